//! `flyby train`, `flyby eval`, `flyby experiment`, `flyby bench train`

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use flyby_rl::{PointMass, Policy, SimVecEnv, TrainConfig, Trainer, UpdateMetrics, VecEnv, evaluate};
use flyby_sim::{EnvConfig, Model, Task, Vehicle, VehicleSpec};
use indicatif::{ProgressBar, ProgressStyle};

use super::vehicle::load_vehicle;
use crate::plot::{self, Panel, Series};

/// Environment options shared by train and eval.
#[derive(clap::Args, Clone, Debug)]
pub struct EnvArgs {
    /// Vehicle TOML file, or `default` / `crazyflie` (default: the 450-class quad)
    #[arg(long)]
    pub vehicle: Option<String>,
    /// Force model: per-rotor BEM tables or the paper's direct ("ideal") model
    #[arg(long, value_parser = ["bem", "ideal"])]
    pub model: Option<String>,
    /// Override the task's episode length (steps)
    #[arg(long)]
    pub episode_steps: Option<u32>,
}

/// Arguments of `flyby train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Task: hover, reach-2, reach-5, reach-10, figure8, gates9, or a task TOML file
    #[arg(long)]
    pub task: String,
    #[command(flatten)]
    pub env: EnvArgs,
    /// Training configuration TOML (see configs/train/); flags override it
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Total environment steps (samples)
    #[arg(long)]
    pub steps: Option<u64>,
    /// Advance through the task's curriculum levels (`--curriculum=false` turns a config's off)
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub curriculum: Option<bool>,
    /// Start at this curriculum level
    #[arg(long)]
    pub level: Option<usize>,
    /// Parallel environments
    #[arg(long)]
    pub envs: Option<usize>,
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long)]
    pub ent_coef: Option<f64>,
    /// Normalise observations (running mean / variance)
    #[arg(long)]
    pub normalize_obs: Option<bool>,
    /// Scale rewards by the running std of the discounted return
    #[arg(long)]
    pub normalize_reward: Option<bool>,
    /// Output policy file (.safetensors); metrics go to <out>.metrics.jsonl
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the training curves (PNG or SVG by extension)
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Save a checkpoint every N updates
    #[arg(long, default_value_t = 10)]
    pub checkpoint_every: usize,
    /// Evaluate (mean action, at the current level) every N updates and stop once the success
    /// rate reaches --stop-at (with --curriculum: at the last level)
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// Success rate at which periodic evaluation stops training
    #[arg(long, default_value_t = 0.95)]
    pub stop_at: f64,
    /// Episodes of each periodic evaluation
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Print the final summary as one JSON object on stdout
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `flyby eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    #[arg(long)]
    pub policy: PathBuf,
    #[arg(long)]
    pub task: String,
    /// Vehicle, model and episode length; default: those stored in the policy file
    #[command(flatten)]
    pub env: EnvArgs,
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Curriculum level to evaluate at (default: the level the policy reached)
    #[arg(long)]
    pub level: Option<usize>,
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `flyby experiment`.
#[derive(clap::Args)]
pub struct ExperimentArgs {
    /// lr-schedule, episode-length, target-distance, entropy, curriculum
    pub name: String,
    /// Seeds per variant
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Environment steps per run (default depends on the study)
    #[arg(long)]
    pub steps: Option<u64>,
    /// Output directory for metrics, policies and the plot
    #[arg(long, default_value = "out/experiments")]
    pub out: PathBuf,
    /// Base training configuration the study varies (default: the paper's, configs/train/paper.toml)
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub env: EnvArgs,
}

/// Arguments of `flyby bench train`.
#[derive(clap::Args)]
pub struct BenchTrainArgs {
    #[arg(long, default_value_t = 160)]
    pub envs: usize,
    /// Steps per env per rollout
    #[arg(long, default_value_t = 128)]
    pub rollout_steps: usize,
    /// Timed updates (after one warm-up update)
    #[arg(long, default_value_t = 5)]
    pub updates: usize,
    /// Environment: a task name (simulator, BEM model) or `point-mass` (the learner's analytic env)
    #[arg(long, default_value = "hover")]
    pub env: String,
    #[arg(long)]
    pub json: bool,
}

// ----------------------------------------------------------------------------- helpers

type Curve = Vec<(f64, f64)>;
type Band = Vec<(f64, f64, f64)>;

fn vehicle_from(args: &EnvArgs, stored: Option<&str>) -> anyhow::Result<Vehicle> {
    match (&args.vehicle, stored) {
        (Some(v), _) => load_vehicle(v),
        (None, Some(json)) if !json.is_empty() => {
            let spec: VehicleSpec = serde_json::from_str(json)
                .context("the policy file's vehicle metadata is not a vehicle spec")?;
            Vehicle::from_spec(spec, "policy file").context("rebuilding the policy's vehicle")
        }
        _ => Ok(Vehicle::default_450()),
    }
}

fn env_config_from(args: &EnvArgs, stored: Option<&str>) -> anyhow::Result<EnvConfig> {
    let mut cfg = match stored {
        Some(s) if !s.is_empty() => {
            serde_json::from_str(s).context("the policy file's env_config metadata is not valid")?
        }
        _ => EnvConfig::default(),
    };
    if let Some(m) = &args.model {
        cfg.model = m
            .parse::<Model>()
            .map_err(|e| anyhow::anyhow!(e))
            .context("--model")?;
    }
    if let Some(s) = args.episode_steps {
        cfg.episode_steps = Some(s);
    }
    Ok(cfg)
}

fn metrics_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".metrics.jsonl");
    PathBuf::from(s)
}

fn build_config(args: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let mut cfg = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(v) = args.steps {
        cfg.total_steps = v;
    }
    if let Some(v) = args.curriculum {
        cfg.curriculum = v;
    }
    if let Some(v) = args.level {
        cfg.start_level = v;
    }
    if let Some(v) = args.envs {
        cfg.num_envs = v;
    }
    if let Some(v) = args.lr {
        cfg.learning_rate = v;
    }
    if let Some(v) = args.ent_coef {
        cfg.ent_coef = v;
    }
    if let Some(v) = args.normalize_obs {
        cfg.normalize_obs = v;
    }
    if let Some(v) = args.normalize_reward {
        cfg.normalize_reward = v;
    }
    cfg.validate("command-line flags")?;
    Ok(cfg)
}

/// One training run with progress, metrics, checkpoints and optional early stop.
struct RunSpec<'a> {
    task_name: &'a str,
    task: &'a Task,
    vehicle: &'a Vehicle,
    env_cfg: &'a EnvConfig,
    cfg: TrainConfig,
    seed: u64,
    out: &'a Path,
    checkpoint_every: usize,
    eval_every: Option<usize>,
    stop_at: f64,
    eval_episodes: usize,
    progress: bool,
}

struct RunResult {
    metrics: Vec<UpdateMetrics>,
    wall_s: f64,
    eval: Option<flyby_rl::EvalReport>,
    stopped_early: bool,
}

fn make_policy(t: &Trainer<SimVecEnv>, spec: &RunSpec<'_>) -> anyhow::Result<Policy> {
    let mut p = Policy::from_trainer(t, &serde_json::to_string(&spec.vehicle.spec)?, spec.task_name);
    p.info.env_config = serde_json::to_string(spec.env_cfg)?;
    Ok(p)
}

fn eval_policy(
    p: &Policy,
    vehicle: &Vehicle,
    task: &Task,
    env_cfg: &EnvConfig,
    episodes: usize,
    seed: u64,
    level: usize,
) -> anyhow::Result<flyby_rl::EvalReport> {
    let mut env =
        SimVecEnv::new(vehicle, task, env_cfg, episodes, seed).context("building the evaluation env")?;
    if level > 0 {
        env.set_level(level);
        env.inner_mut().reset_all();
    }
    let max = env.inner().episode_steps() as usize + 10;
    Ok(evaluate(p, &mut env, max)?)
}

fn run_training(spec: &RunSpec<'_>) -> anyhow::Result<RunResult> {
    let started = Instant::now();
    let n = spec.cfg.num_envs;
    let env = SimVecEnv::new(spec.vehicle, spec.task, spec.env_cfg, n, spec.seed)
        .context("building the training environment")?;
    let mut t = Trainer::new(env, spec.cfg.clone(), spec.seed)?;
    let total = spec.cfg.num_updates() as u64 * spec.cfg.batch_size() as u64;
    let bar = if spec.progress {
        ProgressBar::new(total)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {human_pos}/{human_len} steps {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let mpath = metrics_path(spec.out);
    if let Some(parent) = spec.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let mut mfile = std::io::BufWriter::new(
        std::fs::File::create(&mpath).with_context(|| format!("creating {}", mpath.display()))?,
    );
    let mut metrics = Vec::new();
    let mut last_ret = None;
    let mut eval = None;
    let mut stopped_early = false;
    while !t.is_done() {
        let m = match t.iterate() {
            Ok(m) => m,
            Err(e) => {
                bar.abandon();
                // The trainer restored the last good parameters: keep them as the checkpoint.
                if t.updates_done() > 0 {
                    make_policy(&t, spec)?.save(spec.out)?;
                }
                return Err(e).with_context(|| {
                    format!(
                        "training stopped; the last good policy is in {}",
                        spec.out.display()
                    )
                });
            }
        };
        last_ret = m.mean_return.or(last_ret);
        bar.set_position(m.steps);
        bar.set_message(format!(
            "{:.0} steps/s | return {} | success {:.2} | level {}",
            m.steps_per_s,
            last_ret.map_or("-".into(), |r: f64| format!("{r:.1}")),
            m.success_rate,
            m.next_level
        ));
        let upd = m.update;
        let mut line = serde_json::to_value(&m)?;
        let mut stop = false;
        if let Some(k) = spec.eval_every
            && k > 0
            && upd % k == 0
        {
            let p = make_policy(&t, spec)?;
            let r = eval_policy(
                &p,
                spec.vehicle,
                spec.task,
                spec.env_cfg,
                spec.eval_episodes,
                spec.seed ^ 0xE7A1,
                t.level(),
            )?;
            let msg = format!(
                "update {upd} ({} steps, {:.1} s): eval success {:.2}, return {:.1}",
                m.steps,
                started.elapsed().as_secs_f64(),
                r.success_rate,
                r.mean_return
            );
            if bar.is_hidden() && spec.progress {
                eprintln!("{msg}");
            } else {
                bar.println(msg);
            }
            line["eval_success_rate"] = r.success_rate.into();
            line["eval_mean_return"] = r.mean_return.into();
            line["eval_wall_s"] = started.elapsed().as_secs_f64().into();
            eval = Some(r);
            // Stop only once the curriculum (if any) is at its last level.
            let top = t.level() + 1 >= t.env().num_levels() || !t.config().curriculum;
            stop = top && r.success_rate >= spec.stop_at;
        }
        serde_json::to_writer(&mut mfile, &line)?;
        mfile.write_all(b"\n")?;
        mfile.flush()?; // whole lines, so the file can be followed while training runs
        metrics.push(m);
        if spec.checkpoint_every > 0 && upd % spec.checkpoint_every == 0 {
            make_policy(&t, spec)?.save(spec.out)?;
        }
        if stop {
            stopped_early = true;
            break;
        }
    }
    mfile.flush()?;
    make_policy(&t, spec)?.save(spec.out)?;
    let wall_s = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    Ok(RunResult {
        metrics,
        wall_s,
        eval,
        stopped_early,
    })
}

fn curves(metrics: &[UpdateMetrics]) -> (Curve, Curve, Curve) {
    let ret = metrics
        .iter()
        .filter_map(|m| m.mean_return.map(|r| (m.steps as f64, r)))
        .collect();
    let succ = metrics.iter().map(|m| (m.steps as f64, m.success_rate)).collect();
    let lvl = metrics
        .iter()
        .map(|m| (m.steps as f64, m.next_level as f64))
        .collect();
    (ret, succ, lvl)
}

// ----------------------------------------------------------------------------- train

pub fn train(args: TrainArgs) -> anyhow::Result<()> {
    let cfg = build_config(&args)?;
    let task = Task::from_name(&args.task).with_context(|| format!("task `{}`", args.task))?;
    let vehicle = vehicle_from(&args.env, None)?;
    let env_cfg = env_config_from(&args.env, None)?;
    let spec = RunSpec {
        task_name: &args.task,
        task: &task,
        vehicle: &vehicle,
        env_cfg: &env_cfg,
        cfg,
        seed: args.seed,
        out: &args.out,
        checkpoint_every: args.checkpoint_every,
        eval_every: args.eval_every,
        stop_at: args.stop_at,
        eval_episodes: args.eval_episodes,
        progress: true,
    };
    let r = run_training(&spec)?;
    let last = r.metrics.last();
    if let Some(path) = &args.plot {
        let (ret, succ, lvl) = curves(&r.metrics);
        let mut p1 = Panel::new(
            format!("{}: episode return", args.task),
            "environment steps",
            "mean return",
        );
        p1.push(Series::line("return", ret, 0));
        let mut p2 = Panel::new(
            "success rate and level",
            "environment steps",
            "success rate / level",
        );
        p2.push(Series::line("success rate (window)", succ, 1));
        p2.push(Series::line("curriculum level", lvl, 2));
        plot::draw(path, &[p1, p2], 2)?;
    }
    let summary = serde_json::json!({
        "policy": args.out,
        "metrics": metrics_path(&args.out),
        "steps": last.map_or(0, |m| m.steps),
        "updates": r.metrics.len(),
        "wall_s": r.wall_s,
        "mean_return": last.and_then(|m| m.mean_return),
        "success_rate": last.map(|m| m.success_rate),
        "level": last.map(|m| m.next_level),
        "eval_success_rate": r.eval.map(|e| e.success_rate),
        "stopped_early": r.stopped_early,
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!(
            "trained {} steps in {:.1} s -> {} (level {}, window success {:.2}{})",
            last.map_or(0, |m| m.steps),
            r.wall_s,
            args.out.display(),
            last.map_or(0, |m| m.next_level),
            last.map_or(0.0, |m| m.success_rate),
            r.eval
                .map_or(String::new(), |e| format!(", eval success {:.2}", e.success_rate)),
        );
    }
    Ok(())
}

// ----------------------------------------------------------------------------- eval

pub fn eval(args: EvalArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let policy = Policy::load(&args.policy)?;
    let task = Task::from_name(&args.task).with_context(|| format!("task `{}`", args.task))?;
    let vehicle = vehicle_from(&args.env, Some(&policy.info.vehicle))?;
    let env_cfg = env_config_from(&args.env, Some(&policy.info.env_config))?;
    policy.check_dims(flyby_sim::OBS_DIM, flyby_sim::ACT_DIM, &args.policy)?;
    let level = args.level.unwrap_or(policy.info.level);
    let probe = SimVecEnv::new(&vehicle, &task, &env_cfg, 1, 0)?;
    if level >= probe.num_levels() {
        bail!(
            "--level {level}: task `{}` has {} levels",
            args.task,
            probe.num_levels()
        );
    }
    let r = eval_policy(
        &policy,
        &vehicle,
        &task,
        &env_cfg,
        args.episodes,
        args.seed,
        level,
    )?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "success_rate": r.success_rate,
                "mean_return": r.mean_return,
                "mean_length": r.mean_length,
                "episodes": r.episodes,
            })
        );
    } else {
        println!(
            "{} on {} (level {level}): success rate {:.3}, mean return {:.2}, mean length {:.1} steps over {} episodes",
            args.policy.display(),
            args.task,
            r.success_rate,
            r.mean_return,
            r.mean_length,
            r.episodes
        );
    }
    Ok(())
}

// ----------------------------------------------------------------------------- experiment

struct Variant {
    label: String,
    task: String,
    cfg: TrainConfig,
    episode_steps: Option<u32>,
}

fn band(runs: &[Vec<UpdateMetrics>], f: impl Fn(&UpdateMetrics) -> Option<f64>) -> (Curve, Band) {
    let len = runs.iter().map(|r| r.len()).min().unwrap_or(0);
    let (mut mean, mut bandv) = (Vec::new(), Vec::new());
    let mut last: Vec<Option<f64>> = vec![None; runs.len()];
    for i in 0..len {
        for (k, r) in runs.iter().enumerate() {
            if let Some(v) = f(&r[i]) {
                last[k] = Some(v);
            }
        }
        let vals: Vec<f64> = last.iter().flatten().copied().collect();
        if vals.is_empty() {
            continue;
        }
        let x = runs[0][i].steps as f64;
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        let sd = (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / vals.len() as f64).sqrt();
        mean.push((x, m));
        bandv.push((x, m - sd, m + sd));
    }
    (mean, bandv)
}

pub fn experiment(args: ExperimentArgs) -> anyhow::Result<()> {
    let base = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    let steps = |d: u64| args.steps.unwrap_or(d);
    let v = |label: &str, task: &str, cfg: TrainConfig, ep: Option<u32>| Variant {
        label: label.into(),
        task: task.into(),
        cfg,
        episode_steps: ep,
    };
    let variants: Vec<Variant> = match args.name.as_str() {
        "lr-schedule" => {
            let s = steps(1_000_000);
            vec![
                v(
                    "linear anneal from 8e-4",
                    "reach-5",
                    TrainConfig {
                        total_steps: s,
                        ..base.clone()
                    },
                    None,
                ),
                v(
                    "constant 1e-4",
                    "reach-5",
                    TrainConfig {
                        total_steps: s,
                        learning_rate: 1e-4,
                        anneal_lr: false,
                        ..base.clone()
                    },
                    None,
                ),
                v(
                    "constant 8e-4",
                    "reach-5",
                    TrainConfig {
                        total_steps: s,
                        anneal_lr: false,
                        ..base.clone()
                    },
                    None,
                ),
            ]
        }
        "episode-length" => {
            let s = steps(1_000_000);
            [200u32, 500, 700]
                .iter()
                .map(|&e| {
                    v(
                        &format!("{e} steps"),
                        "reach-5",
                        TrainConfig {
                            total_steps: s,
                            ..base.clone()
                        },
                        Some(e),
                    )
                })
                .collect()
        }
        "target-distance" => {
            let s = steps(1_000_000);
            ["reach-2", "reach-5", "reach-10"]
                .iter()
                .map(|t| {
                    v(
                        t,
                        t,
                        TrainConfig {
                            total_steps: s,
                            ..base.clone()
                        },
                        None,
                    )
                })
                .collect()
        }
        "entropy" => {
            let s = steps(1_000_000);
            [0.001, 0.006, 0.01, 0.1]
                .iter()
                .map(|&c| {
                    v(
                        &format!("ent {c}"),
                        "reach-5",
                        TrainConfig {
                            total_steps: s,
                            ent_coef: c,
                            ..base.clone()
                        },
                        None,
                    )
                })
                .collect()
        }
        "curriculum" => {
            let s = steps(20_000_000);
            vec![
                v(
                    "with curriculum",
                    "figure8",
                    TrainConfig {
                        total_steps: s,
                        curriculum: true,
                        ..base.clone()
                    },
                    None,
                ),
                v(
                    "without (level 3)",
                    "figure8",
                    TrainConfig {
                        total_steps: s,
                        start_level: 3,
                        ..base.clone()
                    },
                    None,
                ),
            ]
        }
        other => bail!(
            "unknown experiment `{other}`; known: lr-schedule, episode-length, target-distance, entropy, curriculum"
        ),
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let vehicle = vehicle_from(&args.env, None)?;
    let mut results: Vec<(String, Vec<Vec<UpdateMetrics>>)> = Vec::new();
    let total_runs = variants.len() as u64 * args.seeds;
    let bar = ProgressBar::new(total_runs);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs {msg}")
            .expect("template"),
    );
    for var in &variants {
        let task = Task::from_name(&var.task).with_context(|| format!("task `{}`", var.task))?;
        let mut env_cfg = env_config_from(&args.env, None)?;
        if var.episode_steps.is_some() {
            env_cfg.episode_steps = var.episode_steps;
        }
        let mut runs = Vec::new();
        for seed in 0..args.seeds {
            bar.set_message(format!("{} seed {seed}", var.label));
            let slug: String = var
                .label
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
                .collect();
            let out = args.out.join(format!("{}-{slug}-s{seed}.safetensors", args.name));
            let spec = RunSpec {
                task_name: &var.task,
                task: &task,
                vehicle: &vehicle,
                env_cfg: &env_cfg,
                cfg: var.cfg.clone(),
                seed,
                out: &out,
                checkpoint_every: 0,
                eval_every: None,
                stop_at: 2.0,
                eval_episodes: 0,
                progress: false,
            };
            runs.push(run_training(&spec)?.metrics);
            bar.inc(1);
        }
        results.push((var.label.clone(), runs));
    }
    bar.finish_and_clear();
    let mut p_ret = Panel::new(
        format!("{}: episode return", args.name),
        "environment steps",
        "mean return",
    );
    let mut p_second = if args.name == "curriculum" {
        Panel::new("success rate (window)", "environment steps", "success rate")
    } else if args.name == "episode-length" {
        Panel::new("episode length", "environment steps", "mean length (steps)")
    } else {
        Panel::new("success rate (window)", "environment steps", "success rate")
    };
    let mut p_level = Panel::new("curriculum level", "environment steps", "level");
    let mut summary = Vec::new();
    for (k, (label, runs)) in results.iter().enumerate() {
        let (m, b) = band(runs, |u| u.mean_return);
        p_ret.push(Series::line(label.clone(), m.clone(), k).with_band(b));
        let (m2, b2) = if args.name == "episode-length" {
            band(runs, |u| u.mean_length)
        } else {
            band(runs, |u| Some(u.success_rate))
        };
        p_second.push(Series::line(label.clone(), m2.clone(), k).with_band(b2));
        let (m3, b3) = band(runs, |u| Some(u.next_level as f64));
        p_level.push(Series::line(label.clone(), m3, k).with_band(b3));
        let (success, _) = band(runs, |u| Some(u.success_rate));
        let (length, _) = band(runs, |u| u.mean_length);
        summary.push(serde_json::json!({
            "variant": label,
            "final_mean_return": m.last().map(|p| p.1),
            "final_success_rate": success.last().map(|p| p.1),
            "final_mean_length": length.last().map(|p| p.1),
        }));
    }
    let mut panels = vec![p_ret, p_second];
    if args.name == "curriculum" {
        panels.push(p_level);
    }
    let plot_path = args.out.join(format!("{}.svg", args.name));
    plot::draw(&plot_path, &panels, panels.len())?;
    println!(
        "{}",
        serde_json::json!({ "experiment": args.name, "plot": plot_path, "variants": summary })
    );
    Ok(())
}

// ----------------------------------------------------------------------------- bench

pub fn bench(args: BenchTrainArgs) -> anyhow::Result<()> {
    if args.updates == 0 {
        bail!("--updates must be at least 1");
    }
    let cfg = TrainConfig {
        num_envs: args.envs,
        rollout_steps: args.rollout_steps,
        total_steps: (args.envs * args.rollout_steps * (args.updates + 1)) as u64,
        ..TrainConfig::default()
    };
    cfg.validate("bench flags")?;
    let env: Box<dyn VecEnv> = if args.env == "point-mass" {
        Box::new(PointMass::new(args.envs, 1))
    } else {
        let task = Task::from_name(&args.env).with_context(|| format!("task `{}`", args.env))?;
        Box::new(SimVecEnv::new(
            &Vehicle::default_450(),
            &task,
            &EnvConfig::default(),
            args.envs,
            1,
        )?)
    };
    let mut t = Trainer::new(env, cfg.clone(), 1)?;
    let arch = t.net().arch;
    t.iterate()?; // warm-up
    let (mut rollout_s, mut update_s) = (0.0, 0.0);
    let start = Instant::now();
    for _ in 0..args.updates {
        let m = t.iterate()?;
        rollout_s += m.rollout_s;
        update_s += m.update_s;
    }
    let wall = start.elapsed().as_secs_f64();
    let samples = (args.updates * cfg.batch_size()) as f64;
    let flop = flyby_rl::bench::flops_per_sample(&arch, cfg.epochs);
    let sps = samples / wall;
    let gflops = sps * flop / 1e9;
    let threads = flyby_rl::bench::threads();
    let sgemm = flyby_rl::bench::sgemm_gflops(
        flyby_rl::ppo::chunk_rows(cfg.minibatch_size()),
        arch.hidden,
        threads,
        1.0,
    );
    let j = serde_json::json!({
        "env": args.env,
        "envs": args.envs,
        "rollout_steps": args.rollout_steps,
        "epochs": cfg.epochs,
        "minibatches": cfg.minibatches,
        "network": format!("{} x {} tanh", arch.layers, arch.hidden),
        "threads": threads,
        "samples_per_s": sps,
        "flop_per_sample": flop,
        "gflop_per_s": gflops,
        "sgemm_gflop_per_s": sgemm,
        "fraction_of_sgemm": gflops / sgemm,
        "rollout_s": rollout_s,
        "update_s": update_s,
        "wall_s": wall,
    });
    if args.json {
        println!("{j}");
    } else {
        println!(
            "PPO training on `{}`: {:.0} samples/s ({} envs x {} steps, {} epochs x {} minibatches, {} threads)\n  \
             {:.2} MFLOP/sample -> {:.1} GFLOP/s = {:.0}% of the measured sgemm rate ({:.1} GFLOP/s at {}x{}x{})\n  \
             time: rollout {:.2} s, update {:.2} s",
            args.env,
            sps,
            args.envs,
            args.rollout_steps,
            cfg.epochs,
            cfg.minibatches,
            threads,
            flop / 1e6,
            gflops,
            100.0 * gflops / sgemm,
            sgemm,
            flyby_rl::ppo::chunk_rows(cfg.minibatch_size()),
            arch.hidden,
            arch.hidden,
            rollout_s,
            update_s
        );
    }
    Ok(())
}
