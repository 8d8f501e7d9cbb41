//! Errors of the learner.

use std::path::PathBuf;

/// Everything that can go wrong while configuring, training, saving or loading.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// A configuration value outside its allowed range.
    #[error("{source_name}: field `{field}` = {value}: {rule}")]
    Config {
        source_name: String,
        field: &'static str,
        value: String,
        rule: &'static str,
    },
    /// A configuration file that is not valid TOML or has unknown / mistyped keys.
    #[error("{path}: {message}")]
    ConfigParse { path: String, message: String },
    /// A file could not be read or written (the OS error is the source, printed once by
    /// error-chain printers such as anyhow's `{:#}`).
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A policy file that cannot be read as a FlyBy policy.
    #[error("policy file {path}: {reason}")]
    PolicyFormat { path: PathBuf, reason: String },
    /// A policy for another observation or action size than the environment.
    #[error("policy file {path}: {what} is {found} but the environment needs {expected}")]
    ShapeMismatch {
        path: PathBuf,
        what: &'static str,
        found: usize,
        expected: usize,
    },
    /// A request whose size or memory would exceed a documented limit (checked before
    /// anything is allocated).
    #[error("{source_name}: {what} would need {needed}, above the limit of {limit}")]
    TooLarge {
        source_name: String,
        what: String,
        needed: String,
        limit: String,
    },
    /// A curriculum level the task does not have; `origin` says where the level came from
    /// (a request, or a policy file's metadata).
    #[error("{origin}: level {level} is out of range: task `{task}` has {levels} level(s), 0..={}", levels.saturating_sub(1))]
    LevelOutOfRange {
        origin: String,
        level: usize,
        task: String,
        levels: usize,
    },
    /// The environment does not match the training configuration.
    #[error("environment: {0}")]
    Env(String),
    /// Training diverged; the parameters are those after the last good update.
    #[error(
        "training diverged at update {update}: {what} is not finite; kept the policy of the last good update"
    )]
    NonFinite { update: usize, what: String },
}

pub type Result<T, E = RlError> = std::result::Result<T, E>;
