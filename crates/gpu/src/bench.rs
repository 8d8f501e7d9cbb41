//! Throughput of both backends, measured in one run (`flyby bench gpu`, `flyby bench train`):
//! env steps per second of the batched simulator and PPO training samples per second, for one
//! agent and for a cohort.

use std::sync::Arc;
use std::time::Instant;

use flyby_rl::{SimVecEnv, TrainConfig, Trainer};
use flyby_sim::{EnvConfig, Task, Vehicle};
use rayon::prelude::*;
use serde::Serialize;

use crate::context::{Gpu, GpuInfo};
use crate::error::{GpuError, Result};
use crate::trainer::{AgentSpec, GpuTrainer};

/// One training throughput measurement.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBench {
    pub backend: &'static str,
    pub agents: usize,
    pub envs_per_agent: usize,
    pub rollout_steps: usize,
    /// Timed updates per agent (after one warm-up update).
    pub updates: usize,
    /// Samples (env steps collected and trained on) of all agents per second.
    pub samples_per_s: f64,
    /// Rollout and update seconds of the timed updates (the GPU trainer's split).
    pub rollout_s: f64,
    pub update_s: f64,
    pub wall_s: f64,
}

fn check(agents: usize, updates: usize) -> Result<()> {
    if agents == 0 || agents > crate::trainer::MAX_AGENTS {
        return Err(GpuError::invalid(
            "benchmark agents",
            format!("must lie in 1..={} (got {agents})", crate::trainer::MAX_AGENTS),
        ));
    }
    if updates == 0 {
        return Err(GpuError::invalid("benchmark updates", "must be at least 1"));
    }
    Ok(())
}

/// `agents` CPU trainers (default vehicle, `task`, seeds 1..) over the rayon pool, one warm-up
/// update then `updates` timed ones each.
pub fn train_cpu(task: &Task, cfg: &TrainConfig, agents: usize, updates: usize) -> Result<TrainBench> {
    check(agents, updates)?;
    let vehicle = Vehicle::default_450();
    let mut trainers = (0..agents)
        .map(|a| {
            let env = SimVecEnv::new(&vehicle, task, &EnvConfig::default(), cfg.num_envs, a as u64 + 1)?;
            Ok(Trainer::new(env, cfg.clone(), a as u64 + 1)?)
        })
        .collect::<Result<Vec<_>>>()?;
    trainers
        .par_iter_mut()
        .try_for_each(|t| t.iterate().map(|_| ()))?;
    let start = Instant::now();
    let splits = trainers
        .par_iter_mut()
        .map(|t| {
            let (mut r, mut u) = (0.0, 0.0);
            for _ in 0..updates {
                let m = t.iterate()?;
                r += m.rollout_s;
                u += m.update_s;
            }
            Ok((r, u))
        })
        .collect::<std::result::Result<Vec<_>, flyby_rl::RlError>>()?;
    let wall = start.elapsed().as_secs_f64();
    let samples = (agents * updates * cfg.batch_size()) as f64;
    let k = agents as f64;
    Ok(TrainBench {
        backend: "cpu",
        agents,
        envs_per_agent: cfg.num_envs,
        rollout_steps: cfg.rollout_steps,
        updates,
        samples_per_s: samples / wall,
        rollout_s: splits.iter().map(|s| s.0).sum::<f64>() / k,
        update_s: splits.iter().map(|s| s.1).sum::<f64>() / k,
        wall_s: wall,
    })
}

/// A GPU cohort of `agents` (default vehicle, seeds 1..), one warm-up update then
/// `updates` timed ones.
pub fn train_gpu(
    gpu: &Arc<Gpu>,
    task: &Task,
    cfg: &TrainConfig,
    agents: usize,
    updates: usize,
) -> Result<TrainBench> {
    check(agents, updates)?;
    let vehicle = Vehicle::default_450();
    let specs: Vec<AgentSpec<'_>> = (0..agents)
        .map(|a| AgentSpec {
            vehicle: &vehicle,
            seed: a as u64 + 1,
            start: Default::default(),
        })
        .collect();
    let mut cfg = cfg.clone();
    cfg.total_steps = cfg.total_steps.max((cfg.batch_size() * (updates + 1)) as u64);
    let mut t = GpuTrainer::new(gpu.clone(), &specs, task, &EnvConfig::default(), cfg.clone())?;
    t.iterate()?;
    let start = Instant::now();
    let (mut r, mut u) = (0.0, 0.0);
    for _ in 0..updates {
        let ms = t.iterate()?;
        if let Some(Some(Ok(m))) = ms.first() {
            r += m.rollout_s;
            u += m.update_s;
        }
        if let Some(Err(e)) = ms.into_iter().flatten().find(|m| m.is_err()) {
            return Err(e.into());
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let samples = (agents * updates * cfg.batch_size()) as f64;
    Ok(TrainBench {
        backend: "gpu",
        agents,
        envs_per_agent: cfg.num_envs,
        rollout_steps: cfg.rollout_steps,
        updates,
        samples_per_s: samples / wall,
        rollout_s: r,
        update_s: u,
        wall_s: wall,
    })
}

/// GPU env steps/s at `envs` envs, timed for about `seconds` (16 steps per submission; a
/// first short run sizes the timed one).
pub fn gpu_env_steps(gpu: &Gpu, vehicle: &Vehicle, task: &Task, envs: usize, seconds: f64) -> Result<f64> {
    const PER_SUBMIT: usize = 16;
    let cfg = EnvConfig::default();
    let first = crate::env::bench_steps(gpu, vehicle, task, &cfg, envs, PER_SUBMIT, 1)?;
    let submits = (seconds * first / (PER_SUBMIT * envs) as f64)
        .ceil()
        .clamp(1.0, 100_000.0) as usize;
    crate::env::bench_steps(gpu, vehicle, task, &cfg, envs, PER_SUBMIT, submits)
}

/// One env throughput row: both backends at `envs`.
#[derive(Clone, Debug, Serialize)]
pub struct EnvRow {
    pub envs: usize,
    pub cpu_steps_per_s: f64,
    pub gpu_steps_per_s: f64,
}

/// One training row: both backends with `agents` agents.
#[derive(Clone, Debug, Serialize)]
pub struct TrainRow {
    pub agents: usize,
    pub cpu: TrainBench,
    pub gpu: TrainBench,
}

/// `flyby bench gpu`'s report.
#[derive(Clone, Debug, Serialize)]
pub struct GpuBenchReport {
    pub adapter: String,
    pub driver: String,
    pub software: bool,
    pub cpu_threads: usize,
    pub task: String,
    pub env: Vec<EnvRow>,
    pub train: Vec<TrainRow>,
    pub wall_s: f64,
}

/// What `flyby bench gpu` measures.
#[derive(Clone, Debug)]
pub struct GpuBenchPlan {
    pub env_sizes: Vec<usize>,
    /// Seconds per env measurement (each backend).
    pub seconds: f64,
    pub agents: Vec<usize>,
    pub train: TrainConfig,
    /// Timed updates per training measurement.
    pub updates: usize,
}

/// Runs the plan on `gpu` and on the CPU, row by row; `progress` hears each finished row.
pub fn gpu_bench(
    gpu: &Arc<Gpu>,
    task: &Task,
    plan: &GpuBenchPlan,
    progress: &mut dyn FnMut(&str),
) -> Result<GpuBenchReport> {
    let start = Instant::now();
    let info: &GpuInfo = gpu.info();
    let vehicle = Vehicle::default_450();
    let threads = rayon::current_num_threads();
    let mut env = Vec::new();
    for &n in &plan.env_sizes {
        let cpu = flyby_sim::bench::measure(&vehicle, task, &EnvConfig::default(), n, threads, plan.seconds)?;
        let g = gpu_env_steps(gpu, &vehicle, task, n, plan.seconds)?;
        progress(&format!(
            "env N = {n}: cpu {:.3e} steps/s, gpu {:.3e} steps/s",
            cpu.steps_per_s, g
        ));
        env.push(EnvRow {
            envs: n,
            cpu_steps_per_s: cpu.steps_per_s,
            gpu_steps_per_s: g,
        });
    }
    let mut train = Vec::new();
    for &k in &plan.agents {
        let cpu = train_cpu(task, &plan.train, k, plan.updates)?;
        let g = train_gpu(gpu, task, &plan.train, k, plan.updates)?;
        progress(&format!(
            "training, {k} agent(s): cpu {:.3e} samples/s, gpu {:.3e} samples/s",
            cpu.samples_per_s, g.samples_per_s
        ));
        train.push(TrainRow {
            agents: k,
            cpu,
            gpu: g,
        });
    }
    Ok(GpuBenchReport {
        adapter: info.to_string(),
        driver: format!("{} {}", info.driver, info.driver_info),
        software: info.software,
        cpu_threads: threads,
        task: task.name().to_string(),
        env,
        train,
        wall_s: start.elapsed().as_secs_f64(),
    })
}
