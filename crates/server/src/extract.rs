//! Request extractors whose rejections are API errors: the bearer token's role, JSON and raw
//! bodies, ids in the path.

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Path, Request};
use axum::http::StatusCode;
use axum::http::header::{AUTHORIZATION, CONTENT_TYPE};
use axum::http::request::Parts;
use flyby_api::{ErrorCode, Validate};
use serde::de::DeserializeOwned;

use crate::auth::{Identity, Role, User};
use crate::error::AppError;
use crate::state::AppState;

fn identity(parts: &Parts, state: &AppState) -> Result<Identity, AppError> {
    let Some(value) = parts.headers.get(AUTHORIZATION) else {
        return Err(AppError::new(
            ErrorCode::Unauthorized,
            "missing bearer token (send `Authorization: Bearer TOKEN`)",
        ));
    };
    let token = value
        .to_str()
        .ok()
        .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")))
        .map(str::trim)
        .ok_or_else(|| {
            AppError::new(
                ErrorCode::Unauthorized,
                "the Authorization header must be `Bearer TOKEN`",
            )
        })?;
    state
        .config
        .tokens
        .identify(token)
        .ok_or_else(|| AppError::new(ErrorCode::Unauthorized, "the bearer token is not recognised"))
}

fn require(parts: &Parts, state: &AppState, want: Role) -> Result<Identity, AppError> {
    let who = identity(parts, state)?;
    let got = who.role();
    if got != want {
        return Err(AppError::new(
            ErrorCode::Forbidden,
            format!(
                "this route needs a {} token; this is a {} token",
                want.as_str(),
                got.as_str()
            ),
        ));
    }
    Ok(who)
}

/// A request with a user token (submit, read, cancel): who it is.
pub(crate) struct UserAuth(pub User);

impl FromRequestParts<Arc<AppState>> for UserAuth {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, state: &Arc<AppState>) -> Result<Self, AppError> {
        match require(parts, state, Role::User)? {
            Identity::User(u) => Ok(UserAuth(u)),
            other => Err(AppError::new(
                ErrorCode::Internal,
                format!("a {} identity passed the user check", other.role().as_str()),
            )),
        }
    }
}

/// A request with a worker token (register, claim, heartbeat, complete, fail, tables).
pub(crate) struct WorkerAuth;

impl FromRequestParts<Arc<AppState>> for WorkerAuth {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, state: &Arc<AppState>) -> Result<Self, AppError> {
        require(parts, state, Role::Worker).map(|_| WorkerAuth)
    }
}

/// A request allowed to read `/metrics`: with a metrics token when any is configured, else any
/// request.
pub(crate) struct MetricsAuth;

impl FromRequestParts<Arc<AppState>> for MetricsAuth {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, state: &Arc<AppState>) -> Result<Self, AppError> {
        if !state.config.tokens.metrics_need_token() {
            return Ok(MetricsAuth);
        }
        require(parts, state, Role::Metrics).map(|_| MetricsAuth)
    }
}

/// The raw body, within the server's body limit (`payload_too_large` past it).
pub(crate) struct RawBody(pub Bytes);

impl<S: Send + Sync> FromRequest<S> for RawBody {
    type Rejection = AppError;
    async fn from_request(req: Request, state: &S) -> Result<Self, AppError> {
        match Bytes::from_request(req, state).await {
            Ok(b) => Ok(RawBody(b)),
            Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => Err(AppError::new(
                ErrorCode::PayloadTooLarge,
                format!("the body is larger than the server's limit ({e})"),
            )),
            Err(e) => Err(AppError::new(
                ErrorCode::MalformedBody,
                format!("cannot read the body: {e}"),
            )),
        }
    }
}

/// The media type of a request, lower case, without parameters.
pub(crate) fn media_type(headers: &axum::http::HeaderMap) -> Option<String> {
    headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| v.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
}

/// A JSON body decoded into `T` and checked against its rules ([`flyby_api::decode`]).
pub(crate) struct JsonBody<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Validate> FromRequest<S> for JsonBody<T> {
    type Rejection = AppError;
    async fn from_request(req: Request, state: &S) -> Result<Self, AppError> {
        match media_type(req.headers()).as_deref() {
            Some("application/json") => {}
            other => {
                return Err(AppError::new(
                    ErrorCode::UnsupportedMediaType,
                    format!(
                        "this route takes `Content-Type: application/json` (got {})",
                        other.map_or("none".to_string(), |t| format!("`{t}`"))
                    ),
                ));
            }
        }
        let RawBody(bytes) = RawBody::from_request(req, state).await?;
        Ok(JsonBody(flyby_api::decode(&bytes)?))
    }
}

/// A positive integer id from the path (`/v1/studies/{id}`).
pub(crate) struct Id(pub i64);

impl<S: Send + Sync> FromRequestParts<S> for Id {
    type Rejection = AppError;
    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, AppError> {
        let Path(raw) = Path::<String>::from_request_parts(parts, state)
            .await
            .map_err(|e| AppError::new(ErrorCode::NotFound, e.to_string()))?;
        match raw.parse::<i64>() {
            Ok(v) if v >= 1 => Ok(Id(v)),
            _ => Err(AppError(flyby_api::ApiError::invalid(
                "id",
                format!("must be an integer >= 1 (got {raw:?})"),
            ))),
        }
    }
}
