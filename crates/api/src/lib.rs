//! flyby-api: the HTTP API of the FlyBy service (`/v1`), shared by the server, the worker and
//! the CLI. It owns every wire type (requests, jobs, and the reports: study lists and shows,
//! generations, candidates, the Pareto export with its CSV form), each request's rules ([`Validate`]), the JSON decoding
//! that turns a bad body into an error naming the field ([`decode`]), and the stable error
//! codes ([`ErrorCode`]) with their HTTP statuses. It has no networking of its own.
//!
//! Error bodies are always `{"error": {"code", "message", "field"?}}` ([`ErrorBody`]).

mod error;
mod report;
mod wire;

pub use error::{ApiError, ErrorBody, ErrorCode};
pub use report::{
    CandidateInfo, CandidateList, FrontMember, GenerationInfo, GenerationList, ObjectiveInfo, ParetoExport,
    StudyLine, StudyList, StudyShow, StudyStatus,
};
pub use wire::{
    Backend, CancelResponse, ClaimRequest, CompleteRequest, CompleteResponse, DEFAULT_PAGE_LIMIT,
    FailRequest, FailResponse, Health, HeartbeatRequest, HeartbeatResponse, Job, Liveness, MAX_CLAIM_WAIT_MS,
    MAX_METRIC_LINES, MAX_NAME_CHARS, MAX_PAGE_LIMIT, MAX_REASON_CHARS, MAX_SEEDS, Page, Readiness,
    RegisterRequest, RegisterResponse, SubmitResponse, TableStored, Validate, decode, field_path,
};

/// Every route's prefix.
pub const API_PREFIX: &str = "/v1";
/// The header carrying a policy's or table's SHA-256 (hex) on downloads.
pub const SHA256_HEADER: &str = "x-flyby-sha256";
