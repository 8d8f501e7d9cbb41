//! The flags that point a study command at a local database (`--db`, default `flyby.db`) or at
//! a server instead, and the one way those commands call the server (bounded retries, errors
//! that name the server, the code, the message and the field). The study commands build on
//! this module; it uses none of theirs.

use std::future::Future;
use std::path::PathBuf;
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

/// `--server` and `--token` of the user commands.
#[derive(clap::Args, Clone, Debug)]
pub struct RemoteArgs {
    /// A FlyBy server (http://HOST:PORT): ask it instead of a local database
    #[arg(long, value_name = "URL", value_parser = server_url)]
    pub server: Option<String>,
    /// The user role's bearer token for --server
    #[arg(long, env = "FLYBY_USER_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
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
            Some(url) => Ok(Source::Remote(Remote::new(url, self.remote.token.as_deref())?)),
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
    pub fn new(url: &str, token: Option<&str>) -> anyhow::Result<Remote> {
        let client = Client::new(url, token).map_err(|e| match e {
            ClientError::BadToken(rule) => anyhow!("--token: {rule}"),
            other => anyhow!("--server: {other}"),
        })?;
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
                format!("{what}: give the user token with --token or FLYBY_USER_TOKEN")
            }
            _ => what.to_string(),
        };
        anyhow::Error::new(e).context(hint)
    }
}
