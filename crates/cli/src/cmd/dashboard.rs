//! `flyby dashboard`: the web dashboard of a local database, read-only.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;

use super::remote::DEFAULT_DB;

pub const LONG_ABOUT: &str = "\
Serve the web dashboard of a local database, read-only: studies, fronts, candidates, training \
curves. It prints the URL and a login token made for this run (256 bits; it logs in as an admin \
of the file), then serves until SIGTERM or SIGINT. It reads beside a running `flyby study run` \
(it takes no lock and never writes). For submitting and cancelling, `flyby serve` serves the same \
dashboard at / with the server's tokens.";

#[derive(clap::Args)]
pub struct DashboardArgs {
    /// SQLite database file (must exist)
    #[arg(long, default_value = DEFAULT_DB)]
    pub db: PathBuf,
    /// Address to listen on (loopback by default: anyone who can reach it may try the token)
    #[arg(long, default_value = "127.0.0.1:8090")]
    pub listen: SocketAddr,
}

pub fn run(a: DashboardArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let store = super::study::open_reading(&a.db).await?;
        if !a.listen.ip().is_loopback() {
            tracing::warn!(
                "the dashboard listens on {} (not loopback): anyone who can reach it may try the token",
                a.listen
            );
        }
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("cannot listen on {}", a.listen))?;
        let addr = listener.local_addr()?;
        let access = flyby_dashboard::LocalAccess::new();
        eprintln!(
            "serving {} read-only; log in with the token below (Ctrl-C stops)",
            a.db.display()
        );
        let mut out = std::io::stdout().lock();
        writeln!(out, "dashboard: http://{addr}/")?;
        writeln!(out, "login token: {}", access.token())?;
        out.flush()?;
        drop(out);
        let app = flyby_dashboard::router(store.clone(), Arc::new(access), Default::default());
        axum::serve(listener, app)
            .with_graceful_shutdown(flyby_server::shutdown_signal())
            .await
            .context("serving the dashboard")?;
        store.close().await;
        anyhow::Ok(())
    })
}

/// `flyby bench dashboard`: a generated study rendered by the dashboard.
#[derive(clap::Args)]
pub struct BenchDashboardArgs {
    /// Candidates of the generated study (population x generations)
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(16..=200_000))]
    pub candidates: u64,
    /// Its population
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(8..=1024))]
    pub population: u64,
    /// Timed requests of each page
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub repeats: u64,
    /// Seed of the synthetic training objectives
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Keep the generated database here (for a look in a browser: `flyby dashboard --db`)
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Print the report as JSON
    #[arg(long)]
    pub json: bool,
}

/// One page's timings.
#[derive(serde::Serialize)]
struct PageTiming {
    page: String,
    status: u16,
    bytes: usize,
    /// A fresh read of the store.
    median_ms: f64,
    p90_ms: f64,
    /// The same page again, nothing changed.
    again_median_ms: f64,
}

#[derive(serde::Serialize)]
struct DashboardBench {
    candidates: u64,
    evaluated: u64,
    front: usize,
    generate_s: f64,
    pages: Vec<PageTiming>,
}

/// The quickstart study at `population` x `generations`, its candidates "trained" at once with
/// synthetic training objectives (a seeded draw; the vehicle objectives are the real
/// prepared vehicles'), each generation finished by the study's own NSGA-II step.
async fn generated_study(
    store: &flyby_store::Store,
    population: u64,
    generations: u64,
    seed: u64,
    progress: &indicatif::ProgressBar,
) -> anyhow::Result<i64> {
    use rand::{Rng, SeedableRng};
    let base = include_str!("../../../../configs/studies/quickstart.toml");
    let mut file = flyby_codesign::Study::from_toml_str(base, "quickstart")?.file;
    file.name = format!("generated-{}", population * generations);
    file.search.population = population as usize;
    file.search.generations = generations;
    let text = file.to_toml_string()?;
    let now = flyby_study::now_ms;
    let (id, study) = flyby_study::create_study(store, &text, "generated", "local", now()).await?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for idx in 0..generations as u32 {
        while let Some(job) = store.claim_job("bench", None, Some(id), now(), 3_600_000).await? {
            let vehicle: serde_json::Value = store
                .job(job.job_id)
                .await?
                .vehicle_json
                .as_deref()
                .and_then(|t| serde_json::from_str(t).ok())
                .unwrap_or_default();
            let mut objectives = serde_json::Map::new();
            let mut stderr = serde_json::Map::new();
            for (kind, _) in &study.objectives {
                let v = if kind.needs_training() {
                    rng.random_range(0.2..0.6)
                } else {
                    vehicle.get(kind.name()).and_then(|v| v.as_f64()).unwrap_or(0.0)
                };
                objectives.insert(kind.name().into(), v.into());
                stderr.insert(kind.name().into(), 0.0.into());
            }
            let summary = serde_json::json!({"seeds": [{"seed": seed, "steps": 1000, "stop": "budget",
                "eval": {"episodes": 10, "success_rate": 0.9}}]});
            let metrics = (1..=10)
                .map(|u| serde_json::json!({"seed": seed, "update": u, "steps": 100 * u, "mean_return": f64::from(u), "success_rate": 0.09 * f64::from(u)}).to_string())
                .collect();
            let outcome = flyby_store::JobOutcome {
                objectives_json: serde_json::Value::Object(objectives).to_string(),
                objective_stderr_json: Some(serde_json::Value::Object(stderr).to_string()),
                vehicle_json: None,
                margins_json: None,
                metrics_summary_json: Some(summary.to_string()),
                policy: None,
                metrics,
                completed_by: Some("bench".into()),
                worker_version: Some(env!("CARGO_PKG_VERSION").into()),
                env_steps: Some(1000),
                fidelity: None,
            };
            store
                .complete_job(job.job_id, job.attempt, Some("bench"), None, &outcome, now())
                .await?;
            progress.inc(1);
        }
        // infeasible candidates have no job: count them too
        progress.set_position(store.study(id).await?.candidates_evaluated);
        flyby_study::finish_generation(store, id, &study, idx, now()).await?;
    }
    Ok(id)
}

pub fn bench(a: BenchDashboardArgs) -> anyhow::Result<()> {
    use tower::ServiceExt;
    let generations = a.candidates.div_ceil(a.population);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let dir = tempfile::tempdir()?;
    let db = match &a.keep {
        Some(p) => {
            if p.exists() {
                anyhow::bail!("--keep {}: the file exists (give a new path)", p.display());
            }
            p.clone()
        }
        None => dir.path().join("dashboard-bench.db"),
    };
    rt.block_on(async move {
        let store = flyby_store::Store::open(&db).await?;
        let bar = indicatif::ProgressBar::new(a.population * generations).with_style(
            indicatif::ProgressStyle::with_template("generating {pos}/{len} candidates {wide_bar} {elapsed}")?,
        );
        let started = std::time::Instant::now();
        let id = generated_study(&store, a.population, generations, a.seed, &bar).await?;
        bar.finish_and_clear();
        let generate_s = started.elapsed().as_secs_f64();
        let pareto = flyby_study::report::pareto(&store, id).await?;
        let show = flyby_study::report::show(&store, id).await?;
        let member = pareto.front.first().map_or(1, |m| m.candidate);
        let pages = [
            "/".to_string(),
            format!("/studies/{id}"),
            format!("/studies/{id}?sort=mass_kg&dir=desc&page=40"),
            format!("/candidates/{member}"),
            format!("/live?study={id}"),
            format!("/studies/{id}/pareto.csv"),
        ];
        // Each repeat: a fresh dashboard (nothing cached), a login, then each page twice: the
        // first request reads the store, the second is the same page viewed again.
        let mut cold: Vec<Vec<f64>> = vec![Vec::new(); pages.len()];
        let mut warm: Vec<Vec<f64>> = vec![Vec::new(); pages.len()];
        let mut answers = vec![(0u16, 0usize); pages.len()];
        for _ in 0..a.repeats {
            let access = Arc::new(flyby_dashboard::LocalAccess::new());
            let token = access.token().to_string();
            let app = flyby_dashboard::router(store.clone(), access, Default::default());
            let login = axum::http::Request::post("/login")
                .header("content-type", "application/x-www-form-urlencoded")
                .body(axum::body::Body::from(format!("token={token}")))?;
            let r = app.clone().oneshot(login).await?;
            let cookie = r
                .headers()
                .get("set-cookie")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.split(';').next())
                .context("the login set no cookie")?
                .to_string();
            for (k, page) in pages.iter().enumerate() {
                for times in [&mut cold[k], &mut warm[k]] {
                    let req = axum::http::Request::get(page)
                        .header("cookie", &cookie)
                        .body(axum::body::Body::empty())?;
                    let t = std::time::Instant::now();
                    let r = app.clone().oneshot(req).await?;
                    let status = r.status().as_u16();
                    let body = axum::body::to_bytes(r.into_body(), usize::MAX).await?;
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                    answers[k] = (status, body.len());
                }
            }
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let timings: Vec<PageTiming> = pages
            .iter()
            .enumerate()
            .map(|(k, page)| {
                let p90 = {
                    let mut v = cold[k].clone();
                    v.sort_by(f64::total_cmp);
                    v[((v.len() - 1) as f64 * 0.9).round() as usize]
                };
                PageTiming {
                    page: page.clone(),
                    status: answers[k].0,
                    bytes: answers[k].1,
                    median_ms: median(&mut cold[k]),
                    p90_ms: p90,
                    again_median_ms: median(&mut warm[k]),
                }
            })
            .collect();
        let report = DashboardBench {
            candidates: a.population * generations,
            evaluated: show.candidates_evaluated,
            front: pareto.front.len(),
            generate_s,
            pages: timings,
        };
        store.close().await;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            println!(
                "study of {} candidates ({} finished, {} on the front), generated in {:.1} s; {} requests per page, server time:",
                report.candidates, report.evaluated, report.front, report.generate_s, a.repeats
            );
            println!(
                "{:<44} {:>6} {:>10} {:>10} {:>10} {:>12}",
                "page", "status", "bytes", "median ms", "p90 ms", "again ms"
            );
            for t in &report.pages {
                println!(
                    "{:<44} {:>6} {:>10} {:>10.1} {:>10.1} {:>12.1}",
                    t.page, t.status, t.bytes, t.median_ms, t.p90_ms, t.again_median_ms
                );
            }
        }
        anyhow::Ok(())
    })
}
