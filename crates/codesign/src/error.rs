//! Errors of the co-design crate.

use flyby_rl::{Policy, RlError, UpdateMetrics};
use flyby_sim::SimError;

/// Everything that can go wrong reading a study, mapping a genome or training a candidate.
#[derive(Debug, thiserror::Error)]
pub enum CodesignError {
    /// A study file that is not valid TOML or has unknown / mistyped keys.
    #[error("{origin}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
    Parse {
        origin: String,
        line: Option<usize>,
        message: String,
    },
    /// A value that parsed but breaks a rule.
    #[error("{origin}: `{field}`: {rule}")]
    Invalid {
        origin: String,
        field: String,
        rule: String,
    },
    /// A name that is not one of the known ones.
    #[error("unknown {what} `{name}` (known: {})", known.join(", "))]
    UnknownName {
        what: &'static str,
        name: String,
        known: Vec<String>,
    },
    /// An evaluation level the task does not have.
    #[error("level {level}: the task has {levels} curriculum levels (0..={})", levels.saturating_sub(1))]
    Level { level: usize, levels: usize },
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Rl(#[from] RlError),
    #[error(transparent)]
    Evo(#[from] flyby_evo::EvoError),
    /// The GPU backend failed (no adapter, a missing limit, a buffer too large, a lost device).
    #[error(transparent)]
    Gpu(#[from] flyby_gpu::GpuError),
    /// Training diverged; the run's last good policy and its metrics come with it.
    #[error("{}", .0.source)]
    Diverged(Box<DivergedRun>),
    /// The caller's checkpoint hook failed (e.g. the disk is full).
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The GPU cohort this candidate trained in failed as a whole (the device's error).
    #[error("the GPU cohort failed: {0}")]
    Cohort(String),
    /// The caller's hooks asked to stop.
    #[error("cancelled")]
    Cancelled,
    #[error("serialising: {0}")]
    Json(String),
}

/// What a diverged run leaves behind.
#[derive(Debug)]
pub struct DivergedRun {
    /// The learner's error (which quantity turned non-finite, at which update).
    pub source: RlError,
    /// The policy after the last good update, if there was one.
    pub last_good: Option<Policy>,
    pub metrics: Vec<UpdateMetrics>,
}

impl CodesignError {
    /// A GPU device fault (see `flyby_gpu::GpuError::is_device_fault`): the device, not the
    /// candidate, failed; the candidate may train elsewhere.
    pub fn is_device_fault(&self) -> bool {
        match self {
            CodesignError::Gpu(e) => e.is_device_fault(),
            _ => false,
        }
    }

    pub(crate) fn invalid(origin: &str, field: &str, rule: impl Into<String>) -> CodesignError {
        CodesignError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            rule: rule.into(),
        }
    }

    pub(crate) fn json(e: serde_json::Error) -> CodesignError {
        CodesignError::Json(e.to_string())
    }

    pub(crate) fn from_toml(origin: &str, text: &str, e: toml::de::Error) -> CodesignError {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        CodesignError::Parse {
            origin: origin.to_string(),
            line,
            message: e.message().to_string(),
        }
    }
}
