//! `flyby bench service`: one real server process and a load generator of many simulated
//! workers in this process, each doing register, then claim -> heartbeat -> complete with tiny
//! jobs (a valid tiny policy, no training), on loopback. Reports job cycles per second and the
//! latency of each endpoint (p50, p99) as the workers saw it. Each simulated worker keeps its
//! own HTTP/1.1 connection, as a real one does.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use base64::Engine;
use rand::SeedableRng;
use serde::Serialize;
use serde_json::{Value, json};

/// What to measure.
#[derive(Clone, Debug)]
pub struct ServiceBenchOptions {
    /// The `flyby` binary that runs the server (`std::env::current_exe()`).
    pub flyby_exe: PathBuf,
    /// Simulated worker counts, one measurement each (a fresh server each time).
    pub workers: Vec<usize>,
    /// Measured window per level, after the warm-up.
    pub seconds: f64,
    pub warmup_seconds: f64,
    /// Jobs queued before the warm-up (in studies of 1,024); a window that empties the queue
    /// shows as empty claims.
    pub jobs: usize,
}

/// One endpoint's latency, ms, over the measured window.
#[derive(Clone, Debug, Serialize)]
pub struct EndpointLatency {
    pub endpoint: &'static str,
    pub requests: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

/// One level's result.
#[derive(Clone, Debug, Serialize)]
pub struct ServiceBenchLevel {
    pub workers: usize,
    pub seconds: f64,
    /// Completed claim -> heartbeat -> complete cycles in the window.
    pub cycles: u64,
    pub cycles_per_s: f64,
    pub endpoints: Vec<EndpointLatency>,
    /// Requests that failed (transport errors or unexpected statuses), whole run.
    pub errors: u64,
    /// Claims answered 204 (no job queued) in the window.
    pub empty_claims: u64,
    /// CPU the server process used in the window (user + system), in cores; `None` where
    /// `/proc` is not readable.
    pub server_cores: Option<f64>,
    /// Server CPU per job cycle, ms.
    pub server_cpu_ms_per_cycle: Option<f64>,
}

/// User + system CPU seconds of process `pid` so far (Linux `/proc/PID/stat`).
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf with a valid name has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (hz > 0).then(|| ticks / hz as f64)
}

/// Errors of the benchmark's set-up.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("bench: {0}")]
    Setup(String),
}

const USER: &str = "bench-user-token-000000";
const WORKER: &str = "bench-worker-token-000000";

/// Feasible everywhere (the arm only), so every candidate becomes a job: 1,024 of them, in one
/// generation (so no next generation's rotor and motor solves compete with the server while it
/// is measured).
const STUDY: &str = r#"
name = "bench"
[search]
population = 1024
generations = 1
seed = 1
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 4096
envs = 8
[evaluation]
episodes = 1
seed = 1
# the tiny budgets here do not learn to fly: the mission constraint is off
success_min = 0.0
[[genome]]
name = "arm_length_m"
lower = 0.22
upper = 0.26
[[objective]]
name = "mean_return"
direction = "maximize"
[[objective]]
name = "mass_kg"
direction = "minimize"
"#;

/// A valid flyby policy of the simulator's sizes, as small as the format allows.
fn tiny_policy() -> Result<String, BenchError> {
    let arch = flyby_rl::Arch {
        obs_dim: flyby_sim::OBS_DIM,
        act_dim: flyby_sim::ACT_DIM,
        hidden: 8,
        layers: 1,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let p = flyby_rl::Policy {
        net: flyby_rl::ActorCritic::init(arch, &mut rng, -0.5),
        obs_norm: None,
        info: flyby_rl::PolicyInfo {
            vehicle: "bench".into(),
            task: "hover".into(),
            env_config: String::new(),
            train_config: None,
            seed: 1,
            steps: 0,
            level: 0,
            code_version: env!("CARGO_PKG_VERSION").into(),
        },
    };
    let bytes = p
        .to_bytes()
        .map_err(|e| BenchError::Setup(format!("tiny policy: {e}")))?;
    Ok(base64::engine::general_purpose::STANDARD.encode(bytes))
}

struct Server {
    child: std::process::Child,
    url: String,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn start_server(exe: &PathBuf) -> Result<Server, BenchError> {
    let dir = tempfile::tempdir().map_err(|e| BenchError::Setup(e.to_string()))?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| BenchError::Setup(e.to_string()))?
        .port();
    let listen = format!("127.0.0.1:{port}");
    let child = std::process::Command::new(exe)
        .args(["serve", "--listen", &listen, "--db"])
        .arg(dir.path().join("bench.db"))
        .env("FLYBY_USER_TOKEN", USER)
        .env("FLYBY_WORKER_TOKEN", WORKER)
        .env("FLYBY_LOG", "warn")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .spawn()
        .map_err(|e| BenchError::Setup(format!("starting {}: {e}", exe.display())))?;
    let server = Server {
        child,
        url: format!("http://{listen}"),
        _dir: dir,
    };
    let c = reqwest::Client::new();
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(30) {
        if let Ok(r) = c.get(format!("{}/healthz", server.url)).send().await
            && r.status() == 200
        {
            return Ok(server);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Err(BenchError::Setup(
        "the server did not become healthy in 30 s".into(),
    ))
}

/// Latency samples of one endpoint, kept only inside the window.
#[derive(Default)]
struct Samples {
    claim: Vec<f64>,
    heartbeat: Vec<f64>,
    complete: Vec<f64>,
}

struct Shared {
    url: String,
    http: reqwest::Client,
    policy: String,
    stop: AtomicBool,
    measuring: AtomicBool,
    cycles: AtomicU64,
    errors: AtomicU64,
    empty: AtomicU64,
}

async fn post(s: &Shared, path: &str, body: &Value) -> Result<(u16, Value), ()> {
    let r = s
        .http
        .post(format!("{}{path}", s.url))
        .bearer_auth(WORKER)
        .json(body)
        .send()
        .await
        .map_err(|_| ())?;
    let status = r.status().as_u16();
    if status == 204 {
        return Ok((status, Value::Null));
    }
    let v = r.json().await.map_err(|_| ())?;
    Ok((status, v))
}

async fn worker(s: Arc<Shared>, k: usize) -> Samples {
    let mut out = Samples::default();
    let reg = json!({"name": format!("bench-{k}"), "cores": 1, "backend": "cpu", "version": "bench"});
    let id = loop {
        match post(&s, "/v1/workers/register", &reg).await {
            Ok((200, v)) => break v["worker_id"].as_i64().unwrap_or(0),
            _ => {
                s.errors.fetch_add(1, Ordering::Relaxed);
                if s.stop.load(Ordering::Relaxed) {
                    return out;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    };
    while !s.stop.load(Ordering::Relaxed) {
        let t = Instant::now();
        let claimed = post(&s, "/v1/jobs/claim", &json!({"worker_id": id, "wait_ms": 1000})).await;
        let measuring = s.measuring.load(Ordering::Relaxed);
        let job = match claimed {
            Ok((200, j)) => j,
            Ok((204, _)) => {
                if measuring {
                    s.empty.fetch_add(1, Ordering::Relaxed);
                }
                continue;
            }
            _ => {
                s.errors.fetch_add(1, Ordering::Relaxed);
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
        };
        if measuring {
            out.claim.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (jid, attempt, token) = (
            job["job_id"].as_i64().unwrap_or(0),
            job["attempt"].as_u64().unwrap_or(0),
            job["lease_token"].as_str().unwrap_or("").to_string(),
        );
        let seed = job["spec"]["seeds"][0].as_u64().unwrap_or(0);
        let t = Instant::now();
        match post(
            &s,
            &format!("/v1/jobs/{jid}/heartbeat"),
            &json!({"worker_id": id, "attempt": attempt, "lease_token": token}),
        )
        .await
        {
            Ok((200, _)) => {
                if measuring {
                    out.heartbeat.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
            _ => {
                s.errors.fetch_add(1, Ordering::Relaxed);
                continue;
            }
        }
        let body = json!({
            "worker_id": id, "attempt": attempt, "lease_token": token,
            "objectives": {"mean_return": (jid % 97) as f64},
            "seeds": [{"seed": seed, "eval": {"success_rate": 1.0}}], "policy_seed": seed, "wall_s": 0.0, "metrics": [],
            "policy": s.policy,
        });
        let t = Instant::now();
        match post(&s, &format!("/v1/jobs/{jid}/complete"), &body).await {
            Ok((200, _)) => {
                if measuring && s.measuring.load(Ordering::Relaxed) {
                    out.complete.push(t.elapsed().as_secs_f64() * 1e3);
                    s.cycles.fetch_add(1, Ordering::Relaxed);
                }
            }
            _ => {
                s.errors.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
    out
}

fn latency(endpoint: &'static str, mut v: Vec<f64>) -> EndpointLatency {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        if v.is_empty() {
            f64::NAN
        } else {
            v[((v.len() - 1) as f64 * p).round() as usize]
        }
    };
    EndpointLatency {
        endpoint,
        requests: v.len(),
        p50_ms: q(0.5),
        p99_ms: q(0.99),
        max_ms: v.last().copied().unwrap_or(f64::NAN),
    }
}

async fn submit(http: &reqwest::Client, url: &str) -> Result<(), BenchError> {
    let r = http
        .post(format!("{url}/v1/studies"))
        .bearer_auth(USER)
        .header("content-type", "application/toml")
        .body(STUDY)
        .send()
        .await
        .map_err(|e| BenchError::Setup(format!("submit: {e}")))?;
    if r.status() != 201 {
        return Err(BenchError::Setup(format!(
            "submit: {}",
            r.text().await.unwrap_or_default()
        )));
    }
    Ok(())
}

/// Runs one level: a fresh server with enough queued tiny jobs, `workers` simulated workers.
pub async fn service_level(
    opts: &ServiceBenchOptions,
    workers: usize,
) -> Result<ServiceBenchLevel, BenchError> {
    let server = start_server(&opts.flyby_exe).await?;
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .map_err(|e| BenchError::Setup(e.to_string()))?;
    for _ in 0..opts.jobs.div_ceil(1024).max(1) {
        submit(&http, &server.url).await?;
    }
    let shared = Arc::new(Shared {
        url: server.url.clone(),
        http,
        policy: tiny_policy()?,
        stop: AtomicBool::new(false),
        measuring: AtomicBool::new(false),
        cycles: AtomicU64::new(0),
        errors: AtomicU64::new(0),
        empty: AtomicU64::new(0),
    });
    let handles: Vec<_> = (0..workers)
        .map(|k| tokio::spawn(worker(shared.clone(), k)))
        .collect();
    tokio::time::sleep(Duration::from_secs_f64(opts.warmup_seconds)).await;
    let pid = server.child.id();
    let cpu0 = cpu_seconds(pid);
    shared.measuring.store(true, Ordering::Relaxed);
    let t = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(opts.seconds)).await;
    shared.measuring.store(false, Ordering::Relaxed);
    let window = t.elapsed().as_secs_f64();
    let server_cpu = cpu0.zip(cpu_seconds(pid)).map(|(a, b)| b - a);
    shared.stop.store(true, Ordering::Relaxed);
    let mut all = Samples::default();
    for h in handles {
        if let Ok(s) = h.await {
            all.claim.extend(s.claim);
            all.heartbeat.extend(s.heartbeat);
            all.complete.extend(s.complete);
        }
    }
    let cycles = shared.cycles.load(Ordering::Relaxed);
    drop(server);
    Ok(ServiceBenchLevel {
        workers,
        seconds: window,
        cycles,
        cycles_per_s: cycles as f64 / window,
        endpoints: vec![
            latency("claim", all.claim),
            latency("heartbeat", all.heartbeat),
            latency("complete", all.complete),
        ],
        errors: shared.errors.load(Ordering::Relaxed),
        empty_claims: shared.empty.load(Ordering::Relaxed),
        server_cores: server_cpu.map(|c| c / window),
        server_cpu_ms_per_cycle: server_cpu.filter(|_| cycles > 0).map(|c| c * 1e3 / cycles as f64),
    })
}
