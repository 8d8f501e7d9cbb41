//! Tasks as data: hover, reach, waypoint tracks (the figure-8 curriculum) and gate tracks.
//! Every built-in task is a TOML file in `configs/tracks/`, embedded here so the product runs
//! without files; `Task::from_file` loads user tracks in the same format.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// Built-in task files: (name, TOML).
pub const BUILTIN_TASKS: [(&str, &str); 6] = [
    ("hover", include_str!("../../../../configs/tracks/hover.toml")),
    ("reach-2", include_str!("../../../../configs/tracks/reach-2.toml")),
    ("reach-5", include_str!("../../../../configs/tracks/reach-5.toml")),
    (
        "reach-10",
        include_str!("../../../../configs/tracks/reach-10.toml"),
    ),
    ("figure8", include_str!("../../../../configs/tracks/figure8.toml")),
    ("gates9", include_str!("../../../../configs/tracks/gates9.toml")),
];

/// Largest episode length, steps (a task's `episode_steps` or
/// [`EnvConfig::episode_steps`](crate::EnvConfig::episode_steps)): 10^6 steps, 5.6 hours of
/// flight at dt = 0.02 s.
pub const MAX_EPISODE_STEPS: u32 = 1_000_000;
/// Largest |coordinate| of a task's bounds, m (positions stay exact to a millimetre in f32).
pub(crate) const MAX_COORD_M: f64 = 10_000.0;
/// Largest reward coefficient, speed or penalty of a task file (`v_opt_m_s`, `final_bonus`,
/// `crash_penalty`, `waypoint_reward`, `progress_scale`, ...), so that rewards stay finite in f32.
pub(crate) const MAX_REWARD_COEF: f64 = 1e6;

/// What ends an episode successfully.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    /// Hold a point; success judged at the time limit.
    Hover,
    /// One target at `reach_distance_m` in a random horizontal direction.
    Reach,
    /// Reach the level's waypoints in order.
    Waypoints,
    /// Pass the level's gates in order.
    Gates,
}

/// `[spawn]`: initial-state distribution around `center_m`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpawnSpec {
    pub center_m: [f64; 3],
    /// Position offset uniform in a ball of this radius, m.
    pub pos_radius_m: f64,
    /// Velocity uniform in a ball of this radius, m/s.
    pub vel_radius_m_s: f64,
    /// Tilt angle uniform in [0, this], at a uniform azimuth, degrees.
    pub tilt_max_deg: f64,
    /// Yaw uniform in [-this, this], degrees.
    pub yaw_max_deg: f64,
    /// Body rates uniform in a ball of this radius, rad/s.
    pub rate_max_rad_s: f64,
}

/// `[hold]`: the hover success region.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoldSpec {
    pub radius_m: f64,
    pub speed_m_s: f64,
    /// Consecutive steps inside the region needed at the end of the episode.
    pub steps: u32,
}

/// `[[gate]]`: a rectangular opening; passing means crossing its plane along the normal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateSpec {
    pub center_m: [f64; 3],
    /// Heading of the passing direction (normal), degrees from +x toward +y.
    pub yaw_deg: f64,
    /// Elevation of the normal, degrees.
    pub pitch_deg: f64,
    pub width_m: f64,
    pub height_m: f64,
}

/// `[[level]]`: one curriculum level with the paper's Table II parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelSpec {
    /// The paper's difficulty label (0, 1, 1.3, ... 4).
    pub difficulty: f64,
    pub waypoint_threshold_m: f64,
    /// w_base of eq. 24.
    pub waypoint_reward: f64,
    /// alpha of eq. 16.
    pub progress_scale: f64,
    /// Success rate over the window above which the curriculum advances.
    pub success_threshold: f64,
    /// Adds eq. 21's height and alignment terms (the paper's level 1.3).
    pub special: bool,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub waypoints: Vec<[f64; 3]>,
    /// Gate tasks: how many of the track's gates (from the first) this level uses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gates: Option<usize>,
    /// Gate tasks: multiplier on the gate openings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opening_scale: Option<f64>,
}

/// A complete task file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    pub name: String,
    pub kind: TaskKind,
    /// T_max in steps.
    pub episode_steps: u32,
    /// Optimal speed of eq. 18, m/s.
    pub v_opt_m_s: f64,
    /// b_final of eq. 24.
    pub final_bonus: f64,
    /// h_target of eq. 22, m.
    pub height_target_m: f64,
    /// Subtracted from the reward of the step that crashes.
    pub crash_penalty: f64,
    pub bounds_min_m: [f64; 3],
    pub bounds_max_m: [f64; 3],
    /// Crash when the body z axis tilts more than this from vertical, degrees.
    pub max_tilt_deg: f64,
    /// Crash when |body rate| exceeds this, rad/s.
    pub max_rate_rad_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reach_distance_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hold: Option<HoldSpec>,
    pub spawn: SpawnSpec,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub gate: Vec<GateSpec>,
    pub level: Vec<LevelSpec>,
}

/// A validated task.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    pub spec: TaskSpec,
    pub origin: String,
}

impl Task {
    /// A built-in task: "hover", "reach-2", "reach-5", "reach-10", "figure8", "gates9";
    /// a name ending in `.toml` is loaded as a file.
    pub fn from_name(name: &str) -> Result<Task, SimError> {
        if name.ends_with(".toml") {
            return Task::from_file(Path::new(name));
        }
        let (_, text) =
            BUILTIN_TASKS
                .iter()
                .find(|(n, _)| *n == name)
                .ok_or_else(|| SimError::UnknownTask {
                    name: name.to_string(),
                    known: BUILTIN_TASKS
                        .iter()
                        .map(|(n, _)| *n)
                        .collect::<Vec<_>>()
                        .join(", "),
                })?;
        Task::from_toml_str(text, &format!("embedded:{name}.toml"))
    }

    pub fn from_file(path: &Path) -> Result<Task, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Task::from_toml_str(&text, &path.display().to_string())
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<Task, SimError> {
        let spec: TaskSpec = toml::from_str(text).map_err(|e| SimError::from_toml(origin, text, e))?;
        Task::from_spec(spec, origin)
    }

    pub fn from_spec(spec: TaskSpec, origin: &str) -> Result<Task, SimError> {
        let bad = |field: String, rule: String| SimError::invalid(origin, &field, rule);
        let fin = |f: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(bad(f.into(), "must be finite".into()))
            }
        };
        let pos = |f: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(f.into(), format!("must be > 0 (got {v})")))
            }
        };
        let nonneg = |f: &str, v: f64| {
            if v.is_finite() && (0.0..=MAX_REWARD_COEF).contains(&v) {
                Ok(())
            } else {
                Err(bad(
                    f.into(),
                    format!("must lie in [0, {MAX_REWARD_COEF:e}] (got {v})"),
                ))
            }
        };
        let max_steps = MAX_EPISODE_STEPS;
        if !(1..=max_steps).contains(&spec.episode_steps) {
            return Err(bad(
                "episode_steps".into(),
                format!("must lie in 1..={max_steps} (got {})", spec.episode_steps),
            ));
        }
        nonneg("v_opt_m_s", spec.v_opt_m_s)?;
        nonneg("final_bonus", spec.final_bonus)?;
        fin("height_target_m", spec.height_target_m)?;
        nonneg("crash_penalty", spec.crash_penalty)?;
        if !(spec.height_target_m.is_finite() && spec.height_target_m.abs() <= MAX_COORD_M) {
            return Err(bad(
                "height_target_m".into(),
                format!(
                    "must lie in [-{MAX_COORD_M}, {MAX_COORD_M}] m (got {})",
                    spec.height_target_m
                ),
            ));
        }
        for k in 0..3 {
            for (name, v) in [
                ("bounds_min_m", spec.bounds_min_m[k]),
                ("bounds_max_m", spec.bounds_max_m[k]),
            ] {
                if !(v.is_finite() && v.abs() <= MAX_COORD_M) {
                    return Err(bad(
                        format!("{name}[{k}]"),
                        format!("must lie in [-{MAX_COORD_M}, {MAX_COORD_M}] m (got {v})"),
                    ));
                }
            }
            if spec.bounds_min_m[k] >= spec.bounds_max_m[k] {
                return Err(bad(
                    format!("bounds_max_m[{k}]"),
                    "must exceed bounds_min_m".into(),
                ));
            }
        }
        if !(spec.max_tilt_deg > 0.0 && spec.max_tilt_deg < 90.0) {
            return Err(bad(
                "max_tilt_deg".into(),
                "must lie in (0, 90) (Euler-rate singularity)".into(),
            ));
        }
        pos("max_rate_rad_s", spec.max_rate_rad_s)?;
        let s = &spec.spawn;
        let inside = |p: [f64; 3]| (0..3).all(|k| p[k] > spec.bounds_min_m[k] && p[k] < spec.bounds_max_m[k]);
        let outside = |p: [f64; 3]| {
            format!(
                "{p:?} must lie inside the bounds {:?}..{:?}",
                spec.bounds_min_m, spec.bounds_max_m
            )
        };
        if !inside(s.center_m) {
            return Err(bad("spawn.center_m".into(), outside(s.center_m)));
        }
        nonneg("spawn.pos_radius_m", s.pos_radius_m)?;
        // every spawn point (the centre plus the offset ball) starts inside the bounds
        for k in 0..3 {
            let (c, r) = (s.center_m[k], s.pos_radius_m);
            if !(c - r > spec.bounds_min_m[k] && c + r < spec.bounds_max_m[k]) {
                return Err(bad(
                    "spawn.pos_radius_m".into(),
                    format!(
                        "{r} m around spawn.center_m {:?} reaches outside the bounds {:?}..{:?}",
                        s.center_m, spec.bounds_min_m, spec.bounds_max_m
                    ),
                ));
            }
        }
        nonneg("spawn.vel_radius_m_s", s.vel_radius_m_s)?;
        nonneg("spawn.rate_max_rad_s", s.rate_max_rad_s)?;
        if !(s.tilt_max_deg >= 0.0 && s.tilt_max_deg < spec.max_tilt_deg) {
            return Err(bad(
                "spawn.tilt_max_deg".into(),
                "must lie in [0, max_tilt_deg)".into(),
            ));
        }
        if !(s.yaw_max_deg >= 0.0 && s.yaw_max_deg <= 180.0) {
            return Err(bad("spawn.yaw_max_deg".into(), "must lie in [0, 180]".into()));
        }
        if spec.level.is_empty() {
            return Err(bad("level".into(), "at least one [[level]] is required".into()));
        }
        match spec.kind {
            TaskKind::Hover => {
                let h = spec
                    .hold
                    .as_ref()
                    .ok_or_else(|| bad("hold".into(), "required for kind = \"hover\"".into()))?;
                pos("hold.radius_m", h.radius_m)?;
                pos("hold.speed_m_s", h.speed_m_s)?;
                if h.steps == 0 || h.steps > spec.episode_steps {
                    return Err(bad("hold.steps".into(), "must lie in 1..=episode_steps".into()));
                }
            }
            TaskKind::Reach => {
                let d = spec
                    .reach_distance_m
                    .ok_or_else(|| bad("reach_distance_m".into(), "required for kind = \"reach\"".into()))?;
                pos("reach_distance_m", d)?;
                // the target lies at this distance from the spawn centre in any horizontal
                // direction: the whole circle must be inside the bounds
                let c = s.center_m;
                for k in 0..2 {
                    if !(c[k] - d > spec.bounds_min_m[k] && c[k] + d < spec.bounds_max_m[k]) {
                        return Err(bad(
                            "reach_distance_m".into(),
                            format!(
                                "targets {d} m around spawn.center_m {c:?} reach outside the bounds {:?}..{:?}",
                                spec.bounds_min_m, spec.bounds_max_m
                            ),
                        ));
                    }
                }
            }
            TaskKind::Waypoints | TaskKind::Gates => {}
        }
        if spec.kind != TaskKind::Reach && spec.reach_distance_m.is_some() {
            return Err(bad(
                "reach_distance_m".into(),
                "only allowed with kind = \"reach\"".into(),
            ));
        }
        if spec.kind != TaskKind::Hover && spec.hold.is_some() {
            return Err(bad("hold".into(), "only allowed with kind = \"hover\"".into()));
        }
        for (g, gate) in spec.gate.iter().enumerate() {
            if !inside(gate.center_m) {
                return Err(bad(format!("gate[{g}].center_m"), outside(gate.center_m)));
            }
            pos(&format!("gate[{g}].width_m"), gate.width_m)?;
            pos(&format!("gate[{g}].height_m"), gate.height_m)?;
            fin(&format!("gate[{g}].yaw_deg"), gate.yaw_deg)?;
            if gate.pitch_deg.is_nan() || gate.pitch_deg.abs() >= 90.0 {
                return Err(bad(
                    format!("gate[{g}].pitch_deg"),
                    "must lie in (-90, 90)".into(),
                ));
            }
        }
        if spec.kind == TaskKind::Gates && spec.gate.is_empty() {
            return Err(bad(
                "gate".into(),
                "kind = \"gates\" needs at least one [[gate]]".into(),
            ));
        }
        if spec.kind != TaskKind::Gates && !spec.gate.is_empty() {
            return Err(bad("gate".into(), "only allowed with kind = \"gates\"".into()));
        }
        for (l, lv) in spec.level.iter().enumerate() {
            let f = |name: &str| format!("level[{l}].{name}");
            fin(&f("difficulty"), lv.difficulty)?;
            pos(&f("waypoint_threshold_m"), lv.waypoint_threshold_m)?;
            nonneg(&f("waypoint_reward"), lv.waypoint_reward)?;
            nonneg(&f("progress_scale"), lv.progress_scale)?;
            if !(lv.success_threshold > 0.0 && lv.success_threshold <= 1.0) {
                return Err(bad(f("success_threshold"), "must lie in (0, 1]".into()));
            }
            for (w, p) in lv.waypoints.iter().enumerate() {
                if !inside(*p) {
                    return Err(bad(format!("level[{l}].waypoints[{w}]"), outside(*p)));
                }
            }
            match spec.kind {
                TaskKind::Waypoints | TaskKind::Hover => {
                    if lv.waypoints.is_empty() {
                        return Err(bad(f("waypoints"), "at least one waypoint is required".into()));
                    }
                    if spec.kind == TaskKind::Hover && lv.waypoints.len() != 1 {
                        return Err(bad(f("waypoints"), "hover takes exactly one point".into()));
                    }
                }
                TaskKind::Reach => {
                    if !lv.waypoints.is_empty() {
                        return Err(bad(
                            f("waypoints"),
                            "reach targets are drawn per episode: leave empty".into(),
                        ));
                    }
                }
                TaskKind::Gates => {
                    let n = lv
                        .gates
                        .ok_or_else(|| bad(f("gates"), "required for kind = \"gates\"".into()))?;
                    if n == 0 || n > spec.gate.len() {
                        return Err(bad(f("gates"), format!("must lie in 1..={}", spec.gate.len())));
                    }
                    pos(&f("opening_scale"), lv.opening_scale.unwrap_or(1.0))?;
                }
            }
            if spec.kind != TaskKind::Gates && (lv.gates.is_some() || lv.opening_scale.is_some()) {
                return Err(bad(f("gates"), "only allowed with kind = \"gates\"".into()));
            }
        }
        Ok(Task {
            spec,
            origin: origin.to_string(),
        })
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Number of curriculum levels (1 for tasks without a curriculum).
    pub fn num_levels(&self) -> usize {
        self.spec.level.len()
    }
}
