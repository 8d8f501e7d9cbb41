//! `flyby evo ...`: multi-objective evolution (NSGA-II) on the standard test problems.

use crate::args::int_in;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use flyby_evo::problems::{PROBLEM_NAMES, Problem};
use flyby_evo::{EvalResult, Nsga2, Nsga2Config, front_objectives, hypervolume, igd, problems};
use serde::Serialize;

use crate::plot::{self, Panel, Series};

#[derive(Subcommand)]
pub enum EvoCommand {
    /// Run NSGA-II on a test problem for several seeds; print per seed the exact hypervolume of the
    /// final non-dominated set, its IGD to the true front and the CPU seconds of the run
    Bench(BenchArgs),
}

#[derive(Args)]
pub struct BenchArgs {
    /// Test problem: zdt1, zdt2, zdt3, zdt4, zdt6, dtlz1, dtlz2, dtlz3, dtlz4, bnh, tnk
    #[arg(long)]
    problem: String,
    /// Population size (and children per generation), 2..=100000
    #[arg(long, default_value_t = 100, allow_negative_numbers = true, value_parser = parse_pop)]
    pop: usize,
    /// Generations, the initial population counting as the first (pop x generations evaluations,
    /// at most 10^9 per seed), 1..=1000000
    #[arg(long, default_value_t = 250, allow_negative_numbers = true, value_parser = parse_generations)]
    generations: u64,
    /// Number of seeds, run one after another on this thread, 1..=10000
    #[arg(long, default_value_t = 10, allow_negative_numbers = true, value_parser = parse_seeds)]
    seeds: u64,
    /// First seed (seeds are first_seed, first_seed + 1, ...; the last must fit in u64)
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = parse_seed)]
    first_seed: u64,
    /// Number of points sampled on the true front for IGD, 2..=1000000
    #[arg(long, default_value_t = 1000, allow_negative_numbers = true, value_parser = parse_front_points)]
    front_points: usize,
    /// Tournaments skip the rank step (pymoo's rule: dominance, then crowding distance)
    #[arg(long)]
    no_tournament_rank: bool,
    /// Print one JSON object {"problem", "ref", "runs": [{"seed", "hv", "igd", "cpu_s"}]} to stdout
    #[arg(long)]
    json: bool,
    /// Draw the first seed's final front against the true front, and its hypervolume by
    /// generation (.svg or .png)
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// Most evaluations (pop x generations) of one seed.
const MAX_EVALUATIONS: u64 = 1_000_000_000;

fn parse_pop(s: &str) -> Result<usize, String> {
    int_in(s, 2, flyby_evo::MAX_NSGA2_POPULATION as u64).map(|v| v as usize)
}
fn parse_generations(s: &str) -> Result<u64, String> {
    int_in(s, 1, 1_000_000)
}
fn parse_seeds(s: &str) -> Result<u64, String> {
    int_in(s, 1, 10_000)
}
fn parse_seed(s: &str) -> Result<u64, String> {
    int_in(s, 0, u64::MAX)
}
fn parse_front_points(s: &str) -> Result<usize, String> {
    int_in(s, 2, 1_000_000).map(|v| v as usize)
}

#[derive(Serialize)]
struct Report {
    problem: String,
    #[serde(rename = "ref")]
    reference: Vec<f64>,
    runs: Vec<Run>,
}

#[derive(Serialize)]
struct Run {
    seed: u64,
    hv: f64,
    igd: f64,
    cpu_s: f64,
}

pub fn run(command: EvoCommand) -> anyhow::Result<()> {
    match command {
        EvoCommand::Bench(args) => bench(args),
    }
}

/// CPU time of the calling thread in seconds (`CLOCK_THREAD_CPUTIME_ID` on Linux, through
/// the `cpu-time` crate); `None` where the platform has no thread CPU clock.
fn thread_cpu_seconds() -> Option<f64> {
    cpu_time::ThreadTime::try_now()
        .ok()
        .map(|t| t.as_duration().as_secs_f64())
}

/// Runs `f`, returning its result and the CPU seconds it took (wall seconds where the thread CPU
/// clock is unavailable: the run is single-threaded).
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let (c0, w0) = (thread_cpu_seconds(), Instant::now());
    let out = f();
    let secs = match (c0, thread_cpu_seconds()) {
        (Some(a), Some(b)) => b - a,
        _ => w0.elapsed().as_secs_f64(),
    };
    (out, secs)
}

fn step_generation(opt: &mut Nsga2, problem: &dyn Problem) -> anyhow::Result<()> {
    let results = opt
        .ask(usize::MAX)
        .into_iter()
        .map(|c| {
            let (f, g) = problem.evaluate(&c.x);
            EvalResult::constrained(c.id, f, g)
        })
        .collect();
    opt.tell(results).context("telling results to NSGA-II")?;
    Ok(())
}

fn bench(args: BenchArgs) -> anyhow::Result<()> {
    let Some(problem) = problems::by_name(&args.problem) else {
        bail!(
            "unknown problem `{}` (known: {})",
            args.problem,
            PROBLEM_NAMES.join(", ")
        );
    };
    if args.seeds == 0 || args.generations == 0 {
        bail!("--seeds and --generations must be at least 1");
    }
    if args.front_points < 2 {
        bail!("--front-points {}: must be at least 2", args.front_points);
    }
    let Some(last_seed) = args.first_seed.checked_add(args.seeds - 1) else {
        bail!(
            "--first-seed {} with --seeds {}: the last seed would exceed {} (the largest seed)",
            args.first_seed,
            args.seeds,
            u64::MAX
        );
    };
    let evals = args.pop as u64 * args.generations;
    if evals > MAX_EVALUATIONS {
        bail!(
            "--pop {} x --generations {} = {evals} evaluations per seed, above the limit of {MAX_EVALUATIONS}",
            args.pop,
            args.generations
        );
    }
    let config = Nsga2Config {
        population: args.pop,
        tournament_rank: !args.no_tournament_rank,
        ..Default::default()
    };
    config.validate().context("--pop")?;
    let reference = problem.hv_reference();
    let front = problem.pareto_front(args.front_points);
    let bar = indicatif::ProgressBar::new(args.seeds);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} seeds {msg}")
            .context("progress style")?,
    );
    let mut runs = Vec::new();
    for seed in args.first_seed..=last_seed {
        let (opt, cpu_s) =
            timed(|| flyby_evo::optimize(problem.as_ref(), config.clone(), seed, args.generations));
        let opt = opt.with_context(|| format!("{} seed {seed}", problem.name()))?;
        let approx = front_objectives(&opt);
        let hv = hypervolume(&approx, &reference).context("hypervolume of the final front")?;
        let igd = if approx.is_empty() {
            bail!("{} seed {seed}: no feasible design found", problem.name());
        } else {
            igd(&approx, &front).context("IGD of the final front")?
        };
        bar.set_message(format!("seed {seed}: HV {hv:.5}"));
        bar.inc(1);
        runs.push(Run { seed, hv, igd, cpu_s });
    }
    bar.finish_and_clear();
    if let Some(path) = &args.plot {
        draw(
            path,
            problem.as_ref(),
            &config,
            args.first_seed,
            args.generations,
            &reference,
            &front,
        )?;
    }
    let report = Report {
        problem: problem.name().to_string(),
        reference,
        runs,
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&report).context("serializing the report")?
        );
        return Ok(());
    }
    println!(
        "{}: NSGA-II pop {} x {} generations ({evals} evaluations), HV reference {:?}",
        report.problem, args.pop, args.generations, report.reference
    );
    println!("{:>6} {:>10} {:>10} {:>9}", "seed", "hv", "igd", "cpu_s");
    for r in &report.runs {
        println!("{:>6} {:>10.5} {:>10.5} {:>9.4}", r.seed, r.hv, r.igd, r.cpu_s);
    }
    let med = |f: fn(&Run) -> f64| median(report.runs.iter().map(f).collect());
    println!(
        "{:>6} {:>10.5} {:>10.5} {:>9.4}",
        "median",
        med(|r| r.hv),
        med(|r| r.igd),
        med(|r| r.cpu_s)
    );
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Final front against the true front (every objective pair), and hypervolume by generation.
fn draw(
    path: &std::path::Path,
    problem: &dyn Problem,
    config: &Nsga2Config,
    seed: u64,
    generations: u64,
    reference: &[f64],
    front: &[Vec<f64>],
) -> anyhow::Result<()> {
    let mut opt = Nsga2::new(problem.spec(), config.clone(), seed).context("starting NSGA-II")?;
    let mut hv_curve = Vec::new();
    while opt.generation() < generations {
        step_generation(&mut opt, problem)?;
        let hv = hypervolume(&front_objectives(&opt), reference).context("hypervolume")?;
        hv_curve.push((opt.generation() as f64, hv));
    }
    let approx = front_objectives(&opt);
    let m = reference.len();
    let mut panels = Vec::new();
    for a in 0..m {
        for b in a + 1..m {
            let mut p = Panel::new(
                format!("{} seed {seed}: final front", problem.name()),
                format!("f{}", a + 1),
                format!("f{}", b + 1),
            );
            p.push(Series::markers(
                "true front",
                front.iter().map(|f| (f[a], f[b])).collect(),
                0,
            ));
            p.push(Series::markers(
                "NSGA-II",
                approx.iter().map(|f| (f[a], f[b])).collect(),
                1,
            ));
            panels.push(p);
        }
    }
    let mut p = Panel::new(
        format!("{}: hypervolume by generation", problem.name()),
        "generation",
        "HV",
    );
    p.push(Series::line(format!("seed {seed}"), hv_curve, 1));
    panels.push(p);
    let cols = panels.len().min(2);
    plot::draw(path, &panels, cols).with_context(|| format!("drawing {}", path.display()))
}
