//! Training configuration: the paper's Table III / DESIGN-NOTES section 5 as
//! defaults, overridable from a TOML file (unknown keys rejected) and from flags.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Result, RlError};

/// Largest `total_steps` of one run: 10^10 samples (about three hours at a million samples
/// per second). A bigger budget is refused before anything is built.
pub const MAX_TOTAL_STEPS: u64 = 10_000_000_000;
/// Largest `num_envs`.
pub(crate) const MAX_NUM_ENVS: usize = 65_536;
/// Largest `rollout_steps`.
pub(crate) const MAX_ROLLOUT_STEPS: usize = 65_536;
/// Largest rollout, `num_envs * rollout_steps` samples (2^22; the rollout buffer of the
/// simulator's 16 observations and 4 actions then takes about 0.4 GB).
pub(crate) const MAX_BATCH_SAMPLES: usize = 1 << 22;
/// Largest trunk width.
pub(crate) const MAX_HIDDEN: usize = 4096;
/// Largest number of trunk layers.
pub(crate) const MAX_LAYERS: usize = 16;
/// Largest `epochs`.
pub(crate) const MAX_EPOCHS: usize = 1000;
/// Largest `curriculum_window` (episodes).
pub(crate) const MAX_CURRICULUM_WINDOW: usize = 1_000_000;
/// Largest `start_level` a configuration may name (the task's own level count is checked
/// when the trainer is built).
pub(crate) const MAX_LEVEL: usize = 1024;
/// Largest value-loss weight (the policy-gradient term weighs 1).
pub(crate) const MAX_VF_COEF: f64 = 10.0;
/// Largest entropy-bonus weight.
pub(crate) const MAX_ENT_COEF: f64 = 1.0;
/// Largest gradient-norm clip.
pub(crate) const MAX_GRAD_NORM: f64 = 1000.0;
/// Memory a trainer may allocate for its rollout buffer, network copies, optimiser state and
/// minibatch workspaces (8 GiB); see [`TrainConfig::memory_estimate`].
pub const MAX_TRAIN_MEMORY_BYTES: u128 = 8 << 30;

/// `n` bytes in the largest binary unit that keeps it >= 1 (for error messages).
pub(crate) fn human_bytes(n: u128) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = n as f64;
    let mut k = 0;
    while v >= 1024.0 && k + 1 < units.len() {
        v /= 1024.0;
        k += 1;
    }
    if k == 0 {
        format!("{n} B")
    } else {
        format!("{v:.1} {}", units[k])
    }
}

/// PPO hyperparameters and training budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Adam learning rate at the start (Table III: 8e-4).
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to zero over the run.
    pub anneal_lr: bool,
    /// Parallel environments (Table III: up to 160).
    pub num_envs: usize,
    /// Steps per environment per rollout.
    pub rollout_steps: usize,
    /// Optimisation epochs per rollout (4).
    pub epochs: usize,
    /// Minibatches per epoch (4).
    pub minibatches: usize,
    /// PPO clip range epsilon (0.2).
    pub clip: f64,
    /// Discount (0.99).
    pub gamma: f64,
    /// GAE lambda (0.95).
    pub gae_lambda: f64,
    /// Value-loss coefficient c1 (0.5).
    pub vf_coef: f64,
    /// Entropy coefficient c2 (0.01).
    pub ent_coef: f64,
    /// Global gradient-norm clip (0.5).
    pub max_grad_norm: f64,
    /// Adam epsilon (1e-5).
    pub adam_eps: f64,
    /// Total environment steps (samples) of the run.
    pub total_steps: u64,
    /// Normalise observations with running mean and variance.
    pub normalize_obs: bool,
    /// Scale rewards by the running standard deviation of the discounted return
    /// (per-env accumulators, reset at episode ends), so value targets stay O(1).
    pub normalize_reward: bool,
    /// Hidden width of the trunk (160).
    pub hidden: usize,
    /// Trunk layers (4).
    pub layers: usize,
    /// Initial log standard deviation of the policy.
    pub log_std_init: f64,
    /// Advance through the task's curriculum levels.
    pub curriculum: bool,
    /// Level the run starts at (the "no curriculum at level 3" ablation sets 3).
    pub start_level: usize,
    /// Episodes in the curriculum's success-rate window.
    pub curriculum_window: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            learning_rate: 8e-4,
            anneal_lr: true,
            num_envs: 160,
            rollout_steps: 128,
            epochs: 4,
            minibatches: 4,
            clip: 0.2,
            gamma: 0.99,
            gae_lambda: 0.95,
            vf_coef: 0.5,
            ent_coef: 0.01,
            max_grad_norm: 0.5,
            adam_eps: 1e-5,
            total_steps: 2_000_000,
            normalize_obs: false,
            normalize_reward: false,
            hidden: 160,
            layers: 4,
            log_std_init: 0.0,
            curriculum: false,
            start_level: 0,
            curriculum_window: 100,
        }
    }
}

fn err(source: &str, field: &'static str, value: impl ToString, rule: &'static str) -> RlError {
    RlError::Config {
        source_name: source.to_string(),
        field,
        value: value.to_string(),
        rule,
    }
}

impl TrainConfig {
    /// Parse TOML text (missing keys take defaults) and validate it.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<TrainConfig> {
        let cfg: TrainConfig = toml::from_str(text).map_err(|e| RlError::ConfigParse {
            path: source_name.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate(source_name)?;
        Ok(cfg)
    }

    /// Read, parse and validate a TOML file.
    pub fn load(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| RlError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Samples per rollout.
    pub fn batch_size(&self) -> usize {
        self.num_envs * self.rollout_steps
    }

    /// Samples per minibatch.
    pub fn minibatch_size(&self) -> usize {
        self.batch_size() / self.minibatches
    }

    /// Number of rollout/update iterations the budget allows (at least one).
    pub fn num_updates(&self) -> usize {
        self.updates_for(self.total_steps)
    }

    /// The learning rate of update `update` (0-based): `learning_rate`, annealed linearly to
    /// zero over the run's updates when `anneal_lr` is on. The one schedule of both backends.
    pub fn learning_rate_at(&self, update: usize) -> f64 {
        self.learning_rate_over(update, self.num_updates())
    }

    /// The learning rate of update `update` of a run of `updates` updates (a run with its own
    /// budget: [`crate::Start::steps`]).
    pub fn learning_rate_over(&self, update: usize, updates: usize) -> f64 {
        if !self.anneal_lr {
            return self.learning_rate;
        }
        self.learning_rate * (1.0 - update as f64 / updates.max(1) as f64).max(0.0)
    }

    /// Updates a budget of `steps` samples allows (at least one).
    pub fn updates_for(&self, steps: u64) -> usize {
        (steps.div_ceil(self.batch_size() as u64)).max(1) as usize
    }

    /// Check every field's range; the error names the field, its value and the rule.
    pub fn validate(&self, src: &str) -> Result<()> {
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !(finite_pos(self.learning_rate) && self.learning_rate <= 1.0) {
            return Err(err(src, "learning_rate", self.learning_rate, "must be in (0, 1]"));
        }
        if self.num_envs == 0 || self.num_envs > MAX_NUM_ENVS {
            return Err(err(src, "num_envs", self.num_envs, "must be in 1..=65536"));
        }
        if self.rollout_steps == 0 || self.rollout_steps > MAX_ROLLOUT_STEPS {
            return Err(err(
                src,
                "rollout_steps",
                self.rollout_steps,
                "must be in 1..=65536",
            ));
        }
        if self.batch_size() > MAX_BATCH_SAMPLES {
            return Err(RlError::TooLarge {
                source_name: src.to_string(),
                what: format!(
                    "a rollout of num_envs * rollout_steps = {} * {} samples",
                    self.num_envs, self.rollout_steps
                ),
                needed: format!("{} samples", self.batch_size()),
                limit: format!("{MAX_BATCH_SAMPLES} samples"),
            });
        }
        if self.epochs == 0 || self.epochs > MAX_EPOCHS {
            return Err(err(src, "epochs", self.epochs, "must be in 1..=1000"));
        }
        if self.minibatches == 0 {
            return Err(err(src, "minibatches", self.minibatches, "must be at least 1"));
        }
        if self.minibatches > self.batch_size() {
            return Err(err(
                src,
                "minibatches",
                self.minibatches,
                "must not exceed num_envs * rollout_steps",
            ));
        }
        if !(finite_pos(self.clip) && self.clip < 1.0) {
            return Err(err(src, "clip", self.clip, "must be in (0, 1)"));
        }
        if !(finite_pos(self.gamma) && self.gamma <= 1.0) {
            return Err(err(src, "gamma", self.gamma, "must be in (0, 1]"));
        }
        if !(self.gae_lambda.is_finite() && (0.0..=1.0).contains(&self.gae_lambda)) {
            return Err(err(src, "gae_lambda", self.gae_lambda, "must be in [0, 1]"));
        }
        // The loss weights are relative to the policy-gradient term (weight 1): past these
        // bounds one term drowns the others and the run learns nothing, while exiting 0.
        if !(self.vf_coef.is_finite() && (0.0..=MAX_VF_COEF).contains(&self.vf_coef)) {
            return Err(err(src, "vf_coef", self.vf_coef, "must be in [0, 10]"));
        }
        if !(self.ent_coef.is_finite() && (0.0..=MAX_ENT_COEF).contains(&self.ent_coef)) {
            return Err(err(src, "ent_coef", self.ent_coef, "must be in [0, 1]"));
        }
        if !(finite_pos(self.max_grad_norm) && self.max_grad_norm <= MAX_GRAD_NORM) {
            return Err(err(
                src,
                "max_grad_norm",
                self.max_grad_norm,
                "must be in (0, 1000]",
            ));
        }
        if !(finite_pos(self.adam_eps) && self.adam_eps < 1.0) {
            return Err(err(src, "adam_eps", self.adam_eps, "must be in (0, 1)"));
        }
        if self.total_steps == 0 || self.total_steps > MAX_TOTAL_STEPS {
            return Err(err(
                src,
                "total_steps",
                self.total_steps,
                "must be in 1..=10000000000 (10^10)",
            ));
        }
        if self.hidden == 0 || self.hidden > MAX_HIDDEN {
            return Err(err(src, "hidden", self.hidden, "must be in 1..=4096"));
        }
        if self.layers == 0 || self.layers > MAX_LAYERS {
            return Err(err(src, "layers", self.layers, "must be in 1..=16"));
        }
        if !(self.log_std_init.is_finite() && (-10.0..=2.0).contains(&self.log_std_init)) {
            return Err(err(src, "log_std_init", self.log_std_init, "must be in [-10, 2]"));
        }
        if self.curriculum_window == 0 || self.curriculum_window > MAX_CURRICULUM_WINDOW {
            return Err(err(
                src,
                "curriculum_window",
                self.curriculum_window,
                "must be in 1..=1000000",
            ));
        }
        if self.start_level > MAX_LEVEL {
            return Err(err(src, "start_level", self.start_level, "must be in 0..=1024"));
        }
        self.check_memory(src, flyby_sim::OBS_DIM, flyby_sim::ACT_DIM)
    }

    /// Refuse a configuration whose [`TrainConfig::memory_estimate`] for these sizes exceeds
    /// [`MAX_TRAIN_MEMORY_BYTES`]; the error says how much it would need.
    pub fn check_memory(&self, src: &str, obs_dim: usize, act_dim: usize) -> Result<()> {
        let need = self.memory_estimate(obs_dim, act_dim);
        if need > MAX_TRAIN_MEMORY_BYTES {
            return Err(RlError::TooLarge {
                source_name: src.to_string(),
                what: format!(
                    "training with num_envs {} x rollout_steps {} / {} minibatches, {} x {} trunk \
                     ({obs_dim} observations, {act_dim} actions)",
                    self.num_envs, self.rollout_steps, self.minibatches, self.layers, self.hidden
                ),
                needed: human_bytes(need),
                limit: human_bytes(MAX_TRAIN_MEMORY_BYTES),
            });
        }
        Ok(())
    }

    /// Bytes a [`crate::Trainer`] with this configuration allocates for an environment of
    /// `obs_dim` observations and `act_dim` actions: the rollout buffer, the network with its
    /// backup, gradient and Adam moments, and the minibatch workspaces (the environment's
    /// own memory not included). Computed without overflow for any field values.
    pub fn memory_estimate(&self, obs_dim: usize, act_dim: usize) -> u128 {
        let (od, ad) = (obs_dim as u128, act_dim as u128);
        let (h, l) = (self.hidden as u128, self.layers as u128);
        let n = self.num_envs as u128;
        let bs = n * self.rollout_steps as u128;
        // trunk weights and biases, fused head, log std
        let params = (od + 1) * h + l.saturating_sub(1) * (h + 1) * h + (h + 1) * (ad + 1) + ad;
        // f32 parameters, backup, gradient; Adam's two moments and their backup
        let net = params * 4 * 7;
        // obs, act (f32); logp, val, rew, trunc_val, adv, ret (f32); term, trunc (bool); perm
        let buffer = bs * ((od + ad) * 4 + 6 * 4 + 2 + 8) + n * (od * 4 * 3 + 16);
        // minibatch / rollout chunks (the trainer's formulas, in u128)
        let mbs = (self.minibatches as u128).max(1);
        let mb = bs / mbs;
        let last_mb = bs - (mbs - 1) * mb;
        let chunk_rows = |r: u128| r.div_ceil(4).max(64).min(r.max(1));
        let num_chunks = |r: u128| r.div_ceil(chunk_rows(r)).max(1);
        let rc = n.div_ceil(2).clamp(32, 1024).min(n.max(1));
        let nchunks = num_chunks(last_mb).max(num_chunks(mb)).max(n.div_ceil(rc));
        let cap = chunk_rows(last_mb).max(chunk_rows(mb)).max(rc);
        let per_row = (od + l * h + 2 * (ad + 1) + 2 * h) * 4;
        net + buffer + nchunks * (cap * per_row + params * 4)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_paper_and_valid() {
        let c = TrainConfig::default();
        c.validate("default").unwrap();
        assert_eq!(
            (c.learning_rate, c.epochs, c.minibatches, c.clip),
            (8e-4, 4, 4, 0.2)
        );
        assert_eq!(
            (c.gamma, c.gae_lambda, c.vf_coef, c.ent_coef, c.max_grad_norm),
            (0.99, 0.95, 0.5, 0.01, 0.5)
        );
        assert_eq!((c.num_envs, c.adam_eps, c.hidden, c.layers), (160, 1e-5, 160, 4));
    }

    #[test]
    fn bad_values_name_the_field() {
        for (text, field) in [
            ("learning_rate = -1e-3", "learning_rate"),
            ("minibatches = 0", "minibatches"),
            ("clip = 0.0", "clip"),
            ("clip = -0.2", "clip"),
            ("gamma = 1.5", "gamma"),
            ("num_envs = 0", "num_envs"),
            ("max_grad_norm = nan", "max_grad_norm"),
            ("max_grad_norm = 1e9", "max_grad_norm"),
            ("ent_coef = 1e30", "ent_coef"),
            ("ent_coef = 1.5", "ent_coef"),
            ("vf_coef = 11", "vf_coef"),
        ] {
            let e = TrainConfig::from_toml_str(text, "x.toml").unwrap_err();
            let msg = e.to_string();
            assert!(
                msg.contains(&format!("`{field}`")) && msg.starts_with("x.toml"),
                "{text}: {msg}"
            );
        }
    }

    #[test]
    fn unknown_and_mistyped_keys_are_rejected() {
        let e = TrainConfig::from_toml_str("learning_rat = 1e-3", "a.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("learning_rat") && e.contains("unknown field"), "{e}");
        let e = TrainConfig::from_toml_str("\nepochs = \"four\"", "b.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("epochs") && e.contains("line 2"), "{e}");
    }

    #[test]
    fn partial_file_keeps_defaults() {
        let c = TrainConfig::from_toml_str("ent_coef = 0.006\nnormalize_obs = true", "c").unwrap();
        assert_eq!(c.ent_coef, 0.006);
        assert!(c.normalize_obs);
        assert_eq!(c.learning_rate, 8e-4);
    }
}
