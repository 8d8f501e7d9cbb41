//! The server's configuration: `configs/server.toml`, then the token environment variables,
//! then the command-line flags, each overriding the one before. Tokens are kept only as their
//! SHA-256.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::auth::{Tokens, hash_token, parse_hash};
use crate::error::ServerError;

/// Default listen address: loopback only (a deployment names its address).
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8080";
/// Default database file.
pub const DEFAULT_DB: &str = "flyby.db";
/// Environment variable with comma-separated user tokens.
pub const USER_TOKEN_ENV: &str = "FLYBY_USER_TOKEN";
/// Environment variable with comma-separated worker tokens.
pub const WORKER_TOKEN_ENV: &str = "FLYBY_WORKER_TOKEN";
/// Environment variable with comma-separated tokens that may read `/metrics` (none: anyone may).
pub const METRICS_TOKEN_ENV: &str = "FLYBY_METRICS_TOKEN";

/// Bounds of each setting: (min, max). One home for them.
const LEASE_MS: (u64, u64) = (1_000, 3_600_000);
const BODY_BYTES: (u64, u64) = (64 * 1024, 1 << 30);
const TIMEOUT_MS: (u64, u64) = (1_000, 600_000);
const TICK_MS: (u64, u64) = (10, 60_000);
const CONNECTIONS: (u64, u64) = (1, 1_000_000);
/// `limits.max_db_bytes`: 64 KiB (a few pages past the schema) to 1 PiB.
const DB_BYTES: (u64, u64) = (65_536, 1 << 50);
const HEADER_READ_MS: (u64, u64) = (100, 600_000);

/// How logs are written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    #[default]
    Text,
    Json,
}

impl std::str::FromStr for LogFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "text" => Ok(LogFormat::Text),
            "json" => Ok(LogFormat::Json),
            other => Err(format!("log format must be text or json (got {other:?})")),
        }
    }
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    listen: Option<String>,
    db: Option<PathBuf>,
    #[serde(default)]
    auth: AuthSection,
    #[serde(default)]
    leases: LeaseSection,
    #[serde(default)]
    limits: LimitSection,
    #[serde(default)]
    log: LogSection,
    #[serde(default)]
    orchestrator: OrchestratorSection,
    #[serde(default)]
    tls: TlsSection,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct TlsSection {
    cert: Option<PathBuf>,
    key: Option<PathBuf>,
}

/// The server's certificate chain and private key (PEM files): it serves HTTPS.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct AuthSection {
    #[serde(default)]
    user_tokens: Vec<String>,
    #[serde(default)]
    worker_tokens: Vec<String>,
    #[serde(default)]
    user_token_sha256: Vec<String>,
    #[serde(default)]
    worker_token_sha256: Vec<String>,
    #[serde(default)]
    metrics_tokens: Vec<String>,
    #[serde(default)]
    metrics_token_sha256: Vec<String>,
    /// Named user tokens: `[[auth.users]] name = "alice", token_sha256 = "..."`.
    #[serde(default)]
    users: Vec<UserEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct UserEntry {
    name: String,
    token: Option<String>,
    token_sha256: Option<String>,
    #[serde(default)]
    admin: bool,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LeaseSection {
    lease_ms: Option<u64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitSection {
    max_body_bytes: Option<u64>,
    request_timeout_ms: Option<u64>,
    max_connections: Option<u64>,
    max_connections_per_ip: Option<u64>,
    header_read_timeout_ms: Option<u64>,
    max_db_bytes: Option<u64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LogSection {
    format: Option<LogFormat>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct OrchestratorSection {
    tick_ms: Option<u64>,
}

/// The validated configuration.
#[derive(Clone, Debug)]
pub struct Config {
    pub listen: SocketAddr,
    pub db: PathBuf,
    pub tokens: Tokens,
    /// A claimed job's lease, ms (heartbeats are asked for every third of it).
    pub lease_ms: u64,
    /// Largest request body, bytes (a completion carries the policy file).
    pub max_body_bytes: u64,
    /// Longest a request may take, ms (a claim's long poll comes on top).
    pub request_timeout_ms: u64,
    /// Connections open at once, in all (more are answered 503 and closed).
    pub max_connections: u64,
    /// Connections open at once from one IP address (behind a proxy, all clients share its
    /// address: raise this to the fleet's size).
    pub max_connections_per_ip: u64,
    /// Longest wait for a complete request head, ms, on a new connection or an idle kept-alive
    /// one; then the connection is closed.
    pub header_read_timeout_ms: u64,
    /// The database file may grow to about this many bytes (`None`: as the disk allows). Past
    /// it, writes that need room fail as on a full disk: answered 503 `unavailable`, nothing
    /// changed, workers keep their results and retry; raise it and restart to go on.
    pub max_db_bytes: Option<u64>,
    /// How often the orchestrator expires leases and looks for finished generations, ms (it
    /// also runs at once after every completion or failure).
    pub tick_ms: u64,
    pub log_format: LogFormat,
    /// HTTPS with these files; `None`: plain HTTP (behind a TLS proxy, or on loopback).
    pub tls: Option<TlsFiles>,
}

fn bounded(key: &str, v: Option<u64>, default: u64, (lo, hi): (u64, u64)) -> Result<u64, ServerError> {
    let v = v.unwrap_or(default);
    if v < lo || v > hi {
        return Err(ServerError::Config(format!(
            "`{key}` must lie in {lo}..={hi} (got {v})"
        )));
    }
    Ok(v)
}

fn split_tokens(text: &str) -> impl Iterator<Item = String> + '_ {
    text.split([',', '\n', '\r'])
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(String::from)
}

/// The tokens of `var` (comma-separated) and of the file named by `var_FILE` (separated by
/// commas or lines: a systemd credential or a mounted Kubernetes Secret).
fn env_tokens(var: &str) -> Result<Vec<String>, ServerError> {
    let mut out: Vec<String> = match std::env::var(var) {
        Ok(v) => split_tokens(&v).collect(),
        Err(std::env::VarError::NotPresent) => Vec::new(),
        Err(std::env::VarError::NotUnicode(_)) => {
            return Err(ServerError::Config(format!("{var} is not valid UTF-8")));
        }
    };
    let file_var = format!("{var}_FILE");
    if let Some(path) = std::env::var_os(&file_var) {
        let text = std::fs::read_to_string(&path).map_err(|e| {
            ServerError::Config(format!(
                "{file_var}: cannot read {}: {e}",
                Path::new(&path).display()
            ))
        })?;
        let before = out.len();
        out.extend(split_tokens(&text));
        if out.len() == before {
            return Err(ServerError::Config(format!(
                "{file_var}: {} holds no token",
                Path::new(&path).display()
            )));
        }
    }
    Ok(out)
}

impl Config {
    /// Reads `config` (if given), the token variables, then applies the flags.
    pub fn from_sources(
        config: Option<&Path>,
        listen: Option<&str>,
        db: Option<&Path>,
    ) -> Result<Config, ServerError> {
        let file: File = match config {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| ServerError::Config(format!("{}: cannot read: {e}", p.display())))?;
                toml::from_str(&text)
                    .map_err(|e| ServerError::Config(format!("{}: {}", p.display(), e.message())))?
            }
            None => File::default(),
        };
        let origin = config.map_or("the configuration".to_string(), |p| p.display().to_string());
        let listen_text = listen
            .map(String::from)
            .or(file.listen)
            .unwrap_or_else(|| DEFAULT_LISTEN.to_string());
        let listen: SocketAddr = listen_text.parse().map_err(|_| {
            ServerError::Config(format!(
                "listen address {listen_text:?} is not IP:PORT (e.g. 127.0.0.1:8080 or 0.0.0.0:8080)"
            ))
        })?;
        let db = db
            .map(Path::to_path_buf)
            .or(file.db)
            .unwrap_or_else(|| PathBuf::from(DEFAULT_DB));
        let mut user = Vec::new();
        let mut worker = Vec::new();
        let mut metrics = Vec::new();
        for (list, plain, hashed, var, key) in [
            (
                &mut user,
                &file.auth.user_tokens,
                &file.auth.user_token_sha256,
                USER_TOKEN_ENV,
                "user",
            ),
            (
                &mut worker,
                &file.auth.worker_tokens,
                &file.auth.worker_token_sha256,
                WORKER_TOKEN_ENV,
                "worker",
            ),
            (
                &mut metrics,
                &file.auth.metrics_tokens,
                &file.auth.metrics_token_sha256,
                METRICS_TOKEN_ENV,
                "metrics",
            ),
        ] {
            for t in plain.iter().cloned().chain(env_tokens(var)?) {
                if t.len() < 16 {
                    return Err(ServerError::Config(format!(
                        "a {key} token (from `auth.{key}_tokens` or {var}) has {} characters; use at least 16",
                        t.len()
                    )));
                }
                list.push(hash_token(&t));
            }
            for h in hashed {
                list.push(parse_hash(h).map_err(|rule| {
                    ServerError::Config(format!("{origin}: `auth.{key}_token_sha256`: {rule}"))
                })?);
            }
        }
        let mut tokens = Tokens::new(user, worker.clone()).with_metrics(metrics);
        let mut names = std::collections::HashSet::new();
        for (i, u) in file.auth.users.iter().enumerate() {
            let key = format!("auth.users[{i}]");
            crate::auth::check_user_name(&u.name)
                .map_err(|rule| ServerError::Config(format!("{origin}: `{key}.name`: {rule}")))?;
            if !names.insert(u.name.as_str()) {
                return Err(ServerError::Config(format!(
                    "{origin}: `{key}.name`: {:?} is named twice; each user has one entry",
                    u.name
                )));
            }
            let digest = match (&u.token, &u.token_sha256) {
                (Some(t), None) if t.len() >= 16 => hash_token(t),
                (Some(t), None) => {
                    return Err(ServerError::Config(format!(
                        "{origin}: `{key}.token` has {} characters; use at least 16",
                        t.len()
                    )));
                }
                (None, Some(h)) => parse_hash(h)
                    .map_err(|rule| ServerError::Config(format!("{origin}: `{key}.token_sha256`: {rule}")))?,
                _ => {
                    return Err(ServerError::Config(format!(
                        "{origin}: `{key}` needs exactly one of `token` and `token_sha256`"
                    )));
                }
            };
            tokens = tokens.with_user(
                digest,
                crate::auth::User {
                    name: u.name.as_str().into(),
                    admin: u.admin,
                },
            );
        }
        if !tokens.has_users() || worker.is_empty() {
            let user = !tokens.has_users();
            return Err(ServerError::Config(format!(
                "no {} tokens: set {} (comma-separated) or `auth.{}_tokens` / `auth.{}_token_sha256`{} in \
                 the configuration file; the server never runs without authentication",
                if user { "user" } else { "worker" },
                if user { USER_TOKEN_ENV } else { WORKER_TOKEN_ENV },
                if user { "user" } else { "worker" },
                if user { "user" } else { "worker" },
                if user { " / `[[auth.users]]`" } else { "" },
            )));
        }
        let max_connections = bounded(
            "limits.max_connections",
            file.limits.max_connections,
            16_384,
            CONNECTIONS,
        )?;
        let max_connections_per_ip = bounded(
            "limits.max_connections_per_ip",
            file.limits.max_connections_per_ip,
            max_connections.min(2_048),
            (CONNECTIONS.0, max_connections),
        )?;
        Ok(Config {
            listen,
            db,
            tokens,
            lease_ms: bounded("leases.lease_ms", file.leases.lease_ms, 60_000, LEASE_MS)?,
            max_body_bytes: bounded(
                "limits.max_body_bytes",
                file.limits.max_body_bytes,
                64 << 20,
                BODY_BYTES,
            )?,
            request_timeout_ms: bounded(
                "limits.request_timeout_ms",
                file.limits.request_timeout_ms,
                30_000,
                TIMEOUT_MS,
            )?,
            max_connections,
            max_connections_per_ip,
            header_read_timeout_ms: bounded(
                "limits.header_read_timeout_ms",
                file.limits.header_read_timeout_ms,
                30_000,
                HEADER_READ_MS,
            )?,
            max_db_bytes: file
                .limits
                .max_db_bytes
                .map(|v| bounded("limits.max_db_bytes", Some(v), v, DB_BYTES))
                .transpose()?,
            tick_ms: bounded("orchestrator.tick_ms", file.orchestrator.tick_ms, 250, TICK_MS)?,
            log_format: file.log.format.unwrap_or_default(),
            tls: tls_files(file.tls.cert, file.tls.key, "`tls.cert`", "`tls.key`")?,
        })
    }

    /// Serves HTTPS with `cert` and `key` where the flags give them (over the file's `[tls]`).
    pub fn set_tls(&mut self, cert: Option<PathBuf>, key: Option<PathBuf>) -> Result<(), ServerError> {
        let (file_cert, file_key) = match self.tls.take() {
            Some(t) => (Some(t.cert), Some(t.key)),
            None => (None, None),
        };
        self.tls = tls_files(cert.or(file_cert), key.or(file_key), "--tls-cert", "--tls-key")?;
        Ok(())
    }

    /// Heartbeat interval asked of workers.
    pub fn heartbeat_ms(&self) -> u64 {
        (self.lease_ms / 3).max(1)
    }
}

fn tls_files(
    cert: Option<PathBuf>,
    key: Option<PathBuf>,
    cert_key: &str,
    key_key: &str,
) -> Result<Option<TlsFiles>, ServerError> {
    match (cert, key) {
        (Some(cert), Some(key)) => Ok(Some(TlsFiles { cert, key })),
        (None, None) => Ok(None),
        (Some(_), None) => Err(ServerError::Config(format!(
            "{cert_key} is given without {key_key}: HTTPS needs both the certificate chain and its private key"
        ))),
        (None, Some(_)) => Err(ServerError::Config(format!(
            "{key_key} is given without {cert_key}: HTTPS needs both the certificate chain and its private key"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(text: &str) -> Result<Config, ServerError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("server.toml");
        std::fs::write(&p, text).unwrap();
        Config::from_sources(Some(&p), None, None)
    }

    const TOKENS: &str = "[auth]\nuser_tokens = [\"u-0123456789abcdef\"]\nworker_token_sha256 = \
        [\"ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad\"]\n";

    fn err(r: Result<Config, ServerError>) -> String {
        r.unwrap_err().to_string()
    }

    #[test]
    fn the_file_then_the_flags_and_every_rule_names_its_key() {
        // These tests assume the token variables are not set in the test environment.
        if std::env::var_os(USER_TOKEN_ENV).is_some() || std::env::var_os(WORKER_TOKEN_ENV).is_some() {
            return;
        }
        let c = with(TOKENS).unwrap();
        assert_eq!(c.listen.to_string(), DEFAULT_LISTEN);
        assert_eq!((c.lease_ms, c.heartbeat_ms()), (60_000, 20_000));
        assert_eq!(c.tokens.role_of("u-0123456789abcdef"), Some(crate::Role::User));
        assert_eq!(c.tokens.role_of("abc"), Some(crate::Role::Worker));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.toml");
        std::fs::write(&p, format!("listen = \"0.0.0.0:9\"\ndb = \"a.db\"\n{TOKENS}")).unwrap();
        let c = Config::from_sources(Some(&p), Some("127.0.0.1:7"), Some(Path::new("b.db"))).unwrap();
        assert_eq!(
            (c.listen.to_string().as_str(), c.db.to_str()),
            ("127.0.0.1:7", Some("b.db"))
        );

        assert!(err(Config::from_sources(None, None, None)).contains("no user tokens"));
        assert!(err(with("[auth]\nuser_tokens = [\"short\"]")).contains("at least 16"));
        assert!(
            err(with(&format!("{TOKENS}[leases]\nlease_ms = 10\n")))
                .contains("`leases.lease_ms` must lie in")
        );
        assert!(
            err(with(&format!("{TOKENS}[limits]\nmax_body_bytes = 1\n"))).contains("limits.max_body_bytes")
        );
        assert!(err(with(&format!("{TOKENS}[leases]\nlease = 10\n"))).contains("unknown field `lease`"));
        assert!(err(with(&format!("listen = \"localhost\"\n{TOKENS}"))).contains("is not IP:PORT"));
        assert!(
            err(with(
                "[auth]\nuser_tokens = [\"u-0123456789abcdef\"]\nworker_token_sha256 = [\"12\"]"
            ))
            .contains("`auth.worker_token_sha256`: must be 64 hex digits")
        );
        assert!(err(with(&format!("{TOKENS}[log]\nformat = \"xml\"\n"))).contains("xml"));
        // The per-address cap can be at most the total one.
        assert!(
            err(with(&format!(
                "{TOKENS}[limits]\nmax_connections = 100\nmax_connections_per_ip = 101\n"
            )))
            .contains("`limits.max_connections_per_ip` must lie in 1..=100 (got 101)")
        );
        assert!(
            err(with(&format!("{TOKENS}[tls]\ncert = \"c.pem\"\n")))
                .contains("`tls.cert` is given without `tls.key`")
        );
        let mut c = with(&format!("{TOKENS}[tls]\ncert = \"c.pem\"\nkey = \"k.pem\"\n")).unwrap();
        // A flag replaces the file's value; the pair stays whole.
        c.set_tls(Some("flag.pem".into()), None).unwrap();
        assert_eq!(
            c.tls,
            Some(TlsFiles {
                cert: "flag.pem".into(),
                key: "k.pem".into()
            })
        );
        let c = with(&format!("{TOKENS}[limits]\nmax_connections = 100\n")).unwrap();
        assert_eq!((c.max_connections, c.max_connections_per_ip), (100, 100));
    }

    #[test]
    fn named_users_are_checked_and_identified() {
        if std::env::var_os(USER_TOKEN_ENV).is_some() || std::env::var_os(WORKER_TOKEN_ENV).is_some() {
            return;
        }
        let worker =
            "worker_token_sha256 = [\"ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad\"]\n";
        let users = |entries: &str| with(&format!("[auth]\n{worker}{entries}"));
        // named users alone are enough user tokens
        let c = users(
            "[[auth.users]]\nname = \"alice\"\ntoken = \"alice-0123456789abcdef\"\n\
             [[auth.users]]\nname = \"ops\"\ntoken_sha256 = \"ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ae\"\nadmin = true\n",
        )
        .unwrap();
        match c.tokens.identify("alice-0123456789abcdef") {
            Some(crate::auth::Identity::User(u)) => assert_eq!((&*u.name, u.admin), ("alice", false)),
            other => panic!("{other:?}"),
        }
        for (entry, want) in [
            (
                "name = \"\"\ntoken = \"alice-0123456789abcdef\"",
                "auth.users[0].name`: must have 1..=64",
            ),
            (
                "name = \"a b\"\ntoken = \"alice-0123456789abcdef\"",
                "auth.users[0].name`: may hold only",
            ),
            (
                "name = \"local\"\ntoken = \"alice-0123456789abcdef\"",
                "`local` is the owner",
            ),
            (
                "name = \"a\"\ntoken = \"short\"",
                "auth.users[0].token` has 5 characters",
            ),
            ("name = \"a\"", "needs exactly one of `token` and `token_sha256`"),
            (
                "name = \"a\"\ntoken_sha256 = \"12\"",
                "auth.users[0].token_sha256`: must be 64 hex digits",
            ),
            (
                "name = \"a\"\ntoken = \"alice-0123456789abcdef\"\nrole = \"x\"",
                "unknown field `role`",
            ),
        ] {
            let e = err(users(&format!("[[auth.users]]\n{entry}\n")));
            assert!(e.contains(want), "{entry}: {e}");
        }
        let twice = "[[auth.users]]\nname = \"a\"\ntoken = \"alice-0123456789abcdef\"\n";
        let e = err(users(&format!("{twice}{}", twice.replace("alice", "other"))));
        assert!(e.contains("auth.users[1].name`: \"a\" is named twice"), "{e}");
        assert!(err(users("")).contains("[[auth.users]]"));
    }
}
