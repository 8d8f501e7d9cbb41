//! The recommended way to train each task: a bundled training configuration
//! (`configs/train/*.toml`, embedded) and the periodic evaluation / stop rule measured with it
//! (BENCHMARKS.md). `flyby train --task T` without `--config` and every co-design study use
//! these, so a defaults-only run trains as well as the tuned command.

use flyby_rl::TrainConfig;
use flyby_sim::{Task, TaskKind};
use serde::Serialize;

use crate::error::CodesignError;
use crate::training::PeriodicEval;

/// Bundled training configurations: (name, TOML).
pub const BUNDLED_CONFIGS: [(&str, &str); 5] = [
    ("hover", include_str!("../../../configs/train/hover.toml")),
    ("reach", include_str!("../../../configs/train/reach.toml")),
    ("figure8", include_str!("../../../configs/train/figure8.toml")),
    (
        "figure8-no-curriculum",
        include_str!("../../../configs/train/figure8-no-curriculum.toml"),
    ),
    ("paper", include_str!("../../../configs/train/paper.toml")),
];

/// A bundled training configuration by name (see [`BUNDLED_CONFIGS`]).
pub fn bundled_config(name: &str) -> Result<TrainConfig, CodesignError> {
    let (_, text) =
        BUNDLED_CONFIGS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| CodesignError::UnknownName {
                what: "training configuration",
                name: name.to_string(),
                known: BUNDLED_CONFIGS.iter().map(|(n, _)| n.to_string()).collect(),
            })?;
    Ok(TrainConfig::from_toml_str(
        text,
        &format!("embedded:configs/train/{name}.toml"),
    )?)
}

/// How a task is trained by default.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Recipe {
    /// Name of the bundled configuration.
    pub config_name: &'static str,
    pub config: TrainConfig,
    /// Periodic evaluation and stop rule.
    pub eval: PeriodicEval,
}

impl Recipe {
    /// The recommended recipe for a task, chosen by its kind, so a task file of one's own gets
    /// the recipe of its kind: hover -> `hover.toml`, evaluate every 10 updates on 100 episodes,
    /// stop at 0.95; reach -> `reach.toml`, same rule; waypoint tracks -> `figure8.toml`
    /// (curriculum), every 20 updates, stop at 0.8 at the last level; gate tracks ->
    /// `figure8.toml`, stop at 0.7 (the measured commands of BENCHMARKS.md).
    pub fn for_task(task: &Task) -> Recipe {
        let (config_name, every, stop_at) = match task.spec.kind {
            TaskKind::Hover => ("hover", 10, 0.95),
            TaskKind::Reach => ("reach", 10, 0.95),
            TaskKind::Waypoints => ("figure8", 20, 0.8),
            TaskKind::Gates => ("figure8", 20, 0.7),
        };
        Recipe {
            config_name,
            config: bundled_config(config_name).expect("bundled configs are valid (tested)"),
            eval: PeriodicEval {
                every,
                episodes: 100,
                stop_at,
            },
        }
    }
}
