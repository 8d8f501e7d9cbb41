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
    CandidateInfo, CandidateList, FailureCount, FrontMember, GenerationInfo, GenerationList, InheritedFrom,
    ObjectiveInfo, ParetoExport, RacingInfo, StudyLine, StudyList, StudyShow, StudyStatus,
};
pub use wire::{
    Backend, CancelResponse, ClaimRequest, CompleteRequest, CompleteResponse, DEFAULT_PAGE_LIMIT,
    FailRequest, FailResponse, Health, HeartbeatRequest, HeartbeatResponse, Job, LEASE_TOKEN_LEN, Liveness,
    MAX_CLAIM_WAIT_MS, MAX_METRIC_LINES, MAX_NAME_CHARS, MAX_PAGE_LIMIT, MAX_REASON_CHARS, MAX_SEEDS, Page,
    Readiness, RegisterRequest, RegisterResponse, SubmitResponse, TableStored, Validate, decode, field_path,
};

/// `s` as it may be printed on a terminal or in a log line: every control character (C0,
/// DEL, C1: a newline, a tab, an escape sequence that would move the cursor or recolour the
/// screen) and every bidirectional override (which would reorder what follows) written as
/// `\u{..}`; other text unchanged. Study names, failure reasons and worker names are user
/// text: front ends print them through this.
/// Whether a user named `viewer` (`admin`: sees everything) may see a study owned by `owner`
/// (`None`: a study from before owners were recorded, an admin's only): the one rule of
/// who sees which study, for the API and the dashboard alike.
pub fn may_see(viewer: &str, admin: bool, owner: Option<&str>) -> bool {
    admin || owner == Some(viewer)
}

pub fn printable(s: &str) -> std::borrow::Cow<'_, str> {
    let hostile = |c: char| c.is_control() || matches!(c, '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}');
    if !s.chars().any(hostile) {
        return std::borrow::Cow::Borrowed(s);
    }
    let mut out = String::with_capacity(s.len() + 8);
    for c in s.chars() {
        if hostile(c) {
            out.push_str(&format!("\\u{{{:x}}}", c as u32));
        } else {
            out.push(c);
        }
    }
    std::borrow::Cow::Owned(out)
}

/// Every route's prefix.
pub const API_PREFIX: &str = "/v1";
/// The header carrying a policy's or table's SHA-256 (hex) on downloads.
pub const SHA256_HEADER: &str = "x-flyby-sha256";

#[cfg(test)]
mod printable_tests {
    use super::printable;

    #[test]
    fn control_characters_and_bidi_overrides_are_escaped_and_plain_text_is_borrowed() {
        assert!(matches!(
            printable("hover 2 · été"),
            std::borrow::Cow::Borrowed("hover 2 · été")
        ));
        assert_eq!(printable("a\u{1b}[2Jb"), "a\\u{1b}[2Jb");
        assert_eq!(printable("line\nfake: ok\r"), "line\\u{a}fake: ok\\u{d}");
        assert_eq!(printable("x\u{202e}gpj.exe"), "x\\u{202e}gpj.exe");
        assert_eq!(printable("\u{9b}31m"), "\\u{9b}31m");
        assert!(!printable("\u{7f}\u{2066}").chars().any(|c| c.is_control()));
    }
}
