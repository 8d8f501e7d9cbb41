//! flyby-dashboard: the web dashboard of FlyBy studies. Server-rendered HTML and SVG over the
//! store, with a little plain JavaScript for live updates; every asset is embedded.
//!
//! - [`router`]: the pages as an axum `Router`, over a [`Store`] and an [`Access`] (who may log
//!   in, and what submitting or cancelling does). `flyby serve` mounts it at `/` beside `/v1`
//!   with the API's tokens and actions; `flyby dashboard` serves it read-only over a local
//!   database with [`LocalAccess`] (one token made at start).
//! - Pages: studies (progress, hypervolume, submit, cancel), a study (the front as a scatter of
//!   any two objectives, hypervolume by generation, parallel coordinates, a sortable,
//!   filterable, paged candidate table, the export's bytes), a candidate (genome, vehicle,
//!   margins, a to-scale top view, training curves, evaluation, who trained it, the policy),
//!   workers (alive, backend, leases, results).
//! - Live: a page polls `GET /live` (one aggregate query: [`Store::change_stamp`]) each second
//!   and, when the stamp moved, swaps its live regions for a fresh render.
//! - Auth: a token is exchanged at `/login` for a session cookie (`HttpOnly`,
//!   `SameSite=Strict`, `Secure` over TLS); a form that changes state carries the session's
//!   CSRF token and must not come from another origin. Only user tokens log in; a viewer sees
//!   the studies the API would show it.
//!
//! It does not: hold SQL (the store does), decide what a study is (flyby-study's reports are
//! the numbers it shows), validate or queue a submitted study itself (the [`Access`] does, the
//! API's way), or keep sessions past the process.

mod auth;
mod format;
mod pages;
mod plots;
mod routes;

use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use flyby_api::ApiError;
use flyby_store::Store;

pub use auth::{LoginRefused, Viewer};
pub use routes::not_found;

/// A boxed future, for the [`Access`] methods.
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Who may log in, and what the state-changing forms do: the front end's hooks.
pub trait Access: Send + Sync + 'static {
    /// The viewer a login token is, or why it may not log in.
    fn identify(&self, token: &str) -> Result<Viewer, LoginRefused>;

    /// Whether submit and cancel are off (a local database's dashboard).
    fn read_only(&self) -> bool;

    /// Validates and queues a study file for `viewer`; its id, or the API's error.
    fn submit<'a>(&'a self, viewer: &'a Viewer, text: String) -> BoxFuture<'a, Result<i64, ApiError>>;

    /// Cancels study `id` for `viewer`, or the API's error.
    fn cancel<'a>(&'a self, viewer: &'a Viewer, id: i64) -> BoxFuture<'a, Result<(), ApiError>>;

    /// When each registered worker (by id) last made a request (unix ms), as far as this
    /// process knows (the store records only registrations).
    fn workers_seen(&self) -> HashMap<i64, i64> {
        HashMap::new()
    }

    /// A worker seen within this many ms is alive.
    fn alive_within_ms(&self) -> i64 {
        60_000
    }
}

/// How the dashboard is served.
#[derive(Clone, Debug)]
pub struct Options {
    /// Served over TLS: the session cookie is `Secure`.
    pub secure_cookies: bool,
    /// How long a session lasts.
    pub session_ttl: Duration,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            secure_cookies: false,
            session_ttl: Duration::from_secs(12 * 3600),
        }
    }
}

/// The dashboard's pages over `store`, with `access` deciding logins and actions.
pub fn router(store: Store, access: Arc<dyn Access>, options: Options) -> axum::Router {
    routes::router(store, access, options)
}

/// The read-only dashboard of a local database: one token, made when it starts, logs in (as
/// an admin: every study of the file).
pub struct LocalAccess {
    token: String,
}

impl LocalAccess {
    /// A fresh login token (256 bits from the operating system).
    pub fn new() -> LocalAccess {
        LocalAccess {
            token: auth::random_hex(),
        }
    }

    /// The token that logs in.
    pub fn token(&self) -> &str {
        &self.token
    }
}

impl Default for LocalAccess {
    fn default() -> Self {
        LocalAccess::new()
    }
}

impl Access for LocalAccess {
    fn identify(&self, token: &str) -> Result<Viewer, LoginRefused> {
        use subtle::ConstantTimeEq;
        if bool::from(token.trim().as_bytes().ct_eq(self.token.as_bytes())) {
            Ok(Viewer {
                name: "local".into(),
                admin: true,
            })
        } else {
            Err(LoginRefused::Unknown)
        }
    }

    fn read_only(&self) -> bool {
        true
    }

    fn submit<'a>(&'a self, _: &'a Viewer, _: String) -> BoxFuture<'a, Result<i64, ApiError>> {
        Box::pin(async { Err(read_only_error()) })
    }

    fn cancel<'a>(&'a self, _: &'a Viewer, _: i64) -> BoxFuture<'a, Result<(), ApiError>> {
        Box::pin(async { Err(read_only_error()) })
    }
}

fn read_only_error() -> ApiError {
    ApiError::new(
        flyby_api::ErrorCode::Forbidden,
        "this dashboard is read-only (flyby dashboard): submit and cancel through flyby serve or the CLI",
    )
}
