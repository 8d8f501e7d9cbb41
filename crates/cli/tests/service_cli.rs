//! The distributed service as it is deployed: `flyby serve` and `flyby worker` as real
//! processes on loopback (127.0.0.1, free ports), the CLI and a raw HTTP client against them.
//!
//! - one server and three workers give the same candidates, objectives and front as
//!   `flyby study run` (the trainer is deterministic per seed), each candidate with exactly one
//!   accepted result;
//! - a worker SIGKILLed mid-job loses its lease to another worker, and the result it would send
//!   afterwards with its old attempt number is refused with 409 and changes nothing;
//! - a server SIGKILLed mid-study and started again completes the study, with the same front;
//! - a result finished while the server was down is accepted when it comes back, at attempt 1
//!   (the boot grants live leases a lease period; the heartbeat runs during delivery);
//! - a busy worker SIGTERMed hands its job back, not counted against the job's attempts;
//! - a backup taken while a study is served checks clean, and a fresh server on the copy
//!   completes the study with the local runner's front; a second server or a local resume on
//!   a served file is refused, naming the holder;
//! - workers and the server stop cleanly on SIGTERM;
//! - 2,000 idle connections from one address leave the service to everyone else (the
//!   per-address cap answers 503 past it; health answers within 1 s; a worker delivers), and a
//!   connection without a complete request head is closed at the header-read timeout;
//! - a metrics token guards `/metrics`; `/livez` and `/readyz` need no token.
//!
//! The API's edge cases (bad input, auth, the OpenAPI table) are tested in process in
//! crates/server/tests/api.rs.
//!
//! Every wait is bounded; every process is killed when its handle drops.

mod common;

use std::path::Path;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::{
    Proc, Server, TinyStudy, USER, WORKER, flyby_as_user, front_key, heavy, http, ok_json, start_worker,
    wait_for,
};
use serde_json::{Value, json};

/// The tiny study of these tests: 6 candidates a generation, narrower genes; children start
/// from their nearer parent's policy, and each generation races (half the budget, then the
/// better half trains on), so every test here also checks a race through the server.
fn tiny() -> TinyStudy {
    TinyStudy {
        population: 6,
        arm_length_m: (0.22, 0.32),
        battery: Some((0, 2)),
        inherit: Some("parent"),
        racing: Some("{ rungs = [0.5], keep = 0.5 }"),
        ..TinyStudy::new("tiny-service")
    }
}

fn flyby(dir: &Path, args: &[&str]) -> std::process::Output {
    flyby_as_user(dir, args)
}

/// The local runner's answer for the tiny study, computed once: `(pareto export JSON, candidates by
/// evo id -> (genome, status, objectives))`.
fn local_reference() -> &'static (Value, Vec<String>) {
    static REF: OnceLock<(Value, Vec<String>)> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        tiny().write(d, "tiny.toml");
        let done = ok_json(&flyby(
            d,
            &["study", "run", "tiny.toml", "--db", "local.db", "--json"],
        ));
        assert_eq!(done["status"], "completed");
        let front = ok_json(&flyby(
            d,
            &["pareto", "export", "1", "--db", "local.db", "--format", "json"],
        ));
        let rt = tokio::runtime::Runtime::new().unwrap();
        let rows = rt.block_on(async {
            let store = flyby_store::Store::open(&d.join("local.db")).await.unwrap();
            store.candidates(1, None).await.unwrap()
        });
        // The same key as `candidate_keys` makes from the API's candidate list.
        let cands = rows
            .iter()
            .map(|r| {
                let genome: Value = serde_json::from_str(&r.genome_json).unwrap();
                let objectives = match &r.objectives_json {
                    Some(t) => serde_json::to_string(&serde_json::from_str::<Value>(t).unwrap()).unwrap(),
                    None => "-".to_string(),
                };
                format!(
                    "{} {} {} {objectives} from {:?} {:?} at {:?} rung {:?}",
                    r.evo_id,
                    serde_json::to_string(&genome).unwrap(),
                    r.status,
                    r.inherited_from,
                    r.env_steps,
                    r.fidelity,
                    r.rung.map(u64::from)
                )
            })
            .collect();
        (front, cands)
    })
}

/// What must agree between runs: each candidate's optimizer id, genome, status and objectives.
fn candidate_keys(list: &Value) -> Vec<String> {
    list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let objectives = if c["objectives"].is_null() {
                "-".to_string()
            } else {
                // The store keeps the JSON text as written; re-serialise the same way.
                serde_json::to_string(&c["objectives"]).unwrap()
            };
            format!(
                "{} {} {} {} from {:?} {:?} at {:?} rung {:?}",
                c["evo_id"],
                serde_json::to_string(&c["genome"]).unwrap(),
                c["status"].as_str().unwrap(),
                objectives,
                c["inherited_from"]["candidate"].as_i64(),
                c["env_steps"].as_u64(),
                c["fidelity"].as_f64(),
                c["rung"].as_u64()
            )
        })
        .collect()
}

fn local_candidate_keys() -> Vec<String> {
    local_reference().1.clone()
}

/// Every candidate has a final state; each evaluated one exactly one accepted result (a done
/// job, a policy); no job was claimed more than `max_attempt` times at any rung (a race
/// moving on bumps the attempt once).
fn assert_complete_once(s: &Server, id: i64, max_attempt: u64) -> Value {
    let list = s.get(&format!("/v1/studies/{id}/candidates"));
    for c in list["candidates"].as_array().unwrap() {
        match c["status"].as_str().unwrap() {
            "evaluated" => {
                assert_eq!(c["job_state"], "done", "{c}");
                assert!(c["policy_id"].as_i64().is_some(), "{c}");
                let rung = c["rung"].as_u64().unwrap_or(0);
                assert!(
                    c["attempt"].as_u64().unwrap() <= max_attempt + rung * (max_attempt + 1),
                    "{c}"
                );
            }
            "infeasible" => assert!(c["job_state"].is_null(), "{c}"),
            other => panic!("candidate left {other}: {c}"),
        }
    }
    let mut policies: Vec<i64> = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|c| c["policy_id"].as_i64())
        .collect();
    let n = policies.len();
    policies.sort();
    policies.dedup();
    assert_eq!(policies.len(), n, "two candidates share a policy");
    list
}

#[test]
fn one_server_three_workers_give_the_local_runners_answer() {
    let reference = local_reference();
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    tiny().write(d, "tiny.toml");
    let server = Server::start(d);
    let workers: Vec<Proc> = (0..3)
        .map(|k| start_worker(d, &server.url, &format!("w{k}"), &[], &[]))
        .collect();

    let sub = ok_json(&flyby(
        d,
        &["study", "submit", "tiny.toml", "--server", &server.url, "--json"],
    ));
    let id = sub["id"].as_i64().unwrap();
    assert_eq!(sub, json!({ "id": id }));
    let watched = flyby(
        d,
        &[
            "study",
            "watch",
            &id.to_string(),
            "--server",
            &server.url,
            "--json",
        ],
    );
    let mut logs: Vec<&Proc> = workers.iter().collect();
    logs.push(&server.proc);
    if !watched.status.success() {
        let all: Vec<String> = logs.iter().map(|p| p.log()).collect();
        panic!(
            "watch failed: {}\n{}",
            String::from_utf8_lossy(&watched.stderr),
            all.join("\n---\n")
        );
    }
    let shown = ok_json(&flyby(
        d,
        &[
            "study",
            "show",
            &id.to_string(),
            "--server",
            &server.url,
            "--json",
        ],
    ));
    assert_eq!(shown["status"], "completed");
    assert_eq!(shown["generations_completed"], 2);

    let list = assert_complete_once(&server, id, 1);
    assert_eq!(candidate_keys(&list), local_candidate_keys());
    // Generation 1 trained from its parents' policies, each fetched from the server and
    // checked against the digest bred into its job.
    let inherited = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| !c["inherited_from"].is_null())
        .count();
    assert!(inherited > 0, "no candidate inherited a policy: {list}");
    assert_eq!(shown["inherited"].as_u64(), Some(inherited as u64));
    assert_eq!(shown["inherit"], "parent");
    let steps: u64 = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|c| c["env_steps"].as_u64())
        .sum();
    assert!(steps > 0);
    assert_eq!(shown["env_steps_total"].as_u64(), Some(steps));
    let remote = ok_json(&flyby(
        d,
        &[
            "pareto",
            "export",
            &id.to_string(),
            "--server",
            &server.url,
            "--format",
            "json",
        ],
    ));
    assert_eq!(front_key(&remote), front_key(&reference.0));
    // The work was shared: the server handed jobs to at least two of the three workers.
    let log = server.proc.log();
    let busy = (0..3)
        .filter(|k| {
            log.lines()
                .any(|l| l.contains("job claimed") && l.contains(&format!("worker=w{k}")))
        })
        .count();
    assert!(busy >= 2, "only {busy} of 3 workers got a job:\n{log}");
    // The rotor table was built once and shared through the server (every genome here has
    // quad450's rotor).
    let key = flyby_sim::VehicleSpec::preset("quad450")
        .unwrap()
        .rotor_table_key()
        .unwrap();
    // The key's text is one URL path segment as it is.
    let segment = key.to_string();
    assert!(
        segment.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-'),
        "{segment}"
    );
    let table = http()
        .get(format!("{}/v1/rotor-tables/{segment}", server.url))
        .bearer_auth(WORKER)
        .send()
        .unwrap();
    assert_eq!(table.status(), 200, "no worker stored the rotor table");
    let cache = flyby_sim::TableCache::default();
    cache.insert_bytes(&table.bytes().unwrap()).unwrap();
    assert!(cache.contains(&key));
    // CSV through the server is what the local command writes for the same front.
    let csv = flyby(
        d,
        &[
            "pareto",
            "export",
            &id.to_string(),
            "--server",
            &server.url,
            "--format",
            "csv",
        ],
    );
    assert!(csv.status.success());
    let rows = String::from_utf8(csv.stdout).unwrap();
    assert_eq!(
        rows.lines().count(),
        1 + reference.0["front"].as_array().unwrap().len()
    );
}

#[test]
fn a_killed_worker_loses_its_job_and_its_late_result_is_refused() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let server = Server::start_on(
        d,
        common::free_port(),
        Some("[leases]\nlease_ms = 2000\n"),
        "server.log",
    );
    let id = server.submit(&tiny().toml());
    let mut a = start_worker(d, &server.url, "doomed", &[], &[]);
    // Wait until `doomed` holds a lease, then SIGKILL it mid-job.
    let mut held: Option<Value> = None;
    wait_for(
        "a lease held by the first worker",
        Duration::from_secs(120),
        &[&a, &server.proc],
        || {
            let list = server.get(&format!("/v1/studies/{id}/candidates"));
            held = list["candidates"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["lease_owner"] == "doomed" && c["job_state"] == "leased")
                .cloned();
            held.is_some()
        },
    );
    a.kill();
    let held = held.unwrap();
    let (job, candidate) = (held["job_id"].as_i64().unwrap(), held["id"].as_i64().unwrap());
    assert_eq!(held["attempt"], 1);

    let b = start_worker(d, &server.url, "survivor", &[], &[]);
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&b, &server.proc],
        || server.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = assert_complete_once(&server, id, 2);
    let taken = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["id"] == candidate)
        .unwrap()
        .clone();
    assert_eq!(taken["status"], "evaluated", "{taken}");
    // two claims at rung 0; a candidate kept in the race moves on (+1) and is claimed once more
    let rung = taken["rung"].as_u64().unwrap();
    assert_eq!(taken["attempt"].as_u64(), Some(2 + 2 * rung), "{taken}");
    assert_eq!(taken["completed_by"], "survivor", "{taken}");
    assert!(
        taken["last_error"]
            .as_str()
            .unwrap_or("")
            .contains("expired (owner doomed)"),
        "{taken}"
    );
    // The same (job, candidate, result) with the same name as the first worker would send
    // it, had it only been cut off (its lease token died with it; any token will do, the
    // attempt moved on): 409, nothing changes.
    let (status, reg) = server.post_json(
        "/v1/workers/register",
        WORKER,
        &json!({"name": "doomed", "cores": 1, "backend": "cpu", "version": "0.1.0"}),
    );
    assert_eq!(status, 200, "{reg}");
    let policy = http()
        .get(format!("{}/v1/candidates/{candidate}/policy", server.url))
        .bearer_auth(USER)
        .send()
        .unwrap();
    assert_eq!(policy.status(), 200);
    use base64::Engine;
    let policy = base64::engine::general_purpose::STANDARD.encode(policy.bytes().unwrap());
    let before = server.get(&format!("/v1/studies/{id}/candidates"));
    let late = json!({
        "worker_id": reg["worker_id"], "attempt": 1, "lease_token": "0".repeat(64),
        "objectives": {"mean_return": 1.0e6}, "seeds": [{"seed": 1}], "policy_seed": 1,
        "wall_s": 1.0, "metrics": [], "policy": policy,
    });
    let (status, err) = server.post_json(&format!("/v1/jobs/{job}/complete"), WORKER, &late);
    assert_eq!(status, 409, "{err}");
    assert_eq!(err["error"]["code"], "lease_lost");
    let (status, err) = server.post_json(
        &format!("/v1/jobs/{job}/heartbeat"),
        WORKER,
        &json!({"worker_id": reg["worker_id"], "attempt": 1, "lease_token": "0".repeat(64)}),
    );
    assert_eq!((status, err["error"]["code"].as_str()), (409, Some("lease_lost")));
    assert_eq!(server.get(&format!("/v1/studies/{id}/candidates")), before);
    // The expiry is counted.
    let metrics = http()
        .get(format!("{}/metrics", server.url))
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(
        metrics.contains("flyby_lease_expiries_total{outcome=\"requeued\"} 1"),
        "{metrics}"
    );
    assert!(metrics.contains("flyby_jobs{state=\"done\"}"), "{metrics}");
}

#[test]
fn a_killed_server_started_again_completes_the_study() {
    let reference = local_reference();
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = common::free_port();
    let mut first = Server::start_on(d, port, Some("[leases]\nlease_ms = 5000\n"), "server-1.log");
    let id = first.submit(&tiny().toml());
    let w0 = start_worker(d, &first.url, "w0", &[], &[]);
    let w1 = start_worker(d, &first.url, "w1", &[], &[]);
    wait_for(
        "a first result",
        Duration::from_secs(180),
        &[&w0, &w1, &first.proc],
        || {
            first.get(&format!("/v1/studies/{id}"))["candidates"]["evaluated"]
                .as_u64()
                .unwrap_or(0)
                >= 1
        },
    );
    let at = first.get(&format!("/v1/studies/{id}"));
    first.proc.kill();
    assert_eq!(at["status"], "running", "killed too late: {at}");
    // Down for a while: the workers keep their results and retry.
    std::thread::sleep(Duration::from_millis(1500));
    let second = Server::start_on(d, port, Some("[leases]\nlease_ms = 5000\n"), "server-2.log");
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&w0, &w1, &second.proc],
        || second.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = assert_complete_once(&second, id, 2);
    assert_eq!(candidate_keys(&list), local_candidate_keys());
    let front = second.get(&format!("/v1/studies/{id}/pareto"));
    assert_eq!(front_key(&front), front_key(&reference.0));
}

#[test]
fn a_backup_of_a_served_study_checks_clean_and_a_fresh_server_completes_the_study_from_it() {
    let reference = local_reference();
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let lease = Some("[leases]\nlease_ms = 5000\n");
    let first = Server::start_on(d, common::free_port(), lease, "server-1.log");
    let id = first.submit(&tiny().toml());
    let mut w0 = start_worker(d, &first.url, "w0", &[], &[]);
    wait_for(
        "a first result",
        Duration::from_secs(180),
        &[&w0, &first.proc],
        || {
            first.get(&format!("/v1/studies/{id}"))["candidates"]["evaluated"]
                .as_u64()
                .unwrap_or(0)
                >= 1
        },
    );

    // The served file has one writer: a second server and a local resume are refused, naming
    // the holder, and change nothing.
    let other = format!("127.0.0.1:{}", common::free_port());
    let out = common::command(d, &["serve", "--listen", &other, "--db", "server.db"])
        .env("FLYBY_USER_TOKEN", USER)
        .env("FLYBY_WORKER_TOKEN", WORKER)
        .output()
        .unwrap();
    let err = common::text(&out.stderr);
    assert!(!out.status.success(), "a second server ran: {err}");
    assert!(err.contains("server.db is in use by flyby serve (pid"), "{err}");
    common::fails_with(
        d,
        &["study", "resume", &id.to_string(), "--db", "server.db"],
        &["in use by flyby serve"],
    );

    // A backup while the worker trains and delivers.
    let fresh = tempfile::tempdir().unwrap();
    let copy = fresh.path().join("server.db");
    let copy_arg = copy.to_str().unwrap();
    let b = ok_json(&flyby(
        d,
        &["db", "backup", "--db", "server.db", "--out", copy_arg, "--json"],
    ));
    assert_eq!(b["schema_version"], flyby_store::known_schema_version());
    assert!(b["bytes"].as_u64().unwrap() > 0, "{b}");
    let at = first.get(&format!("/v1/studies/{id}"));
    // An existing file is never overwritten.
    common::fails_with(
        d,
        &["db", "backup", "--db", "server.db", "--out", copy_arg],
        &["exists", "never overwrites"],
    );
    let check = ok_json(&flyby(d, &["db", "check", "--db", copy_arg, "--json"]));
    assert_eq!(check["ok"], true, "{check}");
    assert!(check["policies_checked"].as_i64().unwrap() >= 1, "{check}");

    // The original service goes away; a fresh server on the copy finishes the study with the
    // same front as the local runner (the copy's leases expire free after their boot grace).
    w0.kill();
    drop(first);
    let second = Server::start_on(fresh.path(), common::free_port(), lease, "server-2.log");
    let s = second.get(&format!("/v1/studies/{id}"));
    assert!(s["status"] == "running" || at["status"] == "completed", "{s}");
    let w1 = start_worker(fresh.path(), &second.url, "w1", &[], &[]);
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&w1, &second.proc],
        || second.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = assert_complete_once(&second, id, 2);
    assert_eq!(candidate_keys(&list), local_candidate_keys());
    let front = second.get(&format!("/v1/studies/{id}/pareto"));
    assert_eq!(front_key(&front), front_key(&reference.0));
}

/// The candidates of study `id` as the server lists them.
fn candidates(s: &Server, id: i64) -> Vec<Value> {
    s.get(&format!("/v1/studies/{id}/candidates"))["candidates"]
        .as_array()
        .unwrap()
        .clone()
}

#[test]
fn a_result_finished_while_the_server_was_down_is_accepted_at_attempt_1() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = common::free_port();
    const LEASE_MS: u64 = 2000;
    let config = format!("[leases]\nlease_ms = {LEASE_MS}\n");
    let mut first = Server::start_on(d, port, Some(config.as_str()), "server-1.log");
    // Long enough to train that the server is down before the result is ready.
    let study = TinyStudy {
        population: 4,
        generations: 1,
        steps: 16_384,
        ..tiny()
    };
    let id = first.submit(&study.toml());
    let w = start_worker(d, &first.url, "w", &[], &[]);
    // The job started and its rotor table is built and uploaded: it trains now, from the
    // worker's own table cache (a server killed before the upload would only delay training
    // until it is back).
    wait_for(
        "the worker to train a job",
        Duration::from_secs(120),
        &[&w, &first.proc],
        || {
            let log = w.log();
            log.contains("job started") && log.contains("rotor table uploaded")
        },
    );
    let leased = candidates(&first, id)
        .into_iter()
        .find(|c| c["lease_owner"] == "w")
        .expect("the started job's lease");
    first.proc.kill();
    let killed = Instant::now();
    let cand = leased["id"].as_i64().unwrap();
    assert_eq!(leased["attempt"], 1, "{leased}");
    // Training ends with the server down: the worker keeps the result and retries.
    let sending = format!("sending the result of candidate {cand}");
    wait_for(
        "the result to wait for the server",
        Duration::from_secs(120),
        &[&w],
        || w.log().contains(&sending),
    );
    // Down for three lease periods: by its stored time the lease expired long ago.
    let down = Duration::from_millis(3 * LEASE_MS + 500);
    std::thread::sleep(down.saturating_sub(killed.elapsed()));
    let second = Server::start_on(d, port, Some(config.as_str()), "server-2.log");
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&w, &second.proc],
        || second.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = assert_complete_once(&second, id, 1);
    let c = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["id"] == cand)
        .unwrap();
    let rung = c["rung"].as_u64().unwrap();
    assert_eq!(
        (&c["status"], c["attempt"].as_u64(), &c["charged_attempts"]),
        (&json!("evaluated"), Some(1 + 2 * rung), &json!(0)),
        "{c}"
    );
    // Nothing was trained twice: each rung of each candidate once.
    let log = w.log();
    for c in list["candidates"].as_array().unwrap() {
        let started = format!("job started: candidate {} ", c["id"]);
        let rungs = c["rung"].as_u64().map_or(0, |r| r + 1);
        assert_eq!(log.matches(&started).count() as u64, rungs, "{started}:\n{log}");
    }
    assert!(
        !log.contains("lease lost") && !log.contains("result dropped"),
        "{log}"
    );
    // No lease expired on the second server.
    let server_log = second.proc.log();
    assert!(!server_log.contains("leases expired"), "{server_log}");
    assert!(
        server_log.contains("boot: live leases granted one lease period") && server_log.contains("leases=1"),
        "{server_log}"
    );
    let metrics = http()
        .get(format!("{}/metrics", second.url))
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(
        !metrics
            .lines()
            .any(|l| l.starts_with("flyby_lease_expiries_total{")),
        "{metrics}"
    );
}

/// A database that cannot grow (`limits.max_db_bytes` below its size: SQLite answers
/// `SQLITE_FULL`, as on a full disk): completions are answered 503 `unavailable` and nothing
/// is stored; the worker keeps its results, and delivers each once, at attempt 1, to a server
/// started again with room.
#[test]
fn a_full_database_answers_unavailable_and_workers_deliver_once_there_is_room() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = common::free_port();
    let study = TinyStudy {
        population: 4,
        generations: 1,
        ..tiny()
    };
    let mut first = Server::start_on(d, port, None, "server-1.log");
    let id = first.submit(&study.toml());
    assert!(
        first.proc.terminate(Duration::from_secs(30)),
        "{}",
        first.proc.log()
    );
    let size = std::fs::metadata(d.join("server.db")).unwrap().len();
    assert!(
        size >= 65_536,
        "the stored study is {size} bytes: the cap below would leave it room"
    );
    let mut full = Server::start_on(
        d,
        port,
        Some("[limits]\nmax_db_bytes = 65536\n"),
        "server-full.log",
    );
    let w = start_worker(d, &full.url, "w", &[], &[]);
    wait_for(
        "a result to be refused for want of room",
        Duration::from_secs(180),
        &[&w, &full.proc],
        || {
            full.proc.log().contains("database busy or failing")
                && w.log().contains("sending the result of candidate")
        },
    );
    let show = full.get(&format!("/v1/studies/{id}"));
    assert_eq!(show["candidates_evaluated"], 0, "{show}");
    assert!(
        w.log().contains("503") || w.log().contains("unavailable"),
        "{}",
        w.log()
    );
    assert!(
        full.proc.terminate(Duration::from_secs(30)),
        "{}",
        full.proc.log()
    );
    let roomy = Server::start_on(d, port, None, "server-roomy.log");
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&w, &roomy.proc],
        || roomy.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = assert_complete_once(&roomy, id, 1);
    let log = w.log();
    for c in list["candidates"].as_array().unwrap() {
        // each rung of each candidate once
        let started = format!("job started: candidate {} ", c["id"]);
        let rungs = c["rung"].as_u64().map_or(0, |r| r + 1);
        assert_eq!(log.matches(&started).count() as u64, rungs, "{started}:\n{log}");
        assert_eq!(c["completed_by"], "w", "{c}");
    }
    assert!(!log.contains("result dropped"), "{log}");
    // study show counts the results by who delivered them
    let evaluated = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["status"] == "evaluated")
        .count();
    let show = roomy.get(&format!("/v1/studies/{id}"));
    assert_eq!(show["completed_by"], json!({"w": evaluated}), "{show}");
}

#[test]
fn a_busy_worker_sigtermed_hands_its_lease_back_uncharged() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The default lease (60 s): no expiry can explain what happens here.
    let server = Server::start(d);
    let study = TinyStudy {
        population: 4,
        generations: 1,
        steps: 2_000_000,
        ..tiny()
    };
    let id = server.submit(&study.toml());
    let mut w = start_worker(d, &server.url, "busy", &["--grace-s", "1"], &[]);
    let mut held: Option<Value> = None;
    // Leased and training (the rotor table, built before training and not cancellable, is
    // uploaded).
    wait_for(
        "a lease held by the worker",
        Duration::from_secs(120),
        &[&w, &server.proc],
        || {
            held = candidates(&server, id)
                .into_iter()
                .find(|c| c["lease_owner"] == "busy" && c["job_state"] == "leased");
            held.is_some() && w.log().contains("rotor table uploaded")
        },
    );
    let cand = held.unwrap()["id"].as_i64().unwrap();
    let t = Instant::now();
    assert!(
        w.terminate(Duration::from_secs(20)),
        "worker did not exit 0:\n{}",
        w.log()
    );
    assert!(
        t.elapsed() < Duration::from_secs(1 + 5),
        "{:?} to stop with a 1 s grace:\n{}",
        t.elapsed(),
        w.log()
    );
    let c = candidates(&server, id)
        .into_iter()
        .find(|c| c["id"] == cand)
        .unwrap();
    assert_eq!(
        (
            &c["job_state"],
            &c["lease_owner"],
            &c["attempt"],
            &c["charged_attempts"]
        ),
        (&json!("queued"), &Value::Null, &json!(1), &json!(0)),
        "{c}"
    );
    assert!(
        c["last_error"]
            .as_str()
            .unwrap_or("")
            .contains("interrupted: the worker is stopping"),
        "{c}"
    );
    assert!(w.log().contains("handing the job back"), "{}", w.log());
}

#[test]
fn workers_stop_cleanly_on_sigterm() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let server = Server::start(d);
    let mut w = start_worker(d, &server.url, "idle", &[], &[]);
    wait_for(
        "the worker to register",
        Duration::from_secs(60),
        &[&w, &server.proc],
        || server.proc.log().contains("worker registered"),
    );
    assert!(
        w.terminate(Duration::from_secs(20)),
        "worker did not exit 0:\n{}",
        w.log()
    );
    let mut s = server;
    assert!(
        s.proc.terminate(Duration::from_secs(20)),
        "server did not exit 0:\n{}",
        s.proc.log()
    );
    assert!(s.proc.log().contains("stopped"), "{}", s.proc.log());
}

/// A TCP connection to the server at 127.0.0.1:`port` from `source` (another loopback address,
/// so that the server sees a second client).
fn connect_from(source: &str, port: u16) -> std::net::TcpStream {
    use socket2::{Domain, Socket, Type};
    let s = Socket::new(Domain::IPV4, Type::STREAM, None).unwrap();
    let from: std::net::SocketAddr = format!("{source}:0").parse().unwrap();
    s.bind(&from.into()).unwrap();
    let to: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    s.connect_timeout(&to.into(), Duration::from_secs(10)).unwrap();
    s.into()
}

/// What the server sent on `c` before it closed it (or before `within` passed), and whether it
/// closed it.
fn read_until_closed(c: &mut std::net::TcpStream, within: Duration) -> (String, bool) {
    use std::io::Read;
    let until = Instant::now() + within;
    let mut got = Vec::new();
    let mut buf = [0u8; 1024];
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return (String::from_utf8_lossy(&got).into_owned(), false);
        }
        c.set_read_timeout(Some(left)).unwrap();
        match c.read(&mut buf) {
            Ok(0) => return (String::from_utf8_lossy(&got).into_owned(), true),
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return (String::from_utf8_lossy(&got).into_owned(), false);
            }
            // A reset after the answer: closed.
            Err(_) => return (String::from_utf8_lossy(&got).into_owned(), true),
        }
    }
}

fn metric(server: &Server, line_start: &str) -> f64 {
    let text = http()
        .get(format!("{}/metrics", server.url))
        .send()
        .unwrap()
        .text()
        .unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(line_start))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0.0)
}

#[test]
fn two_thousand_idle_connections_from_one_address_leave_the_service_to_everyone_else() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The idle connections would be held for 10 minutes: only the per-address cap stops them.
    let server = Server::start_on(
        d,
        common::free_port(),
        Some("[limits]\nmax_connections_per_ip = 100\nheader_read_timeout_ms = 600000\n"),
        "server.log",
    );
    let idle: Vec<std::net::TcpStream> = (0..2_000)
        .map(|_| connect_from("127.0.0.2", server.port))
        .collect();
    wait_for("the refusals", Duration::from_secs(30), &[&server.proc], || {
        metric(
            &server,
            "flyby_connections_refused_total{reason=\"max_connections_per_ip\"} ",
        ) >= 1_900.0
    });
    // The 1,900 past the cap were answered 503 `unavailable` and closed, without being read;
    // the 100 under it are open, and nothing was sent on them.
    let mut refused = 0;
    let mut held = Vec::new();
    for mut c in idle {
        let (text, closed) = read_until_closed(&mut c, Duration::from_millis(20));
        if closed {
            assert!(
                text.starts_with("HTTP/1.1 503") && text.contains("\"code\":\"unavailable\""),
                "{text:?}"
            );
            refused += 1;
        } else {
            assert_eq!(text, "", "an idle connection was sent something");
            held.push(c);
        }
    }
    assert_eq!((held.len(), refused), (100, 1_900));
    // Everyone else is served at once.
    for path in ["/healthz", "/livez", "/readyz"] {
        let t = Instant::now();
        let r = http().get(format!("{}{path}", server.url)).send().unwrap();
        assert_eq!(r.status(), 200, "{path}");
        assert!(
            t.elapsed() < Duration::from_secs(1),
            "{path} took {:?}",
            t.elapsed()
        );
    }
    // A worker trains and delivers while the 100 are held.
    let study = TinyStudy {
        population: 4,
        generations: 1,
        ..tiny()
    };
    let id = server.submit(&study.toml());
    let w = start_worker(d, &server.url, "w0", &[], &[]);
    wait_for("a result", Duration::from_secs(180), &[&w, &server.proc], || {
        server.get(&format!("/v1/studies/{id}"))["candidates"]["evaluated"]
            .as_u64()
            .unwrap_or(0)
            >= 1
    });
    assert!(
        metric(&server, "flyby_connections_open ") >= 100.0,
        "the held connections were closed"
    );
    assert_eq!(
        metric(
            &server,
            "flyby_connections_refused_total{reason=\"max_connections_per_ip\"} "
        ),
        1_900.0
    );
    // Each held one is still open and idle: a request on it is served.
    use std::io::Write;
    let mut c = held.pop().unwrap();
    c.write_all(b"GET /livez HTTP/1.1\r\nhost: 127.0.0.1\r\nconnection: close\r\n\r\n")
        .unwrap();
    let (text, closed) = read_until_closed(&mut c, Duration::from_secs(5));
    assert!(closed && text.starts_with("HTTP/1.1 200"), "{text:?}");
}

#[test]
fn a_connection_without_a_complete_request_head_is_closed_after_the_header_timeout() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let server = Server::start_on(
        d,
        common::free_port(),
        Some("[limits]\nheader_read_timeout_ms = 1000\n"),
        "server.log",
    );
    // Slow headers: half a request head, then nothing.
    let mut slow = connect_from("127.0.0.1", server.port);
    let t = Instant::now();
    slow.write_all(b"GET /livez HTTP/1.1\r\nhost: 127.0.0.1\r\n")
        .unwrap();
    let (_, closed) = read_until_closed(&mut slow, Duration::from_secs(10));
    let took = t.elapsed();
    assert!(
        closed && took >= Duration::from_millis(900) && took < Duration::from_secs(5),
        "closed {closed} after {took:?}"
    );
    // Kept alive after a response, then idle: closed after the same timeout.
    let mut kept = connect_from("127.0.0.1", server.port);
    kept.write_all(b"GET /livez HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n")
        .unwrap();
    let (text, closed) = read_until_closed(&mut kept, Duration::from_millis(500));
    assert!(!closed && text.starts_with("HTTP/1.1 200"), "{text:?}");
    let t = Instant::now();
    let (_, closed) = read_until_closed(&mut kept, Duration::from_secs(10));
    assert!(
        closed && t.elapsed() < Duration::from_secs(5),
        "closed {closed} after {:?}",
        t.elapsed()
    );
    // A connection that sends its request in time is served as ever.
    assert_eq!(server.get("/livez")["status"], "ok");
}

#[test]
fn a_metrics_token_guards_metrics_and_the_probes_need_none() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let metrics_token = "metrics-token-for-tests-01";
    let mut server = Server::start_on(
        d,
        common::free_port(),
        Some(&format!("[auth]\nmetrics_tokens = [\"{metrics_token}\"]\n")),
        "server.log",
    );
    let url = format!("{}/metrics", server.url);
    let (status, v) = common::call("GET", &url, None, None);
    assert_eq!(
        (status, &v["error"]["code"]),
        (401, &json!("unauthorized")),
        "{v}"
    );
    let (status, v) = common::call("GET", &url, Some(USER), None);
    assert_eq!((status, &v["error"]["code"]), (403, &json!("forbidden")), "{v}");
    let r = http().get(&url).bearer_auth(metrics_token).send().unwrap();
    assert_eq!(r.status(), 200);
    let text = r.text().unwrap();
    assert!(text.contains("flyby_jobs{state=\"queued\"} 0"), "{text}");
    assert!(text.contains("flyby_connections_open"), "{text}");
    assert!(text.contains("flyby_orchestrator_restarts_total 0"), "{text}");
    // Ready once the orchestrator has come round (it does every tick, 250 ms by default).
    let ready = server.get("/readyz");
    assert_eq!(ready["status"], "ready", "{ready}");
    assert!(
        ready["orchestrator_seen_ms_ago"].as_i64().unwrap() < 5_000,
        "{ready}"
    );
    // Neither probe needs a token, and neither is guarded by the metrics token.
    assert_eq!(
        common::call("GET", &format!("{}/livez", server.url), None, None).0,
        200
    );
    assert!(
        server.proc.terminate(Duration::from_secs(20)),
        "{}",
        server.proc.log()
    );
}

#[test]
fn over_tls_a_worker_given_the_ca_file_completes_a_study() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A self-signed certificate for the loopback address the server is reached at.
    let rcgen::CertifiedKey { cert, key_pair } =
        rcgen::generate_simple_self_signed(vec!["127.0.0.1".to_string()]).unwrap();
    std::fs::write(d.join("cert.pem"), cert.pem()).unwrap();
    std::fs::write(d.join("key.pem"), key_pair.serialize_pem()).unwrap();
    // A second user token, given to the server in a file (as a systemd credential would be),
    // and to the CLI in a file (not on its command line).
    let file_token = "user-token-from-a-file-0001";
    std::fs::write(d.join("server-users"), format!("{file_token}\n")).unwrap();
    std::fs::write(d.join("my.token"), format!("{file_token}\n")).unwrap();
    let port = common::free_port();
    let listen = format!("127.0.0.1:{port}");
    let server = common::spawn(
        d,
        &[
            "serve",
            "--listen",
            &listen,
            "--db",
            "server.db",
            "--tls-cert",
            "cert.pem",
            "--tls-key",
            "key.pem",
        ],
        &[("FLYBY_USER_TOKEN_FILE", d.join("server-users").to_str().unwrap())],
        "server.log",
    );
    let url = format!("https://{listen}");
    let ca = reqwest::Certificate::from_pem(cert.pem().as_bytes()).unwrap();
    let https = reqwest::blocking::Client::builder()
        .add_root_certificate(ca)
        .timeout(Duration::from_secs(10))
        .build()
        .unwrap();
    wait_for(
        "the server over HTTPS",
        Duration::from_secs(60),
        &[&server],
        || {
            https
                .get(format!("{url}/livez"))
                .send()
                .is_ok_and(|r| r.status() == 200)
        },
    );
    // Plain HTTP on the TLS port gets no answer.
    assert!(
        http().get(format!("http://{listen}/livez")).send().is_err(),
        "plain HTTP was answered on the TLS port"
    );
    let study = TinyStudy {
        population: 4,
        generations: 1,
        ..tiny()
    };
    let file = study.write(d, "tiny.toml");
    let file = file.to_str().unwrap();
    // Without the CA file the certificate is not trusted, and the error says so.
    let out = common::command(
        d,
        &[
            "study",
            "submit",
            file,
            "--server",
            &url,
            "--token-file",
            "my.token",
        ],
    )
    .output()
    .unwrap();
    let err = common::text(&out.stderr);
    assert!(!out.status.success() && err.contains("certificate"), "{err}");
    let out = common::command(
        d,
        &[
            "study",
            "submit",
            file,
            "--server",
            &url,
            "--token-file",
            "my.token",
            "--ca-file",
            "cert.pem",
            "--json",
        ],
    )
    .output()
    .unwrap();
    let id = ok_json(&out)["id"].as_i64().unwrap();
    let w = start_worker(d, &url, "tls-w", &["--ca-file", "cert.pem"], &[]);
    wait_for(
        "the study to complete over TLS",
        Duration::from_secs(240),
        &[&w, &server],
        || {
            https
                .get(format!("{url}/v1/studies/{id}"))
                .bearer_auth(USER)
                .send()
                .ok()
                .and_then(|r| r.json::<Value>().ok())
                .is_some_and(|v| v["status"] == "completed")
        },
    );
    let list: Value = https
        .get(format!("{url}/v1/studies/{id}/candidates"))
        .bearer_auth(file_token)
        .send()
        .unwrap()
        .json()
        .unwrap();
    let trained: Vec<&Value> = list["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["status"] == "evaluated")
        .collect();
    assert!(!trained.is_empty(), "{list}");
    assert!(trained.iter().all(|c| c["lease_owner"].is_null()), "{list}");
    // The worker warned about nothing: its URL is https.
    assert!(!w.log().contains("plain HTTP"), "{}", w.log());
    // Over TLS the dashboard's session cookie is `Secure` (and still HttpOnly, SameSite=Strict).
    let no_redirect = reqwest::blocking::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(cert.pem().as_bytes()).unwrap())
        .redirect(reqwest::redirect::Policy::none())
        .timeout(Duration::from_secs(10))
        .build()
        .unwrap();
    let r = no_redirect
        .post(format!("{url}/login"))
        .form(&[("token", file_token)])
        .send()
        .unwrap();
    assert_eq!(r.status(), 303, "a user token logs in");
    let cookie = r.headers()["set-cookie"].to_str().unwrap().to_string();
    for part in ["flyby_session=", "HttpOnly", "SameSite=Strict", "; Secure"] {
        assert!(cookie.contains(part), "{part} missing from {cookie}");
    }
}

#[test]
fn token_files_and_tls_flags_are_checked_with_errors_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("two.token"), "a-token-0123456789\nanother-0123456789\n").unwrap();
    std::fs::write(d.join("empty.token"), "\n").unwrap();
    let url = format!("http://127.0.0.1:{}", common::closed_port());
    for (args, needles) in [
        (
            vec!["study", "list", "--server", &url, "--token-file", "two.token"],
            vec!["--token-file (FLYBY_USER_TOKEN_FILE)", "holds 2 lines"],
        ),
        (
            vec!["study", "list", "--server", &url, "--token-file", "empty.token"],
            vec!["--token-file (FLYBY_USER_TOKEN_FILE)", "empty"],
        ),
        (
            vec!["study", "list", "--server", &url, "--token-file", "missing.token"],
            vec!["missing.token", "cannot read it"],
        ),
        (
            vec![
                "study",
                "list",
                "--server",
                &url,
                "--token",
                "t-0123456789abcdef",
                "--token-file",
                "two.token",
            ],
            vec!["not both"],
        ),
        (
            vec!["study", "list", "--server", &url, "--ca-file", "missing.pem"],
            vec!["--ca-file (FLYBY_CA_FILE)", "missing.pem", "cannot read it"],
        ),
        (
            vec!["worker", "--server", &url, "--token-file", "two.token"],
            vec!["FLYBY_WORKER_TOKEN_FILE", "holds 2 lines"],
        ),
        (
            vec![
                "serve",
                "--listen",
                "127.0.0.1:0",
                "--db",
                "s.db",
                "--tls-cert",
                "cert.pem",
            ],
            vec!["--tls-cert is given without --tls-key"],
        ),
        (
            vec![
                "serve",
                "--listen",
                "127.0.0.1:0",
                "--db",
                "s.db",
                "--tls-cert",
                "nope.pem",
                "--tls-key",
                "nope.pem",
            ],
            vec!["TLS: certificate nope.pem"],
        ),
    ] {
        let mut c = common::command(d, &args);
        if args[0] == "serve" {
            c.env("FLYBY_USER_TOKEN", USER).env("FLYBY_WORKER_TOKEN", WORKER);
        }
        let out = c.output().unwrap();
        let err = common::text(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        for n in &needles {
            assert!(err.contains(n), "{args:?}: {n:?} not in:\n{err}");
        }
    }
    // Nothing was created by the refused servers.
    assert!(!d.join("s.db").exists());
}
