//! `flyby sim ...` and `flyby bench sim`.

use crate::args::{positive_f64, positive_usize};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Subcommand;
use flyby_sim::{Dynamics, EnvConfig, Model, RigidState, Task};

use super::vehicle::load_vehicle;

#[derive(Subcommand)]
pub enum SimCommand {
    /// Apply one action row per step to one vehicle and write its 12-dim state per step
    ///
    /// The output CSV has the header x,y,z,vx,vy,vz,phi,theta,psi,p,q,r; its first row is the
    /// initial state, then one row per action. Rotors start at hover speed. No crash or
    /// bounds checks: pure dynamics, for comparison with an independent implementation.
    Rollout(RolloutArgs),
}

#[derive(clap::Args)]
pub struct RolloutArgs {
    /// Vehicle TOML file, or `default` / `crazyflie`
    #[arg(long)]
    pub vehicle: String,
    /// Force model
    #[arg(long, default_value = "bem", value_parser = ["bem", "ideal"])]
    pub model: String,
    /// Initial state x,y,z,vx,vy,vz,phi,theta,psi,p,q,r (m, m/s, rad, rad/s): |position| <= 1e4 m,
    /// |velocity| <= 1e3 m/s, |phi|, |psi| <= 4 pi rad, |theta| < pi/2 - 0.01 rad, |rates| <= 100 rad/s
    #[arg(long, allow_hyphen_values = true)]
    pub init: String,
    /// CSV of actions T,tx,ty,tz (one row per step, at most 1000000; an optional header line)
    #[arg(long)]
    pub actions: PathBuf,
    /// Output CSV (written only when the whole rollout succeeded)
    #[arg(long)]
    pub out: PathBuf,
    /// Time step, s, in (0, 0.1]
    #[arg(long, default_value_t = 0.02, allow_negative_numbers = true, value_parser = positive_f64)]
    pub dt: f64,
}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {
        SimCommand::Rollout(a) => rollout(a),
    }
}

/// A comma-separated row of f32 values: `Err(k)` names the first field (0-based) that is not a
/// number.
fn parse_row(line: &str) -> Result<Vec<f32>, usize> {
    line.split(',')
        .enumerate()
        .map(|(k, f)| f.trim().parse::<f32>().map_err(|_| k))
        .collect()
}

fn read_actions(path: &Path) -> anyhow::Result<Vec<[f32; 4]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading actions {}", path.display()))?;
    Ok(flyby_sim::parse_actions(&text, &path.display().to_string())?)
}

fn rollout(a: RolloutArgs) -> anyhow::Result<()> {
    let vehicle = load_vehicle(&a.vehicle)?;
    let model: Model = a.model.parse().map_err(anyhow::Error::msg)?;
    if !(a.dt > 0.0 && a.dt <= 0.1) {
        bail!("--dt {}: must lie in (0, 0.1] s", a.dt);
    }
    let init = match parse_row(&a.init) {
        Ok(r) if r.len() == 12 => r,
        Ok(r) => bail!(
            "--init: expected 12 comma-separated numbers x,y,z,vx,vy,vz,phi,theta,psi,p,q,r, got {}",
            r.len()
        ),
        Err(f) => bail!(
            "--init: value {} (`{}`) is not a number (expected x,y,z,vx,vy,vz,phi,theta,psi,p,q,r)",
            f + 1,
            a.init.split(',').nth(f).unwrap_or("").trim()
        ),
    };
    let actions = read_actions(&a.actions)?;
    let dynm = Dynamics::new(&vehicle, model, a.dt);
    let mut s = RigidState::from_state12(init.try_into().expect("12 values"), dynm.hover_motors());
    s.check_range("--init")?;
    let mut csv = String::with_capacity((actions.len() + 2) * 160);
    let write = |csv: &mut String, s: &RigidState| {
        let row: Vec<String> = s.state12().iter().map(|x| x.to_string()).collect();
        csv.push_str(&row.join(","));
        csv.push('\n');
    };
    csv.push_str("x,y,z,vx,vy,vz,phi,theta,psi,p,q,r\n");
    write(&mut csv, &s);
    for (k, act) in actions.iter().enumerate() {
        dynm.step_checked(&mut s, *act, k + 1)
            .with_context(|| format!("rollout stopped; {} not written", a.out.display()))?;
        write(&mut csv, &s);
    }
    flyby_rl::write_atomic(&a.out, csv.as_bytes()).with_context(|| format!("writing {}", a.out.display()))?;
    tracing::info!(steps = actions.len(), out = %a.out.display(), "rollout written");
    Ok(())
}

/// Arguments of `flyby bench sim`.
#[derive(clap::Args)]
pub struct BenchSimArgs {
    /// Number of environments, 1..=1048576 (default: 160, 4096 and 65536)
    #[arg(long, allow_negative_numbers = true, value_parser = positive_usize)]
    pub envs: Option<usize>,
    /// Worker threads, 1..=1024 (default: 1 and 2)
    #[arg(long, allow_negative_numbers = true, value_parser = positive_usize)]
    pub threads: Option<usize>,
    /// Force model
    #[arg(long, default_value = "bem", value_parser = ["bem", "ideal"])]
    pub model: String,
    /// Task the environments fly
    #[arg(long, default_value = "figure8")]
    pub task: String,
    /// Vehicle TOML file, or `default` / `crazyflie`
    #[arg(long, default_value = "default")]
    pub vehicle: String,
    /// Seconds timed per configuration, in (0, 3600]
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true, value_parser = positive_f64)]
    pub seconds: f64,
    /// Print one JSON object to stdout
    #[arg(long)]
    pub json: bool,
}

pub fn bench(a: BenchSimArgs) -> anyhow::Result<()> {
    let vehicle = load_vehicle(&a.vehicle)?;
    let task = Task::from_name(&a.task).with_context(|| format!("loading task {}", a.task))?;
    let model: Model = a.model.parse().map_err(anyhow::Error::msg)?;
    let cfg = EnvConfig {
        model,
        ..EnvConfig::default()
    };
    let envs = a.envs.map_or(vec![160, 4096, 65536], |n| vec![n]);
    let threads = a.threads.map_or(vec![1, 2], |k| vec![k]);
    // everything is checked before the first configuration runs
    if let Some(&n) = envs.iter().find(|&&n| n == 0 || n > flyby_sim::MAX_ENVS) {
        bail!(
            "--envs {n}: must lie in 1..={} (it would need about {:.1} GB)",
            flyby_sim::MAX_ENVS,
            flyby_sim::BatchEnv::memory_estimate(n) as f64 / 1e9
        );
    }
    if let Some(&k) = threads
        .iter()
        .find(|&&k| k == 0 || k > flyby_sim::bench::MAX_BENCH_THREADS)
    {
        bail!(
            "--threads {k}: must lie in 1..={}",
            flyby_sim::bench::MAX_BENCH_THREADS
        );
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= flyby_sim::bench::MAX_BENCH_SECONDS) {
        bail!(
            "--seconds {}: must be a finite number in (0, {}]",
            a.seconds,
            flyby_sim::bench::MAX_BENCH_SECONDS
        );
    }
    let runs = flyby_sim::sweep_runs(&envs, &threads);
    let bar = indicatif::ProgressBar::new(runs.len() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}").expect("template"));
    let results = flyby_sim::bench_sweep(
        &vehicle,
        &task,
        &cfg,
        &runs,
        a.seconds,
        &mut |n, k| bar.set_message(format!("N={n} threads={k}")),
        &mut |_| bar.inc(1),
    )
    .map_err(|((n, k), e)| anyhow::Error::new(e).context(format!("benchmark N={n} threads={k}")))?;
    bar.finish_and_clear();
    if a.json {
        let j = serde_json::json!({
            "model": a.model,
            "task": task.name(),
            "vehicle": vehicle.spec.name,
            "dt_s": cfg.dt,
            "results": results,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        println!(
            "flyby bench sim: model {}, task {}, vehicle {}",
            a.model,
            task.name(),
            vehicle.spec.name
        );
        println!(
            "{:>8} {:>8} {:>16} {:>14} {:>14} {:>12}",
            "envs", "threads", "env steps/s", "ns/env-step", "cpu ns/step", "resets/s"
        );
        for r in &results {
            let cpu = r
                .cpu_ns_per_env_step
                .map_or("-".to_string(), |c| format!("{c:.1}"));
            println!(
                "{:>8} {:>8} {:>16.0} {:>14.1} {:>14} {:>12.0}",
                r.envs, r.threads, r.steps_per_s, r.ns_per_env_step, cpu, r.resets_per_s
            );
        }
    }
    Ok(())
}
