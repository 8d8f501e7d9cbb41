//! The paper's training studies (`flyby experiment NAME`): which experiments exist, the
//! variants each compares, and the loop that trains every variant once per seed. Front ends
//! pass [`ExperimentHooks`] for progress and to keep each run's files; plotting is theirs.

use flyby_rl::{TrainConfig, UpdateMetrics};
use flyby_sim::{EnvConfig, Task, Vehicle};

use crate::error::CodesignError;
use crate::training::{NoHooks, RunOutcome, RunSpec, train};

/// The experiments, by name.
pub const EXPERIMENTS: [&str; 5] = [
    "lr-schedule",
    "episode-length",
    "target-distance",
    "entropy",
    "curriculum",
];

/// One configuration an experiment compares.
#[derive(Clone, Debug)]
pub struct Variant {
    /// The legend entry.
    pub label: String,
    /// Task name.
    pub task: String,
    pub cfg: TrainConfig,
    /// Overrides the environment's episode length.
    pub episode_steps: Option<u32>,
}

/// The variants of experiment `name`, each a copy of `base` with the experiment's changes and
/// `steps` environment steps (default: the experiment's own). `UnknownName` for a name not in
/// [`EXPERIMENTS`].
pub fn experiment_variants(
    name: &str,
    base: &TrainConfig,
    steps: Option<u64>,
) -> Result<Vec<Variant>, CodesignError> {
    let steps = |d: u64| steps.unwrap_or(d);
    let v = |label: &str, task: &str, cfg: TrainConfig, ep: Option<u32>| Variant {
        label: label.into(),
        task: task.into(),
        cfg,
        episode_steps: ep,
    };
    Ok(match name {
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
        other => {
            return Err(CodesignError::UnknownName {
                what: "experiment",
                name: other.to_string(),
                known: EXPERIMENTS.iter().map(|s| s.to_string()).collect(),
            });
        }
    })
}

/// Callbacks of [`run_experiment`]. Every method has a default that does nothing.
pub trait ExperimentHooks {
    /// Before each run.
    fn run_started(&mut self, _variant: &Variant, _seed: u64) {}
    /// After each run (e.g. to keep its policy and metrics).
    fn run_finished(&mut self, _variant: &Variant, _seed: u64, _outcome: &RunOutcome) {}
    /// Polled after every run: `true` ends the experiment there (the runs so far are returned).
    fn cancelled(&mut self) -> bool {
        false
    }
}

/// Every run of one variant: the update metrics of each seed, in seed order.
#[derive(Clone, Debug)]
pub struct VariantRuns {
    pub label: String,
    pub runs: Vec<Vec<UpdateMetrics>>,
}

/// Trains every variant with seeds `0..seeds` on `vehicle` (the environment `env_cfg`, its
/// episode length replaced where a variant sets one), variant by variant.
pub fn run_experiment(
    variants: &[Variant],
    vehicle: &Vehicle,
    env_cfg: &EnvConfig,
    seeds: u64,
    hooks: &mut dyn ExperimentHooks,
) -> Result<Vec<VariantRuns>, CodesignError> {
    let mut results = Vec::new();
    for var in variants {
        let task = Task::from_name(&var.task)?;
        let mut env_cfg = env_cfg.clone();
        if var.episode_steps.is_some() {
            env_cfg.episode_steps = var.episode_steps;
        }
        let mut runs = Vec::new();
        for seed in 0..seeds {
            hooks.run_started(var, seed);
            let spec = RunSpec {
                task_name: &var.task,
                task: &task,
                vehicle,
                env_cfg: &env_cfg,
                cfg: var.cfg.clone(),
                seed,
                start: Default::default(),
                checkpoint_every: 0,
                eval: None,
            };
            let r = train(&spec, &mut NoHooks)?;
            hooks.run_finished(var, seed, &r);
            runs.push(r.metrics);
            if hooks.cancelled() {
                results.push(VariantRuns {
                    label: var.label.clone(),
                    runs,
                });
                return Ok(results);
            }
        }
        results.push(VariantRuns {
            label: var.label.clone(),
            runs,
        });
    }
    Ok(results)
}

/// A mean curve over runs and its one-standard-deviation band: at each update index (up to
/// the shortest run), the mean and `mean -+ std` of each run's latest value of `f` so far
/// (runs without one yet are left out), against the first run's step count.
#[allow(clippy::type_complexity)]
pub fn mean_band(
    runs: &[Vec<UpdateMetrics>],
    f: impl Fn(&UpdateMetrics) -> Option<f64>,
) -> (Vec<(f64, f64)>, Vec<(f64, f64, f64)>) {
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
