//! `flyby train`, `flyby eval`, `flyby experiment`, `flyby bench train`

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, bail};
use flyby_codesign::{
    self as codesign, CodesignError, PeriodicEval, Recipe, RunSpec, StopReason, TrainHooks,
};
use flyby_rl::{EvalReport, PointMass, Policy, SimVecEnv, TrainConfig, Trainer, UpdateMetrics, VecEnv};
use flyby_sim::{EnvConfig, Model, Task, Vehicle, VehicleSpec};
use indicatif::{ProgressBar, ProgressStyle};

use super::vehicle::load_vehicle;
use crate::args::{BackendArgs, int_in, non_negative_f64, positive_f64, positive_usize, seed, unit_f64};
use crate::output::Staged;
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
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, u32::MAX as u64).map(|v| v as u32))]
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
    /// Training configuration TOML (see configs/train/); flags override it. Default: the
    /// task's recommended configuration and stop rule (hover: configs/train/hover.toml,
    /// evaluate every 10 updates, stop at 0.95)
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = seed)]
    pub seed: u64,
    /// Total environment steps (samples)
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, flyby_rl::config::MAX_TOTAL_STEPS))]
    pub steps: Option<u64>,
    /// Advance through the task's curriculum levels (`--curriculum=false` turns a config's off)
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub curriculum: Option<bool>,
    /// Start at this curriculum level
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 0, 1024).map(|v| v as usize))]
    pub level: Option<usize>,
    /// Parallel environments
    #[arg(long, allow_negative_numbers = true, value_parser = positive_usize)]
    pub envs: Option<usize>,
    #[arg(long, allow_negative_numbers = true, value_parser = positive_f64)]
    pub lr: Option<f64>,
    #[arg(long, allow_negative_numbers = true, value_parser = non_negative_f64)]
    pub ent_coef: Option<f64>,
    /// Normalise observations (running mean / variance)
    #[arg(long)]
    pub normalize_obs: Option<bool>,
    /// Scale rewards by the running std of the discounted return
    #[arg(long)]
    pub normalize_reward: Option<bool>,
    /// Output policy file (.safetensors); metrics go to <out>.metrics.jsonl, checkpoints to
    /// <out>.checkpoint.safetensors. Written only when training ends well.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the training curves (PNG or SVG by extension)
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Save a checkpoint every N updates
    #[arg(long, default_value_t = 10, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 0, u32::MAX as u64).map(|v| v as usize))]
    pub checkpoint_every: usize,
    /// Evaluate (mean action, at the current level) every N updates and stop once the success
    /// rate reaches --stop-at (with --curriculum: at the last level); 0 turns it off. Default:
    /// the task's recipe without --config, none with it
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 0, u32::MAX as u64).map(|v| v as usize))]
    pub eval_every: Option<usize>,
    /// Success rate at which periodic evaluation stops training (default: the task's recipe)
    #[arg(long, allow_negative_numbers = true, value_parser = unit_f64)]
    pub stop_at: Option<f64>,
    /// Episodes of each periodic evaluation (default 100)
    #[arg(long, allow_negative_numbers = true, value_parser = positive_usize)]
    pub eval_episodes: Option<usize>,
    #[command(flatten)]
    pub backend: BackendArgs,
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
    #[arg(long, default_value_t = 100, allow_negative_numbers = true, value_parser = positive_usize)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = seed)]
    pub seed: u64,
    /// Curriculum level to evaluate at (default: the level the policy reached)
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 0, 1024).map(|v| v as usize))]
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
    #[arg(long, default_value_t = 3, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, 1000))]
    pub seeds: u64,
    /// Environment steps per run (default depends on the study)
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, flyby_rl::config::MAX_TOTAL_STEPS))]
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
    #[arg(long, default_value_t = 160, allow_negative_numbers = true, value_parser = positive_usize)]
    pub envs: usize,
    /// Steps per env per rollout
    #[arg(long, default_value_t = 128, allow_negative_numbers = true, value_parser = positive_usize)]
    pub rollout_steps: usize,
    /// Timed updates (after one warm-up update)
    #[arg(long, default_value_t = 5, allow_negative_numbers = true, value_parser = positive_usize)]
    pub updates: usize,
    /// Environment: a task name (simulator, BEM model) or `point-mass` (the learner's analytic env)
    #[arg(long, default_value = "hover")]
    pub env: String,
    /// Agents trained at once (a GPU cohort; on the CPU, trainers over the thread pool)
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = positive_usize)]
    pub agents: usize,
    #[command(flatten)]
    pub backend: BackendArgs,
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
    cfg.validate("--model / --episode-steps / the policy's env_config")?;
    Ok(cfg)
}

fn metrics_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".metrics.jsonl");
    PathBuf::from(s)
}

/// Where periodic checkpoints of a run writing `out` go: beside it, under their own name.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".checkpoint.safetensors");
    PathBuf::from(s)
}

/// The configuration: `--config` if given, else the task's recommended one; flags override.
fn build_config(args: &TrainArgs, recipe: &Recipe) -> anyhow::Result<TrainConfig> {
    let mut cfg = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => recipe.config.clone(),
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

/// The CLI's side of a training run: progress bar, metrics lines to a staged file, checkpoints
/// beside the output, and SIGINT / SIGTERM as cancellation.
struct CliHooks {
    bar: ProgressBar,
    metrics: Option<Staged>,
    checkpoint: Option<PathBuf>,
    stop: Arc<AtomicBool>,
    started: Instant,
    last_ret: Option<f64>,
    error: Option<anyhow::Error>,
}

impl TrainHooks for CliHooks {
    fn update(&mut self, m: &UpdateMetrics, line: &serde_json::Value, eval: Option<&EvalReport>) {
        self.last_ret = m.mean_return.or(self.last_ret);
        self.bar.set_position(m.steps);
        self.bar.set_message(format!(
            "{:.0} steps/s | return {} | success {:.2} | level {}",
            m.steps_per_s,
            self.last_ret.map_or("-".into(), |r: f64| format!("{r:.1}")),
            m.success_rate,
            m.next_level
        ));
        if let Some(r) = eval {
            let msg = format!(
                "update {} ({} steps, {:.1} s): eval success {:.2}, return {:.1}",
                m.update,
                m.steps,
                self.started.elapsed().as_secs_f64(),
                r.success_rate,
                r.mean_return
            );
            if self.bar.is_hidden() {
                eprintln!("{msg}");
            } else {
                self.bar.println(msg);
            }
        }
        if let Some(f) = &mut self.metrics
            && self.error.is_none()
        {
            let w = f.writer();
            // whole lines, so the file can be followed while training runs
            if let Err(e) = serde_json::to_writer(&mut *w, line)
                .map_err(std::io::Error::from)
                .and_then(|_| w.write_all(b"\n"))
                .and_then(|_| w.flush())
            {
                self.error = Some(anyhow::Error::new(e).context("writing the metrics file"));
            }
        }
    }

    fn checkpoint(&mut self, policy: &Policy) -> Result<(), CodesignError> {
        match &self.checkpoint {
            Some(path) => policy
                .save(path)
                .map_err(|e| CodesignError::Checkpoint(e.to_string())),
            None => Ok(()),
        }
    }

    fn cancelled(&mut self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.error.is_some()
    }
}

fn progress_bar(total: u64, show: bool) -> ProgressBar {
    let bar = if show {
        ProgressBar::new(total)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {human_pos}/{human_len} steps {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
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
    let task = Task::from_name(&args.task).with_context(|| format!("task `{}`", args.task))?;
    let recipe = Recipe::for_task(&task);
    let cfg = build_config(&args, &recipe)?;
    let vehicle = vehicle_from(&args.env, None)?;
    let env_cfg = env_config_from(&args.env, None)?;
    let eval = match args.eval_every {
        Some(0) => None,
        Some(every) => Some(PeriodicEval {
            every,
            episodes: args.eval_episodes.unwrap_or(recipe.eval.episodes),
            stop_at: args.stop_at.unwrap_or(recipe.eval.stop_at),
        }),
        // No --config: the task's recipe, stop rule included. With a config of one's own the
        // run evaluates only when asked.
        None if args.config.is_none() => Some(PeriodicEval {
            episodes: args.eval_episodes.unwrap_or(recipe.eval.episodes),
            stop_at: args.stop_at.unwrap_or(recipe.eval.stop_at),
            ..recipe.eval
        }),
        None => {
            if args.stop_at.is_some() || args.eval_episodes.is_some() {
                bail!("--stop-at and --eval-episodes need --eval-every (they apply to periodic evaluation)");
            }
            None
        }
    };
    if let Some(e) = &eval {
        e.validate("command-line flags")?;
    }
    // Everything that can be checked is checked before training starts.
    crate::output::check_writable(&args.out, "--out")?;
    if let Some(p) = &args.plot {
        crate::plot::check_path(p).context("--plot")?;
    }
    let mpath = metrics_path(&args.out);
    let ckpt = checkpoint_path(&args.out);
    let backend = args.backend.open()?;
    let stop = crate::signals::stop_flag()?;
    let mut hooks = CliHooks {
        bar: progress_bar(cfg.num_updates() as u64 * cfg.batch_size() as u64, true),
        metrics: Some(Staged::new(&mpath)?),
        checkpoint: (args.checkpoint_every > 0).then(|| ckpt.clone()),
        stop,
        started: Instant::now(),
        last_ret: None,
        error: None,
    };
    let spec = RunSpec {
        task_name: &args.task,
        task: &task,
        vehicle: &vehicle,
        env_cfg: &env_cfg,
        cfg,
        seed: args.seed,
        checkpoint_every: args.checkpoint_every,
        eval,
    };
    let r = match codesign::train_on(&backend, &spec, &mut hooks) {
        Ok(r) => r,
        Err(CodesignError::Diverged(d)) => {
            hooks.bar.abandon();
            let source = &d.source;
            let kept = match &d.last_good {
                Some(p) => {
                    p.save(&ckpt)?;
                    format!("; the last good policy is in {}", ckpt.display())
                }
                None => String::new(),
            };
            bail!(
                "training stopped: {source}{kept} ({} left unchanged)",
                args.out.display()
            );
        }
        Err(e) => {
            hooks.bar.abandon();
            return Err(e.into());
        }
    };
    hooks.bar.finish_and_clear();
    if let Some(e) = hooks.error.take() {
        return Err(e);
    }
    if r.stop == StopReason::Cancelled {
        let ck = if ckpt.exists() {
            format!("; the latest checkpoint is in {}", ckpt.display())
        } else {
            String::new()
        };
        bail!(
            "interrupted after {} updates{ck} ({} left unchanged)",
            r.metrics.len(),
            args.out.display()
        );
    }
    // Output files only now, each atomically.
    r.policy.save(&args.out)?;
    if let Some(m) = hooks.metrics.take() {
        m.commit()?;
    }
    if ckpt.exists() {
        std::fs::remove_file(&ckpt).with_context(|| format!("removing the checkpoint {}", ckpt.display()))?;
    }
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
        "metrics": mpath,
        "config": args.config.as_ref().map_or_else(|| format!("embedded:{}", recipe.config_name), |p| p.display().to_string()),
        "steps": last.map_or(0, |m| m.steps),
        "updates": r.metrics.len(),
        "wall_s": r.wall_s,
        "mean_return": last.and_then(|m| m.mean_return),
        "success_rate": last.map(|m| m.success_rate),
        "level": last.map(|m| m.next_level),
        "eval_success_rate": r.eval.map(|e| e.success_rate),
        "stopped_early": r.stop == StopReason::Target,
        "backend": backend.kind(),
        "adapter": backend.gpu().map(|g| g.info().to_string()),
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!(
            "trained {} steps in {:.1} s on {backend} -> {} (level {}, window success {:.2}{})",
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
    let policy = Policy::load(&args.policy)?;
    let task = Task::from_name(&args.task).with_context(|| format!("task `{}`", args.task))?;
    let vehicle = vehicle_from(&args.env, Some(&policy.info.vehicle))?;
    let env_cfg = env_config_from(&args.env, Some(&policy.info.env_config))?;
    policy.check_dims(flyby_sim::OBS_DIM, flyby_sim::ACT_DIM, &args.policy)?;
    let level = policy.eval_level(
        args.level.map(|l| (l, "--level")),
        task.num_levels(),
        &args.task,
        &args.policy,
    )?;
    let r = codesign::evaluate_policy(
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
                checkpoint_every: 0,
                eval: None,
            };
            let r = codesign::train(&spec, &mut codesign::NoHooks)?;
            r.policy.save(&out)?;
            let mut lines = String::new();
            for l in &r.lines {
                lines.push_str(&l.to_string());
                lines.push('\n');
            }
            crate::output::write_atomic(&metrics_path(&out), lines.as_bytes())?;
            runs.push(r.metrics);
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
    let backend = args.backend.open()?;
    if backend.gpu().is_some() || args.agents > 1 {
        return bench_cohort(&args, &cfg, &backend);
    }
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
        "backend": "cpu",
        "agents": 1,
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

/// `flyby bench train` with a GPU backend or several agents: the cohort trainer (GPU) or
/// trainers over the thread pool (CPU), samples of all agents per second.
fn bench_cohort(
    args: &BenchTrainArgs,
    cfg: &TrainConfig,
    backend: &flyby_gpu::Backend,
) -> anyhow::Result<()> {
    if args.env == "point-mass" {
        bail!("--env point-mass runs on the CPU with one agent only (the GPU backend trains the simulator)");
    }
    let task = Task::from_name(&args.env).with_context(|| format!("task `{}`", args.env))?;
    let r = match backend.gpu() {
        Some(g) => flyby_gpu::bench::train_gpu(g, &task, cfg, args.agents, args.updates)?,
        None => flyby_gpu::bench::train_cpu(&task, cfg, args.agents, args.updates)?,
    };
    let mut j = serde_json::to_value(&r)?;
    j["env"] = args.env.clone().into();
    j["adapter"] = backend.gpu().map(|g| g.info().to_string()).into();
    if args.json {
        println!("{j}");
    } else {
        println!(
            "PPO training on `{}` ({backend}): {:.0} samples/s ({} agent(s) x {} envs x {} steps, {} timed updates)\n  \
             time: rollout {:.2} s, update {:.2} s, wall {:.2} s",
            args.env,
            r.samples_per_s,
            r.agents,
            r.envs_per_agent,
            r.rollout_steps,
            r.updates,
            r.rollout_s,
            r.update_s,
            r.wall_s
        );
    }
    Ok(())
}
