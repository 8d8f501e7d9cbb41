//! `flyby sim ...` and `flyby bench sim`.

use std::io::Write;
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
    /// Initial state x,y,z,vx,vy,vz,phi,theta,psi,p,q,r (m, m/s, rad, rad/s)
    #[arg(long, allow_hyphen_values = true)]
    pub init: String,
    /// CSV of actions T,tx,ty,tz (one row per step; an optional header line)
    #[arg(long)]
    pub actions: PathBuf,
    /// Output CSV
    #[arg(long)]
    pub out: PathBuf,
    /// Time step, s
    #[arg(long, default_value_t = 0.02)]
    pub dt: f64,
}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {
        SimCommand::Rollout(a) => rollout(a),
    }
}

fn parse_row(line: &str) -> Option<Vec<f32>> {
    line.split(',').map(|f| f.trim().parse::<f32>().ok()).collect()
}

fn read_actions(path: &Path) -> anyhow::Result<Vec<[f32; 4]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading actions {}", path.display()))?;
    let mut rows = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        match parse_row(line) {
            Some(r) if r.len() == 4 && r.iter().all(|x| x.is_finite()) => rows.push([r[0], r[1], r[2], r[3]]),
            Some(r) => bail!(
                "{}:{}: expected 4 finite numbers T,tx,ty,tz, got {}",
                path.display(),
                k + 1,
                r.len()
            ),
            None if rows.is_empty() && k == 0 => {} // header
            None => bail!("{}:{}: not a row of numbers: {line}", path.display(), k + 1),
        }
    }
    if rows.is_empty() {
        bail!("{}: no action rows", path.display());
    }
    Ok(rows)
}

fn rollout(a: RolloutArgs) -> anyhow::Result<()> {
    let vehicle = load_vehicle(&a.vehicle)?;
    let model: Model = a.model.parse().map_err(anyhow::Error::msg)?;
    if !(a.dt > 0.0 && a.dt <= 0.1) {
        bail!("--dt must lie in (0, 0.1] s");
    }
    let init = parse_row(&a.init).filter(|r| r.len() == 12 && r.iter().all(|x| x.is_finite())).with_context(|| {
        format!("--init must be 12 comma-separated finite numbers x,y,z,vx,vy,vz,phi,theta,psi,p,q,r (got `{}`)", a.init)
    })?;
    if init[7].abs() >= flyby_sim::dynamics::THETA_LIMIT {
        bail!(
            "--init: |theta| must be below {} rad (Euler-rate singularity)",
            flyby_sim::dynamics::THETA_LIMIT
        );
    }
    let actions = read_actions(&a.actions)?;
    let dynm = Dynamics::new(&vehicle, model, a.dt);
    let mut s = RigidState::from_state12(init.clone().try_into().expect("12 values"), dynm.hover_motors());
    let file = std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let write = |w: &mut std::io::BufWriter<std::fs::File>, s: &RigidState| -> std::io::Result<()> {
        let row: Vec<String> = s.state12().iter().map(|x| x.to_string()).collect();
        writeln!(w, "{}", row.join(","))
    };
    writeln!(w, "x,y,z,vx,vy,vz,phi,theta,psi,p,q,r")?;
    write(&mut w, &s)?;
    for act in &actions {
        dynm.step(&mut s, *act);
        write(&mut w, &s)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", a.out.display()))?;
    tracing::info!(steps = actions.len(), out = %a.out.display(), "rollout written");
    Ok(())
}

/// Arguments of `flyby bench sim`.
#[derive(clap::Args)]
pub struct BenchSimArgs {
    /// Number of environments (default: 160, 4096 and 65536)
    #[arg(long)]
    pub envs: Option<usize>,
    /// Worker threads (default: 1 and 2)
    #[arg(long)]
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
    /// Seconds timed per configuration
    #[arg(long, default_value_t = 2.0)]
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
    if envs.contains(&0) || threads.contains(&0) {
        bail!("--envs and --threads must be >= 1");
    }
    let runs: Vec<(usize, usize)> = envs
        .iter()
        .flat_map(|&n| threads.iter().map(move |&k| (n, k)))
        .collect();
    let bar = indicatif::ProgressBar::new(runs.len() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}").expect("template"));
    let mut results = Vec::new();
    for (n, k) in runs {
        bar.set_message(format!("N={n} threads={k}"));
        let r = flyby_sim::bench::measure(&vehicle, &task, &cfg, n, k, a.seconds)
            .with_context(|| format!("benchmark N={n} threads={k}"))?;
        results.push(r);
        bar.inc(1);
    }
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
