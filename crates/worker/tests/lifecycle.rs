//! The job lifecycle against an in-memory queue that scripts its answers: a result survives
//! transient delivery errors and equals the candidate trained directly; a lost lease abandons
//! the job; a stop hands it back; bad specs and refused results fail it for good; a claim takes
//! up to the batch; a draining run ends when the queue is empty; a fatal claim ends the worker.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use flyby_codesign::{CandidateHooks, CandidateResult, CandidateSpec, Study, train_candidate};
use flyby_gpu::Backend;
use flyby_sim::{TableCache, TableKey};
use flyby_worker::{
    ClaimedJob, Completed, Events, JobEnd, JobQueue, Lease, Options, QueueError, RunError, run,
};

const TINY: &str = r#"
name = "tiny"
[search]
population = 4
generations = 1
seed = 11
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 2048
envs = 32
[evaluation]
episodes = 4
seed = 5
# the tiny budgets here do not learn to fly: the mission constraint is off
success_min = 0.0
[[genome]]
name = "arm_length_m"
lower = 0.17
upper = 0.32
[[objective]]
name = "mean_return"
direction = "maximize"
[[objective]]
name = "mass_kg"
direction = "minimize"
"#;

/// The study's centre genome's training job, with `steps` samples a seed.
fn spec(steps: u64) -> CandidateSpec {
    let study = Study::from_toml_str(TINY, "tiny.toml").unwrap();
    let mut spec = study
        .prepare(&study.center_genome())
        .job
        .expect("the centre genome is feasible");
    spec.train.total_steps = steps;
    spec
}

fn job(id: i64, spec_json: String, heartbeat_ms: u64) -> ClaimedJob {
    ClaimedJob {
        lease: Lease {
            job_id: id,
            candidate_id: 100 + id,
            attempt: 1,
            holder: 7,
        },
        study_id: 1,
        generation: 0,
        max_attempts: 3,
        heartbeat_every: Duration::from_millis(heartbeat_ms),
        spec_json,
        genome_json: None,
    }
}

/// What the queue was asked, in order.
#[derive(Clone, Debug, PartialEq)]
enum Call {
    Claim(usize),
    Heartbeat(i64),
    Complete(i64),
    Fail { job: i64, retry: bool, reason: String },
    GetTable,
    PutTable,
}

#[derive(Default)]
struct FakeQueue {
    jobs: Mutex<VecDeque<ClaimedJob>>,
    claim_error: Mutex<Option<QueueError>>,
    /// Answers to completions, in order, before they succeed.
    complete_errors: Mutex<VecDeque<QueueError>>,
    heartbeat_lost: AtomicBool,
    tables: Mutex<BTreeMap<TableKey, Vec<u8>>>,
    calls: Mutex<Vec<Call>>,
    delivered: Mutex<Vec<CandidateResult>>,
}

impl FakeQueue {
    fn with_jobs(jobs: Vec<ClaimedJob>) -> FakeQueue {
        FakeQueue {
            jobs: Mutex::new(jobs.into()),
            ..FakeQueue::default()
        }
    }
    fn log(&self, c: Call) {
        self.calls.lock().unwrap().push(c);
    }
    fn calls(&self) -> Vec<Call> {
        self.calls.lock().unwrap().clone()
    }
    fn count(&self, f: impl Fn(&Call) -> bool) -> usize {
        self.calls().iter().filter(|c| f(c)).count()
    }
}

impl JobQueue for FakeQueue {
    type Prepared = CandidateResult;

    async fn claim(&self, max: usize) -> Result<Vec<ClaimedJob>, QueueError> {
        self.log(Call::Claim(max));
        if let Some(e) = self.claim_error.lock().unwrap().clone() {
            return Err(e);
        }
        let mut q = self.jobs.lock().unwrap();
        let n = max.min(q.len());
        Ok(q.drain(..n).collect())
    }

    async fn heartbeat(&self, lease: &Lease, _steps: Option<u64>) -> Result<(), QueueError> {
        self.log(Call::Heartbeat(lease.job_id));
        if self.heartbeat_lost.load(Ordering::SeqCst) {
            Err(QueueError::LeaseLost(format!("job {} moved on", lease.job_id)))
        } else {
            Ok(())
        }
    }

    fn prepare(&self, _lease: &Lease, result: CandidateResult) -> Result<CandidateResult, String> {
        Ok(result)
    }

    async fn complete(&self, lease: &Lease, r: &CandidateResult) -> Result<Completed, QueueError> {
        self.log(Call::Complete(lease.job_id));
        if let Some(e) = self.complete_errors.lock().unwrap().pop_front() {
            return Err(e);
        }
        self.delivered.lock().unwrap().push(r.clone());
        Ok(Completed {
            objectives: r.objectives.clone(),
        })
    }

    async fn fail(&self, lease: &Lease, reason: &str, retry: bool) -> Result<bool, QueueError> {
        self.log(Call::Fail {
            job: lease.job_id,
            retry,
            reason: reason.to_string(),
        });
        Ok(retry)
    }

    async fn rotor_table(&self, key: &TableKey) -> Result<Option<Vec<u8>>, QueueError> {
        self.log(Call::GetTable);
        Ok(self.tables.lock().unwrap().get(key).cloned())
    }

    async fn put_rotor_table(&self, key: &TableKey, bytes: Vec<u8>) -> Result<(), QueueError> {
        self.log(Call::PutTable);
        self.tables.lock().unwrap().insert(key.clone(), bytes);
        Ok(())
    }
}

/// Records each job's end; sets `stop` when a job starts, if asked to.
#[derive(Default)]
struct Record {
    ends: Mutex<Vec<(i64, JobEnd)>>,
    stop_on_start: Option<Arc<AtomicBool>>,
}

impl Events for Record {
    fn job_started(&self, _slot: usize, _job: &ClaimedJob) {
        if let Some(s) = &self.stop_on_start {
            s.store(true, Ordering::SeqCst);
        }
    }
    fn job_ended(&self, _slot: usize, job: &ClaimedJob, end: &JobEnd) {
        self.ends.lock().unwrap().push((job.lease.job_id, end.clone()));
    }
}

fn options() -> Options {
    Options {
        table_budget: Duration::from_secs(2),
        ..Options::drain(1)
    }
}

async fn run_with(
    queue: &Arc<FakeQueue>,
    opts: Options,
    events: &Arc<Record>,
    stop: Arc<AtomicBool>,
) -> Result<flyby_worker::RunReport, RunError> {
    tokio::time::timeout(
        Duration::from_secs(120),
        run(
            queue.clone(),
            Backend::Cpu,
            TableCache::default(),
            opts,
            events.clone(),
            stop,
        ),
    )
    .await
    .expect("the lifecycle ends on its own")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_result_survives_transient_errors_and_equals_the_candidate_trained_directly() {
    let spec = spec(2048);
    let queue = Arc::new(FakeQueue::with_jobs(vec![job(
        1,
        serde_json::to_string(&spec).unwrap(),
        60_000,
    )]));
    queue.complete_errors.lock().unwrap().extend([
        QueueError::Transient("503 unavailable".into()),
        QueueError::Transient("connection reset".into()),
    ]);
    let events = Arc::new(Record::default());
    let report = run_with(&queue, options(), &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    assert_eq!(
        (report.completed, report.failed, report.dropped),
        (1, 0, 0),
        "{report:?}"
    );
    assert_eq!(queue.count(|c| *c == Call::Complete(1)), 3, "{:?}", queue.calls());
    // The table was looked up, built here and offered once.
    assert_eq!(queue.count(|c| *c == Call::GetTable), 1);
    assert_eq!(queue.count(|c| *c == Call::PutTable), 1);
    // The delivered result is what training the spec directly gives (training is seeded).
    struct Quiet;
    impl CandidateHooks for Quiet {}
    let direct = train_candidate(&spec, &TableCache::default(), &mut Quiet).unwrap();
    let delivered = queue.delivered.lock().unwrap().pop().unwrap();
    assert_eq!(delivered.objectives, direct.objectives);
    assert_eq!(
        delivered.policy.to_bytes().unwrap(),
        direct.policy.to_bytes().unwrap()
    );
    assert_eq!(
        events.ends.lock().unwrap().as_slice(),
        &[(1, JobEnd::Completed(direct.objectives.clone()))]
    );
    // The offered table is the one this spec needs: a fresh cache built from it trains the same.
    let key = spec.vehicle.rotor_table_key().unwrap();
    let offered = queue.tables.lock().unwrap().clone();
    assert_eq!(offered.keys().collect::<Vec<_>>(), vec![&key]);
    let tables = TableCache::default();
    tables.insert_bytes(&offered[&key]).unwrap();
    assert!(tables.contains(&key));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_lease_abandons_the_job_without_delivering_anything() {
    let queue = Arc::new(FakeQueue::with_jobs(vec![job(
        2,
        serde_json::to_string(&spec(2_000_000)).unwrap(),
        100,
    )]));
    queue.heartbeat_lost.store(true, Ordering::SeqCst);
    let events = Arc::new(Record::default());
    let started = Instant::now();
    let report = run_with(&queue, options(), &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    assert_eq!(report.lease_lost, 1, "{report:?}");
    assert_eq!(
        report.completed + report.failed + report.handed_back,
        0,
        "{report:?}"
    );
    assert!(queue.count(|c| *c == Call::Heartbeat(2)) >= 1);
    assert_eq!(
        queue.count(|c| matches!(c, Call::Complete(_) | Call::Fail { .. })),
        0,
        "nothing is sent for a lost lease: {:?}",
        queue.calls()
    );
    // Cancelled, not trained to its 2 M-sample budget.
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "{:?}",
        started.elapsed()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_hands_the_running_job_back_for_another_attempt() {
    let stop = Arc::new(AtomicBool::new(false));
    let queue = Arc::new(FakeQueue::with_jobs(vec![
        job(3, serde_json::to_string(&spec(2_000_000)).unwrap(), 60_000),
        job(4, serde_json::to_string(&spec(2048)).unwrap(), 60_000),
    ]));
    let events = Arc::new(Record {
        stop_on_start: Some(stop.clone()),
        ..Record::default()
    });
    let report = run_with(&queue, options(), &events, stop).await.unwrap();
    assert_eq!(report.handed_back, 1, "{report:?}");
    let fails: Vec<Call> = queue
        .calls()
        .into_iter()
        .filter(|c| matches!(c, Call::Fail { .. }))
        .collect();
    assert!(
        matches!(&fails[..], [Call::Fail { job: 3, retry: true, reason }] if reason.contains("interrupted")),
        "{fails:?}"
    );
    // No claim after the stop: the second job is still queued.
    assert_eq!(queue.jobs.lock().unwrap().len(), 1);
    assert_eq!(events.ends.lock().unwrap().as_slice(), &[(3, JobEnd::HandedBack)]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unreadable_specs_and_refused_results_fail_the_job_for_good() {
    let queue = Arc::new(FakeQueue::with_jobs(vec![
        job(5, "{\"not\": \"a spec\"}".into(), 60_000),
        job(6, serde_json::to_string(&spec(2048)).unwrap(), 60_000),
    ]));
    queue
        .complete_errors
        .lock()
        .unwrap()
        .push_back(QueueError::Refused(
            "result refused: `objectives.mean_return`: out of range".into(),
        ));
    let events = Arc::new(Record::default());
    let report = run_with(&queue, options(), &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    assert_eq!((report.failed, report.completed), (2, 0), "{report:?}");
    let fails: Vec<Call> = queue
        .calls()
        .into_iter()
        .filter(|c| matches!(c, Call::Fail { .. }))
        .collect();
    match &fails[..] {
        [
            Call::Fail {
                job: 5,
                retry: false,
                reason: a,
            },
            Call::Fail {
                job: 6,
                retry: false,
                reason: b,
            },
        ] => {
            assert!(a.starts_with("job spec unreadable"), "{a}");
            assert!(b.contains("objectives.mean_return"), "{b}");
        }
        other => panic!("{other:?}"),
    }
    // A refused result is not sent again.
    assert_eq!(queue.count(|c| *c == Call::Complete(6)), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_claim_takes_up_to_the_batch_and_a_draining_run_ends_when_the_queue_is_empty() {
    let bad = |id| job(id, "[]".into(), 60_000);
    let queue = Arc::new(FakeQueue::with_jobs((10..15).map(bad).collect()));
    let events = Arc::new(Record::default());
    let opts = Options {
        batch: 2,
        ..options()
    };
    let report = run_with(&queue, opts, &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    assert_eq!(report.failed, 5, "{report:?}");
    let claims: Vec<Call> = queue
        .calls()
        .into_iter()
        .filter(|c| matches!(c, Call::Claim(_)))
        .collect();
    // 2 + 2 + 1 jobs, then an empty claim ends the drain.
    assert_eq!(claims, vec![Call::Claim(2); 4]);
    let ended: Vec<i64> = events.ends.lock().unwrap().iter().map(|(id, _)| *id).collect();
    assert_eq!(ended, (10..15).collect::<Vec<_>>());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fatal_claim_ends_the_worker_and_bad_options_are_refused() {
    let queue = Arc::new(FakeQueue::default());
    *queue.claim_error.lock().unwrap() = Some(QueueError::Fatal("401 unauthorized".into()));
    let events = Arc::new(Record::default());
    let opts = Options {
        drain: false,
        ..options()
    };
    let e = run_with(&queue, opts.clone(), &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap_err();
    assert_eq!(e, RunError::Queue("claiming a job: 401 unauthorized".into()));
    for bad in [
        Options {
            slots: 0,
            ..opts.clone()
        },
        Options {
            batch: 0,
            ..opts.clone()
        },
        Options {
            batch: flyby_worker::MAX_BATCH + 1,
            ..opts.clone()
        },
    ] {
        let e = run_with(&queue, bad, &events, Arc::new(AtomicBool::new(false)))
            .await
            .unwrap_err();
        assert!(matches!(e, RunError::Options(_)), "{e:?}");
    }
}
