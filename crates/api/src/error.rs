//! Stable error codes and the error body.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The stable error codes. Scripts match on these; their HTTP statuses never change.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// 401: no bearer token, or one the server does not know.
    Unauthorized,
    /// 403: a valid token of a role that may not do this (a user token claiming a job).
    Forbidden,
    /// 404: no such study, candidate, policy, job, table or route.
    NotFound,
    /// 405: the route exists but not with this method.
    MethodNotAllowed,
    /// 400: the body is not valid JSON / TOML / UTF-8 / base64.
    MalformedBody,
    /// 422: a field the request type does not have.
    UnknownField,
    /// 422: a field with a value out of range or of the wrong type; `field` names it.
    InvalidValue,
    /// 415: a Content-Type the route does not take.
    UnsupportedMediaType,
    /// 406: an Accept the route cannot answer.
    NotAcceptable,
    /// 413: the body is larger than the server's limit.
    PayloadTooLarge,
    /// 409: the job's lease moved on (expired and re-claimed, another attempt, another
    /// worker, or the study was cancelled): this heartbeat / result is refused.
    LeaseLost,
    /// 409: the request conflicts with the resource's state (cancelling a finished study).
    Conflict,
    /// 404: the worker id is not registered (register again).
    UnknownWorker,
    /// 408: the request took longer than the server's limit.
    Timeout,
    /// 503: the server is shutting down or its database is unavailable; retry later.
    Unavailable,
    /// 500: a bug or stored data that does not fit together; the message says what.
    Internal,
}

impl ErrorCode {
    /// Every code, for the OpenAPI document and tests.
    pub const ALL: &'static [ErrorCode] = &[
        ErrorCode::Unauthorized,
        ErrorCode::Forbidden,
        ErrorCode::NotFound,
        ErrorCode::MethodNotAllowed,
        ErrorCode::MalformedBody,
        ErrorCode::UnknownField,
        ErrorCode::InvalidValue,
        ErrorCode::UnsupportedMediaType,
        ErrorCode::NotAcceptable,
        ErrorCode::PayloadTooLarge,
        ErrorCode::LeaseLost,
        ErrorCode::Conflict,
        ErrorCode::UnknownWorker,
        ErrorCode::Timeout,
        ErrorCode::Unavailable,
        ErrorCode::Internal,
    ];

    /// The HTTP status that goes with the code.
    pub fn status(self) -> u16 {
        match self {
            ErrorCode::Unauthorized => 401,
            ErrorCode::Forbidden => 403,
            ErrorCode::NotFound | ErrorCode::UnknownWorker => 404,
            ErrorCode::MethodNotAllowed => 405,
            ErrorCode::MalformedBody => 400,
            ErrorCode::UnknownField | ErrorCode::InvalidValue => 422,
            ErrorCode::UnsupportedMediaType => 415,
            ErrorCode::NotAcceptable => 406,
            ErrorCode::PayloadTooLarge => 413,
            ErrorCode::LeaseLost | ErrorCode::Conflict => 409,
            ErrorCode::Timeout => 408,
            ErrorCode::Unavailable => 503,
            ErrorCode::Internal => 500,
        }
    }

    /// The code as it appears on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::Unauthorized => "unauthorized",
            ErrorCode::Forbidden => "forbidden",
            ErrorCode::NotFound => "not_found",
            ErrorCode::MethodNotAllowed => "method_not_allowed",
            ErrorCode::MalformedBody => "malformed_body",
            ErrorCode::UnknownField => "unknown_field",
            ErrorCode::InvalidValue => "invalid_value",
            ErrorCode::UnsupportedMediaType => "unsupported_media_type",
            ErrorCode::NotAcceptable => "not_acceptable",
            ErrorCode::PayloadTooLarge => "payload_too_large",
            ErrorCode::LeaseLost => "lease_lost",
            ErrorCode::Conflict => "conflict",
            ErrorCode::UnknownWorker => "unknown_worker",
            ErrorCode::Timeout => "timeout",
            ErrorCode::Unavailable => "unavailable",
            ErrorCode::Internal => "internal",
        }
    }

    /// Whether a client should retry the same request later (the server may recover).
    pub fn is_transient(self) -> bool {
        matches!(self, ErrorCode::Timeout | ErrorCode::Unavailable)
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An API error: a stable code, a message for people, and the offending field when there is
/// one (a JSON path such as `objectives.mass_kg`, or a study-file key such as
/// `search.population`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema, thiserror::Error)]
#[error("{code}: {message}{}", field.as_ref().map(|f| format!(" (field `{f}`)")).unwrap_or_default())]
pub struct ApiError {
    pub code: ErrorCode,
    pub message: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

impl ApiError {
    pub fn new(code: ErrorCode, message: impl Into<String>) -> ApiError {
        ApiError {
            code,
            message: message.into(),
            field: None,
        }
    }

    /// An out-of-range or mistyped value of `field`.
    pub fn invalid(field: impl Into<String>, rule: impl Into<String>) -> ApiError {
        let field = field.into();
        let rule = rule.into();
        ApiError {
            code: ErrorCode::InvalidValue,
            message: format!("`{field}`: {rule}"),
            field: Some(field),
        }
    }

    pub fn with_field(mut self, field: impl Into<String>) -> ApiError {
        self.field = Some(field.into());
        self
    }
}

/// The body of every error response.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    pub error: ApiError,
}
