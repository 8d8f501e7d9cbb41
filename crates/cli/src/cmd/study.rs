//! `flyby study run|resume|submit|list|show|watch|cancel`, `flyby pareto export|plot`,
//! `flyby policy export`: co-design studies on the embedded SQLite store, or on a FlyBy server
//! (`--server`). Logic is in `flyby-study`, `flyby-codesign` and `flyby-client`; this module
//! parses, calls and prints.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use flyby_sim::TableCache;
use flyby_store::Store;
use flyby_study::report;
use flyby_study::{GenerationDone, Progress, RunOptions, StudyError};
use flyby_worker::{ClaimedJob, Events, JobEnd, Lease};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::remote::{Source, SourceArgs, WATCH_RETRY_BUDGET, server_url};
use crate::args::{BackendArgs, int_in};
use crate::plot::{self, Panel, Series};

fn workers(s: &str) -> Result<usize, String> {
    int_in(s, 1, flyby_study::MAX_LOCAL_WORKERS as u64).map(|v| v as usize)
}

/// A database id (>= 1).
fn id(s: &str) -> Result<i64, String> {
    int_in(s, 1, i64::MAX as u64).map(|v| v as i64)
}

/// Default database file, in the working directory.
pub const DEFAULT_DB: &str = "flyby.db";

#[derive(clap::Args, Clone, Debug)]
pub struct DbArg {
    /// SQLite database file (created if missing)
    #[arg(long, default_value = DEFAULT_DB)]
    pub db: PathBuf,
}

#[derive(clap::Subcommand)]
pub enum StudyCommand {
    /// Run a whole study in this process, with progress, and print a summary
    Run(RunArgs),
    /// Carry on with a study that was interrupted
    Resume(ResumeArgs),
    /// Submit a study file to a FlyBy server (its workers train it); prints the study's id
    Submit(SubmitArgs),
    /// List the studies of a database or a server
    List(ListArgs),
    /// Show one study's status and progress
    Show(ShowArgs),
    /// Follow a study until it ends: progress bar, each generation's hypervolume; exit status
    /// 0 when it completed, non-zero when it failed or was cancelled
    Watch(WatchArgs),
    /// Cancel a running study (its queued and running candidates stop)
    Cancel(CancelArgs),
    /// Measure objective noise: train the study's centre genome once per seed and report each
    /// objective's spread (to choose seeds per candidate and evaluation episodes)
    Noise(NoiseArgs),
}

#[derive(clap::Args)]
pub struct NoiseArgs {
    /// Study file (its training, evaluation and objectives are used)
    pub file: PathBuf,
    /// Training seeds
    #[arg(long, default_value_t = 5, allow_negative_numbers = true,
          value_parser = |s: &str| int_in(s, 2, flyby_codesign::MAX_TRAINING_SEEDS as u64))]
    pub seeds: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// Study file (TOML; see configs/studies/)
    pub file: PathBuf,
    #[command(flatten)]
    pub drive: DriveArgs,
}

/// How `study run` and `study resume` run a study, and what they write at the end.
#[derive(clap::Args)]
pub struct DriveArgs {
    #[command(flatten)]
    pub db: DbArg,
    /// Candidates trained at once (2 measured 1.15x faster than 1 on 2 cores: BENCHMARKS.md)
    #[arg(long, default_value_t = 2, allow_negative_numbers = true, value_parser = workers)]
    pub workers: usize,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Print the final summary as JSON (the `study show --json` object)
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub outputs: FinalOutputs,
}

/// What a finished run also writes.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct FinalOutputs {
    /// Write the Pareto front here when the study completes (CSV or JSON by extension)
    #[arg(long)]
    pub export: Option<PathBuf>,
    /// Plot the front and the hypervolume here when the study completes (.svg or .png)
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

impl FinalOutputs {
    /// Checked before the study starts.
    fn check(&self) -> anyhow::Result<()> {
        if let Some(p) = &self.export {
            export_format(p)?;
            crate::output::check_writable(p, "--export")?;
        }
        if let Some(p) = &self.plot {
            plot::check_path(p).context("--plot")?;
        }
        Ok(())
    }
}

fn export_format(path: &Path) -> anyhow::Result<&'static str> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("csv") => Ok("csv"),
        Some("json") => Ok("json"),
        _ => bail!(
            "--export {}: the file name must end in .csv or .json",
            path.display()
        ),
    }
}

#[derive(clap::Args)]
pub struct ResumeArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    #[command(flatten)]
    pub drive: DriveArgs,
}

#[derive(clap::Args)]
pub struct SubmitArgs {
    /// Study file (TOML; see configs/studies/), checked here before it is sent
    pub file: PathBuf,
    /// The FlyBy server (http://HOST:PORT)
    #[arg(long, value_name = "URL", value_parser = server_url)]
    pub server: String,
    /// The user role's bearer token
    #[arg(long, env = "FLYBY_USER_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Print `{"id": N}`
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct ListArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct ShowArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    #[command(flatten)]
    pub source: SourceArgs,
    #[arg(long)]
    pub json: bool,
}

fn interval(s: &str) -> Result<f64, String> {
    let v = crate::args::positive_f64(s)?;
    if !(0.1..=3600.0).contains(&v) {
        return Err(format!("must lie in 0.1..=3600 seconds (got {v})"));
    }
    Ok(v)
}

#[derive(clap::Args)]
pub struct WatchArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    #[command(flatten)]
    pub source: SourceArgs,
    /// Seconds between two looks at the study
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true, value_parser = interval)]
    pub interval_s: f64,
    /// Print the final `study show --json` object
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct CancelArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    #[command(flatten)]
    pub source: SourceArgs,
    /// Print `{"id", "status"}`
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Subcommand)]
pub enum ParetoCommand {
    /// The non-dominated set with genome, derived vehicle, objectives, margins, rank, policy id
    Export(ExportArgs),
    /// The front (objective pairs) and hypervolume by generation
    Plot(PlotArgs),
}

#[derive(clap::Args)]
pub struct ExportArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    #[arg(long, value_parser = ["csv", "json"], default_value = "json")]
    pub format: String,
    /// Output file (default: standard output)
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub source: SourceArgs,
}

#[derive(clap::Args)]
pub struct PlotArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    /// Output image (.svg or .png)
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub source: SourceArgs,
}

#[derive(clap::Subcommand)]
pub enum PolicyCommand {
    /// Write a candidate's trained policy to a file that `flyby eval` accepts
    Export(PolicyExportArgs),
}

#[derive(clap::Args)]
pub struct PolicyExportArgs {
    /// Candidate id (from `flyby pareto export`)
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub candidate: i64,
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub source: SourceArgs,
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

async fn open(db: &Path, announce: bool) -> anyhow::Result<Store> {
    let store = Store::open(db).await?;
    if announce {
        let shown = std::path::absolute(db).unwrap_or_else(|_| db.to_path_buf());
        eprintln!("database: {}", shown.display());
    }
    Ok(store)
}

/// An existing database (reading commands never create one).
async fn open_existing(db: &Path) -> anyhow::Result<Store> {
    if !db.exists() {
        bail!("database {} does not exist (give --db)", db.display());
    }
    open(db, false).await
}

pub fn run(cmd: StudyCommand) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        match cmd {
            StudyCommand::Run(a) => {
                let text = std::fs::read_to_string(&a.file)
                    .with_context(|| format!("reading {}", a.file.display()))?;
                // The whole file and the outputs are checked before the database is touched.
                flyby_codesign::Study::from_toml_str(&text, &a.file.display().to_string())?;
                a.drive.outputs.check()?;
                let store = open(&a.drive.db.db, true).await?;
                let (id, _) = flyby_study::create_study(
                    &store,
                    &text,
                    &a.file.display().to_string(),
                    flyby_study::now_ms(),
                )
                .await?;
                eprintln!(
                    "study {id} created; resume with `flyby study resume {id} --db {}`",
                    a.drive.db.db.display()
                );
                drive(&store, id, &a.drive).await
            }
            StudyCommand::Resume(a) => {
                a.drive.outputs.check()?;
                let store = open_existing(&a.drive.db.db).await?;
                drive(&store, a.id, &a.drive).await
            }
            StudyCommand::Submit(a) => submit(a).await,
            StudyCommand::List(a) => {
                let l = match a.source.source()? {
                    Source::Local(db) => report::list(&open_existing(&db).await?).await?,
                    Source::Remote(r) => r.call("listing the studies", || r.client.list_studies()).await?,
                };
                if a.json {
                    println!("{}", serde_json::to_string(&l)?);
                } else {
                    for s in &l.studies {
                        println!("{:>5}  {:<10}  {}", s.id, s.status, s.name);
                    }
                }
                Ok(())
            }
            // Synchronous training on this thread; no store involved.
            StudyCommand::Noise(a) => noise(a),
            StudyCommand::Show(a) => {
                let s = Reader::new(&a.source).await?.show(a.id).await?;
                if a.json {
                    println!("{}", serde_json::to_string(&s)?);
                } else {
                    print_show(&s);
                }
                Ok(())
            }
            StudyCommand::Watch(a) => watch(a).await,
            StudyCommand::Cancel(a) => cancel(a).await,
        }
    })
}

/// A study's reports, from a local database or a server.
enum Reader {
    Local(Store),
    Remote(super::remote::Remote),
}

impl Reader {
    async fn new(source: &SourceArgs) -> anyhow::Result<Reader> {
        Ok(match source.source()? {
            Source::Local(db) => Reader::Local(open_existing(&db).await?),
            Source::Remote(r) => Reader::Remote(r),
        })
    }

    async fn show(&self, id: i64) -> anyhow::Result<flyby_api::StudyShow> {
        Ok(match self {
            Reader::Local(store) => report::show(store, id).await?,
            Reader::Remote(r) => r.call(&format!("study {id}"), || r.client.study(id)).await?,
        })
    }

    /// One look for `study watch`: a server that restarts is waited for.
    async fn poll(&self, id: i64) -> anyhow::Result<flyby_api::StudyShow> {
        match self {
            Reader::Local(_) => self.show(id).await,
            Reader::Remote(r) => {
                r.call_with(
                    &format!("study {id}"),
                    WATCH_RETRY_BUDGET,
                    flyby_client::ClientError::is_transient,
                    || r.client.study(id),
                )
                .await
            }
        }
    }

    async fn export_text(&self, id: i64, format: &str) -> anyhow::Result<String> {
        match self {
            Reader::Local(store) => export_text(store, id, format).await,
            Reader::Remote(r) => {
                let f = if format == "csv" {
                    flyby_client::ParetoFormat::Csv
                } else {
                    flyby_client::ParetoFormat::Json
                };
                r.call(&format!("the Pareto front of study {id}"), || {
                    r.client.pareto_text(id, f)
                })
                .await
            }
        }
    }

    /// What the plot shows: the front, every evaluated candidate's objectives, and the
    /// hypervolume by generation.
    async fn plot_data(&self, id: i64) -> anyhow::Result<PlotData> {
        Ok(match self {
            Reader::Local(store) => {
                let pareto = report::pareto(store, id).await?;
                let evaluated = store
                    .candidates(id, None)
                    .await?
                    .iter()
                    .filter(|c| c.status == flyby_store::CandidateStatus::Evaluated)
                    .filter_map(flyby_study::stored_objectives)
                    .collect();
                let hypervolume = report::hypervolume_by_generation(store, id).await?;
                PlotData {
                    pareto,
                    evaluated,
                    hypervolume,
                }
            }
            Reader::Remote(r) => {
                let what = format!("study {id}");
                let pareto = r.call(&what, || r.client.pareto(id)).await?;
                let evaluated = r
                    .call(&what, || r.client.candidates(id, None))
                    .await?
                    .candidates
                    .into_iter()
                    .filter(|c| c.status == flyby_store::CandidateStatus::Evaluated.as_str())
                    .filter_map(|c| c.objectives)
                    .collect();
                let hypervolume = r
                    .call(&what, || r.client.generations(id))
                    .await?
                    .generations
                    .into_iter()
                    .filter_map(|g| g.hypervolume.map(|h| (g.generation, h)))
                    .collect();
                PlotData {
                    pareto,
                    evaluated,
                    hypervolume,
                }
            }
        })
    }
}

async fn submit(a: SubmitArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    // A fast, clear error for a bad file before anything is sent (the server checks again).
    flyby_codesign::Study::from_toml_str(&text, &a.file.display().to_string())?;
    let r = super::remote::Remote::new(&a.server, a.token.as_deref())?;
    let resp = r
        .call_once(&format!("submitting {}", a.file.display()), || {
            r.client.submit_study_toml(&text)
        })
        .await?;
    if a.json {
        println!("{}", serde_json::json!({ "id": resp.id }));
    } else {
        eprintln!(
            "study {} `{}` submitted ({}); follow it with `flyby study watch {} --server {}`",
            resp.id, resp.name, resp.status, resp.id, a.server
        );
        println!("{}", resp.id);
    }
    Ok(())
}

async fn cancel(a: CancelArgs) -> anyhow::Result<()> {
    let resp = match a.source.source()? {
        Source::Local(db) => {
            let store = open_existing(&db).await?;
            store.cancel_study(a.id, flyby_study::now_ms()).await?;
            flyby_api::CancelResponse {
                id: a.id,
                status: store.study(a.id).await?.status.to_string(),
            }
        }
        Source::Remote(r) => {
            r.call(&format!("cancelling study {}", a.id), || {
                r.client.cancel_study(a.id)
            })
            .await?
        }
    };
    if a.json {
        println!("{}", serde_json::to_string(&resp)?);
    } else {
        println!("study {}: {}", resp.id, resp.status);
    }
    Ok(())
}

/// Candidates counted as done for a study's progress.
fn finished(s: &flyby_api::StudyShow) -> u64 {
    ["evaluated", "infeasible", "failed"]
        .iter()
        .map(|k| s.candidates.get(*k).copied().unwrap_or(0) as u64)
        .sum()
}

async fn watch(a: WatchArgs) -> anyhow::Result<()> {
    let reader = Reader::new(&a.source).await?;
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} {prefix} [{bar:30}] {pos}/{len} candidates {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let say = |line: String| {
        if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
    };
    let mut reported: BTreeSet<u32> = BTreeSet::new();
    let mut first = true;
    let s = loop {
        let s = reader.poll(a.id).await?;
        if first {
            say(format!(
                "study {} `{}`: {} generations of {} candidates, task {}",
                s.id, s.name, s.generations, s.population, s.task
            ));
            first = false;
        }
        bar.set_length(u64::from(s.population) * u64::from(s.generations));
        bar.set_position(finished(&s));
        bar.set_prefix(format!(
            "generation {}/{}",
            (s.generations_completed + 1).min(s.generations),
            s.generations
        ));
        for g in &s.generation_log {
            if g.status == "completed" && reported.insert(g.generation) {
                say(format!(
                    "generation {} done: hypervolume {}",
                    g.generation + 1,
                    g.hypervolume.map_or("-".into(), |h| format!("{h:.6}"))
                ));
                bar.set_message(format!(
                    "| HV {}",
                    g.hypervolume.map_or("-".into(), |h| format!("{h:.4}"))
                ));
            }
        }
        if s.status.is_terminal() {
            break s;
        }
        tokio::time::sleep(Duration::from_secs_f64(a.interval_s)).await;
    };
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        print_show(&s);
    }
    match s.status {
        flyby_api::StudyStatus::Completed => Ok(()),
        flyby_api::StudyStatus::Failed => bail!(
            "study {} failed{}",
            s.id,
            s.failure_reason
                .as_deref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        ),
        other => bail!("study {} {other}", s.id),
    }
}

fn noise(a: NoiseArgs) -> anyhow::Result<()> {
    if !(2..=flyby_codesign::MAX_TRAINING_SEEDS as u64).contains(&a.seeds) {
        bail!(
            "--seeds must lie in 2..={} (got {})",
            flyby_codesign::MAX_TRAINING_SEEDS,
            a.seeds
        );
    }
    let study = flyby_codesign::Study::from_path(&a.file)?;
    let x = study.center_genome();
    let seeds: Vec<u64> = (1..=a.seeds).collect();
    struct Bar(ProgressBar);
    impl flyby_codesign::CandidateHooks for Bar {
        fn update(&mut self, _seed: usize, m: &flyby_rl::UpdateMetrics) {
            self.0.set_position(m.steps);
        }
    }
    let bar = ProgressBar::new(study.train_config.total_steps);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {human_pos}/{human_len} steps (one seed)")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let r =
        flyby_codesign::objective_noise(&study, &x, &seeds, &TableCache::default(), &mut Bar(bar.clone()))?;
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "genome {} over seeds {:?} ({:.0} s)",
            serde_json::Value::Object(r.genome.clone()),
            r.seeds,
            r.wall_s
        );
        println!(
            "  over training seeds (each scored on {} episodes):",
            r.eval_episodes
        );
        for (k, o) in &r.objectives {
            println!(
                "    {k}: mean {:.4}, std {:.4}; std error of a 3-seed mean {:.4} (values {:?})",
                o.mean, o.std, o.std_error_of_mean["3"], o.values
            );
        }
        println!("  over evaluation seeds alone (one policy):");
        for (k, o) in &r.evaluation_only {
            println!(
                "    {k}: mean {:.4}, std {:.4} (values {:?})",
                o.mean, o.std, o.values
            );
        }
    }
    Ok(())
}

fn print_show(s: &flyby_api::StudyShow) {
    println!("study {} `{}`: {}", s.id, s.name, s.status);
    if let Some(r) = &s.failure_reason {
        println!("  reason: {r}");
    }
    println!(
        "  generations {}/{}, candidates finished {} (population {}), task {}",
        s.generations_completed, s.generations, s.candidates_evaluated, s.population, s.task
    );
    let counts: Vec<String> = s.candidates.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("  candidates: {}", counts.join(", "));
    for g in &s.generation_log {
        println!(
            "  generation {:>3}: {:<9} {} candidates, hypervolume {}",
            g.generation,
            g.status,
            g.candidates,
            g.hypervolume.map_or("-".into(), |h| format!("{h:.6}"))
        );
    }
    for o in &s.objectives {
        println!(
            "  best {} ({}): {}",
            o.name,
            o.direction,
            s.best.get(&o.name).map_or("-".into(), |v| format!("{v:.4}"))
        );
    }
}

/// Progress bars: the generation's candidates and one line per worker.
struct Bars {
    multi: MultiProgress,
    generation: ProgressBar,
    workers: Vec<ProgressBar>,
    started: Instant,
}

impl Bars {
    fn new(workers: usize) -> Bars {
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
        let generation = multi.add(ProgressBar::new(0));
        generation.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} {prefix} [{bar:30}] {pos}/{len} candidates {msg}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        let workers = (0..workers)
            .map(|k| {
                let b = multi.add(ProgressBar::new(1));
                b.set_style(
                    ProgressStyle::with_template(
                        "  worker {prefix}: [{bar:20}] {human_pos}/{human_len} steps {msg}",
                    )
                    .expect("valid template")
                    .progress_chars("=> "),
                );
                b.set_prefix(k.to_string());
                b.set_message("idle");
                b
            })
            .collect();
        Bars {
            multi,
            generation,
            workers,
            started: Instant::now(),
        }
    }
}

fn fmt_objectives(o: &std::collections::BTreeMap<String, f64>) -> String {
    o.iter()
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

impl Bars {
    /// A log line above the bars, or on its own line when stderr is not a terminal.
    fn say(&self, line: &str) {
        if self.multi.is_hidden() {
            eprintln!("{line}");
        } else {
            let _ = self.multi.println(line);
        }
    }
}

impl Events for Bars {
    fn job_started(&self, worker: usize, job: &ClaimedJob) {
        if let Some(b) = self.workers.get(worker) {
            b.set_position(0);
            b.set_message(format!(
                "candidate {} {}",
                job.lease.candidate_id,
                job.genome_json.as_deref().unwrap_or("")
            ));
        }
    }
    fn job_steps(&self, worker: usize, _lease: &Lease, seed: usize, steps: u64, budget: u64) {
        if let Some(b) = self.workers.get(worker) {
            b.set_length(budget);
            b.set_position(steps);
            if seed > 0 {
                b.set_prefix(format!("{worker} seed {}", seed + 1));
            }
        }
    }
    fn job_ended(&self, worker: usize, job: &ClaimedJob, end: &JobEnd) {
        let candidate = job.lease.candidate_id;
        if let Some(b) = self.workers.get(worker) {
            b.set_prefix(worker.to_string());
            b.set_message("idle");
            b.set_position(0);
        }
        let line = match end {
            JobEnd::Completed(o) => {
                self.generation.inc(1);
                format!("candidate {candidate}: {}", fmt_objectives(o))
            }
            JobEnd::Failed { reason, retry } => {
                if !retry {
                    self.generation.inc(1);
                }
                format!(
                    "candidate {candidate} failed{}: {reason}",
                    if *retry { " (will retry)" } else { "" }
                )
            }
            JobEnd::LeaseLost | JobEnd::HandedBack | JobEnd::Dropped(_) => {
                format!("candidate {candidate} interrupted")
            }
        };
        self.say(&line);
    }
}

impl Progress for Bars {
    fn generation_started(&self, generation: u32, generations: u32, candidates: usize, finished: usize) {
        self.generation
            .set_prefix(format!("generation {}/{}", generation + 1, generations));
        self.generation.set_length(candidates as u64);
        self.generation.set_position(finished as u64);
    }
    fn generation_done(&self, d: &GenerationDone) {
        self.say(&format!(
            "generation {} done after {:.0} s: hypervolume {}, front {}, best {}",
            d.generation + 1,
            self.started.elapsed().as_secs_f64(),
            d.hypervolume.map_or("-".into(), |h| format!("{h:.6}")),
            d.front_size,
            fmt_objectives(&d.best)
        ));
        self.generation.set_message(format!(
            "| HV {}",
            d.hypervolume.map_or("-".into(), |h| format!("{h:.4}"))
        ));
    }
}

async fn drive(store: &Store, id: i64, args: &DriveArgs) -> anyhow::Result<()> {
    let (workers, json, outputs) = (args.workers, args.json, &args.outputs);
    let backend = args.backend.open()?;
    // On a GPU one cohort trains the generation: one progress line.
    let workers = if backend.gpu().is_some() { 1 } else { workers };
    let stop = crate::signals::stop_flag()?;
    let bars = Arc::new(Bars::new(workers));
    let opts = RunOptions {
        workers,
        backend,
        ..RunOptions::default()
    };
    let started = Instant::now();
    let cancel: Arc<AtomicBool> = stop;
    let res = flyby_study::run_study(store, id, &opts, TableCache::default(), bars.clone(), cancel).await;
    bars.generation.finish_and_clear();
    for b in &bars.workers {
        b.finish_and_clear();
    }
    match res {
        Ok(_) => {}
        Err(e @ StudyError::Interrupted { .. }) => bail!("{e}"),
        Err(e) => return Err(e.into()),
    }
    let s = report::show(store, id).await?;
    if json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        eprintln!("finished in {:.1} s", started.elapsed().as_secs_f64());
        print_show(&s);
        let p = report::pareto(store, id).await?;
        println!(
            "  Pareto front: {} designs (flyby pareto export {id})",
            p.front.len()
        );
        for m in &p.front {
            println!(
                "    candidate {:>4}: {}",
                m.candidate,
                fmt_objectives(&m.objectives)
            );
        }
    }
    if let Some(path) = &outputs.export {
        write_export(store, id, path, export_format(path)?).await?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(path) = &outputs.plot {
        let data = Reader::Local(store.clone()).plot_data(id).await?;
        plot_front(&data, path)?;
    }
    Ok(())
}

async fn write_export(store: &Store, id: i64, path: &Path, format: &str) -> anyhow::Result<()> {
    let text = export_text(store, id, format).await?;
    crate::output::write_atomic(path, text.as_bytes())
}

async fn export_text(store: &Store, id: i64, format: &str) -> anyhow::Result<String> {
    let p = report::pareto(store, id).await?;
    Ok(match format {
        "csv" => p.to_csv(),
        _ => {
            let mut s = serde_json::to_string_pretty(&p)?;
            s.push('\n');
            s
        }
    })
}

pub fn pareto(cmd: ParetoCommand) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        match cmd {
            ParetoCommand::Export(a) => {
                if let Some(o) = &a.out {
                    crate::output::check_writable(o, "--out")?;
                }
                let text = Reader::new(&a.source).await?.export_text(a.id, &a.format).await?;
                match &a.out {
                    Some(path) => crate::output::write_atomic(path, text.as_bytes())?,
                    None => print!("{text}"),
                }
                Ok(())
            }
            ParetoCommand::Plot(a) => {
                plot::check_path(&a.out)?;
                let data = Reader::new(&a.source).await?.plot_data(a.id).await?;
                plot_front(&data, &a.out)
            }
        }
    })
}

/// What `pareto plot` draws.
struct PlotData {
    pareto: flyby_api::ParetoExport,
    /// Objectives of every evaluated candidate.
    evaluated: Vec<BTreeMap<String, f64>>,
    /// (generation, hypervolume) of the generations that have one.
    hypervolume: Vec<(u32, f64)>,
}

fn plot_front(data: &PlotData, out: &Path) -> anyhow::Result<()> {
    let p = &data.pareto;
    let all = &data.evaluated;
    let names: Vec<&str> = p.objectives.iter().map(|o| o.name.as_str()).collect();
    let mut panels = Vec::new();
    let pairs: Vec<(usize, usize)> = if names.len() == 1 {
        Vec::new()
    } else {
        (0..names.len())
            .flat_map(|i| ((i + 1)..names.len()).map(move |j| (i, j)))
            .collect()
    };
    for (i, j) in pairs {
        let pts =
            |set: &mut dyn Iterator<Item = &std::collections::BTreeMap<String, f64>>| -> Vec<(f64, f64)> {
                set.filter_map(|o| Some((*o.get(names[i])?, *o.get(names[j])?)))
                    .collect()
            };
        let mut panel = Panel::new(format!("{} vs {}", names[j], names[i]), names[i], names[j]);
        panel.push(Series::markers("evaluated", pts(&mut all.iter()), 7));
        let mut front = pts(&mut p.front.iter().map(|m| &m.objectives));
        front.sort_by(|a, b| a.0.total_cmp(&b.0));
        panel.push(Series::markers("Pareto front", front, 0));
        panels.push(panel);
    }
    let hv = &data.hypervolume;
    let mut hv_panel = Panel::new("hypervolume by generation", "generation", "hypervolume");
    hv_panel.push(Series::line(
        "hypervolume",
        hv.iter().map(|(g, h)| (f64::from(*g + 1), *h)).collect(),
        1,
    ));
    panels.push(hv_panel);
    let cols = panels.len().min(2);
    plot::draw(out, &panels, cols)?;
    eprintln!("wrote {} ({} front members)", out.display(), p.front.len());
    Ok(())
}

pub fn policy(cmd: PolicyCommand) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        match cmd {
            PolicyCommand::Export(a) => {
                crate::output::check_writable(&a.out, "--out")?;
                let bytes = match a.source.source()? {
                    Source::Local(db) => report::policy(&open_existing(&db).await?, a.candidate).await?,
                    // Checked against the server's SHA-256 header and loaded as a policy first.
                    Source::Remote(r) => {
                        let c = a.candidate;
                        r.call(&format!("the policy of candidate {c}"), || r.client.policy(c))
                            .await?
                    }
                };
                crate::output::write_atomic(&a.out, &bytes)?;
                eprintln!("wrote {} ({} bytes)", a.out.display(), bytes.len());
                Ok(())
            }
        }
    })
}
