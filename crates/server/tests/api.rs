//! The API's edge cases, in process: the router flyby-server builds, over an in-memory store,
//! driven request by request (`tower::ServiceExt::oneshot`; no listener, no process). Every
//! refusal gets its status, its stable error code, a message and the field at fault, and
//! leaves the database as the API shows it; the OpenAPI document lists exactly the routes the
//! router answers. The kill tests and end-to-end runs with real processes are the CLI's
//! (crates/cli/tests/service_cli.rs).

mod common;

use common::{ALICE, App, BOB, TINY, USER, WORKER};
use serde_json::{Value, json};
use tower::ServiceExt;

/// Everything a user or worker can get wrong, each with its status and code, and the database
/// (as the API shows it) unchanged afterwards.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_the_right_error_and_changes_nothing() {
    let server = App::new(65536).await;
    let id = server.submit(TINY).await;
    let (status, reg) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "w-bad", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
        )
        .await;
    assert_eq!(status, 200, "{reg}");
    let me = reg["worker_id"].as_i64().unwrap();
    let (_, other) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "w-other", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
        )
        .await;
    let (status, job) = server
        .post_json("/v1/jobs/claim", WORKER, &json!({"worker_id": me}))
        .await;
    assert_eq!(status, 200, "{job}");
    let job_id = job["job_id"].as_i64().unwrap();
    let seed = job["spec"]["seeds"][0].as_u64().unwrap();
    let tok = job["lease_token"].as_str().unwrap().to_string();
    assert_eq!(tok.len(), 64, "{job}");
    let forged = "0".repeat(64);
    let snapshot = || async {
        json!({
            "studies": server.get("/v1/studies").await,
            "show": server.get(&format!("/v1/studies/{id}")).await,
            "candidates": server.get(&format!("/v1/studies/{id}/candidates")).await,
            "generations": server.get(&format!("/v1/studies/{id}/generations")).await,
        })
    };
    let before = snapshot().await;
    let u = |p: &str| p.to_string();
    let json_body = |v: Value| Some(("application/json", serde_json::to_vec(&v).unwrap()));
    let complete = json!({
        "worker_id": other["worker_id"], "attempt": 1, "lease_token": tok, "objectives": {"mean_return": 1.0},
        "seeds": [{}], "policy_seed": 1, "wall_s": 1.0, "metrics": [], "policy": "AAAA",
    });
    let big = vec![b'x'; 100_000];
    // A completion from the lease holder, with one part varied per case.
    let from_me = |objectives: Value, policy_seed: u64, policy: &str| {
        json_body(json!({
            "worker_id": me, "attempt": 1, "lease_token": tok, "objectives": objectives, "seeds": [{}],
            "policy_seed": policy_seed, "wall_s": 1.0, "metrics": [], "policy": policy,
        }))
    };
    type Case<'a> = (
        &'a str,
        String,
        Option<&'a str>,
        Option<(&'a str, Vec<u8>)>,
        u16,
        &'a str,
        Option<&'a str>,
    );
    let cases: Vec<Case> = vec![
        (
            "malformed JSON",
            u("/v1/jobs/claim"),
            Some(WORKER),
            Some(("application/json", b"{\"worker_id\": ".to_vec())),
            400,
            "malformed_body",
            None,
        ),
        (
            "unknown field",
            u("/v1/jobs/claim"),
            Some(WORKER),
            json_body(json!({"worker_id": me, "wait": 1})),
            422,
            "unknown_field",
            Some("wait"),
        ),
        (
            "out of range",
            u("/v1/jobs/claim"),
            Some(WORKER),
            json_body(json!({"worker_id": me, "wait_ms": 999_999})),
            422,
            "invalid_value",
            Some("wait_ms"),
        ),
        (
            "wrong type",
            u("/v1/workers/register"),
            Some(WORKER),
            json_body(json!({"name": "x", "cores": "many", "backend": "cpu", "version": "1"})),
            422,
            "invalid_value",
            Some("cores"),
        ),
        (
            "oversized body",
            u("/v1/jobs/claim"),
            Some(WORKER),
            Some(("application/json", big.clone())),
            413,
            "payload_too_large",
            None,
        ),
        (
            "oversized study",
            u("/v1/studies"),
            Some(USER),
            Some(("application/toml", big)),
            413,
            "payload_too_large",
            None,
        ),
        (
            "no token",
            u("/v1/studies"),
            None,
            None,
            401,
            "unauthorized",
            None,
        ),
        (
            "wrong token",
            u("/v1/studies"),
            Some("not-a-token-at-all-0000"),
            None,
            401,
            "unauthorized",
            None,
        ),
        (
            "claim with a user token",
            u("/v1/jobs/claim"),
            Some(USER),
            json_body(json!({"worker_id": me})),
            403,
            "forbidden",
            None,
        ),
        (
            "submit with a worker token",
            u("/v1/studies"),
            Some(WORKER),
            Some(("application/toml", TINY.as_bytes().to_vec())),
            403,
            "forbidden",
            None,
        ),
        (
            "completion for a job leased to someone else",
            u(&format!("/v1/jobs/{job_id}/complete")),
            Some(WORKER),
            json_body(complete.clone()),
            409,
            "lease_lost",
            None,
        ),
        (
            "heartbeat for a job leased to someone else",
            u(&format!("/v1/jobs/{job_id}/heartbeat")),
            Some(WORKER),
            json_body(json!({"worker_id": other["worker_id"], "attempt": 1, "lease_token": tok})),
            409,
            "lease_lost",
            None,
        ),
        (
            "failure for a job leased to someone else",
            u(&format!("/v1/jobs/{job_id}/fail")),
            Some(WORKER),
            json_body(
                json!({"worker_id": other["worker_id"], "attempt": 1, "lease_token": tok, "reason": "x", "retry": false}),
            ),
            409,
            "lease_lost",
            None,
        ),
        (
            "a hand-back that does not go back to the queue",
            u(&format!("/v1/jobs/{job_id}/fail")),
            Some(WORKER),
            json_body(
                json!({"worker_id": me, "attempt": 1, "lease_token": tok, "reason": "x", "retry": false, "hand_back": true}),
            ),
            422,
            "invalid_value",
            Some("hand_back"),
        ),
        (
            "the right worker with a stale attempt",
            u(&format!("/v1/jobs/{job_id}/fail")),
            Some(WORKER),
            json_body(
                json!({"worker_id": me, "attempt": 2, "lease_token": tok, "reason": "x", "retry": false}),
            ),
            409,
            "lease_lost",
            None,
        ),
        (
            "the holder's worker id and attempt with a forged lease token: heartbeat",
            u(&format!("/v1/jobs/{job_id}/heartbeat")),
            Some(WORKER),
            json_body(json!({"worker_id": me, "attempt": 1, "lease_token": forged})),
            409,
            "lease_lost",
            None,
        ),
        (
            "the holder's worker id and attempt with a forged lease token: failure",
            u(&format!("/v1/jobs/{job_id}/fail")),
            Some(WORKER),
            json_body(
                json!({"worker_id": me, "attempt": 1, "lease_token": forged, "reason": "x", "retry": false}),
            ),
            409,
            "lease_lost",
            None,
        ),
        (
            "the holder's worker id and attempt with a forged lease token: completion",
            u(&format!("/v1/jobs/{job_id}/complete")),
            Some(WORKER),
            json_body({
                let mut c = complete.clone();
                c["worker_id"] = json!(me);
                c["lease_token"] = json!(forged);
                c
            }),
            409,
            "lease_lost",
            None,
        ),
        (
            "a lease token that is not one",
            u(&format!("/v1/jobs/{job_id}/heartbeat")),
            Some(WORKER),
            json_body(json!({"worker_id": me, "attempt": 1, "lease_token": "ABC"})),
            422,
            "invalid_value",
            Some("lease_token"),
        ),
        (
            "an unknown job",
            u("/v1/jobs/999999/heartbeat"),
            Some(WORKER),
            json_body(json!({"worker_id": me, "attempt": 1, "lease_token": tok})),
            404,
            "not_found",
            None,
        ),
        (
            "an unknown worker",
            u("/v1/jobs/claim"),
            Some(WORKER),
            json_body(json!({"worker_id": 999_999})),
            404,
            "unknown_worker",
            None,
        ),
        (
            "a bad result from the lease holder",
            u(&format!("/v1/jobs/{job_id}/complete")),
            Some(WORKER),
            from_me(json!({"mean_return": 1.0}), seed, "not base64!"),
            422,
            "invalid_value",
            Some("policy"),
        ),
        (
            "a policy that is not a policy",
            u(&format!("/v1/jobs/{job_id}/complete")),
            Some(WORKER),
            from_me(json!({"mean_return": 1.0}), seed, "AAAA"),
            422,
            "invalid_value",
            Some("policy"),
        ),
        (
            "a policy seed the job does not train",
            u(&format!("/v1/jobs/{job_id}/complete")),
            Some(WORKER),
            from_me(json!({"mean_return": 1.0}), seed.wrapping_add(1), "AAAA"),
            422,
            "invalid_value",
            Some("policy_seed"),
        ),
        (
            "an objective the job did not ask for",
            u(&format!("/v1/jobs/{job_id}/complete")),
            Some(WORKER),
            from_me(json!({"mean_return": 1.0, "speed": 2.0}), seed, "AAAA"),
            422,
            "invalid_value",
            Some("objectives.speed"),
        ),
        (
            "policy of a candidate that does not exist",
            u("/v1/candidates/999999/policy"),
            Some(USER),
            None,
            404,
            "not_found",
            None,
        ),
        (
            "an unknown study",
            u("/v1/studies/999999"),
            Some(USER),
            None,
            404,
            "not_found",
            None,
        ),
        (
            "an id that is not a number",
            u("/v1/studies/abc"),
            Some(USER),
            None,
            422,
            "invalid_value",
            Some("id"),
        ),
        (
            "a study key that breaks a rule",
            u("/v1/studies"),
            Some(USER),
            Some((
                "application/toml",
                TINY.replace("population = 6", "population = 1").into_bytes(),
            )),
            422,
            "invalid_value",
            Some("search.population"),
        ),
        (
            "an unknown study key",
            u("/v1/studies"),
            Some(USER),
            Some((
                "application/toml",
                TINY.replace("seed = 21", "seed = 21\nelitism = 3").into_bytes(),
            )),
            422,
            "unknown_field",
            Some("search.elitism"),
        ),
        (
            "an unknown study key in JSON",
            u("/v1/studies"),
            Some(USER),
            json_body(json!({"name": "j", "searchh": {}})),
            422,
            "unknown_field",
            Some("searchh"),
        ),
        (
            "a study that is not TOML",
            u("/v1/studies"),
            Some(USER),
            Some(("application/toml", b"name = [".to_vec())),
            400,
            "malformed_body",
            None,
        ),
        (
            "a study as XML",
            u("/v1/studies"),
            Some(USER),
            Some(("application/xml", b"<study/>".to_vec())),
            415,
            "unsupported_media_type",
            None,
        ),
        (
            "a claim that is not JSON",
            u("/v1/jobs/claim"),
            Some(WORKER),
            Some(("text/plain", b"worker_id=1".to_vec())),
            415,
            "unsupported_media_type",
            None,
        ),
        (
            "an unknown route",
            u("/v1/nothing"),
            Some(USER),
            None,
            404,
            "not_found",
            None,
        ),
        (
            "a wrong method",
            u("/v1/jobs/claim"),
            Some(WORKER),
            None,
            405,
            "method_not_allowed",
            None,
        ),
        (
            "a bad query",
            u(&format!("/v1/studies/{id}/candidates?generation=x")),
            Some(USER),
            None,
            422,
            "invalid_value",
            Some("generation"),
        ),
        (
            "a page of no candidates",
            u(&format!("/v1/studies/{id}/candidates?limit=0")),
            Some(USER),
            None,
            422,
            "invalid_value",
            Some("limit"),
        ),
        (
            "a limit that is not a number",
            u("/v1/studies?limit=many"),
            Some(USER),
            None,
            422,
            "invalid_value",
            Some("limit"),
        ),
        (
            "a page past the largest",
            u("/v1/studies?limit=10001"),
            Some(USER),
            None,
            422,
            "invalid_value",
            Some("limit"),
        ),
        (
            "a made-up cursor",
            u(&format!("/v1/studies/{id}/candidates?cursor=abc")),
            Some(USER),
            None,
            422,
            "invalid_value",
            Some("cursor"),
        ),
        (
            "a table key without the version prefix",
            u("/v1/rotor-tables/abc"),
            Some(WORKER),
            None,
            422,
            "invalid_value",
            Some("key"),
        ),
        (
            "a table no job needs",
            u("/v1/rotor-tables/rt1-0000000000000000000000000000000000000000000000000000000000000000"),
            Some(WORKER),
            Some(("application/octet-stream", b"junk".to_vec())),
            422,
            "invalid_value",
            Some("key"),
        ),
        (
            "a table nobody stored",
            u("/v1/rotor-tables/rt1-0000000000000000000000000000000000000000000000000000000000000000"),
            Some(WORKER),
            None,
            404,
            "not_found",
            None,
        ),
    ];
    for (what, url, token, body, want_status, want_code, want_field) in cases {
        let method = if what == "a wrong method" || what == "a table nobody stored" || body.is_none() {
            if what == "a wrong method" { "DELETE" } else { "GET" }
        } else if url.contains("rotor-tables") {
            "PUT"
        } else {
            "POST"
        };
        let (status, v) = server.call(method, &url, token, body).await;
        assert_eq!(status, want_status, "{what}: {v}");
        assert_eq!(v["error"]["code"], want_code, "{what}: {v}");
        assert!(
            v["error"]["message"].as_str().is_some_and(|m| !m.is_empty()),
            "{what}: {v}"
        );
        if let Some(f) = want_field {
            assert_eq!(v["error"]["field"], f, "{what}: {v}");
        }
    }
    assert_eq!(snapshot().await, before, "a refused request changed the database");
    // A cancelled study cannot be cancelled into another state, and its lease is gone.
    let (status, v) = server
        .post_json(&format!("/v1/studies/{id}/cancel"), USER, &json!({}))
        .await;
    assert_eq!((status, v["status"].as_str()), (200, Some("cancelled")), "{v}");
    let (status, v) = server
        .post_json(
            &format!("/v1/jobs/{job_id}/heartbeat"),
            WORKER,
            &json!({"worker_id": me, "attempt": 1, "lease_token": tok}),
        )
        .await;
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (409, Some("lease_lost")),
        "{v}"
    );
}

/// A completion sent again after the first was stored (its answer lost on the way) is answered
/// 200 with the same objectives and counted once; a hand-back requeues its job without
/// counting the attempt.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_retried_completion_is_answered_again_and_a_hand_back_is_free() {
    use base64::Engine as _;
    let server = App::new(64 << 20).await;
    let id = server.submit(TINY).await;
    let (status, reg) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "w-retry", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
        )
        .await;
    assert_eq!(status, 200, "{reg}");
    let me = reg["worker_id"].as_i64().unwrap();
    let claim = || async {
        let (status, job) = server
            .post_json(
                "/v1/jobs/claim",
                WORKER,
                &json!({"worker_id": me, "wait_ms": 5000}),
            )
            .await;
        assert_eq!(status, 200, "{job}");
        job
    };
    let job = claim().await;
    let job_id = job["job_id"].as_i64().unwrap();
    // Train the job's spec for real: the server checks the policy it gets.
    let spec: flyby_codesign::CandidateSpec = serde_json::from_value(job["spec"].clone()).unwrap();
    let r = tokio::task::spawn_blocking(move || {
        struct Quiet;
        impl flyby_codesign::CandidateHooks for Quiet {}
        flyby_codesign::train_candidate(&spec, None, &flyby_sim::TableCache::default(), &mut Quiet).unwrap()
    })
    .await
    .unwrap();
    let metrics: Vec<Value> = r
        .metrics
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let body = json!({
        "worker_id": me, "attempt": job["attempt"], "lease_token": job["lease_token"], "objectives": r.objectives,
        "objective_stderr": r.objective_stderr, "seeds": r.seeds, "policy_seed": r.policy_seed,
        "wall_s": r.wall_s, "metrics": metrics,
        "policy": base64::engine::general_purpose::STANDARD.encode(r.policy.to_bytes().unwrap()),
    });
    let completions = || async {
        let text = server.text("/metrics").await;
        text.lines()
            .find_map(|l| l.strip_prefix("flyby_completions_total "))
            .map(|n| n.trim().parse::<u64>().unwrap())
            .unwrap_or_else(|| panic!("no completions counter:\n{text}"))
    };
    assert_eq!(completions().await, 0);
    let path = format!("/v1/jobs/{job_id}/complete");
    let (status, first) = server.post_json(&path, WORKER, &body).await;
    assert_eq!(status, 200, "{first}");
    let stored = server.get(&format!("/v1/studies/{id}/candidates")).await;
    assert_eq!(completions().await, 1);
    let (status, again) = server.post_json(&path, WORKER, &body).await;
    assert_eq!(status, 200, "{again}");
    assert_eq!(again, first);
    assert_eq!(completions().await, 1, "a retried completion is counted once");
    assert_eq!(server.get(&format!("/v1/studies/{id}/candidates")).await, stored);
    let cand = stored["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["job_id"] == job_id)
        .unwrap();
    assert_eq!(
        (&cand["status"], &cand["attempt"], &cand["charged_attempts"]),
        (&json!("evaluated"), &json!(1), &json!(0)),
        "{cand}"
    );
    // The result records who produced it.
    assert_eq!(
        (&cand["completed_by"], &cand["worker_version"]),
        (&json!("w-retry"), &json!("0.1.0")),
        "{cand}"
    );
    // Another worker's copy of that result is still refused.
    let (_, other) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "w-other", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
        )
        .await;
    let mut theirs = body.clone();
    theirs["worker_id"] = other["worker_id"].clone();
    let (status, v) = server.post_json(&path, WORKER, &theirs).await;
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (409, Some("lease_lost")),
        "{v}"
    );

    // A hand-back: back to the queue, not counted.
    let next = claim().await;
    let next_id = next["job_id"].as_i64().unwrap();
    let (status, v) = server
        .post_json(
            &format!("/v1/jobs/{next_id}/fail"),
            WORKER,
            &json!({"worker_id": me, "attempt": next["attempt"], "lease_token": next["lease_token"],
                "reason": "interrupted: the worker is stopping",
                "retry": true, "hand_back": true}),
        )
        .await;
    assert_eq!((status, &v["requeued"]), (200, &json!(true)), "{v}");
    let list = server.get(&format!("/v1/studies/{id}/candidates")).await;
    let c = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["job_id"] == next_id)
        .unwrap();
    assert_eq!(
        (
            &c["job_state"],
            &c["attempt"],
            &c["charged_attempts"],
            &c["lease_owner"]
        ),
        (&json!("queued"), &json!(1), &json!(0), &Value::Null),
        "{c}"
    );
}

/// The OpenAPI document and the router are one table: every documented operation is served
/// (never "no such route" / "method not allowed"), undocumented ones are not, and the error
/// codes listed are exactly the stable ones.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_lists_exactly_what_the_server_serves() {
    let server = App::new(64 << 20).await;
    let (status, doc) = server.call("GET", "/openapi.json", None, None).await;
    assert_eq!(status, 200);
    let paths = doc["paths"].as_object().unwrap();
    let mut ops = 0;
    for (path, item) in paths {
        for method in ["get", "post", "put", "delete"] {
            let url = path.replace("{id}", "1").replace("{key}", "k");
            let (status, v) = server.call(&method.to_uppercase(), &url, None, None).await;
            let documented = item.get(method).is_some();
            if documented {
                ops += 1;
                let secured = item[method]["security"].as_array().is_some_and(|s| !s.is_empty());
                if secured {
                    assert_eq!(
                        (status, v["error"]["code"].as_str()),
                        (401, Some("unauthorized")),
                        "{method} {path}"
                    );
                } else {
                    assert!(status < 400, "{method} {path}: {status} {v}");
                }
            } else {
                assert_eq!(status, 405, "{method} {path} is served but not documented: {v}");
            }
        }
    }
    assert!(ops >= 18, "only {ops} operations documented");
    let codes: Vec<&str> = doc["components"]["schemas"]["ErrorCode"]["enum"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    let ours: Vec<&str> = flyby_api::ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
    assert_eq!(codes, ours);
    // Request bodies refuse unknown fields, as the server does.
    for name in [
        "ClaimRequest",
        "CompleteRequest",
        "FailRequest",
        "HeartbeatRequest",
        "RegisterRequest",
    ] {
        assert_eq!(
            doc["components"]["schemas"][name]["additionalProperties"], false,
            "{name}: {}",
            doc["components"]["schemas"][name]
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lists_come_in_pages_that_join_into_the_whole_list() {
    let server = App::new(65536).await;
    let id = server.submit(TINY).await;
    server.submit(TINY).await;
    server.submit(TINY).await;
    // A study's generations page too (a new study has generation 0 only).
    let gens = format!("/v1/studies/{id}/generations");
    let first = server.get(&format!("{gens}?limit=1")).await;
    assert_eq!(first["generations"].as_array().unwrap().len(), 1, "{first}");
    assert!(first.get("next_cursor").is_none(), "{first}");
    let after = server.get(&format!("{gens}?cursor=0")).await;
    assert_eq!(after["generations"], json!([]), "{after}");
    let (status, v) = server
        .call("GET", &format!("{gens}?limit=0"), Some(USER), None)
        .await;
    assert_eq!(
        (status, v["error"]["field"].as_str()),
        (422, Some("limit")),
        "{v}"
    );
    for (path, key) in [
        (format!("/v1/studies/{id}/candidates"), "candidates"),
        ("/v1/studies".to_string(), "studies"),
    ] {
        let whole = server.get(&path).await;
        assert!(whole.get("next_cursor").is_none(), "{whole}");
        let whole = whole[key].as_array().unwrap().clone();
        assert!(whole.len() >= 3, "{path}: {}", whole.len());
        let mut joined: Vec<Value> = Vec::new();
        let mut cursor: Option<String> = None;
        let mut pages = 0;
        loop {
            let sep = if path.contains('?') { '&' } else { '?' };
            let url = match &cursor {
                Some(c) => format!("{path}{sep}limit=2&cursor={c}"),
                None => format!("{path}{sep}limit=2"),
            };
            let page = server.get(&url).await;
            let items = page[key].as_array().unwrap();
            assert!(items.len() <= 2, "{url}: {page}");
            joined.extend(items.iter().cloned());
            pages += 1;
            match page.get("next_cursor").and_then(Value::as_str) {
                Some(c) => {
                    assert_eq!(items.len(), 2, "a page before the last is full: {page}");
                    cursor = Some(c.to_string());
                }
                None => break,
            }
            assert!(pages <= whole.len(), "the pages never end");
        }
        assert_eq!(joined, whole, "{path}");
        assert_eq!(pages, whole.len().div_ceil(2), "{path}");
    }
}

/// Studies belong to the user token that submitted them: a named user lists, reads, cancels
/// and downloads only its own (another's answers 404, as a study that does not exist); the
/// admin (an unnamed token) sees every one. A worker that registers a name already registered
/// gets that worker's id, yet cannot touch its lease without the claim's token; an objective
/// outside what it can physically be is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn studies_have_owners_leases_their_token_and_objectives_their_range() {
    let server = App::new(64 << 20).await;
    let with_success = TINY.replace("name = \"mean_return\"", "name = \"success_rate\"");
    let alices = server.submit_as(ALICE, &with_success).await;
    let bobs = server.submit_as(BOB, TINY).await;
    let list = |token: &'static str| {
        let server = &server;
        async move {
            let (status, v) = server.call("GET", "/v1/studies", Some(token), None).await;
            assert_eq!(status, 200, "{v}");
            v["studies"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| {
                    (
                        s["id"].as_i64().unwrap(),
                        s["owner"].as_str().unwrap().to_string(),
                    )
                })
                .collect::<Vec<_>>()
        }
    };
    assert_eq!(list(ALICE).await, [(alices, "alice".to_string())]);
    assert_eq!(list(BOB).await, [(bobs, "bob".to_string())]);
    assert_eq!(
        list(USER).await,
        [(alices, "alice".to_string()), (bobs, "bob".to_string())]
    );
    for path in [
        format!("/v1/studies/{bobs}"),
        format!("/v1/studies/{bobs}/candidates"),
        format!("/v1/studies/{bobs}/generations"),
        format!("/v1/studies/{bobs}/pareto"),
    ] {
        let (status, v) = server.call("GET", &path, Some(ALICE), None).await;
        assert_eq!(
            (status, v["error"]["code"].as_str()),
            (404, Some("not_found")),
            "{path}: {v}"
        );
    }
    let (status, v) = server
        .post_json(&format!("/v1/studies/{bobs}/cancel"), ALICE, &json!({}))
        .await;
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (404, Some("not_found")),
        "{v}"
    );
    let (status, v) = server
        .call("GET", &format!("/v1/studies/{bobs}"), Some(BOB), None)
        .await;
    assert_eq!(
        (status, v["status"].as_str(), v["owner"].as_str()),
        (200, Some("running"), Some("bob")),
        "{v}"
    );

    // Two holders of the worker secret register the same name: the same id, not the same lease.
    let register = || async {
        let (status, reg) = server
            .post_json(
                "/v1/workers/register",
                WORKER,
                &json!({"name": "gpu-7", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
            )
            .await;
        assert_eq!(status, 200, "{reg}");
        reg["worker_id"].as_i64().unwrap()
    };
    let (me, impostor) = (register().await, register().await);
    assert_eq!(me, impostor);
    let (status, job) = server
        .post_json("/v1/jobs/claim", WORKER, &json!({"worker_id": me}))
        .await;
    assert_eq!(status, 200, "{job}");
    assert_eq!(job["study_id"], alices, "{job}");
    let (job_id, tok) = (job["job_id"].as_i64().unwrap(), job["lease_token"].clone());
    let mut guesses = 0;
    for guess in ["0".repeat(64), "f".repeat(64), {
        let mut t = tok.as_str().unwrap().to_string();
        let last = if t.ends_with('0') { "1" } else { "0" };
        t.replace_range(63..64, last);
        t
    }] {
        let (status, v) = server
            .post_json(
                &format!("/v1/jobs/{job_id}/heartbeat"),
                WORKER,
                &json!({"worker_id": impostor, "attempt": job["attempt"], "lease_token": guess}),
            )
            .await;
        assert_eq!(
            (status, v["error"]["code"].as_str()),
            (409, Some("lease_lost")),
            "{v}"
        );
        guesses += 1;
    }
    assert_eq!(guesses, 3);
    let (status, v) = server
        .post_json(
            &format!("/v1/jobs/{job_id}/heartbeat"),
            WORKER,
            &json!({"worker_id": me, "attempt": job["attempt"], "lease_token": tok}),
        )
        .await;
    assert_eq!(status, 200, "{v}");

    // success_rate is a fraction: 5 (or below 0) is not a measurement, and nothing is stored.
    let before = server.get(&format!("/v1/studies/{alices}/candidates")).await;
    let seed = job["spec"]["seeds"][0].clone();
    for bad in [5.0, -0.25] {
        let (status, v) = server
            .post_json(
                &format!("/v1/jobs/{job_id}/complete"),
                WORKER,
                &json!({"worker_id": me, "attempt": job["attempt"], "lease_token": tok,
                    "objectives": {"success_rate": bad}, "seeds": [{"eval": {"success_rate": 1.0}}],
                    "policy_seed": seed, "wall_s": 1.0, "metrics": [], "policy": "AAAA"}),
            )
            .await;
        assert_eq!(
            (status, v["error"]["code"].as_str(), v["error"]["field"].as_str()),
            (422, Some("invalid_value"), Some("objectives.success_rate")),
            "{v}"
        );
        assert!(
            v["error"]["message"].as_str().unwrap().contains("in [0, 1]"),
            "{v}"
        );
    }
    assert_eq!(
        server.get(&format!("/v1/studies/{alices}/candidates")).await,
        before
    );

    // A candidate's policy is its study owner's (and the admin's) to download.
    let cand = job["candidate_id"].as_i64().unwrap();
    let (status, v) = server
        .call("GET", &format!("/v1/candidates/{cand}/policy"), Some(BOB), None)
        .await;
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (404, Some("not_found")),
        "{v}"
    );
}

/// A rotor table upload is kept only when a queued job needs its key and its numbers are the
/// rotor's own: a table with doubled thrust (in the unhashed JSON form anyone can write) is
/// refused naming a node and the BEM value, a table for another key too; the real one is
/// stored once and served back byte for byte.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_rotor_table_is_refused_and_the_real_one_kept() {
    let server = App::new(64 << 20).await;
    server.submit(TINY).await;
    let (_, reg) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "w-tables", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
        )
        .await;
    let (status, job) = server
        .post_json("/v1/jobs/claim", WORKER, &json!({"worker_id": reg["worker_id"]}))
        .await;
    assert_eq!(status, 200, "{job}");
    let spec: flyby_codesign::CandidateSpec = serde_json::from_value(job["spec"].clone()).unwrap();
    let key = spec.vehicle.rotor_table_key().unwrap();
    let (real, forged) = tokio::task::spawn_blocking(move || {
        let cache = flyby_sim::TableCache::default();
        let vehicle = spec.vehicle(&cache).unwrap();
        let t = vehicle.table();
        let vs = t.spec().v_nodes().unwrap();
        let n_w = t.spec().omega_cells + 1;
        let (mut thrust, mut torque) = (Vec::new(), Vec::new());
        for i in 0..vs.len() {
            for j in 0..n_w {
                let [th, q] = t.node(i, j).unwrap();
                thrust.push(2.0 * th);
                torque.push(q);
            }
        }
        let forged = json!({
            "format": flyby_rotor::TABLE_FORMAT, "version": 1,
            "geometry_hash": t.geometry_hash(), "spec": t.spec(),
            "thrust_n": thrust, "torque_nm": torque,
        });
        (vehicle.table_bytes(), serde_json::to_vec(&forged).unwrap())
    })
    .await
    .unwrap();
    let path = format!("/v1/rotor-tables/{key}");
    let put = |bytes: Vec<u8>, path: String| {
        let server = &server;
        async move {
            server
                .call(
                    "PUT",
                    &path,
                    Some(WORKER),
                    Some(("application/octet-stream", bytes)),
                )
                .await
        }
    };
    let (status, v) = put(forged, path.clone()).await;
    assert_eq!(
        (status, v["error"]["code"].as_str(), v["error"]["field"].as_str()),
        (422, Some("invalid_value"), Some("body")),
        "{v}"
    );
    let msg = v["error"]["message"].as_str().unwrap();
    assert!(msg.contains("thrust") && msg.contains("BEM solve"), "{msg}");
    let (status, v) = server.call("GET", &path, Some(WORKER), None).await;
    assert_eq!(status, 404, "a refused table was stored: {v}");
    // the real table under a key no job needs: refused on the key
    let other = format!("/v1/rotor-tables/rt1-{}", "ab".repeat(32));
    let (status, v) = put(real.clone(), other).await;
    assert_eq!((status, v["error"]["field"].as_str()), (422, Some("key")), "{v}");
    let (status, v) = put(real.clone(), path.clone()).await;
    assert_eq!((status, &v["stored"]), (200, &json!(true)), "{v}");
    let (status, v) = put(real.clone(), path.clone()).await;
    assert_eq!((status, &v["stored"]), (200, &json!(false)), "{v}");
    let resp = server
        .router
        .clone()
        .oneshot(
            axum::http::Request::builder()
                .uri(&path)
                .header("authorization", format!("Bearer {WORKER}"))
                .body(axum::body::Body::empty())
                .unwrap(),
        )
        .await
        .unwrap();
    assert_eq!(resp.status(), 200);
    let back = axum::body::to_bytes(resp.into_body(), usize::MAX).await.unwrap();
    assert_eq!(back.as_ref(), real.as_slice());
}

/// The document and the router together: every operation is probed with what a client gets
/// wrong (no token, another role's token, an id of -5 and one that does not exist, a body
/// that does not parse, one of another type, one past the size limit), and every status
/// the server answers must be documented for that operation, with the error body. Path ids
/// are documented with their rule (an integer >= 1).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_status_an_operation_answers_is_documented_with_its_rules() {
    /// What is wrong, the URL, the token and the body of one probe.
    type Probe<'a> = (&'a str, String, Option<&'a str>, Option<(&'a str, Vec<u8>)>);
    let server = App::new(4096).await;
    server.submit(TINY).await;
    let (_, doc) = server.call("GET", "/openapi.json", None, None).await;
    let mut probes = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        for method in ["get", "post", "put", "delete"] {
            let Some(op) = item.get(method) else { continue };
            let responses = op["responses"].as_object().unwrap();
            let roles: Vec<&str> = op["security"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|r| r.as_object())
                .flat_map(|r| r.keys().map(String::as_str))
                .collect();
            let (own, other) = match roles.first() {
                Some(&"worker") => (Some(WORKER), Some(USER)),
                Some(_) => (Some(USER), Some(WORKER)),
                None => (None, None),
            };
            for p in op["parameters"].as_array().into_iter().flatten() {
                if p["name"] == "id" {
                    assert_eq!(p["schema"]["minimum"], 1, "{method} {path}: {p}");
                }
            }
            let json = |b: &[u8]| Some(("application/json", b.to_vec()));
            let mut cases: Vec<Probe> = vec![(
                "no token",
                path.replace("{id}", "1").replace("{key}", "k"),
                None,
                None,
            )];
            if other.is_some() {
                cases.push(("another role", path.replace("{id}", "1"), other, None));
            }
            if path.contains("{id}") {
                cases.push(("id -5", path.replace("{id}", "-5"), own, json(b"{}")));
                cases.push(("no such id", path.replace("{id}", "999999"), own, json(b"{}")));
            }
            if path.contains("{key}") {
                cases.push(("a bad key", path.replace("{key}", "nope"), own, None));
            }
            if op.get("requestBody").is_some() {
                let at = path
                    .replace("{id}", "1")
                    .replace("{key}", &format!("rt1-{}", "0".repeat(64)));
                cases.push(("a body that does not parse", at.clone(), own, json(b"{\"x\": ")));
                cases.push((
                    "a body of another type",
                    at.clone(),
                    own,
                    Some(("text/plain", b"x".to_vec())),
                ));
                cases.push(("a body past the limit", at, own, json(&vec![b' '; 8192])));
            }
            for (what, url, token, body) in cases {
                let (status, v) = server.call(&method.to_uppercase(), &url, token, body).await;
                probes += 1;
                let documented = &responses.get(&status.to_string());
                assert!(
                    documented.is_some(),
                    "{method} {path}, {what}: answered {status} {v}, documented {:?}",
                    responses.keys().collect::<Vec<_>>()
                );
                if status >= 400 {
                    let schema = &documented.unwrap()["content"]["application/json"]["schema"];
                    assert_eq!(
                        schema["$ref"], "#/components/schemas/ErrorBody",
                        "{method} {path} {status}: {schema}"
                    );
                    assert!(v["error"]["code"].is_string(), "{method} {path}, {what}: {v}");
                }
                if what == "id -5" {
                    assert_eq!(
                        status, 422,
                        "{method} {path}: an id below 1 is refused by its rule: {v}"
                    );
                }
            }
        }
    }
    assert!(probes > 60, "{probes} probes");
    // The rules the request schemas state are the server's own limits.
    let schema = |name: &str, field: &str| doc["components"]["schemas"][name]["properties"][field].clone();
    let n = |v: Value, key: &str| v[key].as_u64().unwrap_or_else(|| panic!("{key} of {v}"));
    assert_eq!(
        n(schema("RegisterRequest", "name"), "maxLength"),
        flyby_api::MAX_NAME_CHARS as u64
    );
    assert_eq!(n(schema("RegisterRequest", "name"), "minLength"), 1);
    assert_eq!(n(schema("RegisterRequest", "cores"), "maximum"), 65_536);
    assert_eq!(
        n(schema("ClaimRequest", "wait_ms"), "maximum"),
        flyby_api::MAX_CLAIM_WAIT_MS
    );
    assert_eq!(
        n(schema("FailRequest", "reason"), "maxLength"),
        flyby_api::MAX_REASON_CHARS as u64
    );
    assert_eq!(
        n(schema("CompleteRequest", "seeds"), "maxItems"),
        flyby_api::MAX_SEEDS as u64
    );
    assert_eq!(
        n(schema("CompleteRequest", "metrics"), "maxItems"),
        flyby_api::MAX_METRIC_LINES as u64
    );
    for name in [
        "ClaimRequest",
        "HeartbeatRequest",
        "CompleteRequest",
        "FailRequest",
    ] {
        assert_eq!(n(schema(name, "worker_id"), "minimum"), 1, "{name}");
    }
    for name in ["HeartbeatRequest", "CompleteRequest", "FailRequest"] {
        assert_eq!(n(schema(name, "attempt"), "minimum"), 1, "{name}");
        let t = schema(name, "lease_token");
        assert_eq!(
            n(t.clone(), "maxLength"),
            flyby_api::LEASE_TOKEN_LEN as u64,
            "{name}"
        );
        assert_eq!(t["pattern"], "^[0-9a-f]{64}$", "{name}");
    }
    // and a body that breaks one is refused by the server with that field
    let (status, v) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "a b", "cores": 1, "backend": "cpu", "version": "1"}),
        )
        .await;
    assert_eq!((status, v["error"]["field"].as_str()), (422, Some("name")), "{v}");
}

/// A job's starting policy is a worker's to read, and only a job that inherits one has it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_trained_from_scratch_has_no_starting_policy() {
    let server = App::new(64 << 20).await;
    server.submit(TINY).await;
    let (_, reg) = server
        .post_json(
            "/v1/workers/register",
            WORKER,
            &json!({"name": "w-start", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
        )
        .await;
    let (status, job) = server
        .post_json("/v1/jobs/claim", WORKER, &json!({"worker_id": reg["worker_id"]}))
        .await;
    assert_eq!(status, 200, "{job}");
    assert!(
        job["spec"]["inherit"].is_null(),
        "generation 0 trains from scratch: {job}"
    );
    let path = format!("/v1/jobs/{}/starting-policy", job["job_id"]);
    let (status, v) = server.call("GET", &path, Some(WORKER), None).await;
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (404, Some("not_found")),
        "{v}"
    );
    assert!(
        v["error"]["message"].as_str().unwrap().contains("from scratch"),
        "{v}"
    );
    // A user token cannot read it; an unknown job is not found.
    let (status, _) = server.call("GET", &path, Some(USER), None).await;
    assert_eq!(status, 403);
    let (status, v) = server
        .call("GET", "/v1/jobs/99999/starting-policy", Some(WORKER), None)
        .await;
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (404, Some("not_found")),
        "{v}"
    );
}
