//! Request and response bodies of `/v1`, with their rules.

use std::collections::BTreeMap;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use utoipa::ToSchema;

use crate::error::{ApiError, ErrorCode};

/// Longest worker name, GPU name or version string, in characters.
pub const MAX_NAME_CHARS: usize = 128;
/// Longest failure reason, in characters.
pub const MAX_REASON_CHARS: usize = 4096;
/// Longest a claim may wait for a job, ms.
pub const MAX_CLAIM_WAIT_MS: u64 = 30_000;
/// Most training-metric lines in one completion.
pub const MAX_METRIC_LINES: usize = 200_000;
/// Most per-seed outcomes in one completion.
pub const MAX_SEEDS: usize = 64;
/// Most cores a worker may report.
const MAX_CORES: u32 = 65_536;
/// Most items one page of a list holds (`limit`).
pub const MAX_PAGE_LIMIT: u32 = 10_000;
/// The items of a page when the request gives no `limit`.
pub const DEFAULT_PAGE_LIMIT: u32 = 1_000;

/// Where one page of a list starts and how long it is: `?limit=N&cursor=C`. A cursor is what
/// the previous page's `next_cursor` said (opaque to clients; here, the last id it held).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Page {
    pub limit: u32,
    /// Items after this id.
    pub after: Option<i64>,
}

impl Page {
    /// The page of `limit` (1..=[`MAX_PAGE_LIMIT`], default [`DEFAULT_PAGE_LIMIT`]) and `cursor`
    /// (a `next_cursor`), each error naming its parameter.
    pub fn parse(limit: Option<u32>, cursor: Option<&str>) -> Result<Page, ApiError> {
        let limit = limit.unwrap_or(DEFAULT_PAGE_LIMIT);
        if !(1..=MAX_PAGE_LIMIT).contains(&limit) {
            return Err(ApiError::invalid(
                "limit",
                format!("must lie in 1..={MAX_PAGE_LIMIT} (got {limit})"),
            ));
        }
        let after = match cursor {
            None => None,
            Some(c) => Some(c.parse::<i64>().ok().filter(|v| *v >= 0).ok_or_else(|| {
                ApiError::invalid("cursor", "is not a cursor this server gave (next_cursor)")
            })?),
        };
        Ok(Page { limit, after })
    }

    /// The `next_cursor` of a page that ended at `last_id` (with more after it).
    pub fn cursor_after(last_id: i64) -> String {
        last_id.to_string()
    }
}

/// A request body's rules, checked after it decoded.
pub trait Validate {
    fn validate(&self) -> Result<(), ApiError>;
}

/// Decodes a JSON body into `T` and checks its rules. Not JSON: `malformed_body`; a field `T`
/// does not have: `unknown_field`; a missing field, a wrong type or a value out of range:
/// `invalid_value`; each with the field's path.
pub fn decode<T: DeserializeOwned + Validate>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = match serde_path_to_error::deserialize(&mut de) {
        Ok(v) => v,
        Err(e) => {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let message = inner.to_string();
            return Err(match inner.classify() {
                serde_json::error::Category::Data => {
                    if let Some(name) = message
                        .strip_prefix("unknown field `")
                        .and_then(|r| r.split('`').next())
                    {
                        let field = field_path(&path, name);
                        ApiError {
                            code: ErrorCode::UnknownField,
                            message: format!("unknown field `{field}`: {message}"),
                            field: Some(field),
                        }
                    } else {
                        let field = match message
                            .strip_prefix("missing field `")
                            .and_then(|r| r.split('`').next())
                        {
                            Some(name) => field_path(&path, name),
                            None => path,
                        };
                        ApiError {
                            code: ErrorCode::InvalidValue,
                            message: format!("`{field}`: {message}"),
                            field: Some(field),
                        }
                    }
                }
                _ => ApiError::new(
                    ErrorCode::MalformedBody,
                    format!("the body is not valid JSON: {message}"),
                ),
            });
        }
    };
    if let Err(e) = de.end() {
        return Err(ApiError::new(
            ErrorCode::MalformedBody,
            format!("the body is not valid JSON: {e} (trailing characters after the object)"),
        ));
    }
    value.validate()?;
    Ok(value)
}

/// The path of field `name` given serde_path_to_error's `path` of the error (`.` at the top,
/// else `a.b`, which already ends at `name` for an unknown field).
pub fn field_path(path: &str, name: &str) -> String {
    if path.is_empty() || path == "." {
        name.to_string()
    } else if path == name || path.ends_with(&format!(".{name}")) {
        path.to_string()
    } else {
        format!("{path}.{name}")
    }
}

fn text(field: &str, s: &str, min: usize, max: usize) -> Result<(), ApiError> {
    let n = s.chars().count();
    if n < min || n > max {
        return Err(ApiError::invalid(
            field,
            format!("must have {min}..={max} characters (has {n})"),
        ));
    }
    if s.chars().any(char::is_control) {
        return Err(ApiError::invalid(field, "must not contain control characters"));
    }
    Ok(())
}

fn id(field: &str, v: i64) -> Result<(), ApiError> {
    if v < 1 {
        return Err(ApiError::invalid(field, format!("must be >= 1 (got {v})")));
    }
    Ok(())
}

/// Characters of a lease token: 64 lowercase hex digits (256 random bits).
pub const LEASE_TOKEN_LEN: usize = 64;

fn lease_token(v: &str) -> Result<(), ApiError> {
    if v.len() != LEASE_TOKEN_LEN || !v.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
        return Err(ApiError::invalid(
            "lease_token",
            format!("must be the {LEASE_TOKEN_LEN} lowercase hex digits the claim returned"),
        ));
    }
    Ok(())
}

fn attempt(v: u32) -> Result<(), ApiError> {
    if v < 1 {
        return Err(ApiError::invalid(
            "attempt",
            "must be >= 1 (the attempt number the claim returned)",
        ));
    }
    Ok(())
}

/// The training backend a worker runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    Cpu,
    Gpu,
}

impl Backend {
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        }
    }
}

/// `POST /v1/workers/register`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RegisterRequest {
    /// Unique per worker process (host name and pid by default): letters, digits, `.`, `-`,
    /// `_`, `:`, `/`; 1..=128 characters. Registering a known name again re-uses its id.
    #[schema(min_length = 1, max_length = 128, pattern = "^[A-Za-z0-9._:/-]+$")]
    pub name: String,
    /// CPU cores the worker may use (1..=65536).
    #[schema(minimum = 1, maximum = 65536)]
    pub cores: u32,
    /// The GPU's name, if the worker has one.
    #[serde(default)]
    #[schema(min_length = 1, max_length = 128)]
    pub gpu: Option<String>,
    pub backend: Backend,
    /// The worker's `flyby` version.
    #[schema(min_length = 1, max_length = 128)]
    pub version: String,
}

impl Validate for RegisterRequest {
    fn validate(&self) -> Result<(), ApiError> {
        text("name", &self.name, 1, MAX_NAME_CHARS)?;
        if let Some(c) = self
            .name
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_' | ':' | '/')))
        {
            return Err(ApiError::invalid(
                "name",
                format!("may hold only letters, digits and . - _ : / (found {c:?})"),
            ));
        }
        if !(1..=MAX_CORES).contains(&self.cores) {
            return Err(ApiError::invalid(
                "cores",
                format!("must lie in 1..={MAX_CORES} (got {})", self.cores),
            ));
        }
        if let Some(g) = &self.gpu {
            text("gpu", g, 1, MAX_NAME_CHARS)?;
        }
        text("version", &self.version, 1, MAX_NAME_CHARS)
    }
}

/// The server's answer to a registration: the worker's id and the lease timing to follow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RegisterResponse {
    pub worker_id: i64,
    pub name: String,
    /// A claimed job's lease lasts this long unless a heartbeat renews it.
    pub lease_ms: u64,
    /// Send a heartbeat at least this often while training.
    pub heartbeat_ms: u64,
    /// The longest `wait_ms` a claim may ask for.
    pub max_claim_wait_ms: u64,
}

/// `POST /v1/jobs/claim`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClaimRequest {
    #[schema(minimum = 1)]
    pub worker_id: i64,
    /// With no job queued, wait up to this long for one (0..=30000 ms; 0 answers at once).
    #[serde(default)]
    #[schema(maximum = 30000)]
    pub wait_ms: u64,
}

impl Validate for ClaimRequest {
    fn validate(&self) -> Result<(), ApiError> {
        id("worker_id", self.worker_id)?;
        if self.wait_ms > MAX_CLAIM_WAIT_MS {
            return Err(ApiError::invalid(
                "wait_ms",
                format!("must lie in 0..={MAX_CLAIM_WAIT_MS} (got {})", self.wait_ms),
            ));
        }
        Ok(())
    }
}

/// A claimed job (`200` from a claim; `204` when there is none).
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct Job {
    pub job_id: i64,
    pub candidate_id: i64,
    pub study_id: i64,
    pub generation: u32,
    pub evo_id: u64,
    /// The fencing token: heartbeats, completions and failures carry it.
    pub attempt: u32,
    pub max_attempts: u32,
    /// Unix ms.
    pub lease_expires_at: i64,
    pub lease_ms: u64,
    pub heartbeat_ms: u64,
    /// This claim's secret: every heartbeat, completion and failure of this attempt must
    /// send it back. Only its SHA-256 is stored; a worker that lost it cannot prove its lease.
    #[schema(min_length = 64, max_length = 64, pattern = "^[0-9a-f]{64}$")]
    pub lease_token: String,
    /// The candidate's training job (`flyby_codesign::CandidateSpec`): vehicle, task, training
    /// configuration, seeds, evaluation, objectives. Self-contained.
    #[schema(value_type = Object)]
    pub spec: Box<RawValue>,
}

/// `POST /v1/jobs/{id}/heartbeat`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HeartbeatRequest {
    #[schema(minimum = 1)]
    pub worker_id: i64,
    #[schema(minimum = 1)]
    pub attempt: u32,
    /// The `lease_token` of the claim that returned this attempt.
    #[schema(min_length = 64, max_length = 64, pattern = "^[0-9a-f]{64}$")]
    pub lease_token: String,
    /// Training samples done so far in the current seed (for progress).
    #[serde(default)]
    pub steps: Option<u64>,
}

impl Validate for HeartbeatRequest {
    fn validate(&self) -> Result<(), ApiError> {
        id("worker_id", self.worker_id)?;
        attempt(self.attempt)?;
        lease_token(&self.lease_token)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HeartbeatResponse {
    /// The lease's new expiry, unix ms.
    pub lease_expires_at: i64,
}

/// `POST /v1/jobs/{id}/complete`: what training gave.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CompleteRequest {
    #[schema(minimum = 1)]
    pub worker_id: i64,
    #[schema(minimum = 1)]
    pub attempt: u32,
    /// The `lease_token` of the claim that returned this attempt.
    #[schema(min_length = 64, max_length = 64, pattern = "^[0-9a-f]{64}$")]
    pub lease_token: String,
    /// The training-based objectives the job asked for (`flyby_codesign::CandidateResult`),
    /// averaged over its seeds. The server adds the vehicle's own objectives.
    pub objectives: BTreeMap<String, f64>,
    /// Each of those objectives' standard error over the evaluation episodes, same keys;
    /// optional (a worker that omits it stores none).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub objective_stderr: BTreeMap<String, f64>,
    /// One outcome object per training seed (stored as given).
    #[schema(value_type = Vec<Object>, min_items = 1, max_items = 64)]
    pub seeds: Vec<serde_json::Value>,
    pub policy_seed: u64,
    /// Training wall time, s.
    #[schema(minimum = 0)]
    pub wall_s: f64,
    /// The training curve: one JSON object per update or evaluation, in order.
    #[schema(value_type = Vec<Object>, max_items = 200000)]
    pub metrics: Vec<Box<RawValue>>,
    /// The trained policy's file (safetensors, flyby policy format), base64 (standard alphabet,
    /// padded).
    pub policy: String,
}

impl Validate for CompleteRequest {
    fn validate(&self) -> Result<(), ApiError> {
        id("worker_id", self.worker_id)?;
        attempt(self.attempt)?;
        lease_token(&self.lease_token)?;
        for (k, v) in &self.objectives {
            if !v.is_finite() {
                return Err(ApiError::invalid(format!("objectives.{k}"), "must be finite"));
            }
        }
        for (k, v) in &self.objective_stderr {
            if !(v.is_finite() && *v >= 0.0) {
                return Err(ApiError::invalid(
                    format!("objective_stderr.{k}"),
                    "must be finite and >= 0",
                ));
            }
        }
        if self.seeds.is_empty() || self.seeds.len() > MAX_SEEDS {
            return Err(ApiError::invalid(
                "seeds",
                format!("must hold 1..={MAX_SEEDS} outcomes (has {})", self.seeds.len()),
            ));
        }
        if let Some(i) = self.seeds.iter().position(|s| !s.is_object()) {
            return Err(ApiError::invalid(format!("seeds[{i}]"), "must be an object"));
        }
        if !(self.wall_s.is_finite() && self.wall_s >= 0.0) {
            return Err(ApiError::invalid(
                "wall_s",
                format!("must be finite and >= 0 (got {})", self.wall_s),
            ));
        }
        if self.metrics.len() > MAX_METRIC_LINES {
            return Err(ApiError::invalid(
                "metrics",
                format!("at most {MAX_METRIC_LINES} lines (has {})", self.metrics.len()),
            ));
        }
        if let Some(i) = self
            .metrics
            .iter()
            .position(|m| !m.get().trim_start().starts_with('{'))
        {
            return Err(ApiError::invalid(format!("metrics[{i}]"), "must be an object"));
        }
        if self.policy.is_empty() {
            return Err(ApiError::invalid("policy", "must hold the policy file, base64"));
        }
        Ok(())
    }
}

/// The stored result: the study's objectives as they will be compared.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CompleteResponse {
    pub candidate_id: i64,
    pub objectives: BTreeMap<String, f64>,
}

/// `POST /v1/jobs/{id}/fail`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FailRequest {
    #[schema(minimum = 1)]
    pub worker_id: i64,
    #[schema(minimum = 1)]
    pub attempt: u32,
    /// The `lease_token` of the claim that returned this attempt.
    #[schema(min_length = 64, max_length = 64, pattern = "^[0-9a-f]{64}$")]
    pub lease_token: String,
    /// Why (1..=4096 characters); kept with the candidate.
    #[schema(min_length = 1, max_length = 4096)]
    pub reason: String,
    /// `true`: the failure is the worker's (a panic, out of memory), so the job goes back to
    /// the queue while it has attempts left. `false`: it would fail anywhere (training
    /// diverged), so the candidate fails now.
    pub retry: bool,
    /// With `retry`: not counted against the attempt limit, the job always goes back to the
    /// queue: handed back at a stop, or the device failed. Default `false`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hand_back: bool,
}

impl Validate for FailRequest {
    fn validate(&self) -> Result<(), ApiError> {
        id("worker_id", self.worker_id)?;
        attempt(self.attempt)?;
        lease_token(&self.lease_token)?;
        text("reason", &self.reason, 1, MAX_REASON_CHARS)?;
        if self.hand_back && !self.retry {
            return Err(ApiError::invalid(
                "hand_back",
                "needs `retry`: a job handed back goes back to the queue",
            ));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FailResponse {
    /// Whether the job went back to the queue (else the candidate failed for good).
    pub requeued: bool,
}

/// `201` from `POST /v1/studies`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SubmitResponse {
    pub id: i64,
    pub name: String,
    pub status: String,
}

/// `POST /v1/studies/{id}/cancel`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CancelResponse {
    pub id: i64,
    pub status: String,
}

/// `PUT /v1/rotor-tables/{key}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TableStored {
    pub key: String,
    /// `false` when the server already had it.
    pub stored: bool,
}

/// `GET /healthz`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// `ok` (else the server answers 503 with an error body).
    pub status: String,
    pub version: String,
    pub schema_version: i64,
}

/// `GET /livez`: the process runs and answers (it touches neither the database nor the
/// orchestrator).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Liveness {
    /// `ok`.
    pub status: String,
    pub version: String,
}

/// `GET /readyz` when ready (else 503 `unavailable`, its message saying why): the server is not
/// shutting down, its orchestrator came round recently, and its last write to the database
/// succeeded. Read from memory: the check touches no connection pool.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Readiness {
    /// `ready`.
    pub status: String,
    /// Since the orchestrator last came round, ms.
    pub orchestrator_seen_ms_ago: i64,
    /// Times the orchestrator panicked and was started again since the server started.
    pub orchestrator_restarts: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pages_are_checked_and_their_cursors_round_trip() {
        assert_eq!(
            Page::parse(None, None).unwrap(),
            Page {
                limit: DEFAULT_PAGE_LIMIT,
                after: None
            }
        );
        let c = Page::cursor_after(41);
        assert_eq!(Page::parse(Some(7), Some(&c)).unwrap().after, Some(41));
        for (limit, cursor, field) in [
            (Some(0), None, "limit"),
            (Some(MAX_PAGE_LIMIT + 1), None, "limit"),
            (None, Some("abc"), "cursor"),
            (None, Some("-3"), "cursor"),
        ] {
            let e = Page::parse(limit, cursor).unwrap_err();
            assert_eq!(
                (e.code, e.field.as_deref()),
                (ErrorCode::InvalidValue, Some(field))
            );
        }
    }

    #[test]
    fn decode_names_the_field_of_each_kind_of_error() {
        let e = decode::<ClaimRequest>(b"{\"worker_id\": 1, \"wait\": 5}").unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::UnknownField, Some("wait"))
        );
        let e = decode::<ClaimRequest>(b"{\"worker_id\": 1, \"wait_ms\": 60000}").unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidValue, Some("wait_ms"))
        );
        let e = decode::<ClaimRequest>(b"{\"worker_id\": \"x\"}").unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidValue, Some("worker_id"))
        );
        let e = decode::<ClaimRequest>(b"{}").unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidValue, Some("worker_id"))
        );
        let e = decode::<ClaimRequest>(b"{\"worker_id\": 1,").unwrap_err();
        assert_eq!(e.code, ErrorCode::MalformedBody);
        let e =
            decode::<RegisterRequest>(br#"{"name": "a b", "cores": 2, "backend": "cpu", "version": "0.1"}"#)
                .unwrap_err();
        assert_eq!(e.field.as_deref(), Some("name"));
        let e =
            decode::<RegisterRequest>(br#"{"name": "a", "cores": 2, "backend": "tpu", "version": "0.1"}"#)
                .unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidValue, Some("backend"))
        );
        let e = decode::<ClaimRequest>(b"{\"worker_id\": 1} {}").unwrap_err();
        assert_eq!(e.code, ErrorCode::MalformedBody);
        let ok: ClaimRequest = decode(b"{\"worker_id\": 3}\n").unwrap();
        assert_eq!(ok.wait_ms, 0);
    }

    #[test]
    fn a_hand_back_needs_retry_and_is_left_out_when_false() {
        let token = "ab".repeat(32);
        let e = decode::<FailRequest>(
            format!(
                r#"{{"worker_id": 1, "attempt": 1, "lease_token": "{token}", "reason": "x", "retry": false, "hand_back": true}}"#
            )
            .as_bytes(),
        )
        .unwrap_err();
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::InvalidValue, Some("hand_back"))
        );
        let old: FailRequest = decode(
            format!(
                r#"{{"worker_id": 1, "attempt": 1, "lease_token": "{token}", "reason": "x", "retry": true}}"#
            )
            .as_bytes(),
        )
        .unwrap();
        assert!(!old.hand_back);
        assert!(!serde_json::to_string(&old).unwrap().contains("hand_back"));
        let back = FailRequest {
            hand_back: true,
            ..old
        };
        let text = serde_json::to_string(&back).unwrap();
        assert!(text.contains("\"hand_back\":true"), "{text}");
        assert_eq!(decode::<FailRequest>(text.as_bytes()).unwrap(), back);
    }

    #[test]
    fn every_code_has_a_distinct_name_and_an_error_status() {
        let mut names: Vec<&str> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
        for c in ErrorCode::ALL {
            assert_eq!(
                serde_json::to_value(c).unwrap(),
                serde_json::Value::from(c.as_str())
            );
            assert!((400..600).contains(&c.status()), "{c}");
        }
        names.sort();
        names.dedup();
        assert_eq!(names.len(), ErrorCode::ALL.len());
    }
}
