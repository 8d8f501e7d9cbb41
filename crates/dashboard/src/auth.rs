//! Logins and sessions: a token (the API's) is exchanged once for a session cookie; forms
//! that change state carry the session's CSRF token and must come from this origin.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use axum::http::HeaderMap;
use axum::http::header::{COOKIE, HOST, ORIGIN};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

/// The session cookie's name.
pub(crate) const COOKIE_NAME: &str = "flyby_session";

/// Sessions kept at most (the oldest go first past it).
const MAX_SESSIONS: usize = 10_000;

/// Who is looking: a user token's name, and whether it sees every study.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Viewer {
    pub name: String,
    pub admin: bool,
}

impl Viewer {
    /// Whether this viewer may see a study owned by `owner` (`None`: a study from before
    /// owners were recorded, an admin's only): [`flyby_api::may_see`].
    pub fn may_see(&self, owner: Option<&str>) -> bool {
        flyby_api::may_see(&self.name, self.admin, owner)
    }
}

/// Why a token may not log in.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LoginRefused {
    /// No such token.
    Unknown,
    /// A token of another role (a worker's, a metrics reader's): named.
    Role(&'static str),
}

impl LoginRefused {
    pub(crate) fn message(&self) -> String {
        match self {
            LoginRefused::Unknown => "unknown token: give a user token of this server".into(),
            LoginRefused::Role(r) => {
                format!("a {r} token cannot log in to the dashboard: give a user token")
            }
        }
    }
}

/// A logged-in session.
#[derive(Clone, Debug)]
pub(crate) struct Session {
    pub viewer: Viewer,
    /// The token every state-changing form of this session carries.
    pub csrf: String,
    expires: Instant,
}

/// 32 bytes from the operating system's random source, as hex. Secrets are the one random
/// choice not drawn from a seed: a seed would make them guessable.
pub(crate) fn random_hex() -> String {
    use rand::TryRngCore;
    let mut b = [0u8; 32];
    rand::rngs::OsRng
        .try_fill_bytes(&mut b)
        .expect("the operating system's random source failed");
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn digest(id: &str) -> [u8; 32] {
    Sha256::digest(id.as_bytes()).into()
}

/// The sessions of this process, by the SHA-256 of their cookie value (a memory dump shows no
/// usable cookie). They end with the process: a restart logs everyone out.
pub(crate) struct Sessions {
    map: Mutex<HashMap<[u8; 32], Session>>,
    ttl: Duration,
}

impl Sessions {
    pub(crate) fn new(ttl: Duration) -> Sessions {
        Sessions {
            map: Mutex::new(HashMap::new()),
            ttl,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<[u8; 32], Session>> {
        self.map.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// A new session for `viewer`: its cookie value.
    pub(crate) fn create(&self, viewer: Viewer) -> String {
        let id = random_hex();
        let now = Instant::now();
        let mut m = self.lock();
        m.retain(|_, s| s.expires > now);
        if m.len() >= MAX_SESSIONS
            && let Some(oldest) = m.iter().min_by_key(|(_, s)| s.expires).map(|(k, _)| *k)
        {
            m.remove(&oldest);
        }
        m.insert(
            digest(&id),
            Session {
                viewer,
                csrf: random_hex(),
                expires: now + self.ttl,
            },
        );
        id
    }

    /// The live session the request's cookie names.
    pub(crate) fn of(&self, headers: &HeaderMap) -> Option<Session> {
        let id = cookie(headers, COOKIE_NAME)?;
        let key = digest(&id);
        let mut m = self.lock();
        match m.get(&key) {
            Some(s) if s.expires > Instant::now() => Some(s.clone()),
            Some(_) => {
                m.remove(&key);
                None
            }
            None => None,
        }
    }

    /// Ends the session the request's cookie names.
    pub(crate) fn end(&self, headers: &HeaderMap) {
        if let Some(id) = cookie(headers, COOKIE_NAME) {
            self.lock().remove(&digest(&id));
        }
    }

    pub(crate) fn ttl(&self) -> Duration {
        self.ttl
    }
}

/// The value of cookie `name` in the request.
fn cookie(headers: &HeaderMap, name: &str) -> Option<String> {
    headers
        .get_all(COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v.to_string())
}

/// The `Set-Cookie` value of a new session (`secure`: served over TLS).
pub(crate) fn session_cookie(id: &str, ttl: Duration, secure: bool) -> String {
    format!(
        "{COOKIE_NAME}={id}; Path=/; HttpOnly; SameSite=Strict; Max-Age={}{}",
        ttl.as_secs(),
        if secure { "; Secure" } else { "" }
    )
}

/// The `Set-Cookie` value that removes the session cookie.
pub(crate) fn cleared_cookie(secure: bool) -> String {
    format!(
        "{COOKIE_NAME}=; Path=/; HttpOnly; SameSite=Strict; Max-Age=0{}",
        if secure { "; Secure" } else { "" }
    )
}

/// Whether a state-changing request comes from this dashboard's own pages: no cross-site
/// `Sec-Fetch-Site`, an `Origin` (when sent) naming this host, and (with a session) the
/// session's CSRF token in the form. Each refusal says why.
pub(crate) fn same_origin(headers: &HeaderMap) -> Result<(), String> {
    if let Some(site) = headers.get("sec-fetch-site").and_then(|v| v.to_str().ok())
        && !matches!(site, "same-origin" | "none")
    {
        return Err(format!("a {site} request may not change anything here"));
    }
    if let Some(origin) = headers.get(ORIGIN).and_then(|v| v.to_str().ok()) {
        let host = headers.get(HOST).and_then(|v| v.to_str().ok()).unwrap_or("");
        let bare = origin
            .strip_prefix("https://")
            .or_else(|| origin.strip_prefix("http://"))
            .unwrap_or("");
        if bare.is_empty() || bare != host {
            return Err(format!(
                "the request comes from another origin ({origin}), not this dashboard ({host})"
            ));
        }
    }
    Ok(())
}

/// Whether `given` is the session's CSRF token (compared in constant time).
pub(crate) fn csrf_ok(session: &Session, given: Option<&str>) -> bool {
    given.is_some_and(|g| bool::from(g.as_bytes().ct_eq(session.csrf.as_bytes())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(*k, HeaderValue::from_str(v).unwrap());
        }
        h
    }

    #[test]
    fn a_session_is_found_by_its_cookie_and_ends() {
        let s = Sessions::new(Duration::from_secs(60));
        let v = Viewer {
            name: "alice".into(),
            admin: false,
        };
        let id = s.create(v.clone());
        let h = headers(&[("cookie", &format!("other=1; {COOKIE_NAME}={id}"))]);
        let got = s.of(&h).expect("the session");
        assert_eq!(got.viewer, v);
        assert!(csrf_ok(&got, Some(&got.csrf)));
        assert!(!csrf_ok(&got, Some("nope")) && !csrf_ok(&got, None));
        assert!(
            s.of(&headers(&[("cookie", &format!("{COOKIE_NAME}=x{id}"))]))
                .is_none()
        );
        s.end(&h);
        assert!(s.of(&h).is_none());
        let expired = Sessions::new(Duration::ZERO);
        let id = expired.create(v);
        assert!(
            expired
                .of(&headers(&[("cookie", &format!("{COOKIE_NAME}={id}"))]))
                .is_none()
        );
    }

    #[test]
    fn cross_site_requests_are_refused() {
        assert!(same_origin(&headers(&[("host", "127.0.0.1:8090")])).is_ok());
        assert!(
            same_origin(&headers(&[
                ("host", "127.0.0.1:8090"),
                ("origin", "http://127.0.0.1:8090"),
                ("sec-fetch-site", "same-origin")
            ]))
            .is_ok()
        );
        let e = same_origin(&headers(&[
            ("host", "127.0.0.1:8090"),
            ("origin", "http://127.0.0.1:9999"),
        ]));
        assert!(e.unwrap_err().contains("another origin"));
        assert!(same_origin(&headers(&[("host", "a"), ("origin", "null")])).is_err());
        assert!(same_origin(&headers(&[("host", "a"), ("sec-fetch-site", "same-site")])).is_err());
        let c = session_cookie("abc", Duration::from_secs(5), true);
        assert!(c.contains("HttpOnly") && c.contains("SameSite=Strict") && c.ends_with("; Secure"));
    }
}
