//! `study run` / `study resume`: run a study in this process with progress bars, then
//! print and write its results.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::bail;
use flyby_sim::TableCache;
use flyby_store::Store;
use flyby_study::report;
use flyby_study::{GenerationDone, Progress, RunOptions, StudyError};
use flyby_worker::{ClaimedJob, Events, JobEnd, Lease};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::print::{fmt_objectives, plot_front, print_show};
use super::reader::{Reader, export_text};
use super::{DriveArgs, export_format};

/// Progress bars: the generation's candidates and one line per worker.
pub(super) struct Bars {
    multi: MultiProgress,
    generation: ProgressBar,
    workers: Vec<ProgressBar>,
    started: Instant,
}

impl Bars {
    pub(super) fn new(workers: usize) -> Bars {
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

impl Bars {
    /// Clears every bar.
    pub(super) fn finish(&self) {
        self.generation.finish_and_clear();
        for b in &self.workers {
            b.finish_and_clear();
        }
    }

    /// A log line above the bars, or on its own line when stderr is not a terminal.
    pub(super) fn say(&self, line: &str) {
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
    fn race_moved_on(&self, r: &flyby_study::RaceStep) {
        self.say(&format!(
            "generation {}: race rung {}/{}: the better {} of {} train on",
            r.generation + 1,
            r.rung + 1,
            r.rungs,
            r.kept,
            r.of
        ));
    }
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

pub(super) async fn drive(store: &Store, id: i64, args: &DriveArgs) -> anyhow::Result<()> {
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
    bars.finish();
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
