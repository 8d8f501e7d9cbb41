//! The dashboard's routes: sessions first, then the store's reports rendered by `pages`.

use std::collections::HashMap;
use std::sync::Arc;

use axum::Router;
use axum::extract::{Form, Path, Query, State};
use axum::http::header::{CACHE_CONTROL, CONTENT_DISPOSITION, CONTENT_TYPE, LOCATION, SET_COOKIE};
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use flyby_store::{Store, StoreError};
use flyby_study::StudyError;
use maud::Markup;

use crate::auth::{self, Session, Sessions};
use crate::pages::{self, Ctx};
use crate::{Access, Options};

pub(crate) struct Dash {
    pub store: Store,
    pub access: Arc<dyn Access>,
    pub sessions: Sessions,
    pub options: Options,
    /// Study pages' data by study, with the change stamp it was read at: a page viewed
    /// again (sorted, paged, other axes, a live refresh, another viewer) before anything
    /// changed is drawn without reading the study again.
    studies: std::sync::Mutex<HashMap<i64, (String, Arc<pages::StudyData>)>>,
}

/// Studies whose page data is kept.
const CACHED_STUDIES: usize = 8;

type St = State<Arc<Dash>>;

pub(crate) fn router(store: Store, access: Arc<dyn Access>, options: Options) -> Router {
    let dash = Arc::new(Dash {
        store,
        access,
        sessions: Sessions::new(options.session_ttl),
        options,
        studies: Default::default(),
    });
    Router::new()
        .route("/", get(studies))
        .route("/login", get(login_page).post(login))
        .route("/logout", post(logout))
        .route("/studies", post(submit))
        .route("/studies/{id}", get(study))
        .route("/studies/{id}/cancel", post(cancel))
        .route("/studies/{id}/pareto.csv", get(pareto_csv))
        .route("/studies/{id}/pareto.json", get(pareto_json))
        .route("/candidates/{id}", get(candidate))
        .route("/candidates/{id}/policy", get(policy))
        .route("/workers", get(workers))
        .route("/live", get(live))
        .route("/assets/flyby.css", get(css))
        .route("/assets/flyby.js", get(js))
        .route("/favicon.ico", get(favicon))
        .with_state(dash)
}

/// Headers every page carries: no caching of what a session sees, no framing, no sniffing,
/// and only this origin's scripts and styles.
fn secured(mut r: Response) -> Response {
    let h = r.headers_mut();
    for (k, v) in [
        (
            "content-security-policy",
            "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; \
             form-action 'self'; frame-ancestors 'none'; base-uri 'none'",
        ),
        ("x-content-type-options", "nosniff"),
        ("x-frame-options", "DENY"),
        ("referrer-policy", "same-origin"),
        ("cache-control", "no-store"),
    ] {
        h.insert(k, HeaderValue::from_static(v));
    }
    r
}

pub(crate) fn html(status: StatusCode, page: Markup) -> Response {
    secured(
        (
            status,
            [(CONTENT_TYPE, "text/html; charset=utf-8")],
            page.into_string(),
        )
            .into_response(),
    )
}

fn redirect(to: &str) -> Response {
    let mut r = StatusCode::SEE_OTHER.into_response();
    if let Ok(v) = HeaderValue::from_str(to) {
        r.headers_mut().insert(LOCATION, v);
    }
    secured(r)
}

/// The 404 page (`flyby serve` answers it for an unknown page a browser asks for).
pub fn not_found(message: &str) -> Response {
    html(
        StatusCode::NOT_FOUND,
        pages::error_page(None, "Not found", message),
    )
}

fn problem(ctx: Option<&Ctx>, status: StatusCode, title: &str, message: &str) -> Response {
    html(status, pages::error_page(ctx, title, message))
}

/// A failed read as a page: what does not exist (or is not the viewer's) is a 404.
fn failed(ctx: &Ctx, e: StudyError) -> Response {
    match &e {
        StudyError::Store(StoreError::NotFound { .. }) | StudyError::NotAvailable(_) => {
            problem(Some(ctx), StatusCode::NOT_FOUND, "Not found", &e.to_string())
        }
        StudyError::Store(s) if s.is_transient() => problem(
            Some(ctx),
            StatusCode::SERVICE_UNAVAILABLE,
            "Busy",
            "the database is busy; reload in a moment",
        ),
        _ => {
            tracing::error!("dashboard: {e}");
            problem(
                Some(ctx),
                StatusCode::INTERNAL_SERVER_ERROR,
                "Internal error",
                "the page could not be built (the server log has the details)",
            )
        }
    }
}

impl Dash {
    fn ctx(&self, s: Session) -> Ctx {
        Ctx {
            viewer: s.viewer,
            csrf: s.csrf,
            read_only: self.access.read_only(),
        }
    }

    /// The session's page context, or the login page to go to.
    fn page_ctx(&self, headers: &HeaderMap) -> Result<Ctx, Response> {
        self.sessions
            .of(headers)
            .map(|s| self.ctx(s))
            .ok_or_else(|| redirect("/login"))
    }

    /// For a state-changing form: the session, from this origin, with its CSRF token.
    fn action_ctx(&self, headers: &HeaderMap, form: &HashMap<String, String>) -> Result<Ctx, Response> {
        let Some(s) = self.sessions.of(headers) else {
            return Err(problem(
                None,
                StatusCode::FORBIDDEN,
                "Forbidden",
                "log in first: this action needs a session",
            ));
        };
        let ctx = self.ctx(s.clone());
        if let Err(why) = auth::same_origin(headers) {
            tracing::warn!(viewer = %ctx.viewer.name, "dashboard: refused a cross-origin form: {why}");
            return Err(problem(Some(&ctx), StatusCode::FORBIDDEN, "Forbidden", &why));
        }
        if !auth::csrf_ok(&s, form.get("csrf").map(String::as_str)) {
            tracing::warn!(viewer = %ctx.viewer.name, "dashboard: refused a form without this session's csrf token");
            return Err(problem(
                Some(&ctx),
                StatusCode::FORBIDDEN,
                "Forbidden",
                "the form does not carry this session's csrf token (reload the page and try again)",
            ));
        }
        if ctx.read_only {
            return Err(problem(
                Some(&ctx),
                StatusCode::FORBIDDEN,
                "Read-only",
                "this dashboard is read-only (flyby dashboard): submit and cancel through flyby serve or the CLI",
            ));
        }
        Ok(ctx)
    }

    /// Study `id`'s page data as of `stamp` (read again only when the stamp moved).
    async fn study_data(&self, id: i64, stamp: &str) -> Result<Arc<pages::StudyData>, StudyError> {
        let lock = || {
            self.studies
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
        };
        if let Some((s, data)) = lock().get(&id)
            && s == stamp
        {
            return Ok(data.clone());
        }
        let data = Arc::new(pages::StudyData::load(&self.store, id).await?);
        let mut cache = lock();
        if cache.len() >= CACHED_STUDIES
            && !cache.contains_key(&id)
            && let Some(k) = cache.keys().next().copied()
        {
            cache.remove(&k);
        }
        cache.insert(id, (stamp.to_string(), data.clone()));
        Ok(data)
    }

    /// Study `id` if the viewer may see it (else not found, as the API answers).
    async fn visible_study(&self, ctx: &Ctx, id: i64) -> Result<(), StudyError> {
        let owner = self.store.study_owner(id).await?;
        if !ctx.viewer.may_see(owner.as_deref()) {
            return Err(StoreError::NotFound { what: "study", id }.into());
        }
        Ok(())
    }

    async fn visible_candidate(&self, ctx: &Ctx, id: i64) -> Result<i64, StudyError> {
        let (study, owner) = self.store.candidate_owner(id).await?;
        if !ctx.viewer.may_see(owner.as_deref()) {
            return Err(StoreError::NotFound {
                what: "candidate",
                id,
            }
            .into());
        }
        Ok(study)
    }
}

/// A path id: an integer >= 1, else the page does not exist.
fn id_of(raw: &str) -> Option<i64> {
    raw.parse::<i64>().ok().filter(|v| *v >= 1)
}

macro_rules! ctx_or_login {
    ($d:expr, $h:expr) => {
        match $d.page_ctx(&$h) {
            Ok(c) => c,
            Err(r) => return r,
        }
    };
}

macro_rules! id_or_404 {
    ($raw:expr, $what:expr) => {
        match id_of(&$raw) {
            Some(v) => v,
            None => return not_found(&format!("no {} {:?} (ids are integers >= 1)", $what, $raw)),
        }
    };
}

async fn login_page(State(d): St, headers: HeaderMap) -> Response {
    if d.sessions.of(&headers).is_some() {
        return redirect("/");
    }
    html(StatusCode::OK, pages::login(None, d.access.read_only()))
}

async fn login(State(d): St, headers: HeaderMap, Form(form): Form<HashMap<String, String>>) -> Response {
    if let Err(why) = auth::same_origin(&headers) {
        return problem(None, StatusCode::FORBIDDEN, "Forbidden", &why);
    }
    let token = form.get("token").map(|t| t.trim()).unwrap_or("");
    if token.is_empty() {
        return html(
            StatusCode::UNAUTHORIZED,
            pages::login(Some("`token`: give your user token"), d.access.read_only()),
        );
    }
    match d.access.identify(token) {
        Ok(viewer) => {
            tracing::info!(viewer = %viewer.name, "dashboard: logged in");
            let id = d.sessions.create(viewer);
            let mut r = redirect("/");
            let cookie = auth::session_cookie(&id, d.sessions.ttl(), d.options.secure_cookies);
            if let Ok(v) = HeaderValue::from_str(&cookie) {
                r.headers_mut().insert(SET_COOKIE, v);
            }
            r
        }
        Err(why) => {
            let status = match why {
                crate::LoginRefused::Unknown => StatusCode::UNAUTHORIZED,
                crate::LoginRefused::Role(_) => StatusCode::FORBIDDEN,
            };
            tracing::info!("dashboard: login refused: {}", why.message());
            html(status, pages::login(Some(&why.message()), d.access.read_only()))
        }
    }
}

async fn logout(State(d): St, headers: HeaderMap, Form(form): Form<HashMap<String, String>>) -> Response {
    if let Some(s) = d.sessions.of(&headers)
        && auth::same_origin(&headers).is_ok()
        && auth::csrf_ok(&s, form.get("csrf").map(String::as_str))
    {
        d.sessions.end(&headers);
    }
    let mut r = redirect("/login");
    if let Ok(v) = HeaderValue::from_str(&auth::cleared_cookie(d.options.secure_cookies)) {
        r.headers_mut().insert(SET_COOKIE, v);
    }
    r
}

async fn studies(State(d): St, headers: HeaderMap) -> Response {
    let ctx = ctx_or_login!(d, headers);
    studies_with(&d, &ctx, None, StatusCode::OK).await
}

async fn studies_with(
    d: &Dash,
    ctx: &Ctx,
    submit: Option<pages::SubmitState>,
    status: StatusCode,
) -> Response {
    match pages::StudiesData::load(&d.store, &ctx.viewer).await {
        Ok(data) => {
            let stamp = d.store.change_stamp(None).await.unwrap_or_default();
            html(status, pages::studies(ctx, &data, submit.as_ref(), &stamp))
        }
        Err(e) => failed(ctx, e),
    }
}

async fn submit(State(d): St, headers: HeaderMap, Form(form): Form<HashMap<String, String>>) -> Response {
    let ctx = match d.action_ctx(&headers, &form) {
        Ok(c) => c,
        Err(r) => return r,
    };
    let text = form.get("study").cloned().unwrap_or_default();
    match d.access.submit(&ctx.viewer, text.clone()).await {
        Ok(id) => redirect(&format!("/studies/{id}")),
        Err(error) => {
            let status =
                StatusCode::from_u16(error.code.status()).unwrap_or(StatusCode::UNPROCESSABLE_ENTITY);
            studies_with(&d, &ctx, Some(pages::SubmitState { text, error }), status).await
        }
    }
}

async fn study(
    State(d): St,
    headers: HeaderMap,
    Path(raw): Path<String>,
    Query(q): Query<HashMap<String, String>>,
) -> Response {
    let ctx = ctx_or_login!(d, headers);
    let id = id_or_404!(raw, "study");
    if let Err(e) = d.visible_study(&ctx, id).await {
        return failed(&ctx, e);
    }
    // the stamp first: data read after it is at least as new
    let stamp = match d.store.change_stamp(Some(id)).await {
        Ok(s) => s,
        Err(e) => return failed(&ctx, e.into()),
    };
    let data = match d.study_data(id, &stamp).await {
        Ok(v) => v,
        Err(e) => return failed(&ctx, e),
    };
    let view = match pages::StudyView::parse(&q, &data) {
        Ok(v) => v,
        Err(message) => return problem(Some(&ctx), StatusCode::BAD_REQUEST, "Bad query", &message),
    };
    html(StatusCode::OK, pages::study(&ctx, &data, &view, &stamp))
}

async fn cancel(
    State(d): St,
    headers: HeaderMap,
    Path(raw): Path<String>,
    Form(form): Form<HashMap<String, String>>,
) -> Response {
    let ctx = match d.action_ctx(&headers, &form) {
        Ok(c) => c,
        Err(r) => return r,
    };
    let id = id_or_404!(raw, "study");
    match d.access.cancel(&ctx.viewer, id).await {
        Ok(()) => redirect(&format!("/studies/{id}")),
        Err(e) => {
            let status = StatusCode::from_u16(e.code.status()).unwrap_or(StatusCode::CONFLICT);
            problem(Some(&ctx), status, "Not cancelled", &e.message)
        }
    }
}

async fn export(d: &Dash, headers: &HeaderMap, raw: &str, csv: bool) -> Response {
    let ctx = ctx_or_login!(d, headers);
    let id = id_or_404!(raw, "study");
    if let Err(e) = d.visible_study(&ctx, id).await {
        return failed(&ctx, e);
    }
    match flyby_study::report::pareto(&d.store, id).await {
        // The bytes of `flyby pareto export` and of `/v1/studies/{id}/pareto`.
        Ok(p) => {
            let (body, kind, ext) = if csv {
                (p.to_csv(), "text/csv; charset=utf-8", "csv")
            } else {
                (p.to_json_text(), "application/json", "json")
            };
            download(kind, &format!("study-{id}-pareto.{ext}"), body.into_bytes(), None)
        }
        Err(e) => failed(&ctx, e),
    }
}

async fn pareto_csv(State(d): St, headers: HeaderMap, Path(raw): Path<String>) -> Response {
    export(&d, &headers, &raw, true).await
}

async fn pareto_json(State(d): St, headers: HeaderMap, Path(raw): Path<String>) -> Response {
    export(&d, &headers, &raw, false).await
}

async fn candidate(State(d): St, headers: HeaderMap, Path(raw): Path<String>) -> Response {
    let ctx = ctx_or_login!(d, headers);
    let id = id_or_404!(raw, "candidate");
    let study = match d.visible_candidate(&ctx, id).await {
        Ok(s) => s,
        Err(e) => return failed(&ctx, e),
    };
    match pages::CandidateData::load(&d.store, study, id).await {
        Ok(data) => {
            let stamp = d.store.change_stamp(Some(study)).await.unwrap_or_default();
            html(StatusCode::OK, pages::candidate(&ctx, &data, &stamp))
        }
        Err(e) => failed(&ctx, e),
    }
}

async fn policy(State(d): St, headers: HeaderMap, Path(raw): Path<String>) -> Response {
    let ctx = ctx_or_login!(d, headers);
    let id = id_or_404!(raw, "candidate");
    if let Err(e) = d.visible_candidate(&ctx, id).await {
        return failed(&ctx, e);
    }
    match flyby_study::report::policy(&d.store, id).await {
        Ok(bytes) => {
            let sha = flyby_rl::file_sha256(&bytes);
            download(
                "application/octet-stream",
                &format!("candidate-{id}-policy.safetensors"),
                bytes,
                Some(&sha),
            )
        }
        Err(e) => failed(&ctx, e),
    }
}

/// A file to save: its type, name and bytes, and its SHA-256 in `x-flyby-sha256` (as `/v1`
/// sends a policy).
fn download(kind: &'static str, filename: &str, body: Vec<u8>, sha256: Option<&str>) -> Response {
    let mut r = ([(CONTENT_TYPE, kind)], body).into_response();
    let h = r.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{filename}\"")) {
        h.insert(CONTENT_DISPOSITION, v);
    }
    if let Some(v) = sha256.and_then(|s| HeaderValue::from_str(s).ok()) {
        h.insert("x-flyby-sha256", v);
    }
    secured(r)
}

async fn workers(State(d): St, headers: HeaderMap) -> Response {
    let ctx = ctx_or_login!(d, headers);
    match d.store.workers_overview().await {
        Ok(list) => {
            let seen = d.access.workers_seen();
            let stamp = d.store.change_stamp(None).await.unwrap_or_default();
            html(
                StatusCode::OK,
                pages::workers(
                    &ctx,
                    &list,
                    &seen,
                    d.access.alive_within_ms(),
                    flyby_study::now_ms(),
                    &stamp,
                ),
            )
        }
        Err(e) => failed(&ctx, e.into()),
    }
}

/// `{"stamp": "..."}`: changes whenever the page it is asked for would (`?study=ID`: that
/// study's; else any study's). One aggregate query: the live pages poll it each second.
async fn live(State(d): St, headers: HeaderMap, Query(q): Query<HashMap<String, String>>) -> Response {
    use flyby_api::{ApiError, ErrorBody, ErrorCode};
    let refuse = |e: ApiError| {
        let status = StatusCode::from_u16(e.code.status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        secured((status, axum::Json(ErrorBody { error: e })).into_response())
    };
    let Some(s) = d.sessions.of(&headers) else {
        return refuse(ApiError::new(ErrorCode::Unauthorized, "log in first"));
    };
    let ctx = d.ctx(s);
    let study = match q.get("study").map(|raw| id_of(raw)) {
        None => None,
        Some(None) => return refuse(ApiError::invalid("study", "must be an integer >= 1")),
        Some(Some(id)) => {
            if d.visible_study(&ctx, id).await.is_err() {
                return refuse(ApiError::new(ErrorCode::NotFound, format!("no study {id}")));
            }
            Some(id)
        }
    };
    match d.store.change_stamp(study).await {
        Ok(stamp) => secured(axum::Json(serde_json::json!({ "stamp": stamp })).into_response()),
        Err(e) => {
            tracing::warn!("dashboard: change stamp: {e}");
            refuse(ApiError::new(
                ErrorCode::Unavailable,
                "the database is busy; retry",
            ))
        }
    }
}

fn asset(kind: &'static str, body: &'static str) -> Response {
    (
        [
            (CONTENT_TYPE, kind),
            (CACHE_CONTROL, "public, max-age=300"),
            (axum::http::header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
        ],
        body,
    )
        .into_response()
}

async fn css() -> Response {
    asset("text/css; charset=utf-8", include_str!("../assets/flyby.css"))
}

async fn js() -> Response {
    asset(
        "text/javascript; charset=utf-8",
        include_str!("../assets/flyby.js"),
    )
}

async fn favicon() -> Response {
    asset("image/svg+xml", include_str!("../assets/favicon.svg"))
}
