//! What a call to the server can end with.

use flyby_api::{ApiError, ErrorCode};

/// How a request failed before an HTTP answer came back.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TransportKind {
    /// No connection could be made (refused, unreachable, DNS): the request was never sent,
    /// so sending it again is always safe.
    Connect,
    /// No answer within the request's time limit (the server may have acted on it).
    Timeout,
    /// The connection broke while sending or receiving (reset, closed early).
    Broken,
    /// The request could not be built (a bug, or a value no HTTP request can carry).
    Request,
}

/// A request that got no HTTP answer.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{method} {url}: {message}")]
pub struct TransportError {
    pub method: String,
    pub url: String,
    pub kind: TransportKind,
    pub message: String,
}

/// Everything a [`crate::Client`] call can return as an error.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ClientError {
    /// The server answered with an error status; `error` is its body (or one made up from the
    /// status when the body was not an error object, e.g. a proxy's 502 page).
    #[error("{url}: the server answered {status}: {error}")]
    Api {
        status: u16,
        error: ApiError,
        url: String,
    },
    /// No answer: connection refused or reset, timeout.
    #[error("{0}")]
    Transport(TransportError),
    /// An answer that is not what the endpoint documents (not JSON of the right shape, a
    /// policy whose hash does not match, ...).
    #[error("{url}: unexpected answer: {message}")]
    Decode { url: String, message: String },
    /// The server URL given is unusable.
    #[error("server URL `{url}`: {rule}")]
    BadUrl { url: String, rule: String },
    /// The bearer token cannot go into an HTTP header.
    #[error("token: {0}")]
    BadToken(String),
    /// The CA file given cannot be read or holds no certificate.
    #[error("CA file {path}: {rule}")]
    BadCaFile { path: String, rule: String },
}

impl ClientError {
    /// Whether the same request may succeed later: no answer at all (connection refused or
    /// reset, timeout), or an answer saying so (`unavailable` 503, `timeout` 408, a proxy's
    /// 502 / 504, 429). Every other 4xx and 5xx is final. This is the CLI's rule (a user's
    /// command gives up on a 500); the worker daemon classifies its calls' answers with its
    /// own rule, which retries every 5xx rather than drop a finished result.
    pub fn is_transient(&self) -> bool {
        match self {
            ClientError::Transport(t) => t.kind != TransportKind::Request,
            ClientError::Api { status, error, .. } => {
                error.code.is_transient() || matches!(status, 408 | 429 | 502 | 503 | 504)
            }
            ClientError::Decode { .. }
            | ClientError::BadUrl { .. }
            | ClientError::BadToken(_)
            | ClientError::BadCaFile { .. } => false,
        }
    }

    /// Whether a request that is not idempotent (submitting a study) can be sent again: only
    /// when it certainly was not acted on (no connection, or the server said it is
    /// unavailable).
    pub fn is_safe_to_resend(&self) -> bool {
        match self {
            ClientError::Transport(t) => t.kind == TransportKind::Connect,
            ClientError::Api { status, .. } => *status == 503,
            _ => false,
        }
    }

    /// The API error code, when the server answered with one.
    pub fn code(&self) -> Option<ErrorCode> {
        match self {
            ClientError::Api { error, .. } => Some(error.code),
            _ => None,
        }
    }

    /// The HTTP status, when the server answered.
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Api { status, .. } => Some(*status),
            _ => None,
        }
    }
}

/// The code that goes with a status whose body carried none.
pub(crate) fn code_for_status(status: u16) -> ErrorCode {
    match status {
        400 => ErrorCode::MalformedBody,
        401 => ErrorCode::Unauthorized,
        403 => ErrorCode::Forbidden,
        404 => ErrorCode::NotFound,
        405 => ErrorCode::MethodNotAllowed,
        406 => ErrorCode::NotAcceptable,
        408 => ErrorCode::Timeout,
        409 => ErrorCode::Conflict,
        413 => ErrorCode::PayloadTooLarge,
        415 => ErrorCode::UnsupportedMediaType,
        422 => ErrorCode::InvalidValue,
        502..=504 => ErrorCode::Unavailable,
        _ => ErrorCode::Internal,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn api(status: u16, code: ErrorCode) -> ClientError {
        ClientError::Api {
            status,
            error: ApiError::new(code, "x"),
            url: "http://h/v1".into(),
        }
    }

    fn transport(kind: TransportKind) -> ClientError {
        ClientError::Transport(TransportError {
            method: "GET".into(),
            url: "http://h/v1".into(),
            kind,
            message: "x".into(),
        })
    }

    #[test]
    fn transient_errors_are_the_ones_a_retry_can_fix() {
        for kind in [
            TransportKind::Connect,
            TransportKind::Timeout,
            TransportKind::Broken,
        ] {
            assert!(transport(kind).is_transient(), "{kind:?}");
        }
        assert!(!transport(TransportKind::Request).is_transient());
        assert!(api(503, ErrorCode::Unavailable).is_transient());
        assert!(api(408, ErrorCode::Timeout).is_transient());
        // A proxy in front of the server: its own statuses, bodies that are not ours.
        assert!(api(502, code_for_status(502)).is_transient());
        assert!(api(504, code_for_status(504)).is_transient());
        for (status, code) in [
            (400, ErrorCode::MalformedBody),
            (401, ErrorCode::Unauthorized),
            (403, ErrorCode::Forbidden),
            (404, ErrorCode::NotFound),
            (404, ErrorCode::UnknownWorker),
            (409, ErrorCode::LeaseLost),
            (409, ErrorCode::Conflict),
            (413, ErrorCode::PayloadTooLarge),
            (422, ErrorCode::InvalidValue),
            (422, ErrorCode::UnknownField),
            (500, ErrorCode::Internal),
        ] {
            assert!(!api(status, code).is_transient(), "{status} {code}");
        }
        let bad = ClientError::BadUrl {
            url: "x".into(),
            rule: "y".into(),
        };
        assert!(!bad.is_transient());
        let dec = ClientError::Decode {
            url: "x".into(),
            message: "y".into(),
        };
        assert!(!dec.is_transient());
    }

    #[test]
    fn only_requests_never_acted_on_are_safe_to_resend() {
        assert!(transport(TransportKind::Connect).is_safe_to_resend());
        assert!(!transport(TransportKind::Timeout).is_safe_to_resend());
        assert!(!transport(TransportKind::Broken).is_safe_to_resend());
        assert!(api(503, ErrorCode::Unavailable).is_safe_to_resend());
        // A proxy's 502 may come after the server got the request.
        assert!(!api(502, ErrorCode::Unavailable).is_safe_to_resend());
        assert!(!api(408, ErrorCode::Timeout).is_safe_to_resend());
    }

    #[test]
    fn statuses_without_a_body_get_the_matching_code() {
        for c in ErrorCode::ALL {
            if *c != ErrorCode::UnknownField && *c != ErrorCode::UnknownWorker && *c != ErrorCode::LeaseLost {
                assert_eq!(code_for_status(c.status()), *c, "{c}");
            }
        }
    }
}
