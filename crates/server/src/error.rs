//! Errors: [`ServerError`] for starting and running the server, [`AppError`] for one request
//! (always answered as `{"error": {"code", "message", "field"?}}`).

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use flyby_api::{ApiError, ErrorBody, ErrorCode};
use flyby_codesign::CodesignError;
use flyby_store::StoreError;
use flyby_study::StudyError;

/// What stops the server from starting or running.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("configuration: {0}")]
    Config(String),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Study(#[from] StudyError),
    #[error("serving: {0}")]
    Io(#[from] std::io::Error),
    #[error("TLS: {0}")]
    Tls(String),
}

/// A request's error.
#[derive(Debug)]
pub(crate) struct AppError(pub ApiError);

impl AppError {
    pub(crate) fn new(code: ErrorCode, message: impl Into<String>) -> AppError {
        AppError(ApiError::new(code, message))
    }
}

impl From<ApiError> for AppError {
    fn from(e: ApiError) -> Self {
        AppError(e)
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.0.code.status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        if status.is_server_error() {
            tracing::error!(code = %self.0.code, "{}", self.0.message);
        } else {
            tracing::debug!(code = %self.0.code, "{}", self.0.message);
        }
        (status, axum::Json(ErrorBody { error: self.0 })).into_response()
    }
}

impl From<StoreError> for AppError {
    fn from(e: StoreError) -> Self {
        match &e {
            StoreError::NotFound { .. } => AppError::new(ErrorCode::NotFound, e.to_string()),
            StoreError::LeaseLost { .. } => AppError::new(ErrorCode::LeaseLost, e.to_string()),
            StoreError::InvalidState { .. } => AppError::new(ErrorCode::Conflict, e.to_string()),
            // The database's own errors name its file and SQL: logged here, not sent.
            _ if e.is_transient() => {
                tracing::warn!("database busy or failing: {e}");
                AppError::new(
                    ErrorCode::Unavailable,
                    "the database is busy or failing; retry later",
                )
            }
            _ => {
                tracing::error!("store: {e}");
                AppError::new(
                    ErrorCode::Internal,
                    "internal error in the store (the server log has the details)",
                )
            }
        }
    }
}

/// A study-file or candidate error: a key that breaks a rule names the key.
fn codesign(e: CodesignError) -> AppError {
    match e {
        CodesignError::Invalid { field, rule, .. } => AppError(ApiError::invalid(field, rule)),
        CodesignError::Parse { message, line, .. } => {
            let message = match line {
                Some(l) => format!("line {l}: {message}"),
                None => message,
            };
            AppError::new(ErrorCode::InvalidValue, message)
        }
        e @ CodesignError::UnknownName { .. } => AppError::new(ErrorCode::InvalidValue, e.to_string()),
        e @ CodesignError::Level { .. } => AppError::new(ErrorCode::InvalidValue, e.to_string()),
        other => AppError::new(ErrorCode::InvalidValue, other.to_string()),
    }
}

impl From<StudyError> for AppError {
    fn from(e: StudyError) -> Self {
        match e {
            StudyError::Store(s) => s.into(),
            StudyError::Codesign(c) => codesign(c),
            StudyError::InvalidResult { field, rule } => AppError(ApiError::invalid(field, rule)),
            StudyError::NotAvailable(m) => AppError::new(ErrorCode::NotFound, m),
            other => {
                tracing::error!("{other}");
                AppError::new(
                    ErrorCode::Internal,
                    "internal error (the server log has the details)",
                )
            }
        }
    }
}
