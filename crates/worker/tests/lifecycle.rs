//! The job lifecycle against an in-memory queue that scripts its answers: a result survives
//! transient delivery errors and equals the candidate trained directly; the lease is renewed
//! while a result is delivered; a finished result is delivered even after a lost heartbeat; a
//! lost lease abandons running training; a stop hands the job back (not counted); bad specs
//! and refused results fail it for good; a claim takes up to the batch; a draining run ends
//! when the queue is empty; a fatal claim ends the worker.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use flyby_codesign::{CandidateHooks, CandidateResult, CandidateSpec, Study, train_candidate};
use flyby_gpu::Backend;
use flyby_sim::{TableCache, TableKey};
use flyby_worker::{
    ClaimedJob, Completed, Events, FailKind, JobEnd, JobQueue, Lease, Options, QueueError, RunError, run,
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
            token: None,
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
    Fail {
        job: i64,
        kind: FailKind,
        reason: String,
    },
    GetTable,
    PutTable,
    GetPolicy(i64),
}

#[derive(Default)]
struct FakeQueue {
    jobs: Mutex<VecDeque<ClaimedJob>>,
    claim_error: Mutex<Option<QueueError>>,
    /// Answers to completions, in order, before they succeed.
    complete_errors: Mutex<VecDeque<QueueError>>,
    heartbeat_lost: AtomicBool,
    /// Jobs whose heartbeats are answered "lease lost" (as `heartbeat_lost`, for these only).
    lost_jobs: Mutex<BTreeSet<i64>>,
    /// Jobs whose heartbeat was answered "lease lost", in order.
    lost_answers: Mutex<Vec<i64>>,
    tables: Mutex<BTreeMap<TableKey, Vec<u8>>>,
    /// Stored policy files by candidate id.
    policies: Mutex<BTreeMap<i64, Vec<u8>>>,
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
        if self.heartbeat_lost.load(Ordering::SeqCst)
            || self.lost_jobs.lock().unwrap().contains(&lease.job_id)
        {
            self.lost_answers.lock().unwrap().push(lease.job_id);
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

    async fn fail(&self, lease: &Lease, reason: &str, kind: FailKind) -> Result<bool, QueueError> {
        self.log(Call::Fail {
            job: lease.job_id,
            kind,
            reason: reason.to_string(),
        });
        Ok(kind.retry())
    }

    async fn starting_policy(&self, _lease: &Lease, candidate: i64) -> Result<Vec<u8>, QueueError> {
        self.log(Call::GetPolicy(candidate));
        self.policies
            .lock()
            .unwrap()
            .get(&candidate)
            .cloned()
            .ok_or_else(|| QueueError::Refused(format!("no policy of candidate {candidate}")))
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

/// What a test does when a job reports training progress.
type OnSteps = Box<dyn Fn(&Lease) + Send + Sync>;

/// Records each job's end; sets `stop` when a job starts, if asked to; calls `on_steps` on
/// training progress, if given.
#[derive(Default)]
struct Record {
    ends: Mutex<Vec<(i64, JobEnd)>>,
    stop_on_start: Option<Arc<AtomicBool>>,
    on_steps: Option<OnSteps>,
}

impl Events for Record {
    fn job_started(&self, _slot: usize, _job: &ClaimedJob) {
        if let Some(s) = &self.stop_on_start {
            s.store(true, Ordering::SeqCst);
        }
    }
    fn job_steps(&self, _slot: usize, lease: &Lease, _seed_index: usize, _steps: u64, _budget: u64) {
        if let Some(f) = &self.on_steps {
            f(lease);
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
    let direct = train_candidate(&spec, None, &TableCache::default(), &mut Quiet).unwrap();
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
async fn heartbeats_continue_while_a_result_is_delivered() {
    let queue = Arc::new(FakeQueue::with_jobs(vec![job(
        8,
        serde_json::to_string(&spec(2048)).unwrap(),
        100,
    )]));
    queue
        .complete_errors
        .lock()
        .unwrap()
        .extend((0..4).map(|i| QueueError::Transient(format!("503 unavailable ({i})"))));
    let events = Arc::new(Record::default());
    let report = run_with(&queue, options(), &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    assert_eq!((report.completed, report.dropped), (1, 0), "{report:?}");
    let calls = queue.calls();
    let completes: Vec<usize> = (0..calls.len())
        .filter(|&i| calls[i] == Call::Complete(8))
        .collect();
    assert_eq!(completes.len(), 5, "{calls:?}");
    // The lease was renewed between the first try and the one that got through (seconds of
    // backoff: the lease would have lapsed without it).
    let (first, last) = (completes[0], completes[4]);
    assert!(
        calls[first..last].contains(&Call::Heartbeat(8)),
        "no heartbeat while the result was delivered: {calls:?}"
    );
    // And it stops once the job's end is delivered (a heartbeat already under way when it was
    // stopped may still land: settle first, then watch for more than two periods).
    tokio::time::sleep(Duration::from_millis(50)).await;
    let after = queue.calls().len();
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(queue.calls().len(), after, "{:?}", &queue.calls()[after..]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_finished_result_is_delivered_after_the_heartbeat_lost_the_lease() {
    // Two jobs trained in turn on the CPU. Once the second trains, the first one (trained,
    // waiting to be delivered) gets "lease lost" heartbeats; once one was answered, the second
    // loses its lease too (its training is cancelled, bounding the test).
    let big = serde_json::to_string(&spec(2_000_000)).unwrap();
    let queue = Arc::new(FakeQueue::with_jobs(vec![
        job(21, serde_json::to_string(&spec(2048)).unwrap(), 100),
        job(22, big, 100),
    ]));
    let q = queue.clone();
    let events = Arc::new(Record {
        on_steps: Some(Box::new(move |lease: &Lease| {
            if lease.job_id == 22 {
                let mut lost = q.lost_jobs.lock().unwrap();
                lost.insert(21);
                if q.lost_answers.lock().unwrap().contains(&21) {
                    lost.insert(22);
                }
            }
        })),
        ..Record::default()
    });
    let opts = Options {
        batch: 2,
        ..options()
    };
    let report = run_with(&queue, opts, &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    let calls = queue.calls();
    // 21's heartbeat lost the lease while 22 trained, so before 21's end was delivered (22's
    // lease is lost only after that answer, and 21's heartbeat stops at it).
    assert!(
        queue.lost_answers.lock().unwrap().contains(&21),
        "job 21's heartbeat never lost the lease: {calls:?}"
    );
    // The result was still sent (the queue decides whether it is still the newest), not
    // dropped.
    assert_eq!(queue.count(|c| *c == Call::Complete(21)), 1, "{calls:?}");
    let ends = events.ends.lock().unwrap().clone();
    assert!(
        matches!(&ends[..], [(21, JobEnd::Completed(_)), (22, JobEnd::LeaseLost)]),
        "{ends:?}"
    );
    assert_eq!((report.completed, report.lease_lost), (1, 1), "{report:?}");
    // The cancelled training of 22 is abandoned without a word.
    assert_eq!(
        queue.count(|c| matches!(c, Call::Complete(22) | Call::Fail { .. })),
        0
    );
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
    // Handed back: back to the queue, not counted against the job's attempts.
    assert!(
        matches!(&fails[..], [Call::Fail { job: 3, kind: FailKind::HandBack, reason }] if reason.contains("interrupted")),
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
                kind: FailKind::Candidate,
                reason: a,
            },
            Call::Fail {
                job: 6,
                kind: FailKind::Candidate,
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inheriting_jobs_fetch_their_starting_policy_once_and_train_from_it() {
    struct Quiet;
    impl CandidateHooks for Quiet {}
    // The parent: a candidate trained from scratch.
    let parent_spec = spec(2048);
    let parent = train_candidate(&parent_spec, None, &TableCache::default(), &mut Quiet).unwrap();
    let bytes = parent.policy.to_bytes().unwrap();
    let sha = flyby_rl::file_sha256(&bytes);
    let child = |steps: u64, sha: &str| {
        let mut s = spec(2048);
        s.inherit = Some(flyby_codesign::Inherit {
            candidate: 42,
            policy_sha256: sha.to_string(),
            steps,
        });
        s
    };
    let (a, b) = (child(1024, &sha), child(1024, &sha));
    let forged = child(1024, &"0".repeat(64));
    let queue = Arc::new(FakeQueue::with_jobs(vec![
        job(1, serde_json::to_string(&a).unwrap(), 60_000),
        job(2, serde_json::to_string(&b).unwrap(), 60_000),
        job(3, serde_json::to_string(&forged).unwrap(), 60_000),
    ]));
    queue.policies.lock().unwrap().insert(42, bytes.clone());
    let events = Arc::new(Record::default());
    let report = run_with(&queue, options(), &events, Arc::new(AtomicBool::new(false)))
        .await
        .unwrap();
    assert_eq!((report.completed, report.failed), (2, 1), "{report:?}");
    // Siblings share the parent: fetched once for both (and again for the forged digest,
    // which is not cached).
    assert_eq!(
        queue.count(|c| *c == Call::GetPolicy(42)),
        2,
        "{:?}",
        queue.calls()
    );
    // The forged job fails as the candidate's, naming the digest it expected.
    let calls = queue.calls();
    let reason = calls
        .iter()
        .find_map(|c| match c {
            Call::Fail { job: 3, kind, reason } => Some((*kind, reason.clone())),
            _ => None,
        })
        .expect("job 3 failed");
    assert_eq!(reason.0, FailKind::Candidate);
    assert!(
        reason.1.contains("inherit.policy_sha256") && reason.1.contains(&sha),
        "{}",
        reason.1
    );
    // Each delivered result is the child trained directly from the parent's policy, with
    // its own budget.
    let start = a.starting_policy(Some(&bytes)).unwrap().unwrap();
    let direct = train_candidate(&a, Some(&start), &TableCache::default(), &mut Quiet).unwrap();
    let budget = (a.train.updates_for(1024) * a.train.batch_size()) as u64;
    assert!(budget < a.train.total_steps, "the child's budget is its own");
    assert!(
        direct.seeds.iter().all(|s| s.steps <= budget),
        "{:?}",
        direct.seeds
    );
    let delivered = queue.delivered.lock().unwrap().clone();
    assert_eq!(delivered.len(), 2);
    for d in &delivered {
        assert_eq!(d.objectives, direct.objectives);
        assert_eq!(d.policy.to_bytes().unwrap(), direct.policy.to_bytes().unwrap());
        assert_eq!(d.seeds[0].steps, direct.seeds[0].steps);
    }
    // A job that names a policy trains from it, not from scratch.
    assert_ne!(direct.policy.net.params, parent.policy.net.params);
    let scratch = train_candidate(&spec(2048), None, &TableCache::default(), &mut Quiet).unwrap();
    assert_ne!(
        direct.policy.to_bytes().unwrap(),
        scratch.policy.to_bytes().unwrap()
    );
    // Without the policy the job is refused, naming the key.
    let e = train_candidate(&a, None, &TableCache::default(), &mut Quiet)
        .err()
        .unwrap();
    assert!(e.to_string().contains("inherit"), "{e}");
}
