//! `flyby bench study`: a study file run under several training settings and seeds, side by
//! side (`flyby_study::bench`), printed as a table and optionally written as JSON.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use flyby_study::RunOptions;
use flyby_study::bench::{BenchReport, Setting, bench_settings, combine};

use super::drive::Bars;
use crate::args::BackendArgs;

/// `flyby bench study`.
#[derive(clap::Args)]
pub struct BenchStudyArgs {
    /// The study file
    pub study: PathBuf,
    /// Training settings to compare: none, parent, nearest, each optionally with `:STEPS`
    /// (its inherit budget per training seed), then optionally `+race:SHARES:KEEP` (a race
    /// with rungs at the `/`-separated budget shares: `parent+race:0.25:0.5`; `race:0.25:0.5`
    /// alone races from scratch); the first is the baseline of the ratios
    #[arg(long, value_delimiter = ',', default_values_t = ["none".to_string(), "parent".to_string(), "nearest".to_string()])]
    pub settings: Vec<String>,
    /// Study seeds (`[search] seed`), one run of every setting each
    #[arg(long, value_delimiter = ',', default_values_t = [1u64, 2, 3])]
    pub seeds: Vec<u64>,
    /// The hypervolume reference point in minimisation form (maximised objectives negated),
    /// one value per objective; default: derived from this sitting's runs
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub reference: Option<Vec<f64>>,
    /// Candidates trained at once
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub workers: u64,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Run nothing: join the runs of reports written earlier with `--out` (sittings of one
    /// study, each setting and seed in one of them) into one report, every front measured
    /// against one reference point (`--reference`, else derived from all of their runs)
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["settings", "seeds", "workers"])]
    pub combine: Vec<PathBuf>,
    /// Also write the report as JSON to this file
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the report as JSON instead of a table
    #[arg(long)]
    pub json: bool,
}

pub fn bench(a: BenchStudyArgs) -> anyhow::Result<()> {
    let study = flyby_codesign::Study::from_path(&a.study)?;
    let report = if a.combine.is_empty() {
        run(&a, &study)?
    } else {
        let mut reports = Vec::new();
        for p in &a.combine {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("--combine: reading {}", p.display()))?;
            let r: BenchReport = serde_json::from_str(&text).with_context(|| {
                format!(
                    "--combine: {} is not a `flyby bench study --out` report",
                    p.display()
                )
            })?;
            if r.study != study.file.name {
                anyhow::bail!(
                    "--combine: {} is a report of study `{}`, not of {} (`{}`)",
                    p.display(),
                    r.study,
                    a.study.display(),
                    study.file.name
                );
            }
            reports.push(r);
        }
        combine(reports, a.reference.as_deref())?
    };
    if let Some(p) = &a.out {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_report(&report);
    }
    Ok(())
}

/// Runs every setting for every seed.
fn run(a: &BenchStudyArgs, study: &flyby_codesign::Study) -> anyhow::Result<BenchReport> {
    let settings: Vec<Setting> = a
        .settings
        .iter()
        .map(|s| Setting::parse(s).map_err(|e| anyhow::anyhow!("--settings: {e}")))
        .collect::<anyhow::Result<_>>()?;
    if a.seeds.is_empty() {
        anyhow::bail!("--seeds: give at least one seed");
    }
    let backend = a.backend.open()?;
    let workers = if backend.gpu().is_some() {
        1
    } else {
        a.workers as usize
    };
    let opts = RunOptions {
        workers,
        backend,
        ..RunOptions::default()
    };
    let bars = Arc::new(Bars::new(workers));
    let say = bars.clone();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let report = rt.block_on(bench_settings(
        study,
        &settings,
        &a.seeds,
        a.reference.as_deref(),
        &opts,
        bars.clone(),
        &move |setting: &str, seed: u64| say.say(&format!("run: {setting}, study seed {seed}")),
    ))?;
    bars.finish();
    Ok(report)
}

fn print_report(r: &BenchReport) {
    println!("study `{}`, objectives {}", r.study, r.objectives.join(", "));
    println!("common reference point (minimisation form): {:?}", r.reference);
    // the setting column as wide as its longest name (`parent:200000+race:0.25/0.5:0.5`)
    let w = r
        .runs
        .iter()
        .map(|run| run.setting.len())
        .chain([7])
        .max()
        .unwrap_or(7);
    println!(
        "{:<w$} {:>5} {:>12} {:>8} {:>8} {:>6} {:>10} {:>12} {:>10}",
        "setting", "seed", "env steps", "wall s", "trained", "front", "HV", "HV/M steps", "fresh HV"
    );
    for run in &r.runs {
        println!(
            "{:<w$} {:>5} {:>12} {:>8.1} {:>5}/{:<2} {:>6} {:>10.5} {:>12.5} {:>10.5}",
            run.setting,
            run.seed,
            run.env_steps,
            run.wall_s,
            run.inherited,
            run.trained,
            run.front_size,
            run.hypervolume,
            run.hypervolume_per_msteps,
            run.fresh_hypervolume
        );
    }
    println!(
        "{:<w$} {:>14} {:>9} {:>12} {:>22} {:>12} {:>8} {:>8} {:>12} {:>8}",
        "median",
        "env steps",
        "wall s",
        "HV",
        "HV range",
        "HV/M steps",
        "steps x",
        "HV x",
        "fresh HV",
        "fresh x"
    );
    for s in &r.summary {
        println!(
            "{:<w$} {:>14.0} {:>9.1} {:>12.5} {:>10.5}..{:<10.5} {:>12.5} {:>8.3} {:>8.3} {:>12.5} {:>8.3}",
            s.setting,
            s.median_env_steps,
            s.median_wall_s,
            s.median_hypervolume,
            s.hypervolume_range.0,
            s.hypervolume_range.1,
            s.median_hypervolume_per_msteps,
            s.env_steps_vs_first,
            s.hypervolume_vs_first,
            s.median_fresh_hypervolume,
            s.fresh_hypervolume_vs_first
        );
    }
    println!(
        "fresh HV: the same front members scored on held-out episodes the study never flew \
         (evaluation seed + 1)"
    );
}
