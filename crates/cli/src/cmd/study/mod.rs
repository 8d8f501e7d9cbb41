//! `flyby study run|resume|submit|list|show|watch|cancel`, `flyby pareto export|plot`,
//! `flyby policy export`: co-design studies on the embedded SQLite store, or on a FlyBy server
//! (`--server`). Logic is in `flyby-study`, `flyby-codesign` and `flyby-client`; this module
//! parses, calls and prints.

pub mod bench;
mod compare;
mod drive;
mod noise;
mod print;
mod reader;
mod submit;
mod watch;

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use flyby_store::Store;
use flyby_study::report;

use crate::args::{BackendArgs, int_in};
use crate::cmd::remote::{DbArg, Source, SourceArgs, server_url};
use crate::output::Input;
use crate::plot::{self};

use drive::drive;
use noise::noise;
use print::{plot_front, print_show};
use reader::Reader;
use submit::{cancel, submit};
use watch::watch;

/// The steps bar a one-vehicle training (`study compare`, `study noise`) shows, as the
/// library's per-update hook.
struct StepsBar(indicatif::ProgressBar);

impl StepsBar {
    /// A bar over `total` steps, `what` naming the run on the bar's right.
    fn new(total: u64, what: &str) -> Self {
        let bar = indicatif::ProgressBar::new(total);
        bar.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "{{elapsed_precise}} [{{bar:30}}] {{human_pos}}/{{human_len}} steps ({what})"
            ))
            .expect("valid template")
            .progress_chars("=> "),
        );
        StepsBar(bar)
    }

    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl flyby_codesign::CandidateHooks for StepsBar {
    fn update(&mut self, _seed: usize, m: &flyby_rl::UpdateMetrics) {
        self.0.set_position(m.steps);
    }
}

fn workers(s: &str) -> Result<usize, String> {
    int_in(s, 1, flyby_study::MAX_LOCAL_WORKERS as u64).map(|v| v as usize)
}

/// A database id (>= 1).
fn id(s: &str) -> Result<i64, String> {
    int_in(s, 1, i64::MAX as u64).map(|v| v as i64)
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
    /// List a study's candidates: status, what each training started from, the environment
    /// steps it cost, objectives (`--json`: the API's candidate objects)
    Candidates(CandidatesArgs),
    /// Follow a study until it ends: progress bar, each generation's hypervolume; exit status
    /// 0 when it completed, non-zero when it failed or was cancelled
    Watch(WatchArgs),
    /// Cancel a running study (its queued and running candidates stop)
    Cancel(CancelArgs),
    /// Measure objective noise: train the study's centre genome once per seed and report each
    /// objective's spread (to choose seeds per candidate and evaluation episodes)
    Noise(NoiseArgs),
    /// Train a baseline vehicle (default: the stock quad450) exactly as the study trains a
    /// candidate, and say which front members dominate it, with the numbers
    Compare(CompareArgs),
}

#[derive(clap::Args)]
pub struct CompareArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    /// A vehicle preset name or vehicle file
    #[arg(long, default_value = "quad450")]
    pub baseline: String,
    #[command(flatten)]
    pub db: DbArg,
    /// Also draw the front with the baseline marked (.svg or .png)
    #[arg(long)]
    pub plot: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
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
    /// Checked before the study starts: each can be written and none names an input.
    fn check(&self, inputs: &[Input<'_>]) -> anyhow::Result<()> {
        if let Some(p) = &self.export {
            crate::output::not_an_input(p, "--export", inputs)?;
            export_format(p)?;
            crate::output::check_writable(p, "--export")?;
        }
        if let Some(p) = &self.plot {
            crate::output::not_an_input(p, "--plot", inputs)?;
            plot::check_path(p).context("--plot")?;
        }
        if let (Some(e), Some(p)) = (&self.export, &self.plot) {
            crate::output::not_an_input(p, "--plot", &[Input::File(e)])?;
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
    /// The FlyBy server (http://HOST:PORT or https://...)
    #[arg(long, value_name = "URL", value_parser = server_url)]
    pub server: String,
    #[command(flatten)]
    pub credentials: crate::cmd::remote::UserCredentials,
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

#[derive(clap::Args)]
pub struct CandidatesArgs {
    #[arg(allow_negative_numbers = true, value_parser = id)]
    pub id: i64,
    /// Only this generation's (0 = the initial population)
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 0, u32::MAX as u64).map(|v| v as u32))]
    pub generation: Option<u32>,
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

/// The database a study runs on, opened as its one writer: while this command runs, a
/// server or another run on the same file is refused, and this one is refused while they run.
async fn open_writer(db: &Path, command: &str) -> anyhow::Result<Store> {
    let store = Store::open_exclusive(db, command).await?;
    let shown = std::path::absolute(db).unwrap_or_else(|_| db.to_path_buf());
    eprintln!("database: {}", shown.display());
    Ok(store)
}

fn must_exist(db: &Path) -> anyhow::Result<()> {
    if !db.exists() {
        bail!("database {} does not exist (give --db)", db.display());
    }
    Ok(())
}

/// An existing database, read only: reading commands never create, write or migrate one, and
/// work on a file they may not write.
pub(crate) async fn open_reading(db: &Path) -> anyhow::Result<Store> {
    must_exist(db)?;
    Ok(Store::open_read_only(db).await?)
}

/// An existing database, for a single change beside whatever else runs on it (`study cancel`).
async fn open_existing(db: &Path) -> anyhow::Result<Store> {
    must_exist(db)?;
    Ok(Store::open(db).await?)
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
                a.drive
                    .outputs
                    .check(&[Input::File(&a.file), Input::Database(&a.drive.db.db)])?;
                let store = open_writer(&a.drive.db.db, "flyby study run").await?;
                let (id, _) = flyby_study::create_study(
                    &store,
                    &text,
                    &a.file.display().to_string(),
                    "local",
                    flyby_study::now_ms(),
                )
                .await?;
                eprintln!(
                    "study {id} created; resume with `flyby study resume {id} --db {}`",
                    a.drive.db.db.display()
                );
                // Closed before exit: the WAL is written back and removed (a runtime shut
                // down under open connections leaves it for the next opener to replay).
                let done = drive(&store, id, &a.drive).await;
                store.close().await;
                done
            }
            StudyCommand::Resume(a) => {
                a.drive.outputs.check(&[Input::Database(&a.drive.db.db)])?;
                must_exist(&a.drive.db.db)?;
                let store = open_writer(&a.drive.db.db, "flyby study resume").await?;
                let done = drive(&store, a.id, &a.drive).await;
                store.close().await;
                done
            }
            StudyCommand::Submit(a) => submit(a).await,
            StudyCommand::List(a) => {
                let l = match a.source.source()? {
                    Source::Local(db) => {
                        let store = open_reading(&db).await?;
                        let l = report::list(&store).await;
                        store.close().await;
                        l?
                    }
                    Source::Remote(r) => r.call("listing the studies", || r.client.list_studies()).await?,
                };
                if a.json {
                    println!("{}", serde_json::to_string(&l)?);
                } else {
                    for s in &l.studies {
                        println!("{:>5}  {:<10}  {}", s.id, s.status, flyby_api::printable(&s.name));
                    }
                }
                Ok(())
            }
            // Synchronous training on this thread; no store involved.
            StudyCommand::Noise(a) => noise(a),
            StudyCommand::Compare(a) => compare::compare(a).await,
            StudyCommand::Show(a) => {
                let r = Reader::new(&a.source).await?;
                let s = r.show(a.id).await;
                r.close().await;
                let s = s?;
                if a.json {
                    println!("{}", serde_json::to_string(&s)?);
                } else {
                    print_show(&s);
                }
                Ok(())
            }
            StudyCommand::Candidates(a) => {
                let r = Reader::new(&a.source).await?;
                let list = r.candidates(a.id, a.generation).await;
                r.close().await;
                let list = list?;
                if a.json {
                    println!("{}", serde_json::to_string(&list)?);
                } else {
                    print::print_candidates(&list);
                }
                Ok(())
            }
            StudyCommand::Watch(a) => watch(a).await,
            StudyCommand::Cancel(a) => cancel(a).await,
        }
    })
}

pub fn pareto(cmd: ParetoCommand) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        match cmd {
            ParetoCommand::Export(a) => {
                if let Some(o) = &a.out {
                    crate::output::not_an_input(o, "--out", &a.source.inputs())?;
                    crate::output::check_writable(o, "--out")?;
                }
                let r = Reader::new(&a.source).await?;
                let text = r.export_text(a.id, &a.format).await;
                r.close().await;
                let text = text?;
                match &a.out {
                    Some(path) => crate::output::write_atomic(path, text.as_bytes())?,
                    None => print!("{text}"),
                }
                Ok(())
            }
            ParetoCommand::Plot(a) => {
                crate::output::not_an_input(&a.out, "--out", &a.source.inputs())?;
                plot::check_path(&a.out)?;
                let r = Reader::new(&a.source).await?;
                let data = r.plot_data(a.id).await;
                r.close().await;
                let data = data?;
                plot_front(&data, &a.out)
            }
        }
    })
}

pub fn policy(cmd: PolicyCommand) -> anyhow::Result<()> {
    let rt = runtime()?;
    rt.block_on(async move {
        match cmd {
            PolicyCommand::Export(a) => {
                crate::output::not_an_input(&a.out, "--out", &a.source.inputs())?;
                crate::output::check_writable(&a.out, "--out")?;
                let bytes = match a.source.source()? {
                    Source::Local(db) => {
                        let store = open_reading(&db).await?;
                        let p = report::policy(&store, a.candidate).await;
                        store.close().await;
                        p?
                    }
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
