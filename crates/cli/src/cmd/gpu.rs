//! `flyby bench gpu`: both backends measured in one run (env steps/s, training samples/s).

use std::sync::Arc;

use anyhow::{Context, bail};
use flyby_gpu::{AdapterChoice, Gpu};
use flyby_rl::TrainConfig;
use flyby_sim::Task;

use crate::args::{positive_f64, positive_usize};

/// Arguments of `flyby bench gpu`.
#[derive(clap::Args)]
pub struct BenchGpuArgs {
    /// Environment counts of the env-step rows
    #[arg(long, value_delimiter = ',', default_values_t = [160usize, 4096, 65536, 1_048_576], value_parser = positive_usize)]
    pub envs: Vec<usize>,
    /// Seconds per env measurement and backend
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true, value_parser = positive_f64)]
    pub seconds: f64,
    /// Cohort sizes (agents trained together) of the training rows
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 32], value_parser = positive_usize)]
    pub agents: Vec<usize>,
    /// Environments per agent in the training rows
    #[arg(long, default_value_t = 160, allow_negative_numbers = true, value_parser = positive_usize)]
    pub train_envs: usize,
    /// Steps per env per rollout in the training rows
    #[arg(long, default_value_t = 128, allow_negative_numbers = true, value_parser = positive_usize)]
    pub rollout_steps: usize,
    /// Timed updates per training row (after one warm-up update)
    #[arg(long, default_value_t = 2, allow_negative_numbers = true, value_parser = positive_usize)]
    pub updates: usize,
    /// Task
    #[arg(long, default_value = "hover")]
    pub task: String,
    /// GPU adapter by name (`lavapipe` for Mesa's software Vulkan), `hardware` or `any`
    /// [default: hardware]
    #[arg(long, value_name = "NAME", env = "FLYBY_GPU_ADAPTER")]
    pub gpu_adapter: Option<String>,
    /// Print the report as one JSON object
    #[arg(long)]
    pub json: bool,
}

pub fn bench(a: BenchGpuArgs) -> anyhow::Result<()> {
    let task = Task::from_name(&a.task).with_context(|| format!("task `{}`", a.task))?;
    let choice = a
        .gpu_adapter
        .as_deref()
        .map(AdapterChoice::parse)
        .unwrap_or(AdapterChoice::Hardware);
    let gpu = Arc::new(Gpu::new(&choice).context("--gpu-adapter")?);
    if a.envs.iter().any(|&n| n > flyby_sim::MAX_ENVS) {
        bail!("--envs: each count must be at most {}", flyby_sim::MAX_ENVS);
    }
    let train = TrainConfig {
        num_envs: a.train_envs,
        rollout_steps: a.rollout_steps,
        total_steps: (a.train_envs * a.rollout_steps * (a.updates + 1)) as u64,
        ..TrainConfig::default()
    };
    train.validate("bench flags")?;
    let info = gpu.info().clone();
    eprintln!("adapter: {info}");
    if info.software {
        eprintln!(
            "note: a software rasterizer: these GPU figures check the path, they are not GPU performance"
        );
    }
    let plan = flyby_gpu::bench::GpuBenchPlan {
        env_sizes: a.envs.clone(),
        seconds: a.seconds,
        agents: a.agents.clone(),
        train,
        updates: a.updates,
    };
    let r = flyby_gpu::bench::gpu_bench(&gpu, &task, &plan, &mut |line| eprintln!("  {line}"))?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!(
        "adapter: {}{}",
        r.adapter,
        if r.software {
            " (software rasterizer, not GPU performance)"
        } else {
            ""
        }
    );
    println!(
        "task `{}`, CPU: {} threads, wall {:.0} s",
        r.task, r.cpu_threads, r.wall_s
    );
    println!("| env steps/s | N | CPU | GPU | GPU / CPU |");
    println!("|---|---:|---:|---:|---:|");
    for e in &r.env {
        println!(
            "| | {} | {:.3e} | {:.3e} | {:.2} |",
            e.envs,
            e.cpu_steps_per_s,
            e.gpu_steps_per_s,
            e.gpu_steps_per_s / e.cpu_steps_per_s
        );
    }
    println!("| training samples/s | agents x envs x steps | CPU | GPU | GPU / CPU |");
    println!("|---|---:|---:|---:|---:|");
    for t in &r.train {
        println!(
            "| | {} x {} x {} | {:.3e} | {:.3e} | {:.2} |",
            t.agents,
            t.gpu.envs_per_agent,
            t.gpu.rollout_steps,
            t.cpu.samples_per_s,
            t.gpu.samples_per_s,
            t.gpu.samples_per_s / t.cpu.samples_per_s
        );
    }
    Ok(())
}
