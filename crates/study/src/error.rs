//! Errors of the study runner.

/// Everything that can go wrong creating, running or reporting a study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Codesign(#[from] flyby_codesign::CodesignError),
    #[error(transparent)]
    Store(#[from] flyby_store::StoreError),
    #[error(transparent)]
    Evo(#[from] flyby_evo::EvoError),
    #[error(transparent)]
    Rl(#[from] flyby_rl::RlError),
    /// Stored data that does not fit together.
    #[error("study {study}: stored data is inconsistent: {detail}")]
    Corrupt { study: i64, detail: String },
    /// The run was interrupted (Ctrl-C / SIGTERM); `flyby study resume` carries on.
    #[error("study {study} interrupted; resume it with `flyby study resume {study}`")]
    Interrupted { study: i64 },
    /// A candidate or policy the caller asked for does not exist or has no policy.
    #[error("{0}")]
    NotAvailable(String),
    /// A worker's result that breaks a rule; nothing was stored.
    #[error("result: `{field}`: {rule}")]
    InvalidResult { field: String, rule: String },
    #[error("serialising: {0}")]
    Json(String),
    #[error("worker task: {0}")]
    Join(String),
}
