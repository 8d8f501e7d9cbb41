//! The handlers of `/v1`, `/healthz`, `/metrics` and `/openapi.json`. Each parses, calls the
//! store / `flyby-study`, and answers; the rules live in `flyby-api` and below.

use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::extract::{Query, State};
use axum::http::header::{ACCEPT, CONTENT_TYPE, LOCATION};
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use base64::Engine;
use flyby_api::{
    ApiError, CancelResponse, ClaimRequest, CompleteRequest, CompleteResponse, ErrorBody, ErrorCode,
    FailRequest, FailResponse, Health, HeartbeatRequest, HeartbeatResponse, Job, Liveness, Readiness,
    RegisterRequest, RegisterResponse, SHA256_HEADER, SubmitResponse, TableStored,
};
use flyby_api::{CandidateList, GenerationList, ParetoExport, StudyList, StudyShow};
use flyby_codesign::StudyFile;
use flyby_store::{CompletionCheck, Requeue, StoreError, WorkerInfo};
use flyby_study::{TrainedResult, now_ms};
use sha2::{Digest, Sha256};

use crate::auth::User;
use crate::error::AppError;
use crate::extract::{Id, JsonBody, MetricsAuth, RawBody, UserAuth, WorkerAuth, media_type};
use crate::metrics::OutcomeLabels;
use crate::state::{AppState, off_runtime};

type St = State<Arc<AppState>>;
type Res<T> = Result<T, AppError>;

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

fn octets(bytes: Vec<u8>) -> Response {
    let sha = sha256_hex(&bytes);
    let mut r = bytes.into_response();
    r.headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"));
    if let Ok(v) = HeaderValue::from_str(&sha) {
        r.headers_mut().insert(SHA256_HEADER, v);
    }
    r
}

// ----- studies (user role) -----

/// The study file's TOML text from a TOML or JSON body (a JSON body is decoded key by key
/// here, so its errors name the JSON path; `create_study` decodes the TOML the same way).
fn study_text(headers: &HeaderMap, body: &[u8]) -> Res<String> {
    let text = std::str::from_utf8(body)
        .map_err(|e| AppError::new(ErrorCode::MalformedBody, format!("the body is not UTF-8: {e}")))?;
    match media_type(headers).as_deref() {
        // decoded key by key in `create_study`
        Some("application/toml" | "application/x-toml" | "text/toml" | "text/x-toml" | "text/plain") => {
            Ok(text.to_string())
        }
        Some("application/json") => {
            let value: serde_json::Value = serde_json::from_str(text).map_err(|e| {
                AppError::new(
                    ErrorCode::MalformedBody,
                    format!("the body is not valid JSON: {e}"),
                )
            })?;
            if let Err(e) = serde_path_to_error::deserialize::<_, StudyFile>(&value) {
                let path = e.path().to_string();
                return Err(AppError(file_error(&path, &e.into_inner().to_string())));
            }
            let table = toml::Value::try_from(&value).map_err(|e| {
                AppError(ApiError::invalid(
                    "study",
                    format!("cannot be written as a study file: {e}"),
                ))
            })?;
            toml::to_string(&table).map_err(|e| {
                AppError(ApiError::invalid(
                    "study",
                    format!("cannot be written as a study file: {e}"),
                ))
            })
        }
        other => Err(AppError::new(
            ErrorCode::UnsupportedMediaType,
            format!(
                "a study is submitted as `Content-Type: application/toml` (the study file) or \
                 `application/json` (the same keys as a JSON object); got {}",
                other.map_or("none".to_string(), |t| format!("`{t}`"))
            ),
        )),
    }
}

/// A study file's TOML decoded key by key, so an unknown key or a wrong type is named (the
/// rules are checked when the study is created).
fn decode_study_toml(text: &str) -> Res<()> {
    let de = toml::Deserializer::new(text);
    match serde_path_to_error::deserialize::<_, StudyFile>(de) {
        Ok(_) => Ok(()),
        Err(e) => {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let message = inner.message().to_string();
            if inner.span().is_some() && path == "." && !message.contains("field") {
                return Err(AppError::new(
                    ErrorCode::MalformedBody,
                    format!("the body is not valid TOML: {message}"),
                ));
            }
            Err(AppError(file_error(&path, &message)))
        }
    }
}

/// A study-file decoding error at `path` (serde_path_to_error's, `.` at the top).
fn file_error(path: &str, message: &str) -> ApiError {
    let join = |name: &str| flyby_api::field_path(path, name);
    let named = |prefix: &str| {
        message
            .find(prefix)
            .and_then(|i| message[i + prefix.len()..].split('`').next())
            .map(join)
    };
    if let Some(field) = named("unknown field `") {
        return ApiError {
            code: ErrorCode::UnknownField,
            message: format!("unknown key `{field}`: {message}"),
            field: Some(field),
        };
    }
    let field = named("missing field `").unwrap_or_else(|| path.to_string());
    ApiError::invalid(field, message.to_string())
}

#[utoipa::path(post, path = "/v1/studies", tag = "studies",
    request_body(description = "The study file: TOML (`application/toml`) or the same keys as a JSON object (`application/json`)",
        content((String = "application/toml"), (Object = "application/json"))),
    responses((status = 201, body = SubmitResponse), (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 413, body = ErrorBody), (status = 415, body = ErrorBody), (status = 422, body = ErrorBody)),
    security(("user" = [])))]
pub(crate) async fn submit_study(
    State(st): St,
    UserAuth(user): UserAuth,
    headers: HeaderMap,
    RawBody(body): RawBody,
) -> Res<Response> {
    let text = study_text(&headers, &body)?;
    let (id, name) = create_study(&st, &user, text).await?;
    let mut r = (
        StatusCode::CREATED,
        Json(SubmitResponse {
            id,
            name,
            status: "running".into(),
        }),
    )
        .into_response();
    if let Ok(v) = HeaderValue::from_str(&format!("/v1/studies/{id}")) {
        r.headers_mut().insert(LOCATION, v);
    }
    Ok(r)
}

/// Validates and stores a study file for `user`, queues its first generation and wakes the
/// waiting claims and the orchestrator: the one way a study is submitted (the API's route and
/// the dashboard's form). Its id and name.
pub(crate) async fn create_study(st: &Arc<AppState>, user: &User, text: String) -> Res<(i64, String)> {
    decode_study_toml(&text)?;
    let store = st.store.clone();
    let owner = user.name.clone();
    let (id, study) = off_runtime(async move {
        flyby_study::create_study(&store, &text, "submitted study", &owner, now_ms()).await
    })
    .await??;
    let name = study.file.name.clone();
    st.remember_study(id, study);
    st.jobs_ready.notify_waiters();
    st.touch_study(id);
    tracing::info!(study = id, name = ?name, owner = %user.name, "study submitted");
    Ok((id, name))
}

/// Cancels study `id` for `user` (`not_found` when not theirs): the API's route and the
/// dashboard's button. Its status after.
pub(crate) async fn cancel_for(st: &AppState, user: &User, id: i64) -> Res<String> {
    visible_study(st, user, id).await?;
    st.store.cancel_study(id, now_ms()).await?;
    tracing::info!(study = id, by = %user.name, "study cancelled");
    Ok(st.store.study(id).await?.status.to_string())
}

/// Study `id`, if `user` may see it; else `not_found`, as for a study that does not exist (a
/// user learns nothing of another's studies, not even that they exist).
async fn visible_study(st: &AppState, user: &User, id: i64) -> Res<()> {
    let owner = st.store.study_owner(id).await?;
    if !user.may_see(owner.as_deref()) {
        return Err(StoreError::NotFound { what: "study", id }.into());
    }
    Ok(())
}

/// `?limit=&cursor=` of a list.
#[derive(serde::Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub(crate) struct PageQuery {
    /// Items on this page, 1..=10000 (default 1000).
    #[param(minimum = 1, maximum = 10000)]
    limit: Option<u32>,
    /// The previous page's `next_cursor`.
    cursor: Option<String>,
}

/// A query string decoded, or an error naming what is wrong with it.
fn query<T>(
    q: Result<Query<T>, axum::extract::rejection::QueryRejection>,
    fields: &[&str],
) -> Result<T, AppError> {
    q.map(|Query(t)| t).map_err(|e| {
        let m = e.body_text();
        let code = if m.contains("unknown field") {
            ErrorCode::UnknownField
        } else {
            ErrorCode::InvalidValue
        };
        // serde names the parameter it could not decode (`limit: invalid digit ...`).
        let field = fields
            .iter()
            .find(|f| m.contains(&format!("{f}:")) || m.contains(&format!("`{f}`")))
            .map(|f| f.to_string());
        AppError(ApiError {
            code,
            message: format!("query: {m}"),
            field: field.filter(|_| code == ErrorCode::InvalidValue),
        })
    })
}

/// The page a `?limit=&cursor=` query asks for.
fn page_of(q: Result<Query<PageQuery>, axum::extract::rejection::QueryRejection>) -> Res<flyby_api::Page> {
    let q = query(q, &["limit", "cursor"])?;
    Ok(flyby_api::Page::parse(q.limit, q.cursor.as_deref())?)
}

#[utoipa::path(get, path = "/v1/studies", tag = "studies", params(PageQuery),
    responses((status = 200, body = StudyList), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 422, body = ErrorBody)),
    security(("user" = [])))]
pub(crate) async fn list_studies(
    State(st): St,
    UserAuth(user): UserAuth,
    q: Result<Query<PageQuery>, axum::extract::rejection::QueryRejection>,
) -> Res<Json<StudyList>> {
    let page = page_of(q)?;
    Ok(Json(
        flyby_study::report::list_page(
            &st.store,
            (!user.admin).then_some(&*user.name),
            page.after,
            page.limit,
        )
        .await?,
    ))
}

#[utoipa::path(get, path = "/v1/studies/{id}", tag = "studies", params(("id" = i64, Path)),
    responses((status = 200, body = StudyShow), (status = 404, body = ErrorBody)), security(("user" = [])))]
pub(crate) async fn show_study(State(st): St, UserAuth(user): UserAuth, Id(id): Id) -> Res<Json<StudyShow>> {
    visible_study(&st, &user, id).await?;
    // It reads every evaluated candidate of the study: on the blocking pool, not a request
    // thread.
    let store = st.store.clone();
    Ok(Json(
        off_runtime(async move { flyby_study::report::show(&store, id).await }).await??,
    ))
}

#[utoipa::path(get, path = "/v1/studies/{id}/generations", tag = "studies", params(("id" = i64, Path), PageQuery),
    responses((status = 200, body = GenerationList), (status = 404, body = ErrorBody)), security(("user" = [])))]
pub(crate) async fn study_generations(
    State(st): St,
    UserAuth(user): UserAuth,
    Id(id): Id,
    q: Result<Query<PageQuery>, axum::extract::rejection::QueryRejection>,
) -> Res<Json<GenerationList>> {
    let page = page_of(q)?;
    visible_study(&st, &user, id).await?;
    Ok(Json(
        flyby_study::report::generations_page(&st.store, id, page.after, page.limit).await?,
    ))
}

#[derive(serde::Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub(crate) struct CandidateQuery {
    /// Only this generation's candidates.
    generation: Option<u32>,
    /// Candidates on this page, 1..=10000 (default 1000).
    #[param(minimum = 1, maximum = 10000)]
    limit: Option<u32>,
    /// The previous page's `next_cursor`.
    cursor: Option<String>,
}

#[utoipa::path(get, path = "/v1/studies/{id}/candidates", tag = "studies", params(("id" = i64, Path), CandidateQuery),
    responses((status = 200, body = CandidateList), (status = 404, body = ErrorBody), (status = 422, body = ErrorBody)),
    security(("user" = [])))]
pub(crate) async fn study_candidates(
    State(st): St,
    UserAuth(user): UserAuth,
    Id(id): Id,
    q: Result<Query<CandidateQuery>, axum::extract::rejection::QueryRejection>,
) -> Res<Json<CandidateList>> {
    visible_study(&st, &user, id).await?;
    let q = query(q, &["generation", "limit", "cursor"])?;
    let page = flyby_api::Page::parse(q.limit, q.cursor.as_deref())?;
    Ok(Json(
        flyby_study::report::candidates_page(&st.store, id, q.generation, page.after, page.limit).await?,
    ))
}

#[utoipa::path(get, path = "/v1/studies/{id}/pareto", tag = "studies", params(("id" = i64, Path)),
    responses((status = 200, description = "The non-dominated set of every feasible evaluated candidate; CSV with `Accept: text/csv`",
        content((ParetoExport = "application/json"), (String = "text/csv"))),
        (status = 404, body = ErrorBody), (status = 406, body = ErrorBody)),
    security(("user" = [])))]
pub(crate) async fn study_pareto(
    State(st): St,
    UserAuth(user): UserAuth,
    Id(id): Id,
    headers: HeaderMap,
) -> Res<Response> {
    visible_study(&st, &user, id).await?;
    let accept = headers
        .get(ACCEPT)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("*/*")
        .to_ascii_lowercase();
    let kinds: Vec<&str> = accept
        .split(',')
        .map(|p| p.split(';').next().unwrap_or("").trim())
        .collect();
    let csv = kinds.contains(&"text/csv");
    if !csv
        && !kinds
            .iter()
            .any(|k| matches!(*k, "application/json" | "*/*" | "application/*" | ""))
    {
        return Err(AppError::new(
            ErrorCode::NotAcceptable,
            format!("the front is served as application/json or text/csv (Accept: {accept})"),
        ));
    }
    // The non-dominated filter over every evaluated candidate: on the blocking pool.
    let store = st.store.clone();
    let p = off_runtime(async move { flyby_study::report::pareto(&store, id).await }).await??;
    // Byte for byte what `flyby pareto export` writes locally.
    Ok(if csv {
        ([(CONTENT_TYPE, "text/csv; charset=utf-8")], p.to_csv()).into_response()
    } else {
        ([(CONTENT_TYPE, "application/json")], p.to_json_text()).into_response()
    })
}

#[utoipa::path(post, path = "/v1/studies/{id}/cancel", tag = "studies", params(("id" = i64, Path)),
    responses((status = 200, body = CancelResponse), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "The study already completed or failed")),
    security(("user" = [])))]
pub(crate) async fn cancel_study(
    State(st): St,
    UserAuth(user): UserAuth,
    Id(id): Id,
) -> Res<Json<CancelResponse>> {
    let status = cancel_for(&st, &user, id).await?;
    Ok(Json(CancelResponse { id, status }))
}

#[utoipa::path(get, path = "/v1/candidates/{id}/policy", tag = "studies", params(("id" = i64, Path)),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>,
        description = "The policy file (safetensors); its SHA-256 in `x-flyby-sha256`"),
        (status = 404, body = ErrorBody)),
    security(("user" = [])))]
pub(crate) async fn candidate_policy(State(st): St, UserAuth(user): UserAuth, Id(id): Id) -> Res<Response> {
    let (_, owner) = st.store.candidate_owner(id).await?;
    if !user.may_see(owner.as_deref()) {
        return Err(StoreError::NotFound {
            what: "candidate",
            id,
        }
        .into());
    }
    Ok(octets(flyby_study::report::policy(&st.store, id).await?))
}

// ----- workers (worker role) -----

#[utoipa::path(post, path = "/v1/workers/register", tag = "workers", request_body = RegisterRequest,
    responses((status = 200, body = RegisterResponse), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 422, body = ErrorBody)),
    security(("worker" = [])))]
pub(crate) async fn register_worker(
    State(st): St,
    _: WorkerAuth,
    JsonBody(r): JsonBody<RegisterRequest>,
) -> Res<Json<RegisterResponse>> {
    let now = now_ms();
    let id = st
        .store
        .register_worker(
            &WorkerInfo {
                name: r.name.clone(),
                cores: Some(r.cores),
                gpu: r.gpu.clone(),
                backend: Some(r.backend.as_str().to_string()),
                version: Some(r.version.clone()),
            },
            now,
        )
        .await?;
    st.remember_worker(id, &r.name, &r.version, now);
    tracing::info!(worker = id, name = %r.name, cores = r.cores, gpu = ?r.gpu, backend = r.backend.as_str(), "worker registered");
    Ok(Json(RegisterResponse {
        worker_id: id,
        name: r.name,
        lease_ms: st.config.lease_ms,
        heartbeat_ms: st.config.heartbeat_ms(),
        max_claim_wait_ms: flyby_api::MAX_CLAIM_WAIT_MS,
    }))
}

#[utoipa::path(post, path = "/v1/jobs/claim", tag = "workers", request_body = ClaimRequest,
    responses((status = 200, body = Job), (status = 204, description = "No job is queued (after waiting `wait_ms`)"),
        (status = 404, body = ErrorBody, description = "`unknown_worker`"), (status = 422, body = ErrorBody)),
    security(("worker" = [])))]
pub(crate) async fn claim_job(
    State(st): St,
    _: WorkerAuth,
    JsonBody(r): JsonBody<ClaimRequest>,
) -> Res<Response> {
    let owner = st.worker_name(r.worker_id, now_ms()).await?;
    let deadline = tokio::time::Instant::now() + Duration::from_millis(r.wait_ms);
    let mut shutdown = st.shutdown.clone();
    loop {
        if st.shutting_down() {
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        // Registered before the claim, so a job queued in between is not missed.
        let ready = st.jobs_ready.notified();
        tokio::pin!(ready);
        ready.as_mut().enable();
        let now = now_ms();
        let lease_ms = st.config.lease_ms as i64;
        let token = crate::auth::lease_token().map_err(|e| AppError::new(ErrorCode::Internal, e))?;
        let digest = sha256_hex(token.as_bytes());
        if let Some(j) = st
            .store
            .claim_job(&owner, Some(&digest), None, now, lease_ms)
            .await?
        {
            st.metrics.claims.inc();
            tracing::info!(job = j.job_id, candidate = j.candidate_id, attempt = j.attempt, worker = %owner, "job claimed");
            let spec = serde_json::value::RawValue::from_string(j.payload_json).map_err(|e| {
                AppError::new(
                    ErrorCode::Internal,
                    format!("job {} payload is not JSON: {e}", j.job_id),
                )
            })?;
            return Ok(Json(Job {
                job_id: j.job_id,
                candidate_id: j.candidate_id,
                study_id: j.study_id,
                generation: j.generation,
                evo_id: j.evo_id,
                attempt: j.attempt,
                max_attempts: j.max_attempts,
                lease_expires_at: j.lease_expires_at,
                lease_ms: st.config.lease_ms,
                heartbeat_ms: st.config.heartbeat_ms(),
                lease_token: token,
                spec,
            })
            .into_response());
        }
        let now_i = tokio::time::Instant::now();
        if now_i >= deadline {
            st.metrics.empty_claims.inc();
            return Ok(StatusCode::NO_CONTENT.into_response());
        }
        // Every way a job becomes claimable wakes `ready` (a new study or generation, a
        // requeue by a failure or by the orchestrator's lease expiry); the 5 s nap is only a
        // backstop, so idle workers cost no write transactions.
        let nap = (deadline - now_i).min(Duration::from_secs(5));
        tokio::select! {
            _ = ready => {}
            _ = tokio::time::sleep(nap) => {}
            r = shutdown.changed() => {
                if r.is_err() {
                    return Ok(StatusCode::NO_CONTENT.into_response());
                }
            }
        }
    }
}

#[utoipa::path(post, path = "/v1/jobs/{id}/heartbeat", tag = "workers", params(("id" = i64, Path)),
    request_body = HeartbeatRequest,
    responses((status = 200, body = HeartbeatResponse), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "`lease_lost`: stop working on this job")),
    security(("worker" = [])))]
pub(crate) async fn heartbeat(
    State(st): St,
    _: WorkerAuth,
    Id(job): Id,
    JsonBody(r): JsonBody<HeartbeatRequest>,
) -> Res<Json<HeartbeatResponse>> {
    let now = now_ms();
    let owner = st.worker_name(r.worker_id, now).await?;
    let expires = st
        .store
        .heartbeat(
            job,
            r.attempt,
            Some(&owner),
            Some(&sha256_hex(r.lease_token.as_bytes())),
            now,
            st.config.lease_ms as i64,
        )
        .await?;
    Ok(Json(HeartbeatResponse {
        lease_expires_at: expires,
    }))
}

#[utoipa::path(post, path = "/v1/jobs/{id}/complete", tag = "workers", params(("id" = i64, Path)),
    request_body = CompleteRequest,
    responses((status = 200, body = CompleteResponse), (status = 404, body = ErrorBody),
        (status = 409, body = ErrorBody, description = "`lease_lost`: the result is refused, nothing changes \
            (a retried completion whose result is stored already answers 200 again)"),
        (status = 413, body = ErrorBody), (status = 422, body = ErrorBody)),
    security(("worker" = [])))]
pub(crate) async fn complete_job(
    State(st): St,
    _: WorkerAuth,
    Id(job): Id,
    JsonBody(r): JsonBody<CompleteRequest>,
) -> Res<Json<CompleteResponse>> {
    let now = now_ms();
    let worker = st.worker(r.worker_id, now).await?;
    let owner = worker.name.clone();
    let digest = sha256_hex(r.lease_token.as_bytes());
    let row = st.store.job(job).await?;
    // Refused before the policy is decoded; accepted while this attempt holds the lease, or the
    // job was requeued after it and nobody claimed it again, or its result is stored already.
    if row.completion(r.attempt, Some(&owner), Some(&digest)) == CompletionCheck::Lost {
        return Err(StoreError::LeaseLost {
            job,
            attempt: r.attempt,
        }
        .into());
    }
    let policy = base64::engine::general_purpose::STANDARD
        .decode(r.policy.as_bytes())
        .map_err(|e| AppError(ApiError::invalid("policy", format!("is not base64: {e}"))))?;
    let study = st.study(row.study_id).await?;
    let result = TrainedResult {
        objectives: r.objectives,
        objective_stderr: r.objective_stderr,
        seeds: r.seeds,
        policy_seed: r.policy_seed,
        wall_s: r.wall_s,
        metrics: r.metrics.into_iter().map(|m| m.get().to_string()).collect(),
        policy,
    };
    let who = flyby_study::Delivery {
        owner: Some(&owner),
        token_sha256: Some(&digest),
        by: &worker.name,
        version: &worker.version,
    };
    let accepted = flyby_study::accept_result(&st.store, &study, &row, r.attempt, &who, &result, now).await?;
    let objectives = accepted.objectives;
    if accepted.fresh {
        st.metrics.completions.inc();
        st.touch_study(row.study_id);
        tracing::info!(job, candidate = row.candidate_id, worker = %owner, ?objectives, "result accepted");
    } else {
        // The worker did not hear the first answer (a timeout, a reset) and sent it again.
        tracing::info!(job, candidate = row.candidate_id, worker = %owner, "result already stored: answered again");
    }
    Ok(Json(CompleteResponse {
        candidate_id: row.candidate_id,
        objectives,
    }))
}

#[utoipa::path(post, path = "/v1/jobs/{id}/fail", tag = "workers", params(("id" = i64, Path)),
    request_body = FailRequest,
    responses((status = 200, body = FailResponse), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody),
        (status = 422, body = ErrorBody)),
    security(("worker" = [])))]
pub(crate) async fn fail_job(
    State(st): St,
    _: WorkerAuth,
    Id(job): Id,
    JsonBody(r): JsonBody<FailRequest>,
) -> Res<Json<FailResponse>> {
    let now = now_ms();
    let owner = st.worker_name(r.worker_id, now).await?;
    let study = st.store.job(job).await?.study_id;
    let how = match (r.retry, r.hand_back) {
        (false, _) => Requeue::No,
        (true, false) => Requeue::Charged,
        (true, true) => Requeue::Free,
    };
    let requeued = st
        .store
        .fail_job(
            job,
            r.attempt,
            Some(&owner),
            Some(&sha256_hex(r.lease_token.as_bytes())),
            &r.reason,
            how,
            now,
        )
        .await?;
    st.metrics.failures.inc();
    if requeued {
        st.jobs_ready.notify_waiters();
    }
    st.touch_study(study);
    tracing::warn!(job, worker = %owner, requeued, hand_back = r.hand_back, reason = %r.reason, "job failed");
    Ok(Json(FailResponse { requeued }))
}

/// Grid nodes of an uploaded rotor table re-solved before it is kept (with the largest two):
/// about 10 ms of BEM solves, and a table changed at one node in ten is caught with
/// probability 1 - 0.9^64 > 0.998.
/// The sample's seed comes from the operating system, so an uploader cannot know which nodes
/// will be checked (it is logged with a refusal, so the check can be replayed).
const TABLE_CHECK_NODES: usize = 64;

/// A rotor table key ([`flyby_sim::TableKey`]'s text form, `rt1-` and 64 hex digits).
fn table_key(key: &str) -> Res<flyby_sim::TableKey> {
    key.parse().map_err(|e: flyby_sim::SimError| {
        let rule = match e {
            flyby_sim::SimError::Invalid { rule, .. } => rule,
            other => other.to_string(),
        };
        AppError(ApiError::invalid("key", rule))
    })
}

#[utoipa::path(get, path = "/v1/jobs/{id}/starting-policy", tag = "workers", params(("id" = i64, Path)),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>,
        description = "The policy file the job's training starts from (its `inherit`); its SHA-256 in `x-flyby-sha256`"),
        (status = 404, body = ErrorBody, description = "No such job, or the job trains from scratch")),
    security(("worker" = [])))]
pub(crate) async fn starting_policy(State(st): St, _: WorkerAuth, Id(id): Id) -> Res<Response> {
    let job = st.store.job(id).await?;
    let spec: flyby_codesign::CandidateSpec = serde_json::from_str(&job.payload_json).map_err(|e| {
        AppError::new(
            ErrorCode::Internal,
            format!("job {id}'s payload is unreadable: {e}"),
        )
    })?;
    let Some(inherit) = spec.inherit else {
        return Err(AppError::new(
            ErrorCode::NotFound,
            format!("job {id} trains from scratch: it has no starting policy"),
        ));
    };
    let (_, sha, bytes) = st.store.policy_bytes(inherit.candidate).await?;
    if sha != inherit.policy_sha256 {
        return Err(AppError::new(
            ErrorCode::Internal,
            format!(
                "job {id} starts from candidate {}'s policy {}, but the stored one is {sha}",
                inherit.candidate, inherit.policy_sha256
            ),
        ));
    }
    Ok(octets(bytes))
}

#[utoipa::path(get, path = "/v1/rotor-tables/{key}", tag = "workers", params(("key" = String, Path)),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>), (status = 404, body = ErrorBody)),
    security(("worker" = [])))]
pub(crate) async fn get_table(
    State(st): St,
    _: WorkerAuth,
    axum::extract::Path(key): axum::extract::Path<String>,
) -> Res<Response> {
    let key = table_key(&key)?;
    match st.store.rotor_table(key.as_str()).await? {
        Some(bytes) => Ok(octets(bytes)),
        None => Err(AppError::new(
            ErrorCode::NotFound,
            format!("no rotor table `{key}`"),
        )),
    }
}

#[utoipa::path(put, path = "/v1/rotor-tables/{key}", tag = "workers", params(("key" = String, Path)),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "The table's bytes (`RotorTable::to_bytes`)"),
    responses((status = 200, body = TableStored), (status = 413, body = ErrorBody), (status = 422, body = ErrorBody)),
    security(("worker" = [])))]
pub(crate) async fn put_table(
    State(st): St,
    _: WorkerAuth,
    axum::extract::Path(key): axum::extract::Path<String>,
    RawBody(body): RawBody,
) -> Res<Json<TableStored>> {
    let key = table_key(&key)?;
    // Only a table a queued job needs, and only once its numbers are the rotor's: every later
    // worker flies on the stored copy.
    let Some(vehicle) = st.table_need(&key).await? else {
        return Err(AppError(ApiError::invalid(
            "key",
            "no job of this server needs this rotor table",
        )));
    };
    let text = key.to_string();
    if st.store.has_rotor_table(&text).await? {
        return Ok(Json(TableStored {
            key: text,
            stored: false,
        }));
    }
    let seed =
        u64::from_le_bytes(crate::auth::os_random().map_err(|e| AppError::new(ErrorCode::Internal, e))?);
    let (body, checked) = tokio::task::spawn_blocking(move || {
        let r = vehicle.verify_rotor_table(&key, &body, TABLE_CHECK_NODES, seed);
        (body, r)
    })
    .await
    .map_err(|e| AppError::new(ErrorCode::Internal, format!("table check: {e}")))?;
    if let Err(e) = checked {
        tracing::warn!(key = %text, seed, error = %e, "rotor table upload refused");
        return Err(AppError(ApiError::invalid("body", e.to_string())));
    }
    // two verified uploads of one key may race: the first insert wins, the other is told
    let stored = st.store.put_rotor_table(&text, &body, now_ms()).await?;
    Ok(Json(TableStored { key: text, stored }))
}

// ----- operations (no token) -----

#[utoipa::path(get, path = "/healthz", tag = "operations",
    responses((status = 200, body = Health), (status = 503, body = ErrorBody)))]
pub(crate) async fn healthz(State(st): St) -> Res<Json<Health>> {
    if st.shutting_down() {
        return Err(AppError::new(ErrorCode::Unavailable, "shutting down"));
    }
    let info = st.store.info().await.map_err(|e| {
        tracing::warn!("health check: {e}");
        AppError::new(ErrorCode::Unavailable, "the database does not answer")
    })?;
    Ok(Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        schema_version: info.schema_version,
    }))
}

/// Liveness: answers while the process runs and its runtime serves requests; it touches no
/// pool, no lock and no database, so a busy or broken database never gets the process killed.
#[utoipa::path(get, path = "/livez", tag = "operations",
    responses((status = 200, body = Liveness)))]
pub(crate) async fn livez() -> Json<Liveness> {
    Json(Liveness {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

/// Readiness, from memory: not shutting down, the orchestrator came round lately, and its last
/// write to the database succeeded.
#[utoipa::path(get, path = "/readyz", tag = "operations",
    responses((status = 200, body = Readiness), (status = 503, body = ErrorBody)))]
pub(crate) async fn readyz(State(st): St) -> Res<Json<Readiness>> {
    match st.not_ready() {
        (Some(why), _) => Err(AppError::new(ErrorCode::Unavailable, format!("not ready: {why}"))),
        (None, ago) => Ok(Json(Readiness {
            status: "ready".into(),
            orchestrator_seen_ms_ago: ago,
            orchestrator_restarts: st
                .orchestrator_restarts
                .load(std::sync::atomic::Ordering::Relaxed),
        })),
    }
}

#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses((status = 200, content_type = "text/plain", body = String, description = "Prometheus text format"),
        (status = 401, body = ErrorBody, description = "metrics tokens are configured and none was sent"),
        (status = 403, body = ErrorBody, description = "a user or worker token, not a metrics token")))]
pub(crate) async fn metrics(State(st): St, _auth: MetricsAuth) -> Res<Response> {
    let since = now_ms() - 3 * st.config.lease_ms as i64;
    st.metrics.workers_alive.set(st.workers_seen_since(since) as i64);
    Ok((
        [(CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")],
        st.metrics.encode(),
    )
        .into_response())
}

/// Counts what the orchestrator's lease expiry did.
pub(crate) fn count_expiries(st: &AppState, requeued: usize, failed: usize) {
    for (outcome, n) in [("requeued", requeued), ("failed", failed)] {
        if n > 0 {
            st.metrics
                .lease_expiries
                .get_or_create(&OutcomeLabels {
                    outcome: outcome.into(),
                })
                .inc_by(n as u64);
        }
    }
}
