//! The environment's settings: the integration step, the episode length override and the
//! domain randomisation, with their documented ranges.

use serde::{Deserialize, Serialize};

use crate::dynamics::Model;
use crate::error::SimError;
use crate::task::{MAX_EPISODE_STEPS, Task};

/// Largest [`DomainRandomization::init_scale`].
pub(crate) const MAX_INIT_SCALE: f64 = 10.0;

/// Domain randomisation, drawn per episode per environment; everything off by default.
/// Fractions are half-widths: a value is scaled by U(1 - f, 1 + f).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DomainRandomization {
    pub mass_frac: f64,
    pub inertia_frac: f64,
    pub motor_tau_frac: f64,
    /// Scales rotor thrust and torque (BEM) or the applied thrust and torques (ideal).
    pub thrust_frac: f64,
    /// Multiplies the task's spawn ranges (position, velocity, tilt, yaw, rates); 1 = as the task says.
    pub init_scale: f64,
}

impl Default for DomainRandomization {
    fn default() -> Self {
        DomainRandomization {
            mass_frac: 0.0,
            inertia_frac: 0.0,
            motor_tau_frac: 0.0,
            thrust_frac: 0.0,
            init_scale: 1.0,
        }
    }
}

/// Environment configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub model: Model,
    /// Integration step, s (the paper: 0.02).
    pub dt: f64,
    /// Overrides the task's episode length (T_max, steps).
    pub episode_steps: Option<u32>,
    pub randomization: DomainRandomization,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            model: Model::Bem,
            dt: 0.02,
            episode_steps: None,
            randomization: DomainRandomization::default(),
        }
    }
}

impl EnvConfig {
    /// Checks every field against its documented range: `dt` in (0, 0.1] s, `episode_steps`
    /// in 1..=[`MAX_EPISODE_STEPS`], randomisation fractions in [0, 0.9), `init_scale` in
    /// [0, [`MAX_INIT_SCALE`]]. `origin` names where the settings came from in the error.
    pub fn validate(&self, origin: &str) -> Result<(), SimError> {
        let bad = |field: &str, rule: String| SimError::invalid(origin, field, rule);
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.1) {
            return Err(bad("dt", format!("must lie in (0, 0.1] s (got {})", self.dt)));
        }
        if let Some(n) = self.episode_steps
            && !(1..=MAX_EPISODE_STEPS).contains(&n)
        {
            return Err(bad(
                "episode_steps",
                format!("must lie in 1..={MAX_EPISODE_STEPS} (got {n})"),
            ));
        }
        let d = &self.randomization;
        for (name, f) in [
            ("randomization.mass_frac", d.mass_frac),
            ("randomization.inertia_frac", d.inertia_frac),
            ("randomization.motor_tau_frac", d.motor_tau_frac),
            ("randomization.thrust_frac", d.thrust_frac),
        ] {
            if !(0.0..0.9).contains(&f) {
                return Err(bad(name, format!("must lie in [0, 0.9) (got {f})")));
            }
        }
        if !(d.init_scale.is_finite() && (0.0..=MAX_INIT_SCALE).contains(&d.init_scale)) {
            return Err(bad(
                "randomization.init_scale",
                format!("must lie in [0, {MAX_INIT_SCALE}] (got {})", d.init_scale),
            ));
        }
        Ok(())
    }
}

/// Checks `cfg` against `task` as [`BatchEnv::new`] does; whether any physical parameter is
/// randomised.
pub(super) fn check_setup(task: &Task, cfg: &EnvConfig) -> Result<bool, SimError> {
    cfg.validate("environment config")?;
    let s = &task.spec;
    let k = cfg.randomization.init_scale;
    // the scaled spawn ball must start inside the task's bounds
    for a in 0..3 {
        let (c, r) = (s.spawn.center_m[a], s.spawn.pos_radius_m * k);
        if !(c - r > s.bounds_min_m[a] && c + r < s.bounds_max_m[a]) {
            return Err(SimError::invalid(
                "environment config",
                "randomization.init_scale",
                format!(
                    "{k} scales task `{}`'s spawn radius to {r} m, which reaches outside its bounds",
                    s.name
                ),
            ));
        }
    }
    let d = &cfg.randomization;
    let dr_on = d.mass_frac > 0.0 || d.inertia_frac > 0.0 || d.motor_tau_frac > 0.0 || d.thrust_frac > 0.0;
    Ok(dr_on)
}
