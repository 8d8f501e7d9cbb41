//! flyby-server: the FlyBy service. One process owns the SQLite store and serves the `/v1`
//! HTTP API (axum on tokio): users submit studies, read progress and fronts, download
//! policies and cancel; workers register, claim jobs under fenced leases, heartbeat, and
//! report results or failures. The orchestrator task (in this process) turns results into
//! NSGA-II generations. Workers never touch the database.
//!
//! - [`Config::from_sources`]: `configs/server.toml`, `FLYBY_USER_TOKEN` / `FLYBY_WORKER_TOKEN`,
//!   then flags.
//! - [`run`]: bind, serve until SIGTERM / SIGINT, shut down gracefully.
//! - [`serve`]: the same on a listener the caller bound, until `shutdown` resolves (tests,
//!   benchmarks).
//! - [`openapi`]: the OpenAPI document, generated from the same route table the server uses.
//!
//! Every error is `{"error": {"code", "message", "field"?}}` with a code from
//! [`flyby_api::ErrorCode`].
//!
//! The server trains nothing and holds no study logic of its own: generations are finished
//! by `flyby_study::finish_generation` and results checked by `flyby_study::accept_result`,
//! the same functions the local runner uses; every wire type is `flyby-api`'s. Throughput and
//! latency under simulated workers are in BENCHMARKS.md ("Service").
//!
//! # Routes
//! Users submit a study (TOML, or the same keys as JSON; decoded key by key for errors naming
//! the key, then validated as a study file), list (pages of `limit`, default 1,000, up to
//! 10,000, after `cursor`: the previous page's `next_cursor`; the client follows them), show,
//! read generations, candidates (paged the same way) and
//! the Pareto front (JSON, or CSV with `Accept: text/csv`, byte for byte the local export),
//! download a policy (SHA-256 in `x-flyby-sha256`) and cancel. Workers register, claim (a
//! long poll, woken when jobs are queued), heartbeat, complete, fail, and get / put rotor
//! tables (a put is checked to be the table its key names). `/livez` answers while the
//! process does, `/readyz` while the orchestrator comes round and its writes succeed (both
//! from memory), `/healthz` while the database answers, `/metrics` gives Prometheus text from
//! memory (jobs by state, workers alive, connections, claims, lease expiries, completions,
//! failures, request latency by route), `/openapi.json` the document.
//!
//! **OpenAPI**: `utoipa-axum`'s `OpenApiRouter` builds the router and the document from one
//! route table, so the document lists exactly what is served (a test checks every operation
//! both ways).
//!
//! # Auth and TLS
//! Bearer tokens from the config file, `FLYBY_USER_TOKEN` / `FLYBY_WORKER_TOKEN` (each a
//! comma-separated list) and the files `FLYBY_*_TOKEN_FILE` name, kept only as SHA-256
//! digests and compared in constant time (`subtle`). The user role submits, reads and
//! cancels; the worker role makes the job calls; 401 without a known token, 403 for the other
//! role. The server refuses to start without both kinds of token. Metrics tokens
//! (`FLYBY_METRICS_TOKEN`, `auth.metrics_token_sha256`), when any is set, are the only ones
//! that read `/metrics`. With `tls.cert` / `tls.key` (or `--tls-cert` / `--tls-key`) it serves
//! HTTPS (rustls with ring; HTTP/1.1), the files checked before the database is opened.
//!
//! # Leases and results
//! The owner of a claim is the worker's registered name; heartbeats, completions and
//! failures are fenced by attempt and owner inside the store's transaction (a cheap check
//! first refuses a stale lease before a policy is decoded), so a refused call is 409
//! `lease_lost` and changes nothing. A result is checked by `accept_result` (objectives
//! exactly the job's, finite; the policy loads and has the simulator's sizes; the policy
//! seed is one of the job's) before it is stored. A finished result is not dropped for being
//! late: a completion from the job's latest attempt is accepted while the job is requeued and
//! not claimed again, and a retried completion whose first try was stored answers 200 with
//! the stored objectives (counted once). A failure report says whose fault it is: `retry:
//! false` fails the candidate, `retry: true` requeues while attempts remain, and `retry` with
//! `hand_back` (a stop, a device fault) requeues without counting the attempt.
//!
//! # Orchestrator
//! One task, supervised: after a panic it is logged, counted (`flyby_orchestrator_restarts`,
//! `/readyz`) and started again a second later. After results (coalesced over a short window) and on every tick (`tick_ms`) it
//! finishes each running study's generation once it is complete (tell, next ask, or the
//! study completed at its budget); on every tick it expires leases (requeue while attempts
//! remain, then the candidate fails with the reason). All state is in the store, so a
//! restarted server carries on. At boot, before it serves or ticks, the server grants every
//! live lease of the previous run one lease period (`Store::grant_boot_grace`): workers that
//! kept training while it was down heartbeat or deliver within it, and a lease nobody renews
//! expires without being counted against the job's attempts.
//!
//! # Limits and shutdown
//! Connections are bounded before a request is read (the accept loop is the server's own):
//! `limits.max_connections` in all and `limits.max_connections_per_ip` from one address (over
//! either, 503 `unavailable` and close), and a connection that does not deliver a request head
//! within `limits.header_read_timeout_ms` (new, or idle after a response) is closed. Request
//! body (`limits.max_body_bytes`, 413 `payload_too_large`), a per-request timeout
//! (408 `timeout`; a claim's wait comes on top), graceful shutdown on SIGTERM / SIGINT
//! (waiting claims answer 204 at once, requests in flight finish, the store is closed), the
//! open-files limit raised to the hard limit. The server is the single writer of its
//! database: run one per database, on a local disk (SQLite's WAL does not work on network
//! filesystems).

mod auth;
mod config;
mod dashboard;
mod error;
mod extract;
mod listen;
mod metrics;
mod orchestrator;
mod routes;
mod state;

use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use flyby_api::ErrorCode;
use flyby_store::Store;
use tokio::net::TcpListener;
use utoipa::OpenApi;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub use auth::{Role, Tokens, User, hash_token};
pub use config::{
    Config, DEFAULT_DB, DEFAULT_LISTEN, LogFormat, METRICS_TOKEN_ENV, TlsFiles, USER_TOKEN_ENV,
    WORKER_TOKEN_ENV,
};
pub use error::ServerError;

use crate::error::AppError;
use crate::metrics::RequestLabels;
use crate::state::AppState;

#[derive(OpenApi)]
#[openapi(
    info(title = "FlyBy", description = "Co-design studies of multirotor drones: submit studies, follow them, \
        export Pareto fronts; workers claim and train candidates under fenced leases. Every error is \
        `{\"error\": {\"code\", \"message\", \"field\"?}}`; `ErrorCode` lists the stable codes."),
    modifiers(&Security),
    components(schemas(flyby_api::ErrorCode, flyby_api::ErrorBody, flyby_api::ApiError)),
    tags((name = "studies", description = "User role"), (name = "workers", description = "Worker role"),
        (name = "operations", description = "No token"))
)]
struct ApiDoc;

struct Security;

impl utoipa::Modify for Security {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        for (name, what) in [
            ("user", "a user token (submit, read, cancel)"),
            ("worker", "a worker token"),
        ] {
            components.add_security_scheme(
                name,
                SecurityScheme::Http(
                    HttpBuilder::new()
                        .scheme(HttpAuthScheme::Bearer)
                        .description(Some(format!("Bearer: {what}")))
                        .build(),
                ),
            );
        }
    }
}

fn route_table() -> OpenApiRouter<Arc<AppState>> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(routes::submit_study, routes::list_studies))
        .routes(routes!(routes::show_study))
        .routes(routes!(routes::study_generations))
        .routes(routes!(routes::study_candidates))
        .routes(routes!(routes::study_pareto))
        .routes(routes!(routes::cancel_study))
        .routes(routes!(routes::candidate_policy))
        .routes(routes!(routes::register_worker))
        .routes(routes!(routes::claim_job))
        .routes(routes!(routes::heartbeat))
        .routes(routes!(routes::complete_job))
        .routes(routes!(routes::fail_job))
        .routes(routes!(routes::starting_policy))
        .routes(routes!(routes::get_table, routes::put_table))
        .routes(routes!(routes::healthz))
        .routes(routes!(routes::livez))
        .routes(routes!(routes::readyz))
        .routes(routes!(routes::metrics))
}

/// The OpenAPI document of every route the server serves (and `/openapi.json` itself).
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (_, mut doc) = route_table().split_for_parts();
    for (path, item) in doc.paths.paths.iter_mut() {
        for op in [&mut item.get, &mut item.put, &mut item.post, &mut item.delete]
            .into_iter()
            .flatten()
        {
            document_errors(path, op);
        }
    }
    doc.paths.paths.insert(
        "/openapi.json".into(),
        utoipa::openapi::path::PathItem::new(
            utoipa::openapi::HttpMethod::Get,
            utoipa::openapi::path::OperationBuilder::new()
                .tag("operations")
                .summary(Some("This document"))
                .response("200", utoipa::openapi::Response::new("OpenAPI 3.1 JSON")),
        ),
    );
    doc
}

/// Adds to `op` (of `path`) every error status the server's shared machinery can answer,
/// each with the error body, and the path id's rule: the one home of what the extractors,
/// the body limit and the store answer for every route, so no operation's annotation can
/// forget one. A status an operation documents itself keeps its own description.
fn document_errors(path: &str, op: &mut utoipa::openapi::path::Operation) {
    use utoipa::openapi::schema::{Object, Schema, Type};
    use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
    let secured = op.security.as_ref().is_some_and(|s| !s.is_empty());
    let mut add = |status: &str, what: &str| {
        op.responses
            .responses
            .entry(status.to_string())
            .or_insert_with(|| {
                RefOr::T(
                    ResponseBuilder::new()
                        .description(what)
                        .content(
                            "application/json",
                            ContentBuilder::new()
                                .schema(Some(Ref::from_schema_name("ErrorBody")))
                                .build(),
                        )
                        .build(),
                )
            });
    };
    if path.starts_with(flyby_api::API_PREFIX) {
        add(
            "503",
            "`unavailable`: the database is busy or full, or the server is stopping; retry",
        );
        add(
            "408",
            "`timeout`: the request took longer than the server's limit; retry",
        );
        add(
            "500",
            "`internal`: a fault of the server (logged); nothing was changed",
        );
    }
    if secured {
        add(
            "401",
            "`unauthorized`: no bearer token, or one the server does not know",
        );
        add("403", "`forbidden`: a token of another role");
    }
    if path.contains("{id}") {
        add(
            "404",
            "`not_found`: no such study, candidate or job (or not yours)",
        );
        add("422", "`invalid_value`: the id is not an integer >= 1");
    }
    if path.contains("{key}") {
        add("404", "`not_found`: nothing stored under the key");
        add(
            "422",
            "`invalid_value`: not a table key (`rt1-` and 64 hex digits)",
        );
    }
    let has_query = op
        .parameters
        .iter()
        .flatten()
        .any(|p| matches!(p.parameter_in, utoipa::openapi::path::ParameterIn::Query));
    if has_query {
        add(
            "422",
            "`invalid_value` / `unknown_field`: a query parameter breaks its rule",
        );
    }
    if op.request_body.is_some() {
        add("400", "`malformed_body`: the body does not parse");
        add(
            "413",
            "`payload_too_large`: the body is larger than the server's limit",
        );
        add(
            "415",
            "`unsupported_media_type`: another content type than the ones listed",
        );
        add(
            "422",
            "`invalid_value` / `unknown_field`: a field breaks its rule (named in `field`)",
        );
    }
    for p in op.parameters.iter_mut().flatten() {
        if p.name == "id" {
            let mut o = Object::with_type(Type::Integer);
            o.format = Some(utoipa::openapi::SchemaFormat::KnownFormat(
                utoipa::openapi::KnownFormat::Int64,
            ));
            o.minimum = Some(utoipa::Number::Int(1));
            p.schema = Some(RefOr::T(Schema::Object(o)));
        }
    }
}

/// Times each request (by matched route), and answers `timeout` when it takes too long.
async fn track(State(st): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched".to_string(), |m| m.as_str().to_string());
    let method = req.method().to_string();
    let mut limit = Duration::from_millis(st.config.request_timeout_ms);
    if route == "/v1/jobs/claim" {
        limit += Duration::from_millis(flyby_api::MAX_CLAIM_WAIT_MS);
    }
    let started = Instant::now();
    let resp = match tokio::time::timeout(limit, next.run(req)).await {
        Ok(r) => r,
        Err(_) => AppError::new(
            ErrorCode::Timeout,
            format!("the request took longer than {} ms", limit.as_millis()),
        )
        .into_response(),
    };
    st.metrics
        .requests
        .get_or_create(&RequestLabels {
            route,
            method,
            status: resp.status().as_u16(),
        })
        .observe(started.elapsed().as_secs_f64());
    resp
}

/// Whether a request is a browser's page load (it accepts HTML): an unknown path then gets the
/// dashboard's 404 page, an API client the JSON error.
fn wants_html(headers: &axum::http::HeaderMap) -> bool {
    headers
        .get(axum::http::header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|a| a.contains("text/html"))
}

fn router(st: Arc<AppState>) -> Router {
    let doc = Arc::new(openapi());
    let (router, _) = route_table().split_for_parts();
    let pages = flyby_dashboard::router(
        st.store.clone(),
        Arc::new(dashboard::ServerAccess(st.clone())),
        flyby_dashboard::Options {
            secure_cookies: st.config.tls.is_some(),
            ..Default::default()
        },
    );
    router
        .route(
            "/openapi.json",
            axum::routing::get(move || {
                let doc = doc.clone();
                async move { axum::Json((*doc).clone()) }
            }),
        )
        .merge(pages.with_state::<Arc<AppState>>(()))
        .route_layer(axum::middleware::from_fn_with_state(st.clone(), track))
        .fallback(|headers: axum::http::HeaderMap| async move {
            if wants_html(&headers) {
                flyby_dashboard::not_found("no such page")
            } else {
                AppError::new(ErrorCode::NotFound, "no such route (see /openapi.json)").into_response()
            }
        })
        .method_not_allowed_fallback(|| async {
            AppError::new(
                ErrorCode::MethodNotAllowed,
                "this route does not take that method (see /openapi.json)",
            )
        })
        .layer(DefaultBodyLimit::max(st.config.max_body_bytes as usize))
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(
            |req: &Request| tracing::info_span!("request", method = %req.method(), path = %req.uri().path()),
        ))
        .with_state(st)
}

/// The service in process, without a listener: the router over `store` and its orchestrator,
/// spawned on the current tokio runtime, which runs until the returned sender sends `true` or
/// is dropped. For driving the API through `tower::ServiceExt::oneshot` (tests).
pub fn app(store: Store, config: Config) -> (Router, tokio::sync::watch::Sender<bool>) {
    let (tx, rx) = tokio::sync::watch::channel(false);
    let st = Arc::new(AppState::new(store, config, rx));
    let orchestrated = st.clone();
    tokio::spawn(async move {
        if let Err(e) = orchestrator::boot(&orchestrated).await {
            tracing::error!("boot: granting live leases: {e}");
        }
        orchestrator::supervised(orchestrated).await
    });
    (router(st), tx)
}

/// Serves on `listener` until `shutdown` resolves, then stops taking requests, lets the ones in
/// flight finish (waiting claims answer at once) and closes the store.
pub async fn serve(
    listener: TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    // The file's one writer: a second server, or a local `study resume` on this file, is
    // refused while this one runs (it would expire or release this server's leases).
    // A bad certificate or key is refused before the database is touched.
    let tls = config.tls.as_ref().map(listen::tls_acceptor).transpose()?;
    let store = Store::open_exclusive_capped(&config.db, "flyby serve", config.max_db_bytes).await?;
    let (tx, rx) = tokio::sync::watch::channel(false);
    let tx = Arc::new(tx);
    let st = Arc::new(AppState::new(store.clone(), config, rx));
    // Before the orchestrator's first expiry and the first claim (which may take over an
    // expired lease): the previous run's leases get their period first.
    orchestrator::boot(&st).await?;
    let orchestrator = tokio::spawn(orchestrator::supervised(st.clone()));
    let addr = listener.local_addr()?;
    let scheme = if tls.is_some() { "https" } else { "http" };
    tracing::info!(%addr, scheme, db = %st.config.db.display(), lease_ms = st.config.lease_ms, "serving");
    let app = router(st.clone());
    let signal = {
        let tx = tx.clone();
        async move {
            shutdown.await;
            tracing::info!("shutting down");
            let _ = tx.send(true);
        }
    };
    let limits = listen::ConnLimits {
        max_total: st.config.max_connections as usize,
        max_per_ip: st.config.max_connections_per_ip as usize,
        header_read_timeout: Duration::from_millis(st.config.header_read_timeout_ms),
        // A request's own limit, with a claim's wait on top (waiting claims answer at once).
        drain: Duration::from_millis(st.config.request_timeout_ms + flyby_api::MAX_CLAIM_WAIT_MS),
    };
    let served = listen::serve_connections(listener, app, limits, tls, &st.metrics, signal).await;
    // However serving ended, the orchestrator and any waiting claim hear of it.
    let _ = tx.send(true);
    served?;
    let _ = orchestrator.await;
    store.close().await;
    tracing::info!("stopped");
    Ok(())
}

/// Resolves on SIGTERM or SIGINT.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!("cannot listen for SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

/// Raises the soft limit on open files to the hard limit: each worker keeps a connection, and
/// a default soft limit of 1,024 would refuse the 1,025th. Returns the limit now in force.
// `rlim_t` is u64 here but not on every unix.
#[allow(clippy::unnecessary_cast)]
fn raise_open_files_limit() -> Option<u64> {
    #[cfg(unix)]
    // SAFETY: getrlimit/setrlimit with a valid pointer to a local struct.
    unsafe {
        let mut l = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) != 0 {
            return None;
        }
        if l.rlim_cur < l.rlim_max {
            let want = l.rlim_max;
            let was = l.rlim_cur;
            l.rlim_cur = want;
            if libc::setrlimit(libc::RLIMIT_NOFILE, &l) != 0 {
                tracing::warn!("cannot raise the open-files limit to {want}");
                return Some(was as u64);
            }
        }
        Some(l.rlim_cur as u64)
    }
    #[cfg(not(unix))]
    None
}

/// Files the server keeps open besides connections: the database, its WAL and shared memory,
/// the lock, logs, and the blocking pool's headroom.
const FILES_BESIDES_CONNECTIONS: u64 = 64;

/// Binds `config.listen` and serves until SIGTERM or SIGINT.
pub async fn run(config: Config) -> Result<(), ServerError> {
    if let Some(files) = raise_open_files_limit()
        && files < config.max_connections + FILES_BESIDES_CONNECTIONS
    {
        tracing::warn!(
            "the open-files limit ({files}) is below limits.max_connections ({}) + {FILES_BESIDES_CONNECTIONS}: \
             connections past it wait in the listen queue; raise the limit (ulimit -n, LimitNOFILE=) or lower \
             limits.max_connections",
            config.max_connections
        );
    }
    let listener = TcpListener::bind(config.listen)
        .await
        .map_err(|source| ServerError::Bind {
            addr: config.listen,
            source,
        })?;
    serve(listener, config, shutdown_signal()).await
}
