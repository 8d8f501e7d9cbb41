//! `flyby serve` (the server, `flyby-server`) and `flyby worker` (the worker daemon,
//! `flyby-client`): parse, set up logging, call.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use flyby_client::WorkerOptions;

use super::remote::server_url;
use crate::args::{BackendArgs, int_in};
use crate::logging::{self, LogFormat};

pub const SERVE_LONG_ABOUT: &str = "\
Serve the FlyBy HTTP API (/v1) over a SQLite database: users submit studies and read their \
progress, fronts and policies; workers (`flyby worker`) claim candidates, train them and send \
the results. Serves until SIGTERM or SIGINT, then shuts down gracefully.

Settings come from the configuration file (--config, see configs/server.toml), then the \
environment, then the flags, each overriding the one before.

Environment:
  FLYBY_USER_TOKEN    comma-separated bearer tokens of the user role (submit, read, cancel)
  FLYBY_WORKER_TOKEN  comma-separated bearer tokens of the worker role (register, claim, report)
  FLYBY_METRICS_TOKEN comma-separated bearer tokens that may read /metrics (unset: anyone may)
  FLYBY_USER_TOKEN_FILE, FLYBY_WORKER_TOKEN_FILE, FLYBY_METRICS_TOKEN_FILE
                      a file of more such tokens, one per line or comma-separated (a systemd \
credential, a mounted Kubernetes Secret)
  FLYBY_LOG           log filter (tracing EnvFilter syntax, e.g. `info`, `flyby_server=debug`); \
default info
  FLYBY_LOG_FORMAT    log format, text or json (as --log-format)";

pub const WORKER_LONG_ABOUT: &str = "\
Run a worker: register with a FlyBy server, claim candidates' training jobs, train them here \
and send the results (HTTP only; the worker never touches a database). Runs until SIGTERM or \
SIGINT: it then stops claiming, gives a running job up to --grace-s seconds to finish and send \
its result, hands it back past that, and exits 0. A second signal exits at once.

Environment:
  FLYBY_SERVER        the server's URL (as --server)
  FLYBY_WORKER_TOKEN  the worker role's bearer token (as --token)
  FLYBY_WORKER_TOKEN_FILE  a file holding it (as --token-file)
  FLYBY_CA_FILE       CA certificates to trust for an https:// server (as --ca-file)
  FLYBY_LOG           log filter (tracing EnvFilter syntax, e.g. `info`, `flyby_client=debug`); \
default info
  FLYBY_LOG_FORMAT    log format, text or json (as --log-format)";

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Configuration file (TOML; see configs/server.toml)
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Address to listen on, HOST:PORT [default: the file's `listen`, else 127.0.0.1:8080]
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<String>,
    /// SQLite database file [default: the file's `db`, else flyby.db]
    #[arg(long)]
    pub db: Option<PathBuf>,
    /// Log format [default: the file's `[log] format`, else text]
    #[arg(long, value_enum, env = "FLYBY_LOG_FORMAT")]
    pub log_format: Option<LogFormat>,
    /// Serve HTTPS with this certificate chain (PEM, leaf first; with --tls-key) [default: the
    /// file's `[tls] cert`, else plain HTTP]
    #[arg(long, value_name = "PEM")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert (PEM: PKCS#8, PKCS#1 or SEC1)
    #[arg(long, value_name = "PEM")]
    pub tls_key: Option<PathBuf>,
}

fn concurrency(s: &str) -> Result<usize, String> {
    int_in(s, 1, flyby_client::MAX_CONCURRENCY as u64).map(|v| v as usize)
}

fn batch(s: &str) -> Result<usize, String> {
    int_in(s, 1, flyby_worker::MAX_BATCH as u64).map(|v| v as usize)
}

/// Longest shutdown grace, s (a day).
const MAX_GRACE_S: u64 = 86_400;

fn grace(s: &str) -> Result<u64, String> {
    int_in(s, 0, MAX_GRACE_S)
}

#[derive(clap::Args)]
pub struct WorkerArgs {
    /// The FlyBy server (http://HOST:PORT)
    #[arg(long, value_name = "URL", env = "FLYBY_SERVER", value_parser = server_url)]
    pub server: String,
    /// The worker role's bearer token (visible to `ps`: prefer --token-file)
    #[arg(
        long,
        env = "FLYBY_WORKER_TOKEN",
        hide_env_values = true,
        required_unless_present = "token_file"
    )]
    pub token: Option<String>,
    /// A file holding the worker role's bearer token (its one line)
    #[arg(long, value_name = "FILE", env = "FLYBY_WORKER_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// Also trust the CA certificates of this PEM file for an https:// server
    #[arg(long, value_name = "PEM", env = "FLYBY_CA_FILE")]
    pub ca_file: Option<PathBuf>,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Job slots, 1..=256: each claims and trains on its own (on the CPU each trainer also uses
    /// every core through the thread pool)
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = concurrency)]
    pub concurrency: usize,
    /// Jobs one slot claims at once, 1..=256 [default: 1 on the CPU, 256 on a GPU, where a
    /// slot's jobs train as one cohort]
    #[arg(long, allow_negative_numbers = true, value_parser = batch)]
    pub batch: Option<usize>,
    /// Name to register under, unique per worker process [default: HOSTNAME-PID]
    #[arg(long)]
    pub name: Option<String>,
    /// After SIGTERM / SIGINT, seconds a running job may take to finish and send its result
    #[arg(long, value_name = "SECONDS", default_value_t = 120, allow_negative_numbers = true, value_parser = grace)]
    pub grace_s: u64,
    /// Log format
    #[arg(long, value_enum, env = "FLYBY_LOG_FORMAT", default_value = "text")]
    pub log_format: LogFormat,
}

pub fn serve(a: ServeArgs) -> anyhow::Result<()> {
    let mut config =
        flyby_server::Config::from_sources(a.config.as_deref(), a.listen.as_deref(), a.db.as_deref())?;
    if let Some(f) = a.log_format {
        config.log_format = f.into();
    }
    config.set_tls(a.tls_cert, a.tls_key)?;
    logging::init("info", config.log_format.into())?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(flyby_server::run(config))?;
    Ok(())
}

pub fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    logging::init("info", a.log_format)?;
    let stop = crate::signals::stop_flag()?;
    let opts = WorkerOptions {
        server: a.server,
        token: super::remote::token_from(a.token.as_deref(), a.token_file.as_deref(), "FLYBY_WORKER_TOKEN")?
            .context("no worker token: give --token-file (FLYBY_WORKER_TOKEN_FILE) or --token (FLYBY_WORKER_TOKEN)")?,
        ca_file: a.ca_file,
        backend: a.backend.backend.into(),
        gpu_adapter: a.backend.gpu_adapter.clone(),
        concurrency: a.concurrency,
        batch: a.batch,
        name: a.name,
        grace: Duration::from_secs(a.grace_s),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let report = rt.block_on(flyby_client::run_worker(opts, stop))?;
    // The blocking pool may still hold a cancelled training's thread: do not wait for it.
    rt.shutdown_timeout(Duration::from_secs(1));
    tracing::info!(
        "worker {} stopped: {} completed, {} failed, {} abandoned (lease lost), {} handed back, {} dropped",
        report.name,
        report.completed,
        report.failed,
        report.lease_lost,
        report.handed_back,
        report.dropped
    );
    Ok(())
}

fn worker_count(s: &str) -> Result<usize, String> {
    int_in(s, 1, 10_000).map(|v| v as usize)
}

fn bench_seconds(s: &str) -> Result<f64, String> {
    let v = crate::args::positive_f64(s)?;
    if !(0.5..=600.0).contains(&v) {
        return Err(format!("must lie in 0.5..=600 s (got {v})"));
    }
    Ok(v)
}

#[derive(clap::Args)]
pub struct BenchServiceArgs {
    /// Simulated worker counts, one measurement each (a fresh server each)
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 1000], value_parser = worker_count)]
    pub workers: Vec<usize>,
    /// Measured window per worker count, s (after the warm-up)
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true, value_parser = bench_seconds)]
    pub seconds: f64,
    /// Warm-up before each window, s
    #[arg(long, default_value_t = 3.0, allow_negative_numbers = true, value_parser = bench_seconds)]
    pub warmup: f64,
    /// Tiny jobs queued before each warm-up (studies of 1,024 candidates)
    #[arg(long, default_value_t = 16_384, allow_negative_numbers = true,
          value_parser = |s: &str| int_in(s, 1024, 1 << 20).map(|v| v as usize))]
    pub jobs: usize,
    #[arg(long)]
    pub json: bool,
}

/// `flyby bench service`: a server process (this binary) and the load generator here.
pub fn bench(a: BenchServiceArgs) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("finding the flyby binary")?;
    let opts = flyby_client::ServiceBenchOptions {
        flyby_exe: exe,
        workers: a.workers.clone(),
        seconds: a.seconds,
        warmup_seconds: a.warmup,
        jobs: a.jobs,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let mut levels = Vec::new();
    for &n in &a.workers {
        eprintln!(
            "{n} simulated workers: {:.0} s warm-up, {:.0} s measured ...",
            a.warmup, a.seconds
        );
        let l = rt.block_on(flyby_client::service_level(&opts, n))?;
        if !a.json {
            println!(
                "workers {:>5}: {:>8.0} job cycles/s ({} in {:.1} s), {} errors, {} empty claims",
                l.workers, l.cycles_per_s, l.cycles, l.seconds, l.errors, l.empty_claims
            );
            if let (Some(c), Some(ms)) = (l.server_cores, l.server_cpu_ms_per_cycle) {
                println!("  server CPU: {c:.2} cores, {ms:.3} ms per job cycle");
            }
            for e in &l.endpoints {
                println!(
                    "  {:<10} {:>8} requests  p50 {:>7.2} ms  p99 {:>7.2} ms  max {:>7.2} ms",
                    e.endpoint, e.requests, e.p50_ms, e.p99_ms, e.max_ms
                );
            }
        }
        levels.push(l);
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({ "levels": levels }))?
        );
    }
    Ok(())
}
