//! The distributed service as it is deployed: `flyby serve` and `flyby worker` as real
//! processes on loopback (127.0.0.1, free ports), the CLI and a raw HTTP client against them.
//!
//! - one server and three workers give the same candidates, objectives and front as
//!   `flyby study run` (the trainer is deterministic per seed), each candidate with exactly one
//!   accepted result;
//! - a worker SIGKILLed mid-job loses its lease to another worker, and the result it would send
//!   afterwards with its old attempt number is refused with 409 and changes nothing;
//! - a server SIGKILLed mid-study and started again completes the study, with the same front;
//! - bad input gets the right status and error code, and leaves the database as it was;
//! - the OpenAPI document lists exactly the routes the server answers.
//!
//! Every wait is bounded; every process is killed when its handle drops.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

const USER: &str = "user-token-for-tests-0001";
const WORKER: &str = "worker-token-for-tests-0001";

const TINY: &str = r#"
name = "tiny-service"
[search]
population = 6
generations = 2
seed = 21
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 4096
envs = 32
eval_every = 2
[evaluation]
episodes = 12
seed = 5
[[genome]]
name = "arm_length_m"
lower = 0.22
upper = 0.32
[[genome]]
name = "battery"
lower = 0
upper = 2
[[objective]]
name = "mean_return"
direction = "maximize"
[[objective]]
name = "hover_endurance_min"
direction = "maximize"
"#;

/// The tests that train share two cores: one at a time keeps their leases honest.
fn heavy() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_flyby")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed (SIGKILL) when dropped, with its log file.
struct Proc {
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
    /// SIGTERM, then wait up to `within` for a clean exit; returns whether it exited 0.
    fn terminate(&mut self, within: Duration) -> bool {
        // SAFETY: sending a signal to our own child process.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let t = Instant::now();
        while t.elapsed() < within {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s.success();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.kill();
        false
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

fn spawn(dir: &Path, args: &[&str], log_name: &str) -> Proc {
    let log = dir.join(log_name);
    let child = Command::new(bin())
        .args(args)
        .current_dir(dir)
        .env("FLYBY_USER_TOKEN", USER)
        .env("FLYBY_WORKER_TOKEN", WORKER)
        .env("FLYBY_LOG", "info")
        .env_remove("FLYBY_SERVER")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("start flyby");
    Proc { child, log }
}

struct Server {
    proc: Proc,
    url: String,
}

fn start_server(dir: &Path, port: u16, config: Option<&str>, log_name: &str) -> Server {
    let listen = format!("127.0.0.1:{port}");
    let mut args = vec!["serve", "--listen", &listen, "--db", "server.db"];
    let cfg_path;
    if let Some(text) = config {
        cfg_path = dir.join("server.toml");
        std::fs::write(&cfg_path, text).unwrap();
        args.extend(["--config", cfg_path.to_str().unwrap()]);
    }
    let mut proc = spawn(dir, &args, log_name);
    let url = format!("http://{listen}");
    let t = Instant::now();
    loop {
        if let Ok(Some(status)) = proc.child.try_wait() {
            panic!("the server exited ({status}):\n{}", proc.log());
        }
        if let Ok(r) = http().get(format!("{url}/healthz")).send()
            && r.status() == 200
        {
            return Server { proc, url };
        }
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the server did not become healthy:\n{}",
            proc.log()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn start_worker(dir: &Path, url: &str, name: &str) -> Proc {
    spawn(
        dir,
        &[
            "worker",
            "--server",
            url,
            "--name",
            name,
            "--concurrency",
            "1",
            "--grace-s",
            "5",
        ],
        &format!("{name}.log"),
    )
}

fn http() -> reqwest::blocking::Client {
    static C: OnceLock<reqwest::blocking::Client> = OnceLock::new();
    C.get_or_init(|| {
        reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(60))
            .build()
            .unwrap()
    })
    .clone()
}

/// `(status, JSON body or Null)`.
fn call(method: &str, url: &str, token: Option<&str>, body: Option<(&str, Vec<u8>)>) -> (u16, Value) {
    let c = http();
    let mut req = match method {
        "GET" => c.get(url),
        "POST" => c.post(url),
        "PUT" => c.put(url),
        "DELETE" => c.delete(url),
        m => panic!("method {m}"),
    };
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    if let Some((ct, b)) = body {
        req = req.header("content-type", ct).body(b);
    }
    let r = req.send().unwrap();
    let status = r.status().as_u16();
    let bytes = r.bytes().unwrap();
    (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
}

fn get(s: &Server, path: &str) -> Value {
    let (status, v) = call("GET", &format!("{}{path}", s.url), Some(USER), None);
    assert_eq!(status, 200, "GET {path}: {v}");
    v
}

fn post_json(s: &Server, path: &str, token: &str, body: &Value) -> (u16, Value) {
    call(
        "POST",
        &format!("{}{path}", s.url),
        Some(token),
        Some(("application/json", serde_json::to_vec(body).unwrap())),
    )
}

fn submit(s: &Server, toml_text: &str) -> i64 {
    let (status, v) = call(
        "POST",
        &format!("{}/v1/studies", s.url),
        Some(USER),
        Some(("application/toml", toml_text.as_bytes().to_vec())),
    );
    assert_eq!(status, 201, "{v}");
    v["id"].as_i64().unwrap()
}

fn wait_for(what: &str, limit: Duration, logs: &[&Proc], mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        if t.elapsed() > limit {
            let all: Vec<String> = logs
                .iter()
                .map(|p| format!("--- {}\n{}", p.log.display(), p.log()))
                .collect();
            panic!("timed out waiting for {what}\n{}", all.join("\n"));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn flyby(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(bin())
        .args(args)
        .current_dir(dir)
        .env("FLYBY_USER_TOKEN", USER)
        .env_remove("FLYBY_WORKER_TOKEN")
        .stdin(Stdio::null())
        .output()
        .expect("run flyby")
}

fn ok_json(out: &std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "flyby failed: {}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(Value::Null)
}

/// The local runner's answer for TINY, computed once: `(pareto export JSON, candidates by
/// evo id -> (genome, status, objectives))`.
fn local_reference() -> &'static (Value, Vec<String>) {
    static REF: OnceLock<(Value, Vec<String>)> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("tiny.toml"), TINY).unwrap();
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
                    "{} {} {} {objectives}",
                    r.evo_id,
                    serde_json::to_string(&genome).unwrap(),
                    r.status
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
                "{} {} {} {}",
                c["evo_id"],
                serde_json::to_string(&c["genome"]).unwrap(),
                c["status"].as_str().unwrap(),
                objectives
            )
        })
        .collect()
}

fn local_candidate_keys() -> Vec<String> {
    local_reference().1.clone()
}

/// The front without policy ids (those follow completion order).
fn front_key(v: &Value) -> Vec<String> {
    v["front"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            format!(
                "{} {} {} {}",
                m["candidate"], m["genome"], m["objectives"], m["vehicle"]
            )
        })
        .collect()
}

/// Every candidate has a final state; each evaluated one exactly one accepted result (a done
/// job, a policy); no job was claimed more than `max_attempt` times.
fn assert_complete_once(s: &Server, id: i64, max_attempt: u64) -> Value {
    let list = get(s, &format!("/v1/studies/{id}/candidates"));
    for c in list["candidates"].as_array().unwrap() {
        match c["status"].as_str().unwrap() {
            "evaluated" => {
                assert_eq!(c["job_state"], "done", "{c}");
                assert!(c["policy_id"].as_i64().is_some(), "{c}");
                assert!(c["attempt"].as_u64().unwrap() <= max_attempt, "{c}");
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
    std::fs::write(d.join("tiny.toml"), TINY).unwrap();
    let server = start_server(d, free_port(), None, "server.log");
    let workers: Vec<Proc> = (0..3)
        .map(|k| start_worker(d, &server.url, &format!("w{k}")))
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
    let server = start_server(d, free_port(), Some("[leases]\nlease_ms = 2000\n"), "server.log");
    let id = submit(&server, TINY);
    let mut a = start_worker(d, &server.url, "doomed");
    // Wait until `doomed` holds a lease, then SIGKILL it mid-job.
    let mut held: Option<Value> = None;
    wait_for(
        "a lease held by the first worker",
        Duration::from_secs(120),
        &[&a, &server.proc],
        || {
            let list = get(&server, &format!("/v1/studies/{id}/candidates"));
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

    let b = start_worker(d, &server.url, "survivor");
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&b, &server.proc],
        || get(&server, &format!("/v1/studies/{id}"))["status"] == "completed",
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
    assert_eq!(taken["attempt"], 2, "{taken}");
    assert!(
        taken["last_error"]
            .as_str()
            .unwrap_or("")
            .contains("expired (owner doomed)"),
        "{taken}"
    );
    // The same (job, candidate, result) with the same name and the same result as the first
    // worker would send it, had it only been cut off: the lease moved on, 409, nothing changes.
    let (status, reg) = post_json(
        &server,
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
    let before = get(&server, &format!("/v1/studies/{id}/candidates"));
    let late = json!({
        "worker_id": reg["worker_id"], "attempt": 1,
        "objectives": {"mean_return": 1.0e6}, "seeds": [{"seed": 1}], "policy_seed": 1,
        "wall_s": 1.0, "metrics": [], "policy": policy,
    });
    let (status, err) = post_json(&server, &format!("/v1/jobs/{job}/complete"), WORKER, &late);
    assert_eq!(status, 409, "{err}");
    assert_eq!(err["error"]["code"], "lease_lost");
    let (status, err) = post_json(
        &server,
        &format!("/v1/jobs/{job}/heartbeat"),
        WORKER,
        &json!({"worker_id": reg["worker_id"], "attempt": 1}),
    );
    assert_eq!((status, err["error"]["code"].as_str()), (409, Some("lease_lost")));
    assert_eq!(get(&server, &format!("/v1/studies/{id}/candidates")), before);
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
    let port = free_port();
    let mut first = start_server(d, port, Some("[leases]\nlease_ms = 5000\n"), "server-1.log");
    let id = submit(&first, TINY);
    let w0 = start_worker(d, &first.url, "w0");
    let w1 = start_worker(d, &first.url, "w1");
    wait_for(
        "a first result",
        Duration::from_secs(180),
        &[&w0, &w1, &first.proc],
        || {
            get(&first, &format!("/v1/studies/{id}"))["candidates"]["evaluated"]
                .as_u64()
                .unwrap_or(0)
                >= 1
        },
    );
    let at = get(&first, &format!("/v1/studies/{id}"));
    first.proc.kill();
    assert_eq!(at["status"], "running", "killed too late: {at}");
    // Down for a while: the workers keep their results and retry.
    std::thread::sleep(Duration::from_millis(1500));
    let second = start_server(d, port, Some("[leases]\nlease_ms = 5000\n"), "server-2.log");
    wait_for(
        "the study to complete",
        Duration::from_secs(300),
        &[&w0, &w1, &second.proc],
        || get(&second, &format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = assert_complete_once(&second, id, 2);
    assert_eq!(candidate_keys(&list), local_candidate_keys());
    let front = get(&second, &format!("/v1/studies/{id}/pareto"));
    assert_eq!(front_key(&front), front_key(&reference.0));
}

#[test]
fn workers_stop_cleanly_on_sigterm() {
    let _g = heavy();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let server = start_server(d, free_port(), None, "server.log");
    let mut w = start_worker(d, &server.url, "idle");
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

/// Everything a user or worker can get wrong, each with its status and code, and the database
/// (as the API shows it) unchanged afterwards.
#[test]
fn bad_input_gets_the_right_error_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let server = start_server(
        d,
        free_port(),
        Some("[limits]\nmax_body_bytes = 65536\n"),
        "server.log",
    );
    let id = submit(&server, TINY);
    let (status, reg) = post_json(
        &server,
        "/v1/workers/register",
        WORKER,
        &json!({"name": "w-bad", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
    );
    assert_eq!(status, 200, "{reg}");
    let me = reg["worker_id"].as_i64().unwrap();
    let (_, other) = post_json(
        &server,
        "/v1/workers/register",
        WORKER,
        &json!({"name": "w-other", "cores": 2, "backend": "cpu", "version": "0.1.0"}),
    );
    let (status, job) = post_json(&server, "/v1/jobs/claim", WORKER, &json!({"worker_id": me}));
    assert_eq!(status, 200, "{job}");
    let job_id = job["job_id"].as_i64().unwrap();
    let seed = job["spec"]["seeds"][0].as_u64().unwrap();
    let snapshot = || {
        json!({
            "studies": get(&server, "/v1/studies"),
            "show": get(&server, &format!("/v1/studies/{id}")),
            "candidates": get(&server, &format!("/v1/studies/{id}/candidates")),
            "generations": get(&server, &format!("/v1/studies/{id}/generations")),
        })
    };
    let before = snapshot();
    let u = |p: &str| format!("{}{p}", server.url);
    let json_body = |v: Value| Some(("application/json", serde_json::to_vec(&v).unwrap()));
    let complete = json!({
        "worker_id": other["worker_id"], "attempt": 1, "objectives": {"mean_return": 1.0},
        "seeds": [{}], "policy_seed": 1, "wall_s": 1.0, "metrics": [], "policy": "AAAA",
    });
    let big = vec![b'x'; 100_000];
    // A completion from the lease holder, with one part varied per case.
    let from_me = |objectives: Value, policy_seed: u64, policy: &str| {
        json_body(json!({
            "worker_id": me, "attempt": 1, "objectives": objectives, "seeds": [{}],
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
            json_body(json!({"worker_id": other["worker_id"], "attempt": 1})),
            409,
            "lease_lost",
            None,
        ),
        (
            "failure for a job leased to someone else",
            u(&format!("/v1/jobs/{job_id}/fail")),
            Some(WORKER),
            json_body(json!({"worker_id": other["worker_id"], "attempt": 1, "reason": "x", "retry": false})),
            409,
            "lease_lost",
            None,
        ),
        (
            "the right worker with a stale attempt",
            u(&format!("/v1/jobs/{job_id}/fail")),
            Some(WORKER),
            json_body(json!({"worker_id": me, "attempt": 2, "reason": "x", "retry": false})),
            409,
            "lease_lost",
            None,
        ),
        (
            "an unknown job",
            u("/v1/jobs/999999/heartbeat"),
            Some(WORKER),
            json_body(json!({"worker_id": me, "attempt": 1})),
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
            "a table key without the version prefix",
            u("/v1/rotor-tables/abc"),
            Some(WORKER),
            None,
            422,
            "invalid_value",
            Some("key"),
        ),
        (
            "a table that is not a table",
            u("/v1/rotor-tables/rt1-0000000000000000000000000000000000000000000000000000000000000000"),
            Some(WORKER),
            Some(("application/octet-stream", b"junk".to_vec())),
            422,
            "invalid_value",
            Some("body"),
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
        let (status, v) = call(method, &url, token, body);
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
    assert_eq!(snapshot(), before, "a refused request changed the database");
    // A cancelled study cannot be cancelled into another state, and its lease is gone.
    let (status, v) = post_json(&server, &format!("/v1/studies/{id}/cancel"), USER, &json!({}));
    assert_eq!((status, v["status"].as_str()), (200, Some("cancelled")), "{v}");
    let (status, v) = post_json(
        &server,
        &format!("/v1/jobs/{job_id}/heartbeat"),
        WORKER,
        &json!({"worker_id": me, "attempt": 1}),
    );
    assert_eq!(
        (status, v["error"]["code"].as_str()),
        (409, Some("lease_lost")),
        "{v}"
    );
}

/// The OpenAPI document and the router are one table: every documented operation is served
/// (never "no such route" / "method not allowed"), undocumented ones are not, and the error
/// codes listed are exactly the stable ones.
#[test]
fn openapi_lists_exactly_what_the_server_serves() {
    let dir = tempfile::tempdir().unwrap();
    let server = start_server(dir.path(), free_port(), None, "server.log");
    let (status, doc) = call("GET", &format!("{}/openapi.json", server.url), None, None);
    assert_eq!(status, 200);
    let paths = doc["paths"].as_object().unwrap();
    let mut ops = 0;
    for (path, item) in paths {
        for method in ["get", "post", "put", "delete"] {
            let url = format!(
                "{}{}",
                server.url,
                path.replace("{id}", "1").replace("{key}", "k")
            );
            let (status, v) = call(&method.to_uppercase(), &url, None, None);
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
