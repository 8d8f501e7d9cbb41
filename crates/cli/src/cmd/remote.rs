//! The flags that point a study command at a local database (`--db`, default `flyby.db`) or at
//! a server instead, and the one way those commands call the server (bounded retries, errors
//! that name the server, the code, the message and the field). The study commands build on
//! this module; it uses none of theirs.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::anyhow;
use flyby_client::{Client, ClientError, Retry};
use flyby_worker::Backoff;

/// How long a user command retries a server that does not answer (connection refused, 503)
/// before it gives up: a few seconds, not forever.
pub const USER_RETRY_BUDGET: Duration = Duration::from_secs(5);
/// The same for each poll of `study watch` (a server restart should not end a watch).
pub const WATCH_RETRY_BUDGET: Duration = Duration::from_secs(60);

/// `--server`'s value parser: http(s), a host; the error names the rule.
pub fn server_url(s: &str) -> Result<String, String> {
    flyby_client::validate_server_url(s).map_err(|e| match e {
        ClientError::BadUrl { rule, .. } => rule,
        other => other.to_string(),
    })
}

/// Default database file, in the working directory.
pub const DEFAULT_DB: &str = "flyby.db";

#[derive(clap::Args, Clone, Debug)]
pub struct DbArg {
    /// SQLite database file (created if missing)
    #[arg(long, default_value = DEFAULT_DB)]
    pub db: PathBuf,
}

/// A reading or writing study command's source: a local database or a server.
#[derive(clap::Args, Clone, Debug)]
pub struct SourceArgs {
    /// SQLite database file [default: flyby.db]
    #[arg(long, conflicts_with = "server")]
    pub db: Option<PathBuf>,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// `--server` and how to call it, of the user commands.
#[derive(clap::Args, Clone, Debug)]
pub struct RemoteArgs {
    /// A FlyBy server (http://HOST:PORT or https://...): ask it instead of a local database
    #[arg(long, value_name = "URL", value_parser = server_url)]
    pub server: Option<String>,
    #[command(flatten)]
    pub credentials: UserCredentials,
}

/// The user token (on the command line, in the environment or in a file) and the CA file.
#[derive(clap::Args, Clone, Debug)]
pub struct UserCredentials {
    /// The user role's bearer token for --server (visible to `ps`: prefer --token-file)
    #[arg(long, env = "FLYBY_USER_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A file holding the user role's bearer token (its one line)
    #[arg(long, value_name = "FILE", env = "FLYBY_USER_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// Also trust the CA certificates of this PEM file for an https:// server (an internal CA
    /// or a self-signed server; the system's roots are trusted anyway)
    #[arg(long, value_name = "PEM", env = "FLYBY_CA_FILE")]
    pub ca_file: Option<PathBuf>,
}

impl UserCredentials {
    /// The token, from `--token` or `--token-file`.
    pub fn token(&self) -> anyhow::Result<Option<String>> {
        token_from(
            self.token.as_deref(),
            self.token_file.as_deref(),
            "FLYBY_USER_TOKEN",
        )
    }
}

/// The one token of `--token` (`var`) or `--token-file` (`var_FILE`): both is an error, a
/// file must hold exactly one non-empty line.
pub fn token_from(token: Option<&str>, file: Option<&Path>, var: &str) -> anyhow::Result<Option<String>> {
    match (token, file) {
        (Some(_), Some(_)) => Err(anyhow!(
            "give the token once: --token ({var}) or --token-file ({var}_FILE), not both"
        )),
        (Some(t), None) => Ok(Some(t.to_string())),
        (None, None) => Ok(None),
        (None, Some(p)) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| anyhow!("--token-file ({var}_FILE) {}: cannot read it: {e}", p.display()))?;
            let lines: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
            match lines.as_slice() {
                [one] => Ok(Some(one.to_string())),
                [] => Err(anyhow!(
                    "--token-file ({var}_FILE) {}: the file is empty",
                    p.display()
                )),
                more => Err(anyhow!(
                    "--token-file ({var}_FILE) {}: holds {} lines; it must hold the one token",
                    p.display(),
                    more.len()
                )),
            }
        }
    }
}

/// Where a command reads from.
pub enum Source {
    Local(PathBuf),
    Remote(Remote),
}

impl SourceArgs {
    /// What an output of the command must not overwrite: the local database, if that is the
    /// source.
    pub fn inputs(&self) -> Vec<crate::output::Input<'_>> {
        match (&self.remote.server, &self.db) {
            (None, Some(db)) => vec![crate::output::Input::Database(db)],
            (None, None) => vec![crate::output::Input::Database(std::path::Path::new(DEFAULT_DB))],
            (Some(_), _) => Vec::new(),
        }
    }

    pub fn source(&self) -> anyhow::Result<Source> {
        match &self.remote.server {
            Some(url) => Ok(Source::Remote(Remote::new(url, &self.remote.credentials)?)),
            None => Ok(Source::Local(
                self.db.clone().unwrap_or_else(|| PathBuf::from(DEFAULT_DB)),
            )),
        }
    }
}

/// A server and how to call it from a user command.
pub struct Remote {
    pub client: Client,
    url: String,
    has_token: bool,
}

impl Remote {
    pub fn new(url: &str, credentials: &UserCredentials) -> anyhow::Result<Remote> {
        let token = credentials.token()?;
        let client = Client::with_ca_file(url, token.as_deref(), credentials.ca_file.as_deref()).map_err(
            |e| match e {
                ClientError::BadToken(rule) => anyhow!("--token: {rule}"),
                e @ ClientError::BadCaFile { .. } => anyhow!("--ca-file (FLYBY_CA_FILE): {e}"),
                other => anyhow!("--server: {other}"),
            },
        )?;
        Ok(Remote {
            url: client.base_url(),
            client,
            has_token: token.is_some(),
        })
    }

    /// `f`, retried for [`USER_RETRY_BUDGET`] while the server cannot be reached.
    pub async fn call<T, F, Fut>(&self, what: &str, f: F) -> anyhow::Result<T>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, ClientError>>,
    {
        self.call_with(what, USER_RETRY_BUDGET, ClientError::is_transient, f)
            .await
    }

    /// `f` for a request that must not reach the server twice (a submission): retried only
    /// while it certainly was not acted on.
    pub async fn call_once<T, F, Fut>(&self, what: &str, f: F) -> anyhow::Result<T>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, ClientError>>,
    {
        self.call_with(what, USER_RETRY_BUDGET, ClientError::is_safe_to_resend, f)
            .await
    }

    pub async fn call_with<T, F, Fut, P>(
        &self,
        what: &str,
        budget: Duration,
        retry_if: P,
        f: F,
    ) -> anyhow::Result<T>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, ClientError>>,
        P: Fn(&ClientError) -> bool,
    {
        let mut retry = Retry::new(Backoff::new(flyby_worker::seed_from_name(&self.url)))
            .within(budget)
            .quiet();
        retry
            .run_if(what, retry_if, f)
            .await
            .map_err(|e| self.explain(what, budget, e))
    }

    fn explain(&self, what: &str, budget: Duration, e: ClientError) -> anyhow::Error {
        let hint = match &e {
            _ if e.is_transient() => format!(
                "{what}: the server at {} did not answer (retried for {} s)",
                self.url,
                budget.as_secs()
            ),
            ClientError::Api { status: 401, .. } if !self.has_token => {
                format!(
                    "{what}: give the user token with --token-file, FLYBY_USER_TOKEN_FILE, --token or FLYBY_USER_TOKEN"
                )
            }
            _ => what.to_string(),
        };
        anyhow::Error::new(e).context(hint)
    }
}
