//! `flyby train`, `flyby eval`, `flyby experiment`, `flyby bench train`: arguments, the
//! environment they share, progress and printing. Training runs, the experiment catalogue and
//! the bench loop are flyby-codesign's and flyby-rl's.

mod bench;
mod eval;
mod experiment;
mod train;

pub use bench::bench;
pub use eval::eval;
pub use experiment::experiment;
pub use train::train;

use std::path::{Path, PathBuf};

use anyhow::Context;
use flyby_sim::{EnvConfig, Model, Vehicle, VehicleSpec};

use crate::args::{BackendArgs, int_in, non_negative_f64, positive_f64, positive_usize, seed, unit_f64};
use crate::cmd::vehicle::load_vehicle;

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
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, flyby_rl::MAX_TOTAL_STEPS))]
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
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, flyby_rl::MAX_TOTAL_STEPS))]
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
