//! `flyby bench study`: one study file run under several training settings and seeds, side by
//! side, in one sitting: what each setting costs (environment steps, wall time) and what it
//! finds (the hypervolume of its front against one reference point common to every run).
//! Each run is a real local study on its own in-memory store, through the same runner as
//! `flyby study run`.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use flyby_codesign::{Inheritance, RacingSection, Study};
use flyby_sim::TableCache;
use flyby_store::Store;
use serde::{Deserialize, Serialize};

use crate::error::StudyError;
use crate::orchestrator::{create_study, feasible_points};
use crate::runner::{Progress, RunOptions, run_study};

/// One training setting to compare.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Setting {
    /// `[training] inherit`.
    pub inherit: Inheritance,
    /// `[training] inherit_steps` (absent: the study's default).
    pub inherit_steps: Option<u64>,
    /// `[training] racing` (absent: no race).
    pub racing: Option<RacingSection>,
}

impl Setting {
    /// `none`, `parent`, `nearest`, with `:STEPS` for the inherit budget (`parent:100000`),
    /// then optionally `+race:SHARES:KEEP` for a race with rungs at the `/`-separated budget
    /// shares (`parent+race:0.25:0.5`, `none+race:0.25/0.5:0.5`; `race:...` alone is
    /// `none+race:...`).
    pub fn parse(text: &str) -> Result<Setting, String> {
        let (warm, race) = match text.split_once("race:") {
            Some((w, r)) => (w.strip_suffix('+').unwrap_or(w), Some(r)),
            None => (text, None),
        };
        let warm = if warm.is_empty() { "none" } else { warm };
        let (rule, steps) = match warm.split_once(':') {
            Some((r, s)) => (
                r,
                Some(
                    s.parse::<u64>()
                        .map_err(|_| format!("`{text}`: the inherit budget after `:` must be an integer"))?,
                ),
            ),
            None => (warm, None),
        };
        let inherit = match rule {
            "none" => Inheritance::None,
            "parent" => Inheritance::Parent,
            "nearest" => Inheritance::Nearest,
            _ => {
                return Err(format!(
                    "`{text}`: must be none, parent or nearest, optionally with :STEPS, then optionally +race:SHARES:KEEP"
                ));
            }
        };
        if inherit == Inheritance::None && steps.is_some() {
            return Err(format!("`{text}`: none has no inherit budget"));
        }
        let racing = match race {
            None => None,
            Some(r) => {
                let (shares, keep) = r
                    .rsplit_once(':')
                    .ok_or_else(|| format!("`{text}`: a race is race:SHARES:KEEP, e.g. race:0.25:0.5"))?;
                let rungs = shares
                    .split('/')
                    .map(|v| v.parse::<f64>())
                    .collect::<Result<Vec<f64>, _>>()
                    .map_err(|_| format!("`{text}`: race shares must be numbers separated by /"))?;
                let keep = keep
                    .parse::<f64>()
                    .map_err(|_| format!("`{text}`: the race's keep share must be a number"))?;
                Some(RacingSection { rungs, keep })
            }
        };
        Ok(Setting {
            inherit,
            inherit_steps: steps,
            racing,
        })
    }

    /// Its name as [`Setting::parse`] reads it.
    pub fn name(&self) -> String {
        let warm = match self.inherit_steps {
            Some(s) => format!("{}:{s}", self.inherit.name()),
            None => self.inherit.name().to_string(),
        };
        match &self.racing {
            None => warm,
            Some(r) => {
                let shares: Vec<String> = r.rungs.iter().map(|v| v.to_string()).collect();
                format!("{warm}+race:{}:{}", shares.join("/"), r.keep)
            }
        }
    }
}

/// One study run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchRun {
    pub setting: String,
    pub seed: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    /// Candidates trained (evaluated or failed), and how many started from a relative.
    pub trained: usize,
    pub inherited: usize,
    pub front_size: usize,
    /// Hypervolume of the run's feasible front against [`BenchReport::reference`].
    pub hypervolume: f64,
    /// `hypervolume` per million environment steps.
    pub hypervolume_per_msteps: f64,
    /// The hypervolume of the same front members scored again on held-out episodes the study
    /// never flew (its evaluation seed plus one): members whose fresh success rate misses the
    /// mission constraint drop out. A front selected on noisy scores looks better on the
    /// episodes it was selected on than on fresh ones; this is the figure to compare.
    #[serde(default)]
    pub fresh_hypervolume: f64,
    /// Every feasible evaluated candidate's objectives, in minimisation form (maximised
    /// objectives negated): what the front and the derived reference point are taken from,
    /// kept so runs of separate sittings can be measured again against one point
    /// ([`combine`]).
    #[serde(default)]
    pub feasible: Vec<Vec<f64>>,
    /// The front members' objectives on the fresh episodes (minimisation form), those that
    /// still fly the mission there.
    #[serde(default)]
    pub fresh_front: Vec<Vec<f64>>,
}

/// Medians of one setting over the seeds, and their ratios to the first setting's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchSummary {
    pub setting: String,
    pub median_env_steps: f64,
    pub median_wall_s: f64,
    pub median_hypervolume: f64,
    /// Smallest and largest hypervolume over the seeds.
    pub hypervolume_range: (f64, f64),
    pub median_hypervolume_per_msteps: f64,
    pub env_steps_vs_first: f64,
    pub hypervolume_vs_first: f64,
    /// Median and range of [`BenchRun::fresh_hypervolume`], and its ratio to the first's.
    #[serde(default)]
    pub median_fresh_hypervolume: f64,
    #[serde(default)]
    pub fresh_hypervolume_range: (f64, f64),
    #[serde(default)]
    pub fresh_hypervolume_vs_first: f64,
}

/// Every run and each setting's summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    pub study: String,
    pub objectives: Vec<String>,
    /// The common reference point, in minimisation form (maximised objectives negated): the
    /// one given, else each objective's worst feasible value over every run plus 10 % of its
    /// range over them.
    pub reference: Vec<f64>,
    pub runs: Vec<BenchRun>,
    /// Derived from `runs` (a ratio to a baseline of 0 is NaN, written as null): not read
    /// back by [`combine`].
    #[serde(default, skip_deserializing)]
    pub summary: Vec<BenchSummary>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Runs `study` once per setting and seed (the study file's `[search] seed` replaced), each
/// to completion on its own in-memory store with `opts`; `progress` hears every run's
/// events and `started(setting, seed)` each run's start. `reference` (minimisation form, one
/// value per objective) replaces the common reference point derived from the runs, so two
/// sittings can be compared.
pub async fn bench_settings(
    study: &Study,
    settings: &[Setting],
    seeds: &[u64],
    reference: Option<&[f64]>,
    opts: &RunOptions,
    progress: Arc<dyn Progress>,
    started: &(dyn Fn(&str, u64) + Sync),
) -> Result<BenchReport, StudyError> {
    let tables = TableCache::default();
    let mut runs = Vec::new();
    for s in settings {
        for &seed in seeds {
            let mut file = study.file.clone();
            file.search.seed = seed;
            file.training.inherit = s.inherit;
            file.training.inherit_steps = s.inherit_steps;
            file.training.racing = s.racing.clone();
            let text = file.to_toml_string()?;
            started(&s.name(), seed);
            let store = Store::open_memory().await?;
            let begun = Instant::now();
            let (id, variant) = create_study(&store, &text, "bench", "local", crate::now_ms()).await?;
            run_study(
                &store,
                id,
                opts,
                tables.clone(),
                progress.clone(),
                Arc::new(AtomicBool::new(false)),
            )
            .await?;
            let wall_s = begun.elapsed().as_secs_f64();
            let rows = store.candidates(id, None).await?;
            let feasible = feasible_points(&variant, &rows);
            let points: Vec<Vec<f64>> = feasible.iter().map(|p| p.2.clone()).collect();
            let mut fresh_front = Vec::new();
            for i in flyby_evo::non_dominated(&points) {
                if let Some(p) = fresh_score(&store, &variant, &rows, feasible[i].0, &tables).await? {
                    fresh_front.push(p);
                }
            }
            runs.push(BenchRun {
                setting: s.name(),
                seed,
                env_steps: rows.iter().filter_map(|r| r.env_steps).sum(),
                wall_s,
                trained: rows.iter().filter(|r| r.job_id.is_some()).count(),
                inherited: rows.iter().filter(|r| r.inherited_from.is_some()).count(),
                front_size: 0,
                hypervolume: 0.0,
                hypervolume_per_msteps: 0.0,
                fresh_hypervolume: 0.0,
                feasible: points,
                fresh_front,
            });
            store.close().await;
        }
    }
    measure(
        study.file.name.clone(),
        study.objective_names().iter().map(|s| s.to_string()).collect(),
        runs,
        reference,
    )
}

/// Candidate `id`'s stored policy scored on fresh held-out episodes
/// ([`flyby_codesign::rescore`] with the study's evaluation seed plus one), its training
/// objectives replaced in the stored set: its minimisation vector, or `None` when it misses
/// the mission constraint there.
async fn fresh_score(
    store: &Store,
    study: &Study,
    rows: &[flyby_store::CandidateRow],
    id: i64,
    tables: &TableCache,
) -> Result<Option<Vec<f64>>, StudyError> {
    let row = rows.iter().find(|r| r.id == id).expect("a feasible point's row");
    let (Some(job), Some(mut objectives)) = (row.job_id, crate::orchestrator::stored_objectives(row)) else {
        return Ok(None);
    };
    let spec: flyby_codesign::CandidateSpec = serde_json::from_str(&store.job(job).await?.payload_json)
        .map_err(|e| StudyError::Corrupt {
            study: row.study_id,
            detail: format!("job {job} payload: {e}"),
        })?;
    let bytes = store.policy_bytes(id).await?.2;
    let policy = flyby_rl::Policy::from_bytes(&bytes, std::path::Path::new(&format!("candidate {id}")))?;
    let (seed, tables) = (spec.eval_seed.wrapping_add(1), tables.clone());
    let fresh = tokio::task::spawn_blocking(move || flyby_codesign::rescore(&spec, &policy, seed, &tables))
        .await
        .map_err(|e| StudyError::NotAvailable(format!("rescoring candidate {id}: {e}")))??;
    if !study.flies_mission(fresh.success_rate) {
        return Ok(None);
    }
    objectives.extend(fresh.objectives);
    Ok(crate::orchestrator::minimization_vector(study, &objectives))
}

/// Joins the runs of earlier reports (each written by [`bench_settings`], in the order given)
/// into one report, every front measured again against one reference point: `reference`, else
/// the one derived from all of their runs, as one sitting would. The reports must be of one study with the same
/// objectives, and no setting and seed may be in two of them. Settings are summarised in the
/// order they first appear; the first is the baseline.
pub fn combine(reports: Vec<BenchReport>, reference: Option<&[f64]>) -> Result<BenchReport, StudyError> {
    let bad = |why: String| {
        Err(StudyError::NotAvailable(format!(
            "combining bench reports: {why}"
        )))
    };
    let Some(first) = reports.first() else {
        return bad("give at least one report".into());
    };
    let (study, objectives) = (first.study.clone(), first.objectives.clone());
    let mut runs: Vec<BenchRun> = Vec::new();
    for r in reports {
        if r.study != study || r.objectives != objectives {
            return bad(format!(
                "report of study `{}` ({}) does not match `{study}` ({})",
                r.study,
                r.objectives.join(", "),
                objectives.join(", ")
            ));
        }
        for run in r.runs {
            if runs
                .iter()
                .any(|o| o.setting == run.setting && o.seed == run.seed)
            {
                return bad(format!(
                    "setting `{}` with study seed {} is in two reports",
                    run.setting, run.seed
                ));
            }
            if run.front_size > 0 && run.feasible.is_empty() {
                return bad(format!(
                    "setting `{}` seed {}: the report holds no objectives (written before they were kept)",
                    run.setting, run.seed
                ));
            }
            runs.push(run);
        }
    }
    measure(study, objectives, runs, reference)
}

/// Each run's front and hypervolume against `reference` (or the point derived from every
/// run's feasible candidates),
/// and each setting's medians, in the order the settings first appear.
fn measure(
    study: String,
    objectives: Vec<String>,
    mut runs: Vec<BenchRun>,
    reference: Option<&[f64]>,
) -> Result<BenchReport, StudyError> {
    let m = objectives.len();
    if let Some(r) = reference
        && (r.len() != m || r.iter().any(|v| !v.is_finite()))
    {
        return Err(StudyError::NotAvailable(format!(
            "reference point: must have {m} finite values, one per objective (got {r:?})"
        )));
    }
    if let Some(run) = runs.iter().find(|r| {
        r.feasible
            .iter()
            .any(|p| p.len() != m || p.iter().any(|v| !v.is_finite()))
    }) {
        return Err(StudyError::NotAvailable(format!(
            "setting `{}` seed {}: a candidate's objectives are not {m} finite values",
            run.setting, run.seed
        )));
    }
    let all: Vec<&Vec<f64>> = runs.iter().flat_map(|r| r.feasible.iter()).collect();
    let derived: Vec<f64> = (0..m)
        .map(|j| {
            let hi = all.iter().map(|p| p[j]).fold(f64::NEG_INFINITY, f64::max);
            let lo = all.iter().map(|p| p[j]).fold(f64::INFINITY, f64::min);
            if !hi.is_finite() {
                return 0.0;
            }
            let range = hi - lo;
            hi + if range > 0.0 {
                0.1 * range
            } else {
                (0.1 * hi.abs()).max(1e-6)
            }
        })
        .collect();
    let reference = reference.map_or(derived, <[f64]>::to_vec);
    for run in &mut runs {
        let front: Vec<&Vec<f64>> = flyby_evo::non_dominated(&run.feasible)
            .into_iter()
            .map(|i| &run.feasible[i])
            .collect();
        run.front_size = front.len();
        run.hypervolume = if front.is_empty() {
            0.0
        } else {
            flyby_evo::hypervolume(&front, &reference)?
        };
        run.hypervolume_per_msteps = run.hypervolume / (run.env_steps.max(1) as f64 / 1e6);
        let fresh: Vec<&Vec<f64>> = flyby_evo::non_dominated(&run.fresh_front)
            .into_iter()
            .map(|i| &run.fresh_front[i])
            .collect();
        run.fresh_hypervolume = if fresh.is_empty() {
            0.0
        } else {
            flyby_evo::hypervolume(&fresh, &reference)?
        };
    }
    let mut order: Vec<String> = Vec::new();
    for r in &runs {
        if !order.contains(&r.setting) {
            order.push(r.setting.clone());
        }
    }
    let mut summary: Vec<BenchSummary> = Vec::new();
    for setting in order {
        let rs: Vec<&BenchRun> = runs.iter().filter(|r| r.setting == setting).collect();
        let hv: Vec<f64> = rs.iter().map(|r| r.hypervolume).collect();
        let steps = median(rs.iter().map(|r| r.env_steps as f64).collect());
        let hv_med = median(hv.clone());
        let fresh: Vec<f64> = rs.iter().map(|r| r.fresh_hypervolume).collect();
        let fresh_med = median(fresh.clone());
        let (first_steps, first_hv, first_fresh) = summary.first().map_or((steps, hv_med, fresh_med), |f| {
            (
                f.median_env_steps,
                f.median_hypervolume,
                f.median_fresh_hypervolume,
            )
        });
        summary.push(BenchSummary {
            setting,
            median_env_steps: steps,
            median_wall_s: median(rs.iter().map(|r| r.wall_s).collect()),
            median_hypervolume: hv_med,
            hypervolume_range: (
                hv.iter().copied().fold(f64::INFINITY, f64::min),
                hv.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ),
            median_hypervolume_per_msteps: median(rs.iter().map(|r| r.hypervolume_per_msteps).collect()),
            env_steps_vs_first: steps / first_steps,
            hypervolume_vs_first: hv_med / first_hv,
            median_fresh_hypervolume: fresh_med,
            fresh_hypervolume_range: (
                fresh.iter().copied().fold(f64::INFINITY, f64::min),
                fresh.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ),
            fresh_hypervolume_vs_first: fresh_med / first_fresh,
        });
    }
    Ok(BenchReport {
        study,
        objectives,
        reference,
        runs,
        summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_parse_as_written_and_bad_ones_name_the_rule() {
        let p = |t: &str| Setting::parse(t);
        assert_eq!(
            p("none").unwrap(),
            Setting {
                inherit: Inheritance::None,
                inherit_steps: None,
                racing: None,
            }
        );
        assert_eq!(
            p("parent:50000").unwrap(),
            Setting {
                inherit: Inheritance::Parent,
                inherit_steps: Some(50_000),
                racing: None,
            }
        );
        let raced = p("parent+race:0.25/0.5:0.4").unwrap();
        assert_eq!(
            raced.racing,
            Some(RacingSection {
                rungs: vec![0.25, 0.5],
                keep: 0.4
            })
        );
        assert_eq!(Setting::parse(&raced.name()).unwrap(), raced);
        assert_eq!(p("race:0.25:0.5").unwrap().inherit, Inheritance::None);
        assert_eq!(p("race:0.25:0.5").unwrap().name(), "none+race:0.25:0.5");
        assert!(p("race:0.25").unwrap_err().contains("race:SHARES:KEEP"));
        assert!(p("race:a:0.5").unwrap_err().contains("numbers"));
        assert_eq!(p("nearest").unwrap().name(), "nearest");
        assert_eq!(p("parent:50000").unwrap().name(), "parent:50000");
        assert!(p("cousin").unwrap_err().contains("none, parent or nearest"));
        assert!(p("parent:lots").unwrap_err().contains("integer"));
        assert!(p("none:10").unwrap_err().contains("no inherit budget"));
    }

    #[test]
    fn medians_of_odd_and_even_counts() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(median(Vec::new()).is_nan());
    }

    fn run(setting: &str, seed: u64, env_steps: u64, feasible: Vec<Vec<f64>>) -> BenchRun {
        BenchRun {
            setting: setting.into(),
            seed,
            env_steps,
            wall_s: 1.0,
            trained: feasible.len(),
            inherited: 0,
            front_size: 0,
            hypervolume: 0.0,
            hypervolume_per_msteps: 0.0,
            fresh_hypervolume: 0.0,
            feasible,
            fresh_front: Vec::new(),
        }
    }

    fn report(runs: Vec<BenchRun>) -> BenchReport {
        BenchReport {
            study: "s".into(),
            objectives: vec!["a".into(), "b".into()],
            reference: vec![9.0, 9.0],
            runs,
            summary: Vec::new(),
        }
    }

    #[test]
    fn sittings_combine_into_one_report_measured_against_one_point() {
        // Two sittings, written and read back as JSON; the areas are worked by hand.
        let a = report(vec![
            // front {(1,2), (2,1)}, (2.5,2.5) dominated: area against (3,3) = 2*1 + 1*1 = 3
            run(
                "none",
                1,
                4_000_000,
                vec![vec![1.0, 2.0], vec![2.0, 1.0], vec![2.5, 2.5]],
            ),
            run("none", 2, 2_000_000, vec![vec![2.0, 2.0]]), // area 1
        ]);
        let b = report(vec![
            BenchRun {
                // fresh episodes: (1.5, 2) still flies, area 1.5 * 1
                fresh_front: vec![vec![1.5, 2.0]],
                ..run("parent", 1, 1_000_000, vec![vec![1.5, 1.5]]) // area 2.25
            },
            run("none", 3, 3_000_000, vec![]), // nothing feasible: 0
        ]);
        let back = |r: &BenchReport| -> BenchReport {
            serde_json::from_str(&serde_json::to_string(r).unwrap()).unwrap()
        };
        let c = combine(vec![back(&a), back(&b)], Some(&[3.0, 3.0])).unwrap();
        assert_eq!(c.reference, vec![3.0, 3.0]);
        let hv: Vec<(String, u64, f64, usize)> = c
            .runs
            .iter()
            .map(|r| (r.setting.clone(), r.seed, r.hypervolume, r.front_size))
            .collect();
        let close = |x: f64, y: f64| (x - y).abs() < 1e-12;
        assert_eq!(hv.len(), 4);
        assert!(close(hv[0].2, 3.0) && hv[0].3 == 2, "{hv:?}");
        assert!(
            close(hv[1].2, 1.0) && close(hv[2].2, 2.25) && hv[3].2 == 0.0,
            "{hv:?}"
        );
        assert!(close(c.runs[2].hypervolume_per_msteps, 2.25));
        assert!(close(c.runs[2].fresh_hypervolume, 1.5) && c.runs[0].fresh_hypervolume == 0.0);
        assert!(close(c.summary[1].median_fresh_hypervolume, 1.5));
        // settings in the order they first appear; the first is the baseline
        let names: Vec<&str> = c.summary.iter().map(|s| s.setting.as_str()).collect();
        assert_eq!(names, ["none", "parent"]);
        assert!(close(c.summary[0].median_hypervolume, 1.0));
        assert_eq!(c.summary[0].hypervolume_range, (0.0, 3.0));
        assert!(close(c.summary[1].hypervolume_vs_first, 2.25));
        assert!(close(c.summary[1].env_steps_vs_first, 1.0 / 3.0));
        // without a reference: the worst feasible value of every run plus 10 % of the range
        let d = combine(vec![a.clone(), b.clone()], None).unwrap();
        assert!(
            close(d.reference[0], 2.5 + 0.15) && close(d.reference[1], 2.5 + 0.15),
            "{:?}",
            d.reference
        );
    }

    #[test]
    fn combining_refuses_what_would_count_twice_or_not_compare() {
        let a = report(vec![run("none", 1, 10, vec![vec![1.0, 1.0]])]);
        let e = combine(vec![a.clone(), a.clone()], None).unwrap_err().to_string();
        assert!(e.contains("`none` with study seed 1 is in two reports"), "{e}");
        let mut other = report(vec![run("none", 2, 10, vec![vec![1.0, 1.0]])]);
        other.objectives = vec!["a".into(), "c".into()];
        let e = combine(vec![a.clone(), other], None).unwrap_err().to_string();
        assert!(e.contains("does not match"), "{e}");
        let e = combine(vec![a.clone()], Some(&[1.0])).unwrap_err().to_string();
        assert!(e.contains("2 finite values"), "{e}");
        let bad = report(vec![run("none", 3, 10, vec![vec![1.0]])]);
        let e = combine(vec![bad], None).unwrap_err().to_string();
        assert!(e.contains("not 2 finite values"), "{e}");
        let mut old = report(vec![run("none", 4, 10, vec![])]);
        old.runs[0].front_size = 2;
        let e = combine(vec![old], None).unwrap_err().to_string();
        assert!(e.contains("holds no objectives"), "{e}");
        assert!(combine(Vec::new(), None).is_err());
    }
}
