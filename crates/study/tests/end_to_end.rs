//! A tiny study end to end on a real SQLite file: it completes, every candidate is evaluated
//! once, the exported front equals the non-dominated set computed independently from the
//! database rows, and a run interrupted mid-generation resumes to the same result as an
//! uninterrupted one.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use flyby_sim::TableCache;
use flyby_store::{CandidateStatus, Store, StudyStatus};
use flyby_study::{NoProgress, Progress, RunOptions, StudyError, report};
use flyby_worker::{ClaimedJob, Events, JobEnd};

pub const TINY: &str = r#"
name = "tiny"
[search]
population = 4
generations = 2
seed = 11
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 2048
envs = 32
eval_every = 1
[evaluation]
episodes = 12
seed = 5
# the tiny budgets here do not learn to fly: the mission constraint is off
success_min = 0.0
[[genome]]
name = "arm_length_m"
lower = 0.17
upper = 0.32
[[genome]]
name = "blades"
lower = 2
upper = 3
[[genome]]
name = "battery"
lower = 0
upper = 3
[[objective]]
name = "mean_return"
direction = "maximize"
[[objective]]
name = "hover_endurance_min"
direction = "maximize"
[[objective]]
name = "mass_kg"
direction = "minimize"
"#;

fn opts(workers: usize) -> RunOptions {
    RunOptions {
        workers,
        ..RunOptions::default()
    }
}

async fn run_fresh(path: &std::path::Path, workers: usize) -> (Store, i64) {
    let store = Store::open(path).await.unwrap();
    let (id, _) = flyby_study::create_study(&store, TINY, "tiny.toml", "local", 1)
        .await
        .unwrap();
    let row = flyby_study::run_study(
        &store,
        id,
        &opts(workers),
        TableCache::default(),
        Arc::new(NoProgress),
        Arc::new(AtomicBool::new(false)),
    )
    .await
    .unwrap();
    assert_eq!(row.status, StudyStatus::Completed);
    (store, id)
}

/// Objectives of every candidate by optimizer id (what must not depend on how the run went).
async fn outcome(store: &Store, id: i64) -> BTreeMap<u64, (CandidateStatus, String, Option<String>)> {
    store
        .candidates(id, None)
        .await
        .unwrap()
        .into_iter()
        .map(|c| (c.evo_id, (c.status, c.genome_json, c.objectives_json)))
        .collect()
}

/// Independent non-dominated filter over the raw objective maps (maximised objectives compared
/// the other way), written without the optimizer's code.
fn front_ids(rows: &[(i64, BTreeMap<String, f64>)]) -> Vec<i64> {
    let better = |a: &BTreeMap<String, f64>, b: &BTreeMap<String, f64>| {
        // a dominates b
        let keys = [
            ("mean_return", 1.0),
            ("hover_endurance_min", 1.0),
            ("mass_kg", -1.0),
        ];
        let ge = keys.iter().all(|(k, s)| s * a[*k] >= s * b[*k]);
        let gt = keys.iter().any(|(k, s)| s * a[*k] > s * b[*k]);
        ge && gt
    };
    let mut ids: Vec<i64> = rows
        .iter()
        .filter(|(_, o)| !rows.iter().any(|(_, p)| better(p, o)))
        .map(|(i, _)| *i)
        .collect();
    ids.sort();
    ids
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tiny_study_completes_and_the_front_matches_the_database() {
    let dir = tempfile::tempdir().unwrap();
    let (store, id) = run_fresh(&dir.path().join("a.db"), 2).await;
    let show = report::show(&store, id).await.unwrap();
    assert_eq!(show.generations_completed, 2);
    assert_eq!(show.candidates_evaluated, 8);
    let cands = store.candidates(id, None).await.unwrap();
    assert_eq!(cands.len(), 8);
    let mut feasible = Vec::new();
    for c in &cands {
        assert!(c.status.is_finished(), "{c:?}");
        if c.status == CandidateStatus::Evaluated {
            // One job, one attempt, one stored policy that loads.
            assert_eq!(c.attempt, Some(1));
            let bytes = report::policy(&store, c.id).await.unwrap();
            assert!(!bytes.is_empty());
            assert!(!store.training_metrics(c.id).await.unwrap().is_empty());
            let m = flyby_study::stored_margins(c).unwrap();
            if m.feasible() {
                feasible.push((c.id, flyby_study::stored_objectives(c).unwrap()));
            }
        } else {
            assert!(c.policy_id.is_none());
        }
    }
    assert!(!feasible.is_empty(), "no feasible candidate in {cands:?}");
    // Every trained candidate's rotor table was stored, so no worker has to build it again.
    let (_, study) = flyby_study::load_study(&store, id).await.unwrap();
    for c in cands.iter().filter(|c| c.status == CandidateStatus::Evaluated) {
        let genome: serde_json::Map<String, serde_json::Value> =
            serde_json::from_str(&c.genome_json).unwrap();
        let x: Vec<f64> = study
            .genes
            .iter()
            .map(|(g, _, _)| genome[g.name()].as_f64().unwrap())
            .collect();
        let job = study.prepare(&x).job.unwrap();
        let key = job.vehicle.rotor_table_key().unwrap().to_string();
        let bytes = store.rotor_table(&key).await.unwrap().expect("table stored");
        let table = flyby_sim::rotor::RotorTable::from_bytes(&bytes, None).unwrap();
        assert!(table.max_abs_thrust() > 0.0);
    }
    let export = report::pareto(&store, id).await.unwrap();
    let mut exported: Vec<i64> = export.front.iter().map(|m| m.candidate).collect();
    exported.sort();
    assert_eq!(exported, front_ids(&feasible));
    for m in &export.front {
        let row = cands.iter().find(|c| c.id == m.candidate).unwrap();
        assert_eq!(Some(&m.objectives), flyby_study::stored_objectives(row).as_ref());
        assert_eq!(m.policy_id, row.policy_id);
        assert!(m.vehicle["mass_kg"].as_f64().unwrap() > 0.5);
    }
    // The CSV has a header and one line per member.
    let csv = export.to_csv();
    assert_eq!(csv.lines().count(), 1 + export.front.len());
    assert!(csv.lines().next().unwrap().contains("objective.mass_kg"));
    // Hypervolume is recorded for both generations and never falls (elitism).
    let hv = report::hypervolume_by_generation(&store, id).await.unwrap();
    assert_eq!(hv.len(), 2);
    assert!(hv[1].1 >= hv[0].1, "{hv:?}");
    // The dashboard's one-read page gives exactly what the three reports give.
    let page = report::study_page(&store, id).await.unwrap();
    let json = |v: Result<serde_json::Value, serde_json::Error>| v.unwrap();
    let show = report::show(&store, id).await.unwrap();
    let listed = report::candidates(&store, id, None).await.unwrap().candidates;
    assert_eq!(
        json(serde_json::to_value(&page.show)),
        json(serde_json::to_value(&show))
    );
    assert_eq!(
        json(serde_json::to_value(&page.pareto)),
        json(serde_json::to_value(&export))
    );
    assert_eq!(
        json(serde_json::to_value(&page.candidates)),
        json(serde_json::to_value(&listed))
    );
    assert!(page.candidates.len() >= page.pareto.front.len() && !page.pareto.front.is_empty());
}

/// Cancels the run once `after` candidates have finished.
struct CancelAfter {
    after: usize,
    done: AtomicUsize,
    flag: Arc<AtomicBool>,
}

impl Progress for CancelAfter {}
impl Events for CancelAfter {
    fn job_ended(&self, _slot: usize, _job: &ClaimedJob, end: &JobEnd) {
        if matches!(end, JobEnd::Completed(_)) && self.done.fetch_add(1, Ordering::SeqCst) + 1 >= self.after {
            self.flag.store(true, Ordering::SeqCst);
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_interrupted_study_resumes_to_the_same_result() {
    let dir = tempfile::tempdir().unwrap();
    let (reference, ref_id) = run_fresh(&dir.path().join("ref.db"), 1).await;

    let store = Store::open(&dir.path().join("cut.db")).await.unwrap();
    let (id, _) = flyby_study::create_study(&store, TINY, "tiny.toml", "local", 1)
        .await
        .unwrap();
    let flag = Arc::new(AtomicBool::new(false));
    let progress = Arc::new(CancelAfter {
        after: 2,
        done: AtomicUsize::new(0),
        flag: flag.clone(),
    });
    let r = flyby_study::run_study(&store, id, &opts(1), TableCache::default(), progress, flag).await;
    assert!(matches!(r, Err(StudyError::Interrupted { .. })), "{r:?}");
    let mid = store.study(id).await.unwrap();
    assert_eq!(mid.status, StudyStatus::Running);
    assert!(mid.generations_completed < 2);
    // Resume with another worker count: the result may not depend on it.
    let row = flyby_study::run_study(
        &store,
        id,
        &opts(2),
        TableCache::default(),
        Arc::new(NoProgress),
        Arc::new(AtomicBool::new(false)),
    )
    .await
    .unwrap();
    assert_eq!(row.status, StudyStatus::Completed);
    assert_eq!(outcome(&store, id).await, outcome(&reference, ref_id).await);
    let a = report::pareto(&store, id).await.unwrap();
    let b = report::pareto(&reference, ref_id).await.unwrap();
    // Policy ids follow completion order, which may differ; everything else must not.
    let key = |f: &[flyby_api::FrontMember]| -> Vec<String> {
        f.iter()
            .map(|m| {
                format!(
                    "{} {} {:?} {} {}",
                    m.candidate, m.genome, m.objectives, m.vehicle, m.margins
                )
            })
            .collect()
    };
    assert_eq!(key(&a.front), key(&b.front));
    // Each candidate has exactly one stored policy at most.
    for c in store.candidates(id, None).await.unwrap() {
        assert_eq!(c.policy_id.is_some(), c.status == CandidateStatus::Evaluated);
    }
}
