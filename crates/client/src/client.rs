//! [`Client`]: one typed method per endpoint of the FlyBy server.

use std::path::Path;
use std::time::Duration;

use flyby_api::{
    API_PREFIX, CancelResponse, ClaimRequest, CompleteRequest, CompleteResponse, ErrorBody, FailRequest,
    FailResponse, Health, HeartbeatRequest, HeartbeatResponse, Job, RegisterRequest, RegisterResponse,
    SHA256_HEADER, SubmitResponse, TableStored,
};
use flyby_api::{CandidateList, GenerationList, ParetoExport, StudyList, StudyShow};
use reqwest::header::{ACCEPT, AUTHORIZATION, CONTENT_TYPE, HeaderMap, HeaderValue};
use reqwest::{Method, StatusCode, Url};
use serde::Serialize;
use serde::de::DeserializeOwned;
use sha2::{Digest, Sha256};

use crate::error::{ClientError, TransportError, TransportKind, code_for_status};

/// Time to establish a connection.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// Time for a whole request and its answer (a claim: its wait plus [`CLAIM_SLACK`]).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(60);
/// How long an idle pooled connection is kept for the next request: under the server's
/// default `limits.header_read_timeout_ms` (30 s), after which the server closes it, so a
/// request is rarely sent on a connection the server is closing (one that is, fails as a
/// transport error and is retried).
pub(crate) const POOL_IDLE_TIMEOUT: Duration = Duration::from_secs(20);
/// What a long-polling claim may take beyond its `wait_ms`.
pub const CLAIM_SLACK: Duration = Duration::from_secs(30);

/// The two formats of `GET /v1/studies/{id}/pareto`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParetoFormat {
    Csv,
    Json,
}

/// Checks a server URL: `http` or `https`, a host, no user name or password, no query or
/// fragment (a path prefix is kept, a trailing slash is fine). Returns it normalised, without
/// the trailing slash.
pub fn validate_server_url(url: &str) -> Result<String, ClientError> {
    parse_base(url).map(|u| u.as_str().trim_end_matches('/').to_string())
}

fn parse_base(text: &str) -> Result<Url, ClientError> {
    let bad = |rule: String| ClientError::BadUrl {
        url: text.to_string(),
        rule,
    };
    let url =
        Url::parse(text.trim()).map_err(|e| bad(format!("not a URL ({e}); give it as http://HOST:PORT")))?;
    if !matches!(url.scheme(), "http" | "https") {
        return Err(bad(format!(
            "the scheme must be http or https (got `{}`); give it as http://HOST:PORT",
            url.scheme()
        )));
    }
    if url.host_str().is_none_or(str::is_empty) {
        return Err(bad("has no host".into()));
    }
    if !url.username().is_empty() || url.password().is_some() {
        return Err(bad(
            "must not carry a user name or password (the token is given separately)".into(),
        ));
    }
    if url.query().is_some() || url.fragment().is_some() {
        return Err(bad("must not have a query or a fragment".into()));
    }
    Ok(url)
}

/// Whether `url`'s host is this machine (a loopback address or `localhost`).
fn is_loopback(url: &Url) -> bool {
    let host = url
        .host_str()
        .unwrap_or("")
        .trim_start_matches('[')
        .trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost") || host.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback())
}

/// The certificates of the PEM file `path`.
fn ca_certificates(path: &Path) -> Result<Vec<reqwest::Certificate>, ClientError> {
    let bad = |rule: String| ClientError::BadCaFile {
        path: path.display().to_string(),
        rule,
    };
    let pem = std::fs::read(path).map_err(|e| bad(format!("cannot read it: {e}")))?;
    let certs = reqwest::Certificate::from_pem_bundle(&pem)
        .map_err(|e| bad(format!("not PEM certificates: {}", chain(&e))))?;
    if certs.is_empty() {
        return Err(bad("holds no PEM CERTIFICATE block".into()));
    }
    Ok(certs)
}

/// A FlyBy server and the bearer token to present. Cheap to clone (one connection pool).
#[derive(Clone, Debug)]
pub struct Client {
    http: reqwest::Client,
    base: Url,
    auth: Option<HeaderValue>,
}

/// A request's body: its content type and bytes.
struct Body {
    content_type: &'static str,
    bytes: Vec<u8>,
}

/// A successful answer.
struct Answer {
    status: StatusCode,
    headers: HeaderMap,
    bytes: Vec<u8>,
    url: String,
}

fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cur = e.source();
    while let Some(c) = cur {
        let t = c.to_string();
        if !out.contains(&t) {
            out.push_str(": ");
            out.push_str(&t);
        }
        cur = c.source();
    }
    out
}

fn transport(method: &Method, url: &str, e: reqwest::Error) -> ClientError {
    let kind = if e.is_timeout() {
        TransportKind::Timeout
    } else if e.is_connect() {
        TransportKind::Connect
    } else if e.is_builder() {
        TransportKind::Request
    } else {
        TransportKind::Broken
    };
    let message = match kind {
        TransportKind::Connect => format!("cannot connect to the server: {}", chain(&e.without_url())),
        TransportKind::Timeout => format!("no answer in time: {}", chain(&e.without_url())),
        _ => chain(&e.without_url()),
    };
    ClientError::Transport(TransportError {
        method: method.to_string(),
        url: url.to_string(),
        kind,
        message,
    })
}

fn snippet(bytes: &[u8]) -> String {
    let t = String::from_utf8_lossy(bytes);
    let t = t.trim();
    let mut s: String = t.chars().take(200).collect();
    if t.chars().count() > 200 {
        s.push_str("...");
    }
    s
}

fn to_json<T: Serialize>(v: &T) -> Result<Body, ClientError> {
    serde_json::to_vec(v)
        .map(|bytes| Body {
            content_type: "application/json",
            bytes,
        })
        .map_err(|e| {
            ClientError::Transport(TransportError {
                method: "-".into(),
                url: "-".into(),
                kind: TransportKind::Request,
                message: format!("the request body could not be written as JSON: {e}"),
            })
        })
}

fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

impl Answer {
    fn json<T: DeserializeOwned>(&self) -> Result<T, ClientError> {
        serde_json::from_slice(&self.bytes).map_err(|e| ClientError::Decode {
            url: self.url.clone(),
            message: format!("{e} (body: {})", snippet(&self.bytes)),
        })
    }

    fn text(self) -> Result<String, ClientError> {
        String::from_utf8(self.bytes).map_err(|e| ClientError::Decode {
            url: self.url.clone(),
            message: format!("the body is not UTF-8: {e}"),
        })
    }

    /// Checks the body against the SHA-256 header; `required`: the header must be there.
    fn check_sha256(&self, required: bool) -> Result<(), ClientError> {
        let Some(h) = self.headers.get(SHA256_HEADER) else {
            if required {
                return Err(ClientError::Decode {
                    url: self.url.clone(),
                    message: format!("no `{SHA256_HEADER}` header"),
                });
            }
            return Ok(());
        };
        let want = h.to_str().unwrap_or_default().trim().to_ascii_lowercase();
        let got = sha256_hex(&self.bytes);
        if want != got {
            return Err(ClientError::Decode {
                url: self.url.clone(),
                message: format!(
                    "the body's SHA-256 is {got} but `{SHA256_HEADER}` says {want} ({} bytes; truncated or corrupted in transit)",
                    self.bytes.len()
                ),
            });
        }
        Ok(())
    }
}

impl Client {
    /// A client for the server at `base_url` (see [`validate_server_url`]), presenting `token`
    /// as `Authorization: Bearer TOKEN` when given. HTTPS servers are trusted by the system's
    /// roots and the bundled Mozilla roots.
    pub fn new(base_url: &str, token: Option<&str>) -> Result<Client, ClientError> {
        Client::with_ca_file(base_url, token, None)
    }

    /// As [`Client::new`], also trusting the CA certificates of the PEM file `ca_file` (an
    /// internal CA, a self-signed server). A plain `http://` URL to a host that is not loopback
    /// is logged as a warning: the token would cross the network in clear.
    pub fn with_ca_file(
        base_url: &str,
        token: Option<&str>,
        ca_file: Option<&Path>,
    ) -> Result<Client, ClientError> {
        let base = parse_base(base_url)?;
        if base.scheme() == "http" && !is_loopback(&base) {
            tracing::warn!(
                "{}: plain HTTP to a host that is not loopback: the token and results cross the network \
                 unencrypted; serve HTTPS (flyby serve --tls-cert/--tls-key, or a TLS proxy) and use https://",
                base.as_str().trim_end_matches('/')
            );
        }
        let roots = match ca_file {
            None => Vec::new(),
            Some(p) => ca_certificates(p)?,
        };
        let auth = match token {
            None => None,
            Some(t) => {
                let t = t.trim();
                if t.is_empty() {
                    return Err(ClientError::BadToken("is empty".into()));
                }
                let mut v = HeaderValue::from_str(&format!("Bearer {t}"))
                    .map_err(|_| ClientError::BadToken("may hold only visible ASCII characters".into()))?;
                v.set_sensitive(true);
                Some(v)
            }
        };
        let mut builder = reqwest::Client::builder()
            .connect_timeout(CONNECT_TIMEOUT)
            .timeout(REQUEST_TIMEOUT)
            .pool_idle_timeout(POOL_IDLE_TIMEOUT)
            .user_agent(concat!("flyby/", env!("CARGO_PKG_VERSION")));
        for c in roots {
            builder = builder.add_root_certificate(c);
        }
        let http = builder.build().map_err(|e| {
            ClientError::Transport(TransportError {
                method: "-".into(),
                url: base.to_string(),
                kind: TransportKind::Request,
                message: format!("the HTTP client could not start: {}", chain(&e)),
            })
        })?;
        Ok(Client { http, base, auth })
    }

    /// The server's base URL (normalised, no trailing slash).
    pub fn base_url(&self) -> String {
        self.base.as_str().trim_end_matches('/').to_string()
    }

    /// `base` + the path segments (each percent-encoded).
    fn url(&self, segments: &[&str]) -> Url {
        let mut u = self.base.clone();
        {
            let mut p = u
                .path_segments_mut()
                .expect("an http(s) URL with a host has path segments");
            p.pop_if_empty();
            for s in segments {
                p.push(s);
            }
        }
        u
    }

    fn v1(&self, segments: &[&str]) -> Url {
        let mut all = vec![API_PREFIX.trim_start_matches('/')];
        all.extend_from_slice(segments);
        self.url(&all)
    }

    async fn call(
        &self,
        method: Method,
        url: Url,
        body: Option<Body>,
        accept: &str,
        timeout: Option<Duration>,
    ) -> Result<Answer, ClientError> {
        let shown = url.to_string();
        let mut req = self.http.request(method.clone(), url).header(ACCEPT, accept);
        if let Some(a) = &self.auth {
            req = req.header(AUTHORIZATION, a.clone());
        }
        if let Some(b) = body {
            req = req.header(CONTENT_TYPE, b.content_type).body(b.bytes);
        }
        if let Some(t) = timeout {
            req = req.timeout(t);
        }
        tracing::debug!("{method} {shown}");
        let resp = req.send().await.map_err(|e| transport(&method, &shown, e))?;
        let status = resp.status();
        let headers = resp.headers().clone();
        let bytes = resp
            .bytes()
            .await
            .map_err(|e| transport(&method, &shown, e))?
            .to_vec();
        if status.is_success() {
            return Ok(Answer {
                status,
                headers,
                bytes,
                url: shown,
            });
        }
        let code = status.as_u16();
        let error = match serde_json::from_slice::<ErrorBody>(&bytes) {
            Ok(b) => b.error,
            Err(_) => flyby_api::ApiError::new(
                code_for_status(code),
                format!(
                    "HTTP {status} without an error body{}",
                    if bytes.is_empty() {
                        String::new()
                    } else {
                        format!(": {}", snippet(&bytes))
                    }
                ),
            ),
        };
        Err(ClientError::Api {
            status: code,
            error,
            url: shown,
        })
    }

    async fn get_json<T: DeserializeOwned>(&self, url: Url) -> Result<T, ClientError> {
        self.call(Method::GET, url, None, "application/json", None)
            .await?
            .json()
    }

    async fn post_json<T: DeserializeOwned>(
        &self,
        url: Url,
        body: &impl Serialize,
    ) -> Result<T, ClientError> {
        self.call(Method::POST, url, Some(to_json(body)?), "application/json", None)
            .await?
            .json()
    }

    // ----- public -----

    /// `GET /healthz`.
    pub async fn health(&self) -> Result<Health, ClientError> {
        self.get_json(self.url(&["healthz"])).await
    }

    /// `GET /metrics` (Prometheus text).
    pub async fn metrics(&self) -> Result<String, ClientError> {
        self.call(Method::GET, self.url(&["metrics"]), None, "text/plain", None)
            .await?
            .text()
    }

    /// `GET /openapi.json`.
    pub async fn openapi(&self) -> Result<serde_json::Value, ClientError> {
        self.get_json(self.url(&["openapi.json"])).await
    }

    // ----- user role -----

    /// `POST /v1/studies` with the study file as TOML.
    pub async fn submit_study_toml(&self, toml: &str) -> Result<SubmitResponse, ClientError> {
        let body = Body {
            content_type: "application/toml",
            bytes: toml.as_bytes().to_vec(),
        };
        self.call(
            Method::POST,
            self.v1(&["studies"]),
            Some(body),
            "application/json",
            None,
        )
        .await?
        .json()
    }

    /// `POST /v1/studies` with the study file as a JSON object (the TOML's structure).
    pub async fn submit_study_json(&self, study: &serde_json::Value) -> Result<SubmitResponse, ClientError> {
        self.post_json(self.v1(&["studies"]), study).await
    }

    /// `GET /v1/studies`, every page of it.
    pub async fn list_studies(&self) -> Result<StudyList, ClientError> {
        let mut studies = Vec::new();
        self.every_page(self.v1(&["studies"]), |p: StudyList| {
            studies.extend(p.studies);
            p.next_cursor
        })
        .await?;
        Ok(StudyList {
            studies,
            next_cursor: None,
        })
    }

    /// Every page of the list at `url`, one `cursor` after another; `take` keeps a page's items
    /// and gives back its `next_cursor`.
    async fn every_page<P: DeserializeOwned>(
        &self,
        url: Url,
        mut take: impl FnMut(P) -> Option<String>,
    ) -> Result<(), ClientError> {
        let mut cursor: Option<String> = None;
        loop {
            let mut page_url = url.clone();
            if let Some(c) = &cursor {
                page_url.query_pairs_mut().append_pair("cursor", c);
            }
            // A cursor that does not move would loop for ever: the list ends there.
            match take(self.get_json(page_url).await?) {
                Some(c) if Some(&c) != cursor.as_ref() => cursor = Some(c),
                _ => return Ok(()),
            }
        }
    }

    /// `GET /v1/studies/{id}`.
    pub async fn study(&self, id: i64) -> Result<StudyShow, ClientError> {
        self.get_json(self.v1(&["studies", &id.to_string()])).await
    }

    /// `GET /v1/studies/{id}/generations`, every page of it.
    pub async fn generations(&self, id: i64) -> Result<GenerationList, ClientError> {
        let mut generations = Vec::new();
        let url = self.v1(&["studies", &id.to_string(), "generations"]);
        self.every_page(url, |p: GenerationList| {
            generations.extend(p.generations);
            p.next_cursor
        })
        .await?;
        Ok(GenerationList {
            generations,
            next_cursor: None,
        })
    }

    /// `GET /v1/studies/{id}/candidates[?generation=G]`, every page of it.
    pub async fn candidates(&self, id: i64, generation: Option<u32>) -> Result<CandidateList, ClientError> {
        let mut url = self.v1(&["studies", &id.to_string(), "candidates"]);
        if let Some(g) = generation {
            url.query_pairs_mut().append_pair("generation", &g.to_string());
        }
        let mut candidates = Vec::new();
        self.every_page(url, |p: CandidateList| {
            candidates.extend(p.candidates);
            p.next_cursor
        })
        .await?;
        Ok(CandidateList {
            candidates,
            next_cursor: None,
        })
    }

    /// `GET /v1/studies/{id}/pareto` as the server's text: byte for byte what the local
    /// `flyby pareto export --format csv|json` prints.
    pub async fn pareto_text(&self, id: i64, format: ParetoFormat) -> Result<String, ClientError> {
        let accept = match format {
            ParetoFormat::Csv => "text/csv",
            ParetoFormat::Json => "application/json",
        };
        self.call(
            Method::GET,
            self.v1(&["studies", &id.to_string(), "pareto"]),
            None,
            accept,
            None,
        )
        .await?
        .text()
    }

    /// `GET /v1/studies/{id}/pareto`, decoded.
    pub async fn pareto(&self, id: i64) -> Result<ParetoExport, ClientError> {
        self.get_json(self.v1(&["studies", &id.to_string(), "pareto"]))
            .await
    }

    /// `POST /v1/studies/{id}/cancel`.
    pub async fn cancel_study(&self, id: i64) -> Result<CancelResponse, ClientError> {
        self.call(
            Method::POST,
            self.v1(&["studies", &id.to_string(), "cancel"]),
            None,
            "application/json",
            None,
        )
        .await?
        .json()
    }

    /// `GET /v1/candidates/{id}/policy`: the policy file's bytes, checked against the
    /// `x-flyby-sha256` header and loaded once as a flyby policy before they are returned.
    pub async fn policy(&self, candidate: i64) -> Result<Vec<u8>, ClientError> {
        let a = self
            .call(
                Method::GET,
                self.v1(&["candidates", &candidate.to_string(), "policy"]),
                None,
                "application/octet-stream",
                None,
            )
            .await?;
        a.check_sha256(true)?;
        let origin = format!("candidate {candidate} policy");
        flyby_rl::Policy::from_bytes(&a.bytes, Path::new(&origin)).map_err(|e| ClientError::Decode {
            url: a.url.clone(),
            message: format!("not a policy file flyby can load: {e}"),
        })?;
        Ok(a.bytes)
    }

    // ----- worker role -----

    /// `POST /v1/workers/register`.
    pub async fn register(&self, req: &RegisterRequest) -> Result<RegisterResponse, ClientError> {
        self.post_json(self.v1(&["workers", "register"]), req).await
    }

    /// `POST /v1/jobs/claim`: a job, or `None` when nothing was queued within `wait_ms` (the
    /// request may take `wait_ms` + [`CLAIM_SLACK`]).
    pub async fn claim(&self, req: &ClaimRequest) -> Result<Option<Job>, ClientError> {
        let timeout = Duration::from_millis(req.wait_ms) + CLAIM_SLACK;
        let a = self
            .call(
                Method::POST,
                self.v1(&["jobs", "claim"]),
                Some(to_json(req)?),
                "application/json",
                Some(timeout),
            )
            .await?;
        if a.status == StatusCode::NO_CONTENT {
            return Ok(None);
        }
        a.json().map(Some)
    }

    /// `POST /v1/jobs/{job}/heartbeat`.
    pub async fn heartbeat(
        &self,
        job: i64,
        req: &HeartbeatRequest,
    ) -> Result<HeartbeatResponse, ClientError> {
        self.post_json(self.v1(&["jobs", &job.to_string(), "heartbeat"]), req)
            .await
    }

    /// `POST /v1/jobs/{job}/complete`.
    pub async fn complete(&self, job: i64, req: &CompleteRequest) -> Result<CompleteResponse, ClientError> {
        self.post_json(self.v1(&["jobs", &job.to_string(), "complete"]), req)
            .await
    }

    /// `POST /v1/jobs/{job}/fail`.
    pub async fn fail(&self, job: i64, req: &FailRequest) -> Result<FailResponse, ClientError> {
        self.post_json(self.v1(&["jobs", &job.to_string(), "fail"]), req)
            .await
    }

    /// `GET /v1/rotor-tables/{key}`: the table's bytes, or `None` if the server has none.
    pub async fn rotor_table(&self, key: &str) -> Result<Option<Vec<u8>>, ClientError> {
        match self
            .call(
                Method::GET,
                self.v1(&["rotor-tables", key]),
                None,
                "application/octet-stream",
                None,
            )
            .await
        {
            Ok(a) => {
                a.check_sha256(false)?;
                Ok(Some(a.bytes))
            }
            Err(ClientError::Api {
                status: 404, error, ..
            }) if error.code == flyby_api::ErrorCode::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// `GET /v1/jobs/{id}/starting-policy`: the policy file job `id` starts from, its
    /// SHA-256 checked against the server's header.
    pub async fn starting_policy(&self, job: i64) -> Result<Vec<u8>, ClientError> {
        let a = self
            .call(
                Method::GET,
                self.v1(&["jobs", &job.to_string(), "starting-policy"]),
                None,
                "application/octet-stream",
                None,
            )
            .await?;
        a.check_sha256(true)?;
        Ok(a.bytes)
    }

    /// `PUT /v1/rotor-tables/{key}`.
    pub async fn put_rotor_table(&self, key: &str, bytes: &[u8]) -> Result<TableStored, ClientError> {
        let body = Body {
            content_type: "application/octet-stream",
            bytes: bytes.to_vec(),
        };
        self.call(
            Method::PUT,
            self.v1(&["rotor-tables", key]),
            Some(body),
            "application/json",
            None,
        )
        .await?
        .json()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_urls_are_checked() {
        for ok in [
            "http://127.0.0.1:8080",
            "http://127.0.0.1:8080/",
            "https://flyby.example.org",
            "http://[::1]:9000/",
            "http://host/prefix/",
        ] {
            assert!(
                validate_server_url(ok).is_ok(),
                "{ok}: {:?}",
                validate_server_url(ok)
            );
        }
        assert_eq!(validate_server_url("http://h:1/").unwrap(), "http://h:1");
        assert_eq!(validate_server_url("http://h:1/p/").unwrap(), "http://h:1/p");
        for (bad, needle) in [
            ("localhost:8080", "scheme must be http or https"),
            ("127.0.0.1:8080", "not a URL"),
            ("ftp://h/", "scheme must be http or https"),
            ("http://", "not a URL"),
            ("", "not a URL"),
            ("http://user:pw@h/", "user name or password"),
            ("http://h/?a=1", "query"),
            ("http://h/#x", "fragment"),
            ("file:///etc/passwd", "scheme"),
        ] {
            match validate_server_url(bad) {
                Err(e @ ClientError::BadUrl { .. }) => {
                    let t = e.to_string();
                    assert!(t.contains(needle) && t.contains(bad), "{bad}: {t}");
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
    }

    #[test]
    fn endpoint_urls_keep_the_prefix_and_encode_keys() {
        let c = Client::new("http://h:1/base/", Some("tok")).unwrap();
        assert_eq!(c.v1(&["studies", "3"]).as_str(), "http://h:1/base/v1/studies/3");
        assert_eq!(c.url(&["healthz"]).as_str(), "http://h:1/base/healthz");
        let c = Client::new("http://h:1", None).unwrap();
        assert_eq!(c.v1(&["studies"]).as_str(), "http://h:1/v1/studies");
        // Any key text is one encoded path segment (a TableKey needs no encoding).
        let key = "ab12|TableSpec { v_min: -10.0, dv: 0.5 }/x?y#z%";
        let u = c.v1(&["rotor-tables", key]);
        assert_eq!(u.path_segments().unwrap().count(), 3);
        assert!(
            !u.as_str().contains(' ') && u.query().is_none() && u.fragment().is_none(),
            "{u}"
        );
        let decoded: String = u.path_segments().unwrap().next_back().unwrap().to_string();
        assert_eq!(percent_decode(&decoded), key);
    }

    fn percent_decode(s: &str) -> String {
        let b = s.as_bytes();
        let mut out = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i] == b'%' {
                out.push(u8::from_str_radix(&s[i + 1..i + 3], 16).unwrap());
                i += 3;
            } else {
                out.push(b[i]);
                i += 1;
            }
        }
        String::from_utf8(out).unwrap()
    }

    #[test]
    fn tokens_must_fit_a_header() {
        assert!(matches!(
            Client::new("http://h", Some("a\nb")),
            Err(ClientError::BadToken(_))
        ));
        assert!(matches!(
            Client::new("http://h", Some("  ")),
            Err(ClientError::BadToken(_))
        ));
        assert!(Client::new("http://h", Some("s3cr3t-token_1")).is_ok());
        for (url, local) in [
            ("http://127.0.0.1:8080", true),
            ("http://127.1.2.3", true),
            ("http://[::1]:9", true),
            ("http://LOCALHOST:1", true),
            ("http://10.0.0.1:8080", false),
            ("http://gpu-node-3:8080", false),
            ("http://[fe80::1]:9", false),
        ] {
            assert_eq!(is_loopback(&parse_base(url).unwrap()), local, "{url}");
        }
        let dir = tempfile::tempdir().unwrap();
        let not_pem = dir.path().join("ca.pem");
        std::fs::write(&not_pem, "hello\n").unwrap();
        for (path, needle) in [
            (dir.path().join("missing.pem"), "cannot read it"),
            (not_pem, "holds no PEM CERTIFICATE block"),
        ] {
            let e = Client::with_ca_file("https://h", None, Some(&path))
                .unwrap_err()
                .to_string();
            assert!(e.contains(needle) && e.contains("CA file"), "{e}");
        }
        // The token never shows in Debug output.
        let c = Client::new("http://h", Some("s3cr3t")).unwrap();
        assert!(!format!("{c:?}").contains("s3cr3t"));
    }

    #[tokio::test]
    async fn an_unreachable_server_is_a_transient_connect_error_naming_the_url() {
        // A port nothing listens on: bind one, note it, close it.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let c = Client::new(&format!("http://127.0.0.1:{port}"), Some("t")).unwrap();
        let e = c.list_studies().await.unwrap_err();
        assert!(e.is_transient() && e.is_safe_to_resend(), "{e:?}");
        let t = e.to_string();
        assert!(t.contains(&format!("http://127.0.0.1:{port}/v1/studies")), "{t}");
        assert!(t.contains("cannot connect"), "{t}");
    }

    /// An HTTP server answering every connection with `status`, `headers` and `body`.
    async fn serve_once(status: &str, headers: &str, body: &[u8]) -> String {
        let mut response = format!(
            "HTTP/1.1 {status}\r\n{headers}content-length: {}\r\nconnection: close\r\n\r\n",
            body.len()
        )
        .into_bytes();
        response.extend_from_slice(body);
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = l.local_addr().unwrap();
        tokio::spawn(async move {
            while let Ok((mut s, _)) = l.accept().await {
                let mut buf = vec![0u8; 65536];
                let _ = s.read(&mut buf).await;
                let _ = s.write_all(&response).await;
                let _ = s.shutdown().await;
            }
        });
        format!("http://{addr}")
    }

    /// A server answering `GET /v1/studies[?cursor=C]` with `page(C)`, counting requests.
    async fn serve_pages(
        page: fn(Option<&str>) -> String,
    ) -> (String, std::sync::Arc<std::sync::atomic::AtomicUsize>) {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", l.local_addr().unwrap());
        let count = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let n = count.clone();
        tokio::spawn(async move {
            while let Ok((mut s, _)) = l.accept().await {
                let mut buf = vec![0u8; 4096];
                let got = s.read(&mut buf).await.unwrap_or(0);
                let head = String::from_utf8_lossy(&buf[..got]).into_owned();
                let target = head.split_whitespace().nth(1).unwrap_or("").to_string();
                let cursor = target.split_once("cursor=").map(|(_, c)| c.to_string());
                n.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                let body = page(cursor.as_deref());
                let r = format!(
                    "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
                    body.len()
                );
                let _ = s.write_all(r.as_bytes()).await;
            }
        });
        (url, count)
    }

    #[tokio::test]
    async fn a_list_is_read_page_by_page_and_a_cursor_that_does_not_move_ends_it() {
        let (url, count) = serve_pages(|c| {
            let line = |id: i64| format!(r#"{{"id":{id},"name":"s{id}","status":"running"}}"#);
            match c {
                None => format!(r#"{{"studies":[{},{}],"next_cursor":"2"}}"#, line(1), line(2)),
                Some("2") => format!(r#"{{"studies":[{},{}],"next_cursor":"4"}}"#, line(3), line(4)),
                _ => format!(r#"{{"studies":[{}]}}"#, line(5)),
            }
        })
        .await;
        let all = Client::new(&url, Some("t"))
            .unwrap()
            .list_studies()
            .await
            .unwrap();
        assert_eq!(
            all.studies.iter().map(|s| s.id).collect::<Vec<_>>(),
            [1, 2, 3, 4, 5]
        );
        assert_eq!(
            (all.next_cursor, count.load(std::sync::atomic::Ordering::SeqCst)),
            (None, 3)
        );
        // A server that keeps naming the same cursor: read twice, then the list ends.
        let (url, count) = serve_pages(|_| r#"{"studies":[],"next_cursor":"7"}"#.to_string()).await;
        let all = Client::new(&url, Some("t"))
            .unwrap()
            .list_studies()
            .await
            .unwrap();
        assert!(all.studies.is_empty());
        assert_eq!(count.load(std::sync::atomic::Ordering::SeqCst), 2);
    }

    #[tokio::test]
    async fn error_bodies_become_api_errors_and_foreign_ones_keep_their_status() {
        let url = serve_once(
            "409 Conflict",
            "content-type: application/json\r\n",
            br#"{"error":{"code":"lease_lost","message":"moved on","field":"attempt"}}"#,
        )
        .await;
        let c = Client::new(&url, Some("t")).unwrap();
        let req = HeartbeatRequest {
            worker_id: 1,
            attempt: 1,
            lease_token: "0".repeat(64),
            steps: None,
        };
        let e = c.heartbeat(5, &req).await.unwrap_err();
        assert_eq!(e.code(), Some(flyby_api::ErrorCode::LeaseLost));
        assert_eq!(e.status(), Some(409));
        assert!(!e.is_transient());
        assert!(e.to_string().contains("field `attempt`"), "{e}");

        let url = serve_once(
            "502 Bad Gateway",
            "content-type: text/html\r\n",
            b"<html>oops</html>",
        )
        .await;
        let c = Client::new(&url, None).unwrap();
        let e = c.health().await.unwrap_err();
        assert_eq!(e.status(), Some(502));
        assert!(e.is_transient());
        assert!(e.to_string().contains("oops"), "{e}");
    }

    #[tokio::test]
    async fn a_204_claim_is_no_job_and_a_bad_json_answer_is_a_decode_error() {
        let url = serve_once("204 No Content", "", b"").await;
        let c = Client::new(&url, Some("t")).unwrap();
        let none = c
            .claim(&ClaimRequest {
                worker_id: 1,
                wait_ms: 0,
            })
            .await
            .unwrap();
        assert!(none.is_none());

        let url = serve_once("200 OK", "content-type: application/json\r\n", b"{\"x\": 1}").await;
        let c = Client::new(&url, Some("t")).unwrap();
        let e = c.list_studies().await.unwrap_err();
        assert!(
            matches!(e, ClientError::Decode { .. }) && !e.is_transient(),
            "{e:?}"
        );
    }

    #[tokio::test]
    async fn a_policy_whose_hash_does_not_match_is_refused() {
        let url = serve_once("200 OK", "x-flyby-sha256: 00\r\n", b"abcd").await;
        let c = Client::new(&url, Some("t")).unwrap();
        let e = c.policy(3).await.unwrap_err();
        assert!(e.to_string().contains("SHA-256"), "{e}");
        // The right hash but not a policy file.
        let url = serve_once(
            "200 OK",
            "x-flyby-sha256: 88d4266fd4e6338d13b845fcf289579d209c897823b9217da3e161936f031589\r\n",
            b"abcd",
        )
        .await;
        let c = Client::new(&url, Some("t")).unwrap();
        let e = c.policy(3).await.unwrap_err();
        assert!(e.to_string().contains("not a policy file"), "{e}");
    }
}
