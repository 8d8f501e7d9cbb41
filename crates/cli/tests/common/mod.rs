//! The CLI tests' one harness: the `flyby` command (every `FLYBY_*` variable of the test
//! process cleared, run in a temporary working directory), `flyby serve` / `flyby worker` as
//! real processes on loopback (127.0.0.1, a free port, readiness waited for within a bound,
//! killed when their handle drops), an HTTP helper, and a tiny study that trains in seconds.
//!
//! Every wait here is bounded; nothing listens beyond 127.0.0.1.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use serde_json::Value;

pub mod browser;

/// The user and worker tokens the servers of these tests accept.
pub const USER: &str = "user-token-for-tests-0001";
pub const WORKER: &str = "worker-token-for-tests-0001";

/// How long a server may take to answer `/healthz` after it starts.
pub const SERVER_READY: Duration = Duration::from_secs(60);

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_flyby")
}

/// The workspace root (for `configs/...`).
pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A fresh temporary directory (removed when dropped).
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("a temporary directory")
}

/// Tests that train share the machine's cores: those that hold this run one at a time (leases
/// and timings stay honest).
pub fn heavy() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

// ----------------------------------------------------------------------------- the command

/// `flyby ARGS` in `dir`, with no `FLYBY_*` variable of the test process inherited and stdin
/// closed. Set what a test needs with `.env(..)` on the result.
pub fn command(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(bin());
    c.args(args).current_dir(dir).stdin(Stdio::null());
    for (k, _) in std::env::vars_os() {
        if k.to_string_lossy().starts_with("FLYBY_") {
            c.env_remove(k);
        }
    }
    c
}

/// Runs `flyby ARGS` in `dir` (see [`command`]).
pub fn flyby(dir: &Path, args: &[&str]) -> Output {
    command(dir, args).output().expect("run flyby")
}

/// Runs `flyby ARGS` in `dir` (see [`command`]) with the user token in `FLYBY_USER_TOKEN`.
pub fn flyby_as_user(dir: &Path, args: &[&str]) -> Output {
    command(dir, args)
        .env("FLYBY_USER_TOKEN", USER)
        .output()
        .expect("run flyby")
}

/// The working directory of commands whose paths are all absolute: Cargo's scratch
/// directory for integration tests (`target/tmp`).
pub fn scratch() -> &'static Path {
    Path::new(env!("CARGO_TARGET_TMPDIR"))
}

/// `flyby` (arguments still to add) in [`scratch`], no `FLYBY_*` variable inherited.
pub fn flyby_cmd() -> Command {
    command(scratch(), &[])
}

/// Runs `flyby ARGS` in [`scratch`] (for commands whose paths are all absolute).
pub fn flyby_anywhere(args: &[&str]) -> Output {
    flyby(scratch(), args)
}

/// The one JSON object a successful run printed (Null when stdout is not JSON).
pub fn ok_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "flyby failed ({}): {}\n{}",
        out.status,
        text(&out.stderr),
        text(&out.stdout)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(Value::Null)
}

/// As [`ok_json`], but stdout must be one JSON object; `what` names the run in failures.
pub fn json_of(what: &str, out: &Output) -> Value {
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        text(&out.stderr),
        text(&out.stdout)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{what}: stdout is not one JSON object ({e}):\n{}",
            text(&out.stdout)
        )
    })
}

/// Runs `flyby ARGS` in `dir`, which must fail without a panic, its stderr containing every
/// needle; returns stderr.
pub fn fails_with(dir: &Path, args: &[&str], needles: &[&str]) -> String {
    let out = flyby(dir, args);
    let err = text(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    err
}

// ----------------------------------------------------------------------------- processes

/// A loopback port free when asked (the listener is closed again before it returns).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A loopback port nothing listens on.
pub fn closed_port() -> u16 {
    free_port()
}

/// A child process killed (SIGKILL) when dropped, with its log file (its stderr).
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The exit status once it exits within `within`, else `None` (still running).
    pub fn wait_exit(&mut self, within: Duration) -> Option<ExitStatus> {
        let t = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return Some(s);
            }
            if t.elapsed() > within {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM, then wait up to `within` for it to exit (SIGKILL after that); whether it
    /// exited 0 in time.
    pub fn terminate(&mut self, within: Duration) -> bool {
        // SAFETY: sending a signal to our own child process.
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        match self.wait_exit(within) {
            Some(s) => s.success(),
            None => {
                self.kill();
                false
            }
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Starts `flyby ARGS` in `dir` (see [`command`]) with both tokens, `FLYBY_LOG=info` and
/// `env`; stdout discarded, stderr to `dir/log_name`.
pub fn spawn(dir: &Path, args: &[&str], env: &[(&str, &str)], log_name: &str) -> Proc {
    let log = dir.join(log_name);
    let mut c = command(dir, args);
    c.env("FLYBY_USER_TOKEN", USER)
        .env("FLYBY_WORKER_TOKEN", WORKER)
        .env("FLYBY_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap());
    for (k, v) in env {
        c.env(k, v);
    }
    Proc {
        child: c.spawn().expect("start flyby"),
        log,
    }
}

/// Waits up to `limit` for `done`, polling every 100 ms; on a timeout, panics with `what` and
/// the logs of `logs`.
pub fn wait_for(what: &str, limit: Duration, logs: &[&Proc], mut done: impl FnMut() -> bool) {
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

pub fn http() -> reqwest::blocking::Client {
    static C: OnceLock<reqwest::blocking::Client> = OnceLock::new();
    C.get_or_init(|| {
        reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(60))
            .build()
            .unwrap()
    })
    .clone()
}

/// `(status, JSON body or Null)` of one request to `url`.
pub fn call(method: &str, url: &str, token: Option<&str>, body: Option<(&str, Vec<u8>)>) -> (u16, Value) {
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

/// `flyby serve` on 127.0.0.1 and a free port, database `server.db` in its directory.
pub struct Server {
    pub proc: Proc,
    pub url: String,
    pub port: u16,
}

impl Server {
    /// A server in `dir`, log `server.log`, healthy before this returns.
    pub fn start(dir: &Path) -> Server {
        Server::start_on(dir, free_port(), None, "server.log")
    }

    /// A server on `port` (a fixed one: to start a server again where it was), with the
    /// server configuration `config` (written to `dir/server.toml`) when given.
    pub fn start_on(dir: &Path, port: u16, config: Option<&str>, log_name: &str) -> Server {
        let listen = format!("127.0.0.1:{port}");
        let mut args = vec!["serve", "--listen", &listen, "--db", "server.db"];
        let cfg_path;
        if let Some(text) = config {
            cfg_path = dir.join("server.toml");
            std::fs::write(&cfg_path, text).unwrap();
            args.extend(["--config", cfg_path.to_str().unwrap()]);
        }
        let mut proc = spawn(dir, &args, &[], log_name);
        let url = format!("http://{listen}");
        let t = Instant::now();
        loop {
            if let Ok(Some(status)) = proc.child.try_wait() {
                panic!("the server exited ({status}):\n{}", proc.log());
            }
            if let Ok(r) = http().get(format!("{url}/healthz")).send()
                && r.status() == 200
            {
                return Server { proc, url, port };
            }
            assert!(
                t.elapsed() < SERVER_READY,
                "the server did not become healthy:\n{}",
                proc.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// GET `path` with the user token; must answer 200.
    pub fn get(&self, path: &str) -> Value {
        let (status, v) = call("GET", &format!("{}{path}", self.url), Some(USER), None);
        assert_eq!(status, 200, "GET {path}: {v}");
        v
    }

    /// POST `body` as JSON to `path` with `token`.
    pub fn post_json(&self, path: &str, token: &str, body: &Value) -> (u16, Value) {
        call(
            "POST",
            &format!("{}{path}", self.url),
            Some(token),
            Some(("application/json", serde_json::to_vec(body).unwrap())),
        )
    }

    /// Submits a study file; must answer 201; its id.
    pub fn submit(&self, toml_text: &str) -> i64 {
        let (status, v) = call(
            "POST",
            &format!("{}/v1/studies", self.url),
            Some(USER),
            Some(("application/toml", toml_text.as_bytes().to_vec())),
        );
        assert_eq!(status, 201, "submitting the study: {v}");
        v["id"].as_i64().unwrap()
    }
}

/// `flyby worker` named `name` for the server at `url` (one job at a time, 5 s grace unless
/// `extra` sets `--grace-s`), log `dir/NAME.log`, with `extra` flags and `env`.
pub fn start_worker(dir: &Path, url: &str, name: &str, extra: &[&str], env: &[(&str, &str)]) -> Proc {
    let mut args = vec!["worker", "--server", url, "--name", name, "--concurrency", "1"];
    // clap refuses a repeated `--grace-s`.
    if !extra.contains(&"--grace-s") {
        args.extend(["--grace-s", "5"]);
    }
    args.extend_from_slice(extra);
    spawn(dir, &args, env, &format!("{name}.log"))
}

// ----------------------------------------------------------------------------- the tiny study

/// A study small enough to train in seconds: 2 generations of 4 candidates, 4,096 hover steps
/// each, evaluated every 2 updates on 12 episodes; genes arm length and battery. Each setter
/// changes one key (the fixture is one file, its variants named where they are used).
#[derive(Clone, Debug)]
pub struct TinyStudy {
    pub name: String,
    pub population: u32,
    pub generations: u32,
    pub search_seed: u64,
    pub steps: u64,
    /// `training.seeds` (absent: the study's default).
    pub training_seeds: Option<u32>,
    /// `training.eval_every` (absent: none).
    pub eval_every: Option<u32>,
    pub episodes: u32,
    pub arm_length_m: (f64, f64),
    /// The battery gene's catalogue range (absent: no battery gene).
    pub battery: Option<(u32, u32)>,
    /// `training.inherit` (absent: the study's default, from scratch).
    pub inherit: Option<&'static str>,
    /// `training.racing`, as TOML (`{ rungs = [0.5], keep = 0.5 }`; absent: no race).
    pub racing: Option<&'static str>,
}

impl TinyStudy {
    pub fn new(name: &str) -> TinyStudy {
        TinyStudy {
            name: name.to_string(),
            population: 4,
            generations: 2,
            search_seed: 21,
            steps: 4096,
            training_seeds: None,
            eval_every: Some(2),
            episodes: 12,
            arm_length_m: (0.17, 0.32),
            battery: Some((0, 3)),
            inherit: None,
            racing: None,
        }
    }

    /// The study file's text.
    pub fn toml(&self) -> String {
        let mut s = format!(
            "\nname = \"{}\"\n[search]\npopulation = {}\ngenerations = {}\nseed = {}\n\
             [vehicle]\nbase = \"quad450\"\n[training]\ntask = \"hover\"\nsteps = {}\nenvs = 32\n",
            self.name, self.population, self.generations, self.search_seed, self.steps
        );
        if let Some(n) = self.training_seeds {
            s.push_str(&format!("seeds = {n}\n"));
        }
        if let Some(n) = self.eval_every {
            s.push_str(&format!("eval_every = {n}\n"));
        }
        if let Some(rule) = self.inherit {
            s.push_str(&format!("inherit = \"{rule}\"\n"));
        }
        if let Some(race) = self.racing {
            s.push_str(&format!("racing = {race}\n"));
        }
        // tiny budgets do not learn to fly: the mission constraint is off
        s.push_str(&format!(
            "[evaluation]\nepisodes = {}\nseed = 5\nsuccess_min = 0.0\n[[genome]]\nname = \"arm_length_m\"\nlower = {}\nupper = {}\n",
            self.episodes, self.arm_length_m.0, self.arm_length_m.1
        ));
        if let Some((lo, hi)) = self.battery {
            s.push_str(&format!(
                "[[genome]]\nname = \"battery\"\nlower = {lo}\nupper = {hi}\n"
            ));
        }
        s.push_str(
            "[[objective]]\nname = \"mean_return\"\ndirection = \"maximize\"\n\
             [[objective]]\nname = \"hover_endurance_min\"\ndirection = \"maximize\"\n",
        );
        s
    }

    /// Writes the study to `dir/file`; its path.
    pub fn write(&self, dir: &Path, file: &str) -> PathBuf {
        let p = dir.join(file);
        std::fs::write(&p, self.toml()).unwrap();
        p
    }
}

/// The front of a `pareto export --format json` without policy ids (those follow completion
/// order): what must agree between two runs of one study.
pub fn front_key(v: &Value) -> Vec<String> {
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
