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
        let at = e.span().map(|s| s.start.min(text.len()));
        let line = at.map(|a| text[..a].matches('\n').count() + 1);
        let message = match at.and_then(|a| key_at(text, a)) {
            Some(key) => format!("`{key}`: {}", e.message()),
            None => e.message().to_string(),
        };
        CodesignError::Parse {
            origin: origin.to_string(),
            line,
            message,
        }
    }
}

/// The dotted key whose value starts at byte `at` of a study file (`training.inherit`,
/// `objective[1].direction`), read from the `key = value` line and the table header above
/// it; `None` where the offset is not in such a line.
fn key_at(text: &str, at: usize) -> Option<String> {
    let start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    let line = text[start..].lines().next()?;
    let (key, _) = line.split_once('=')?;
    let key = key.trim();
    if key.is_empty() || key.starts_with('#') || key.starts_with('[') {
        return None;
    }
    let mut table: Option<String> = None;
    let mut counts: std::collections::BTreeMap<&str, usize> = std::collections::BTreeMap::new();
    for l in text[..start].lines().map(str::trim) {
        if let Some(name) = l.strip_prefix("[[").and_then(|r| r.split("]]").next()) {
            let name = name.trim();
            let n = counts.entry(name).or_insert(0);
            table = Some(format!("{name}[{n}]"));
            *n += 1;
        } else if let Some(name) = l.strip_prefix('[').and_then(|r| r.split(']').next()) {
            table = Some(name.trim().to_string());
        }
    }
    Some(match table {
        Some(t) => format!("{t}.{key}"),
        None => key.to_string(),
    })
}
