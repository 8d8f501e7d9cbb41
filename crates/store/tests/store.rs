//! Integration tests of flyby-store on real SQLite files (one test binary).

use flyby_store::*;
use sha2::{Digest, Sha256};
use sqlx::Connection;
use sqlx::sqlite::{SqliteConnectOptions, SqliteConnection};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// Waits (up to 10 s) until the last connection to `path` has gone: SQLite checkpoints the
/// WAL into the file and deletes it when its last connection closes, and sqlx finishes that
/// close on its worker thread after `Store::close` returns. A test that compares or copies
/// the file's bytes must wait for it.
fn wait_closed(path: &Path) {
    let wal = PathBuf::from(format!("{}-wal", path.display()));
    let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while wal.exists() && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

fn tmp() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flyby.db");
    (dir, path)
}

fn new_study(name: &str, seed: u64) -> NewStudy {
    NewStudy {
        name: name.to_string(),
        config_toml: format!("name = \"{name}\"\n"),
        config_json: format!("{{\"name\":\"{name}\"}}"),
        seed,
        population: 4,
        generations: 2,
        reference_point: Some(vec![1.0, 2.5]),
        optimizer_state_json: "{\"gen\":0}".to_string(),
        owner: Some("alice".to_string()),
        now: 1_000,
    }
}

fn queued(evo_id: u64) -> NewCandidate {
    NewCandidate {
        evo_id,
        genome_json: format!("{{\"arm\":{evo_id}}}"),
        vehicle_json: Some("{\"mass\":1.2}".to_string()),
        margins_json: None,
        status: CandidateStatus::Queued,
        failure_reason: None,
        payload_json: format!("{{\"train\":{evo_id}}}"),
        inherited_from: None,
    }
}

fn infeasible(evo_id: u64) -> NewCandidate {
    NewCandidate {
        status: CandidateStatus::Infeasible,
        failure_reason: Some("thrust to weight 0.8 < 1.5".to_string()),
        vehicle_json: None,
        ..queued(evo_id)
    }
}

fn outcome(tag: u32, policy: Option<Vec<u8>>) -> JobOutcome {
    JobOutcome {
        objectives_json: format!("[{tag}.5, -1.25]"),
        objective_stderr_json: Some(format!("[0.{tag}, 0.5]")),
        vehicle_json: None,
        margins_json: Some("{\"tw\":2.1}".to_string()),
        metrics_summary_json: Some("{\"return\":12.0}".to_string()),
        policy,
        metrics: vec![
            "{\"update\":0,\"loss\":1.5}".to_string(),
            "{\"update\":1,\"loss\":0.75}".to_string(),
        ],
        completed_by: Some(format!("worker-{tag}")),
        worker_version: Some("0.0.0-test".to_string()),
        env_steps: Some(1000 + u64::from(tag)),
        fidelity: None,
    }
}

/// Claims the next job of `study` and completes it as a first rung (fidelity 0.5) with
/// `outcome(tag, policy)`: the candidate's id.
async fn finish_first_rung(store: &Store, study: i64, tag: u32, policy: Vec<u8>) -> i64 {
    let j = store
        .claim_job("w", None, Some(study), 2_100, 60_000)
        .await
        .unwrap()
        .unwrap();
    let rung0 = JobOutcome {
        fidelity: Some(0.5),
        ..outcome(tag, Some(policy))
    };
    store
        .complete_job(j.job_id, j.attempt, None, None, &rung0, 2_200)
        .await
        .unwrap();
    j.candidate_id
}

async fn raw(path: &Path) -> SqliteConnection {
    SqliteConnection::connect_with(&SqliteConnectOptions::new().filename(path))
        .await
        .unwrap()
}

async fn migration_rows(path: &Path) -> Vec<i64> {
    let mut conn = raw(path).await;
    let v: Vec<i64> = sqlx::query_scalar("SELECT version FROM _sqlx_migrations ORDER BY version")
        .fetch_all(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
    v
}

/// Every file of the directory with the sha256 of its bytes (the db and any
/// -wal), so a failed comparison prints something readable. A `-shm` file is
/// recorded by name and size only: it is SQLite's shared-memory WAL index, not
/// data, and every reader (the refusing inspection included) may rewrite its
/// read marks.
fn snapshot(dir: &Path) -> Vec<(String, u64, String)> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let bytes = std::fs::read(e.path()).unwrap_or_else(|err| panic!("{}: {err}", e.path().display()));
            let name = e.file_name().to_string_lossy().into_owned();
            let sha: String = if name.ends_with("-shm") {
                "(wal index)".into()
            } else {
                Sha256::digest(&bytes)
                    .iter()
                    .map(|b| format!("{b:02x}"))
                    .collect()
            };
            (name, bytes.len() as u64, sha)
        })
        .collect();
    files.sort();
    files
}

// ----- opening -----

#[tokio::test]
async fn open_creates_reopen_keeps_data_and_migrates_once() {
    let (_dir, path) = tmp();
    assert!(!path.exists());
    let store = Store::open(&path).await.unwrap();
    assert_eq!(store.path(), Some(path.as_path()));
    let id = store.create_study(&new_study("a", 7)).await.unwrap();
    store.close().await;
    assert!(path.exists());

    for _ in 0..2 {
        let store = Store::open(&path).await.unwrap();
        let studies = store.list_studies().await.unwrap();
        assert_eq!(studies.len(), 1);
        assert_eq!(studies[0].id, id);
        assert_eq!(studies[0].name, "a");
        assert_eq!(studies[0].status, StudyStatus::Running);
        store.close().await;
    }
    assert_eq!(
        migration_rows(&path).await,
        (1..=known_schema_version()).collect::<Vec<_>>()
    );
    assert_eq!(known_schema_version(), 8);
}

#[tokio::test]
async fn connections_have_wal_foreign_keys_full_sync_and_busy_timeout() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    // Several at once, so that more than one pooled connection answers.
    let infos = futures_join(&store, 6).await;
    for info in infos {
        assert_eq!(info.journal_mode, "wal");
        assert!(info.foreign_keys);
        assert_eq!(info.synchronous, 2, "FULL");
        assert_eq!(info.busy_timeout_ms, 10_000);
        assert_eq!(info.schema_version, known_schema_version());
    }
    // WAL is a property of the file: a plain connection sees it too.
    let mut conn = raw(&path).await;
    let mode: String = sqlx::query_scalar("PRAGMA journal_mode")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(mode, "wal");
    conn.close().await.unwrap();
}

async fn futures_join(store: &Store, n: usize) -> Vec<StoreInfo> {
    let mut handles = Vec::new();
    for _ in 0..n {
        let s = store.clone();
        handles.push(tokio::spawn(async move { s.info().await.unwrap() }));
    }
    let mut out = Vec::new();
    for h in handles {
        out.push(h.await.unwrap());
    }
    out
}

#[tokio::test]
async fn empty_file_is_initialised() {
    let (_dir, path) = tmp();
    std::fs::write(&path, b"").unwrap();
    let store = Store::open(&path).await.unwrap();
    assert!(store.list_studies().await.unwrap().is_empty());
    assert_eq!(store.info().await.unwrap().schema_version, known_schema_version());
}

#[tokio::test]
async fn foreign_sqlite_database_is_refused_and_left_byte_identical() {
    let (dir, path) = tmp();
    let mut conn = SqliteConnection::connect_with(
        &SqliteConnectOptions::new()
            .filename(&path)
            .create_if_missing(true),
    )
    .await
    .unwrap();
    sqlx::query("CREATE TABLE notes (id INTEGER PRIMARY KEY, body TEXT)")
        .execute(&mut conn)
        .await
        .unwrap();
    sqlx::query("INSERT INTO notes (body) VALUES ('keep me')")
        .execute(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
    let before = snapshot(dir.path());

    let err = Store::open(&path).await.unwrap_err();
    match &err {
        StoreError::NotOurs { path: p, reason } => {
            assert_eq!(p, &path);
            assert!(reason.contains("notes"), "{reason}");
        }
        other => panic!("expected NotOurs, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(msg.contains("not a FlyBy database"), "{msg}");
    assert_eq!(snapshot(dir.path()), before, "the foreign file was modified");
}

#[tokio::test]
async fn foreign_app_meta_is_refused() {
    let (dir, path) = tmp();
    let mut conn = SqliteConnection::connect_with(
        &SqliteConnectOptions::new()
            .filename(&path)
            .create_if_missing(true),
    )
    .await
    .unwrap();
    sqlx::query("CREATE TABLE app_meta (id INTEGER PRIMARY KEY, application TEXT, schema_version INTEGER)")
        .execute(&mut conn)
        .await
        .unwrap();
    sqlx::query("INSERT INTO app_meta VALUES (1, 'otherapp', 1)")
        .execute(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
    let before = snapshot(dir.path());
    let err = Store::open(&path).await.unwrap_err();
    assert!(
        matches!(&err, StoreError::NotOurs { reason, .. } if reason.contains("otherapp")),
        "{err:?}"
    );
    assert_eq!(snapshot(dir.path()), before);
}

#[tokio::test]
async fn non_sqlite_file_is_refused_and_unchanged() {
    let (dir, path) = tmp();
    let content = b"name = \"not a database\"\npopulation = 8\n".repeat(20);
    std::fs::write(&path, &content).unwrap();
    let err = Store::open(&path).await.unwrap_err();
    assert!(
        matches!(&err, StoreError::NotOurs { reason, .. } if reason.contains("not an SQLite file")),
        "{err:?}"
    );
    assert!(err.to_string().contains(&path.display().to_string()));
    assert_eq!(std::fs::read(&path).unwrap(), content);
    assert_eq!(snapshot(dir.path()).len(), 1, "no -wal/-shm created");

    // Shorter than the header.
    std::fs::write(&path, b"SQLite").unwrap();
    assert!(matches!(
        Store::open(&path).await,
        Err(StoreError::NotOurs { .. })
    ));
    assert_eq!(std::fs::read(&path).unwrap(), b"SQLite");
}

#[tokio::test]
async fn newer_migration_is_refused_before_anything_is_written() {
    let (dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    store.create_study(&new_study("old", 1)).await.unwrap();
    store.close().await;

    let future = known_schema_version() + 1;
    let mut conn = raw(&path).await;
    sqlx::query(
        "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
         VALUES (?1, 'from the future', TRUE, x'00', 0)",
    )
    .bind(future)
    .execute(&mut conn)
    .await
    .unwrap();
    conn.close().await.unwrap();
    let before = snapshot(dir.path());

    let err = Store::open(&path).await.unwrap_err();
    match &err {
        StoreError::NewerSchema {
            path: p,
            found,
            known,
        } => {
            assert_eq!(p, &path);
            assert_eq!((*found, *known), (future, known_schema_version()));
        }
        other => panic!("expected NewerSchema, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains(&format!(
            "was written by a newer flyby: schema {future}, this build knows up to {}",
            known_schema_version()
        )),
        "{msg}"
    );
    assert_eq!(snapshot(dir.path()), before, "the newer database was modified");
    let mut rows: Vec<i64> = (1..=known_schema_version()).collect();
    rows.push(future);
    assert_eq!(migration_rows(&path).await, rows);
}

#[tokio::test]
async fn newer_app_meta_version_is_refused() {
    let (dir, path) = tmp();
    Store::open(&path).await.unwrap().close().await;
    let mut conn = raw(&path).await;
    let future = known_schema_version() + 1;
    sqlx::query("UPDATE app_meta SET schema_version = ?1")
        .bind(future)
        .execute(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
    let before = snapshot(dir.path());
    let err = Store::open(&path).await.unwrap_err();
    assert!(
        matches!(
            err,
            StoreError::NewerSchema { found, known, .. }
                if found == future && known == known_schema_version()
        ),
        "{err:?}"
    );
    assert_eq!(snapshot(dir.path()), before);
}

#[tokio::test]
async fn a_failing_migration_leaves_the_database_at_the_previous_schema() {
    let (dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let id = store.create_study(&new_study("kept", 3)).await.unwrap();
    store.close().await;

    // The embedded migrations plus a broken next one that first does work
    // (a new table, an update) and then fails.
    let mig = dir.path().join("migrations");
    std::fs::create_dir(&mig).unwrap();
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../migrations");
    for entry in std::fs::read_dir(&real).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, mig.join(p.file_name().unwrap())).unwrap();
    }
    let next = known_schema_version() + 1;
    std::fs::write(
        mig.join(format!("{next:04}_broken.sql")),
        format!(
            "CREATE TABLE half_done (x INTEGER);\n\
         UPDATE app_meta SET schema_version = {next};\n\
         UPDATE studies SET name = 'changed';\n\
         INSERT INTO no_such_table VALUES (1);\n"
        ),
    )
    .unwrap();
    let migrator = sqlx::migrate::Migrator::new(mig.as_path()).await.unwrap();
    let mut conn = raw(&path).await;
    let err = migrator.run(&mut conn).await.unwrap_err();
    assert!(err.to_string().contains("no_such_table"), "{err}");
    let half: i64 = sqlx::query_scalar("SELECT count(*) FROM sqlite_schema WHERE name = 'half_done'")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(half, 0, "the failed migration left a table behind");
    let version: i64 = sqlx::query_scalar("SELECT schema_version FROM app_meta")
        .fetch_one(&mut conn)
        .await
        .unwrap();
    assert_eq!(version, known_schema_version());
    conn.close().await.unwrap();
    let all: Vec<i64> = (1..=known_schema_version()).collect();
    assert_eq!(migration_rows(&path).await, all);

    let store = Store::open(&path).await.unwrap();
    assert_eq!(store.study(id).await.unwrap().name, "kept");
}

#[tokio::test]
async fn memory_store_works() {
    let store = Store::open_memory().await.unwrap();
    assert_eq!(store.path(), None);
    let id = store.create_study(&new_study("m", 5)).await.unwrap();
    let refs = store
        .start_generation(id, 0, "{}", &[queued(1), queued(2)], 2, 10)
        .await
        .unwrap();
    assert_eq!(refs.len(), 2);
    let clone = store.clone();
    let job = clone.claim_job("w", None, None, 20, 1000).await.unwrap().unwrap();
    assert_eq!(job.evo_id, 1);
    assert_eq!(store.info().await.unwrap().schema_version, known_schema_version());
}

// ----- the study life cycle -----

#[tokio::test]
async fn generation_claim_complete_finish_round_trip() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("rt", 42)).await.unwrap();
    let row = store.study(study).await.unwrap();
    assert_eq!(row.status, StudyStatus::Running);
    assert_eq!(row.seed, 42);
    assert_eq!(row.reference_point, Some(vec![1.0, 2.5]));
    assert_eq!((row.generations_completed, row.candidates_evaluated), (0, 0));

    let gen0 = [queued(10), queued(11), infeasible(12), queued(13)];
    let refs = store
        .start_generation(study, 0, "{\"gen\":\"0-asked\"}", &gen0, 3, 2_000)
        .await
        .unwrap();
    assert_eq!(refs.len(), 4);
    assert_eq!(
        refs.iter().map(|r| r.evo_id).collect::<Vec<_>>(),
        [10, 11, 12, 13]
    );
    assert!(refs[2].job_id.is_none());
    assert!(refs.iter().filter(|r| r.evo_id != 12).all(|r| r.job_id.is_some()));
    assert_eq!(
        store.study(study).await.unwrap().optimizer_state_json,
        "{\"gen\":\"0-asked\"}"
    );
    // The same generation again is refused.
    let again = store
        .start_generation(study, 0, "{}", &[queued(99)], 3, 2_000)
        .await
        .unwrap_err();
    assert!(matches!(again, StoreError::InvalidState { .. }), "{again:?}");
    // So is the next one while this one runs.
    assert!(matches!(
        store
            .start_generation(study, 1, "{}", &[queued(99)], 3, 2_000)
            .await,
        Err(StoreError::InvalidState { .. })
    ));

    let inf = store.candidate(refs[2].candidate_id).await.unwrap();
    assert_eq!(inf.status, CandidateStatus::Infeasible);
    assert_eq!(inf.failure_reason.as_deref(), Some("thrust to weight 0.8 < 1.5"));
    assert_eq!(inf.job_id, None);

    let mut claimed = Vec::new();
    while let Some(job) = store
        .claim_job("w1", None, Some(study), 3_000, 60_000)
        .await
        .unwrap()
    {
        claimed.push(job);
    }
    assert_eq!(
        claimed.iter().map(|j| j.evo_id).collect::<Vec<_>>(),
        [10, 11, 13],
        "claimed in job order"
    );
    let j0 = &claimed[0];
    assert_eq!(j0.attempt, 1);
    assert_eq!(j0.max_attempts, 3);
    assert_eq!(j0.lease_expires_at, 63_000);
    assert_eq!(j0.payload_json, "{\"train\":10}");
    assert_eq!((j0.study_id, j0.generation), (study, 0));
    let c0 = store.candidate(j0.candidate_id).await.unwrap();
    assert_eq!(c0.status, CandidateStatus::Running);
    assert_eq!(c0.job_state, Some(JobState::Leased));
    assert_eq!(c0.lease_owner.as_deref(), Some("w1"));

    // Not finishable while candidates run.
    let early = store
        .finish_generation(study, 0, Some(1.0), &[], "{}", None, 3_500)
        .await
        .unwrap_err();
    assert!(matches!(early, StoreError::InvalidState { .. }), "{early:?}");

    store
        .heartbeat(j0.job_id, 1, None, None, 4_000, 60_000)
        .await
        .unwrap();
    assert_eq!(
        store.candidate(j0.candidate_id).await.unwrap().lease_expires_at,
        Some(64_000)
    );
    let policy = b"safetensors bytes \x00\x01\x02".to_vec();
    for (i, job) in claimed.iter().enumerate() {
        let pol = (i == 0).then(|| policy.clone());
        store
            .complete_job(
                job.job_id,
                job.attempt,
                None,
                None,
                &outcome(i as u32, pol),
                5_000,
            )
            .await
            .unwrap();
    }
    // Completing twice (a retry whose first answer was lost) is answered as stored, and
    // changes nothing: not the objectives, the policy or the training curve.
    let stored = store.candidate(j0.candidate_id).await.unwrap();
    assert_eq!(
        store
            .complete_job(
                j0.job_id,
                1,
                None,
                None,
                &outcome(7, Some(b"other".to_vec())),
                5_100
            )
            .await
            .unwrap(),
        Completion::AlreadyStored
    );
    assert_eq!(store.candidate(j0.candidate_id).await.unwrap(), stored);
    assert_eq!(
        store.training_metrics(j0.candidate_id).await.unwrap(),
        outcome(0, None).metrics
    );
    // Another attempt's completion of a done job is still refused.
    assert!(matches!(
        store.complete_job(j0.job_id, 2, None, None, &outcome(0, None), 5_100).await,
        Err(StoreError::LeaseLost { job, attempt: 2 }) if job == j0.job_id
    ));
    let c0 = store.candidate(j0.candidate_id).await.unwrap();
    assert_eq!(c0.status, CandidateStatus::Evaluated);
    assert_eq!(c0.objectives_json.as_deref(), Some("[0.5, -1.25]"));
    assert_eq!(
        c0.vehicle_json.as_deref(),
        Some("{\"mass\":1.2}"),
        "kept when not given"
    );
    assert_eq!(c0.margins_json.as_deref(), Some("{\"tw\":2.1}"));
    assert_eq!(c0.metrics_summary_json.as_deref(), Some("{\"return\":12.0}"));
    assert_eq!(c0.job_state, Some(JobState::Done));
    assert_eq!(c0.lease_owner, None);
    let (pid, sha, bytes) = store.policy_bytes(j0.candidate_id).await.unwrap();
    assert_eq!(Some(pid), c0.policy_id);
    assert_eq!(bytes, policy);
    let expected: String = Sha256::digest(&policy)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(sha, expected);
    assert!(matches!(
        store.policy_bytes(claimed[1].candidate_id).await,
        Err(StoreError::NotFound { .. })
    ));
    assert_eq!(
        store.training_metrics(j0.candidate_id).await.unwrap(),
        outcome(0, None).metrics
    );
    let row = store.study(study).await.unwrap();
    assert_eq!(row.candidates_evaluated, 4, "3 evaluated + 1 infeasible");
    assert!(
        store
            .claim_job("w1", None, None, 6_000, 1_000)
            .await
            .unwrap()
            .is_none()
    );

    // Finish generation 0 and start 1 in one go.
    let ranks = [
        (claimed[0].candidate_id, Some(0), Some(f64::INFINITY)),
        (claimed[1].candidate_id, Some(1), Some(0.25)),
        (refs[2].candidate_id, None, None),
    ];
    let next = [queued(20), queued(21)];
    let refs1 = store
        .finish_generation(
            study,
            0,
            Some(0.75),
            &ranks,
            "{\"gen\":1}",
            Some((&next, 2)),
            7_000,
        )
        .await
        .unwrap();
    assert_eq!(refs1.len(), 2);
    let gens = store.generations(study).await.unwrap();
    assert_eq!(gens.len(), 2);
    assert_eq!(gens[0].status, GenerationStatus::Completed);
    assert_eq!(gens[0].hypervolume, Some(0.75));
    assert_eq!(gens[0].completed_at, Some(7_000));
    assert_eq!(gens[0].candidates, 4);
    assert_eq!(gens[1].status, GenerationStatus::Running);
    assert_eq!(
        (gens[1].idx, gens[1].candidates, gens[1].started_at),
        (1, 2, 7_000)
    );
    let c0 = store.candidate(claimed[0].candidate_id).await.unwrap();
    assert_eq!((c0.rank, c0.crowding), (Some(0), Some(f64::INFINITY)));
    let c1 = store.candidate(claimed[1].candidate_id).await.unwrap();
    assert_eq!((c1.rank, c1.crowding), (Some(1), Some(0.25)));
    let st = store.study(study).await.unwrap();
    assert_eq!(st.optimizer_state_json, "{\"gen\":1}");
    assert_eq!(st.generations_completed, 1);
    assert_eq!(store.candidates(study, Some(0)).await.unwrap().len(), 4);
    assert_eq!(store.candidates(study, Some(1)).await.unwrap().len(), 2);
    assert_eq!(store.candidates(study, None).await.unwrap().len(), 6);

    for _ in 0..2 {
        let job = store
            .claim_job("w2", None, None, 8_000, 1_000)
            .await
            .unwrap()
            .unwrap();
        assert_eq!(job.generation, 1);
        assert_eq!(job.max_attempts, 2);
        store
            .complete_job(job.job_id, job.attempt, None, None, &outcome(9, None), 8_500)
            .await
            .unwrap();
    }
    let none = store
        .finish_generation(study, 1, Some(0.9), &[], "{\"gen\":\"done\"}", None, 9_000)
        .await
        .unwrap();
    assert!(none.is_empty());
    let st = store.study(study).await.unwrap();
    assert_eq!(st.status, StudyStatus::Completed);
    assert_eq!(st.generations_completed, 2);
    assert_eq!(st.candidates_evaluated, 6);
    assert_eq!(st.updated_at, 9_000);
    // A completed study takes no more generations.
    assert!(matches!(
        store
            .start_generation(study, 2, "{}", &[queued(30)], 1, 9_500)
            .await,
        Err(StoreError::InvalidState { .. })
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn claims_are_exclusive_under_concurrency() {
    let (_dir, path) = tmp();
    let a = Store::open(&path).await.unwrap();
    let b = Store::open(&path).await.unwrap();
    let study = a.create_study(&new_study("c", 1)).await.unwrap();
    let cands: Vec<_> = (0..48).map(queued).collect();
    let refs = a.start_generation(study, 0, "{}", &cands, 1, 0).await.unwrap();
    let jobs: HashSet<i64> = refs.iter().map(|r| r.job_id.unwrap()).collect();

    let mut tasks = Vec::new();
    for t in 0..8 {
        let store = if t % 2 == 0 { a.clone() } else { b.clone() };
        tasks.push(tokio::spawn(async move {
            let mut mine = Vec::new();
            while let Some(job) = store
                .claim_job(&format!("worker-{t}"), None, None, 10, 60_000)
                .await
                .unwrap()
            {
                mine.push(job.job_id);
                tokio::task::yield_now().await;
            }
            mine
        }));
    }
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    assert_eq!(all.len(), jobs.len(), "some job was claimed twice or not at all");
    assert_eq!(all.iter().copied().collect::<HashSet<_>>(), jobs);
    for c in b.candidates(study, None).await.unwrap() {
        assert_eq!(c.status, CandidateStatus::Running);
        assert_eq!(c.attempt, Some(1));
    }
}

#[tokio::test]
async fn fencing_rejects_a_stale_attempt_and_exhausted_jobs_fail() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("f", 1)).await.unwrap();
    let refs = store
        .start_generation(study, 0, "{}", &[queued(1)], 2, 0)
        .await
        .unwrap();
    let cand = refs[0].candidate_id;

    let first = store.claim_job("A", None, None, 0, 1_000).await.unwrap().unwrap();
    assert_eq!(first.attempt, 1);
    // Not expired yet (expiry is strict: lease_expires_at < now).
    assert!(
        store
            .claim_job("B", None, None, 1_000, 1_000)
            .await
            .unwrap()
            .is_none()
    );
    let second = store
        .claim_job("B", None, None, 1_001, 1_000)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((second.job_id, second.attempt), (first.job_id, 2));
    let job = first.job_id;

    let before = store.candidate(cand).await.unwrap();
    assert_eq!(before.lease_owner.as_deref(), Some("B"));
    let lost = |r: Result<()>| match r {
        Err(StoreError::LeaseLost { job: j, attempt: 1 }) if j == job => {}
        other => panic!("expected LeaseLost, got {other:?}"),
    };
    lost(store.heartbeat(job, 1, None, None, 1_100, 1_000).await.map(drop));
    lost(
        store
            .complete_job(job, 1, None, None, &outcome(1, Some(vec![1, 2, 3])), 1_100)
            .await
            .map(drop),
    );
    for how in [Requeue::No, Requeue::Charged, Requeue::Free] {
        lost(
            store
                .fail_job(job, 1, None, None, "stale worker", how, 1_100)
                .await
                .map(drop),
        );
    }
    assert_eq!(
        store.candidate(cand).await.unwrap(),
        before,
        "a stale attempt changed the row"
    );
    assert!(store.training_metrics(cand).await.unwrap().is_empty());
    assert!(matches!(
        store.heartbeat(9_999, 1, None, None, 0, 10).await,
        Err(StoreError::NotFound {
            what: "job",
            id: 9_999
        })
    ));

    store.heartbeat(job, 2, None, None, 1_500, 1_000).await.unwrap();
    assert_eq!(store.candidate(cand).await.unwrap().lease_expires_at, Some(2_500));
    // B goes silent; attempts exhausted: nobody can claim it, expiry fails it.
    assert!(
        store
            .claim_job("C", None, None, 3_000, 1_000)
            .await
            .unwrap()
            .is_none()
    );
    let report = store.expire_leases(3_000).await.unwrap();
    assert_eq!(
        report,
        ExpiredReport {
            requeued: vec![],
            failed: vec![job]
        }
    );
    let c = store.candidate(cand).await.unwrap();
    assert_eq!(c.status, CandidateStatus::Failed);
    assert_eq!(
        c.failure_reason.as_deref(),
        Some("lease expired after 2 attempts")
    );
    assert_eq!(c.job_state, Some(JobState::Failed));
    assert_eq!(c.lease_owner, None);
    assert_eq!(c.charged_attempts, Some(2));
    lost_2(
        store
            .complete_job(job, 2, None, None, &outcome(1, None), 3_100)
            .await
            .map(drop),
        job,
    );
    assert_eq!(
        store.expire_leases(4_000).await.unwrap(),
        ExpiredReport::default()
    );
}

fn lost_2(r: Result<()>, job: i64) {
    assert!(
        matches!(r, Err(StoreError::LeaseLost { job: j, attempt: 2 }) if j == job),
        "{r:?}"
    );
}

#[tokio::test]
async fn expired_leases_are_requeued_and_fail_job_retries_while_attempts_remain() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("r", 1)).await.unwrap();
    let refs = store
        .start_generation(study, 0, "{}", &[queued(1), queued(2)], 3, 0)
        .await
        .unwrap();

    let a = store.claim_job("A", None, None, 0, 100).await.unwrap().unwrap();
    let report = store.expire_leases(101).await.unwrap();
    assert_eq!(report.requeued, vec![a.job_id]);
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(c.status, CandidateStatus::Queued);
    assert_eq!(c.job_state, Some(JobState::Queued));
    assert_eq!(c.attempt, Some(1));
    assert!(c.last_error.unwrap().contains("expired"));
    lost_1(
        store.heartbeat(a.job_id, 1, None, None, 102, 100).await.map(drop),
        a.job_id,
    );

    let a2 = store.claim_job("A", None, None, 200, 100).await.unwrap().unwrap();
    assert_eq!((a2.job_id, a2.attempt), (a.job_id, 2));
    store
        .fail_job(a2.job_id, 2, None, None, "NaN in the loss", Requeue::Charged, 210)
        .await
        .unwrap();
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(c.status, CandidateStatus::Queued);
    assert_eq!(c.last_error.as_deref(), Some("NaN in the loss"));
    let a3 = store.claim_job("A", None, None, 300, 100).await.unwrap().unwrap();
    assert_eq!(a3.attempt, 3);
    // Last attempt: a retry request still fails it for good.
    store
        .fail_job(a3.job_id, 3, None, None, "NaN again", Requeue::Charged, 310)
        .await
        .unwrap();
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(c.status, CandidateStatus::Failed);
    assert_eq!(c.failure_reason.as_deref(), Some("NaN again"));
    assert_eq!(c.job_state, Some(JobState::Failed));

    // No retry asked: failed at once.
    let b = store.claim_job("B", None, None, 400, 100).await.unwrap().unwrap();
    assert_eq!(b.candidate_id, refs[1].candidate_id);
    store
        .fail_job(b.job_id, 1, None, None, "unstable airframe", Requeue::No, 410)
        .await
        .unwrap();
    let c = store.candidate(b.candidate_id).await.unwrap();
    assert_eq!(
        (c.status, c.failure_reason.as_deref()),
        (CandidateStatus::Failed, Some("unstable airframe"))
    );
    assert_eq!(store.study(study).await.unwrap().candidates_evaluated, 2);
    // Failed candidates allow the generation to finish.
    store
        .finish_generation(study, 0, None, &[], "{}", None, 500)
        .await
        .unwrap();
    assert_eq!(store.generations(study).await.unwrap()[0].hypervolume, None);
}

#[tokio::test]
async fn boot_grace_keeps_leases_and_their_expiry_is_not_charged() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("boot", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2)], 2, 0)
        .await
        .unwrap();
    // Two leases of 100 ms from t = 0; the server was down until t = 1000, so both expired
    // long ago by their stored time.
    let a = store.claim_job("A", None, None, 0, 100).await.unwrap().unwrap();
    let b = store.claim_job("B", None, None, 0, 100).await.unwrap().unwrap();
    assert_eq!(store.grant_boot_grace(1_000, 100).await.unwrap(), 2);
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(
        (c.job_state, c.lease_expires_at),
        (Some(JobState::Leased), Some(1_100))
    );
    // Within the granted period: nobody can take them over, nothing expires.
    assert!(
        store
            .claim_job("C", None, None, 1_050, 100)
            .await
            .unwrap()
            .is_none()
    );
    assert_eq!(
        store.expire_leases(1_050).await.unwrap(),
        ExpiredReport::default()
    );
    // B's holder is alive: its heartbeat ends the grace.
    store
        .heartbeat(b.job_id, 1, Some("B"), None, 1_050, 200)
        .await
        .unwrap();
    // A's holder never came back: its lease expires, requeued and not counted.
    let report = store.expire_leases(1_200).await.unwrap();
    assert_eq!(report.requeued, vec![a.job_id]);
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(
        (c.job_state, c.attempt, c.charged_attempts),
        (Some(JobState::Queued), Some(1), Some(0))
    );
    let reason = c.last_error.unwrap();
    assert!(
        reason.contains("lease of attempt 1 expired after a server restart (owner A); not counted"),
        "{reason}"
    );
    // B's later expiry is counted again (one attempt of two: requeued, charged 1).
    let report = store.expire_leases(1_300).await.unwrap();
    assert_eq!(report.requeued, vec![b.job_id]);
    let c = store.candidate(b.candidate_id).await.unwrap();
    assert_eq!((c.attempt, c.charged_attempts), (Some(1), Some(1)));
    assert!(c.last_error.unwrap().contains("expired (owner B)"));
    // A grace over an expired lease also lets a claim take it over without a charge.
    let b2 = store
        .claim_job("B", None, Some(study), 1_400, 100)
        .await
        .unwrap()
        .unwrap();
    let a2 = store
        .claim_job("A", None, Some(study), 1_400, 100)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((b2.job_id, a2.job_id), (a.job_id, b.job_id));
    assert_eq!(store.grant_boot_grace(2_000, 100).await.unwrap(), 2);
    let taken = store
        .claim_job("C", None, None, 2_101, 100)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((taken.job_id, taken.attempt), (a.job_id, 3));
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(
        (c.lease_owner.as_deref(), c.charged_attempts),
        (Some("C"), Some(0))
    );
    // b's job has charged 1 of 2: its expiry after a heartbeat would fail it, but with the
    // boot grace a claim may still take it over, uncharged.
    let taken = store
        .claim_job("C", None, None, 2_101, 100)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((taken.job_id, taken.attempt), (b.job_id, 3));
    assert_eq!(
        store.candidate(b.candidate_id).await.unwrap().charged_attempts,
        Some(1)
    );
    assert!(matches!(
        store.grant_boot_grace(1, 0).await,
        Err(StoreError::InvalidState { .. })
    ));
}

#[tokio::test]
async fn a_completion_while_requeued_is_accepted_once() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("late", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2)], 3, 0)
        .await
        .unwrap();
    let a = store.claim_job("A", None, None, 0, 100).await.unwrap().unwrap();
    // A's lease expires while its result is on the way: the job is requeued, nobody claims it.
    assert_eq!(store.expire_leases(101).await.unwrap().requeued, vec![a.job_id]);
    let row = store.job(a.job_id).await.unwrap();
    assert_eq!(row.state, JobState::Queued);
    assert_eq!(row.completion(1, Some("A"), None), CompletionCheck::Open);
    assert_eq!(row.completion(1, Some("B"), None), CompletionCheck::Lost);
    assert_eq!(row.completion(2, Some("A"), None), CompletionCheck::Lost);
    // Another owner or another attempt is refused, and nothing changes.
    let before = store.candidate(a.candidate_id).await.unwrap();
    for (attempt, owner) in [(1, "B"), (2, "A")] {
        assert!(
            matches!(
                store
                    .complete_job(a.job_id, attempt, Some(owner), None, &outcome(1, None), 110)
                    .await,
                Err(StoreError::LeaseLost { .. })
            ),
            "{attempt} {owner}"
        );
    }
    assert_eq!(store.candidate(a.candidate_id).await.unwrap(), before);
    // The late result is the newest there is: stored.
    assert_eq!(
        store
            .complete_job(a.job_id, 1, Some("A"), None, &outcome(1, Some(vec![9, 9])), 120)
            .await
            .unwrap(),
        Completion::Stored
    );
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(
        (c.status, c.job_state, c.attempt),
        (CandidateStatus::Evaluated, Some(JobState::Done), Some(1))
    );
    assert_eq!(c.objectives_json.as_deref(), Some("[1.5, -1.25]"));
    // The same again: answered, nothing written twice.
    assert_eq!(
        store
            .complete_job(a.job_id, 1, Some("A"), None, &outcome(1, Some(vec![9, 9])), 130)
            .await
            .unwrap(),
        Completion::AlreadyStored
    );
    assert_eq!(store.candidate(a.candidate_id).await.unwrap(), c);
    assert_eq!(
        store.job(a.job_id).await.unwrap().completion(1, Some("A"), None),
        CompletionCheck::Stored
    );
    // Nothing left to claim of it: the next claim is the other candidate.
    let b = store.claim_job("B", None, None, 140, 100).await.unwrap().unwrap();
    assert_ne!(b.job_id, a.job_id);
    // Once a requeued job is claimed again, the old attempt's result is refused.
    assert_eq!(store.expire_leases(241).await.unwrap().requeued, vec![b.job_id]);
    let b2 = store.claim_job("C", None, None, 250, 100).await.unwrap().unwrap();
    assert_eq!((b2.job_id, b2.attempt), (b.job_id, 2));
    assert!(matches!(
        store
            .complete_job(b.job_id, 1, Some("B"), None, &outcome(2, None), 260)
            .await,
        Err(StoreError::LeaseLost { attempt: 1, .. })
    ));
    assert_eq!(
        store.candidate(b.candidate_id).await.unwrap().status,
        CandidateStatus::Running
    );
}

#[tokio::test]
async fn free_requeues_are_not_charged() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("free", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1)], 2, 0)
        .await
        .unwrap();
    // Handed back five times with a limit of two attempts: still queued, nothing charged.
    for k in 1..=5u32 {
        let j = store
            .claim_job("w", None, None, i64::from(k), 100)
            .await
            .unwrap()
            .unwrap();
        assert_eq!(j.attempt, k);
        assert!(
            store
                .fail_job(
                    j.job_id,
                    k,
                    Some("w"),
                    None,
                    "interrupted",
                    Requeue::Free,
                    i64::from(k)
                )
                .await
                .unwrap()
        );
    }
    let c = store.candidates(study, None).await.unwrap().remove(0);
    assert_eq!(
        (c.status, c.job_state, c.attempt, c.charged_attempts),
        (CandidateStatus::Queued, Some(JobState::Queued), Some(5), Some(0))
    );
    // Two worker faults use the two attempts: the second fails the candidate.
    let j = store.claim_job("w", None, None, 10, 100).await.unwrap().unwrap();
    assert!(
        store
            .fail_job(j.job_id, j.attempt, None, None, "panicked", Requeue::Charged, 11)
            .await
            .unwrap()
    );
    let j = store.claim_job("w", None, None, 12, 100).await.unwrap().unwrap();
    assert!(
        !store
            .fail_job(
                j.job_id,
                j.attempt,
                None,
                None,
                "panicked again",
                Requeue::Charged,
                13
            )
            .await
            .unwrap()
    );
    let c = store.candidates(study, None).await.unwrap().remove(0);
    assert_eq!(
        (c.status, c.job_state, c.attempt, c.charged_attempts),
        (CandidateStatus::Failed, Some(JobState::Failed), Some(7), Some(2))
    );
    assert_eq!(c.failure_reason.as_deref(), Some("panicked again"));
}

fn lost_1(r: Result<()>, job: i64) {
    assert!(
        matches!(r, Err(StoreError::LeaseLost { job: j, attempt: 1 }) if j == job),
        "{r:?}"
    );
}

// ----- exact values -----

#[tokio::test]
async fn u64_seeds_ids_and_awkward_floats_round_trip_exactly() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let awkward = vec![
        0.1 + 0.2,
        1e-310,
        5e-324,
        f64::MAX,
        f64::MIN,
        f64::MIN_POSITIVE,
        -0.0,
        1.0 / 3.0,
        std::f64::consts::PI,
        123_456_789.123_456_79,
    ];
    let state = serde_json::to_string(&serde_json::json!({ "genes": awkward, "rng": u64::MAX })).unwrap();
    let mut ids = Vec::new();
    for seed in [u64::MAX, u64::MAX - 1, 1u64 << 63, (1u64 << 63) - 1, 0] {
        let mut s = new_study("seed", seed);
        s.optimizer_state_json = state.clone();
        s.reference_point = Some(awkward.clone());
        ids.push((store.create_study(&s).await.unwrap(), seed));
    }
    store.close().await;
    let store = Store::open(&path).await.unwrap();
    for (id, seed) in ids {
        let row = store.study(id).await.unwrap();
        assert_eq!(row.seed, seed);
        assert_eq!(row.optimizer_state_json, state);
        let back: serde_json::Value = serde_json::from_str(&row.optimizer_state_json).unwrap();
        let genes: Vec<f64> = serde_json::from_value(back["genes"].clone()).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&genes), bits(&awkward));
        assert_eq!(back["rng"].as_u64(), Some(u64::MAX));
        assert_eq!(bits(row.reference_point.as_deref().unwrap()), bits(&awkward));
    }

    // Optimizer ids above i64::MAX, and exact floats in ranks / hypervolume.
    let study = store.create_study(&new_study("ids", 1)).await.unwrap();
    let refs = store
        .start_generation(
            study,
            0,
            &state,
            &[infeasible(u64::MAX), infeasible(1 << 63)],
            1,
            0,
        )
        .await
        .unwrap();
    assert_eq!(refs[0].evo_id, u64::MAX);
    let cand = store.candidate(refs[0].candidate_id).await.unwrap();
    assert_eq!(cand.evo_id, u64::MAX);
    assert_eq!(
        store.candidate(refs[1].candidate_id).await.unwrap().evo_id,
        1 << 63
    );
    store
        .finish_generation(
            study,
            0,
            Some(0.1 + 0.2),
            &[(refs[0].candidate_id, Some(u32::MAX), Some(1e-310))],
            &state,
            None,
            1,
        )
        .await
        .unwrap();
    let g = &store.generations(study).await.unwrap()[0];
    assert_eq!(g.hypervolume.map(f64::to_bits), Some((0.1f64 + 0.2).to_bits()));
    let cand = store.candidate(refs[0].candidate_id).await.unwrap();
    assert_eq!(cand.rank, Some(u32::MAX));
    assert_eq!(cand.crowding.map(f64::to_bits), Some(1e-310f64.to_bits()));
}

// ----- atomicity -----

#[tokio::test]
async fn a_failing_statement_inside_finish_generation_changes_nothing() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("atomic", 1)).await.unwrap();
    let refs = store
        .start_generation(study, 0, "{\"s\":0}", &[queued(1), infeasible(2)], 1, 0)
        .await
        .unwrap();
    let job = store.claim_job("w", None, None, 1, 100).await.unwrap().unwrap();
    store
        .complete_job(job.job_id, 1, None, None, &outcome(1, None), 2)
        .await
        .unwrap();

    let study_before = store.study(study).await.unwrap();
    let cands_before = store.candidates(study, None).await.unwrap();
    let gens_before = store.generations(study).await.unwrap();
    let ranks = [(refs[0].candidate_id, Some(0), Some(1.5))];

    // The next generation reuses evo_id 1: the insert fails after the
    // generation was marked completed and the ranks were written.
    let err = store
        .finish_generation(
            study,
            0,
            Some(2.0),
            &ranks,
            "{\"s\":1}",
            Some((&[queued(3), queued(1)], 1)),
            10,
        )
        .await
        .unwrap_err();
    assert!(
        matches!(&err, StoreError::InvalidState { detail, .. } if detail.contains("evo_id 1")),
        "{err:?}"
    );
    // An unknown candidate id in the ranks.
    let err = store
        .finish_generation(
            study,
            0,
            Some(2.0),
            &[ranks[0], (987_654, Some(1), None)],
            "{\"s\":1}",
            None,
            10,
        )
        .await
        .unwrap_err();
    assert!(matches!(err, StoreError::NotFound { id: 987_654, .. }), "{err:?}");
    // A duplicate inside a new generation's own list.
    let err = store
        .finish_generation(
            study,
            0,
            Some(2.0),
            &ranks,
            "{\"s\":1}",
            Some((&[queued(5), queued(5)], 1)),
            10,
        )
        .await
        .unwrap_err();
    assert!(matches!(err, StoreError::InvalidState { .. }), "{err:?}");

    assert_eq!(store.study(study).await.unwrap(), study_before);
    assert_eq!(store.candidates(study, None).await.unwrap(), cands_before);
    assert_eq!(store.generations(study).await.unwrap(), gens_before);
    assert!(
        store.claim_job("w", None, None, 20, 100).await.unwrap().is_none(),
        "no job of the refused generation"
    );

    // The same call without the bad candidate goes through.
    store
        .finish_generation(
            study,
            0,
            Some(2.0),
            &ranks,
            "{\"s\":1}",
            Some((&[queued(3)], 1)),
            10,
        )
        .await
        .unwrap();
    assert_eq!(store.generations(study).await.unwrap().len(), 2);
    assert_eq!(
        store.study(study).await.unwrap().optimizer_state_json,
        "{\"s\":1}"
    );
}

#[tokio::test]
async fn a_refused_start_generation_inserts_nothing() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("s", 1)).await.unwrap();
    let mut bad = queued(2);
    bad.payload_json = "{not json".to_string();
    let err = store
        .start_generation(study, 0, "{\"new\":1}", &[queued(1), bad], 1, 5)
        .await
        .unwrap_err();
    assert!(matches!(err, StoreError::Sqlx { .. }), "{err:?}");
    assert!(store.generations(study).await.unwrap().is_empty());
    assert!(store.candidates(study, None).await.unwrap().is_empty());
    assert_eq!(
        store.study(study).await.unwrap().optimizer_state_json,
        "{\"gen\":0}"
    );
    let mut running = queued(3);
    running.status = CandidateStatus::Running;
    assert!(matches!(
        store.start_generation(study, 0, "{}", &[running], 1, 5).await,
        Err(StoreError::InvalidState { .. })
    ));
    assert!(matches!(
        store.start_generation(424_242, 0, "{}", &[queued(1)], 1, 5).await,
        Err(StoreError::NotFound {
            what: "study",
            id: 424_242
        })
    ));
    assert!(store.generations(study).await.unwrap().is_empty());
}

// ----- policies, cancel, rotor tables -----

#[tokio::test]
async fn a_corrupted_policy_blob_is_detected_on_read() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("p", 1)).await.unwrap();
    let refs = store
        .start_generation(study, 0, "{}", &[queued(1)], 1, 0)
        .await
        .unwrap();
    let job = store.claim_job("w", None, None, 0, 100).await.unwrap().unwrap();
    let policy: Vec<u8> = (0..=255u8).cycle().take(10_000).collect();
    store
        .complete_job(job.job_id, 1, None, None, &outcome(1, Some(policy.clone())), 1)
        .await
        .unwrap();
    assert_eq!(store.policy_bytes(refs[0].candidate_id).await.unwrap().2, policy);

    let mut conn = raw(&path).await;
    let changed = sqlx::query("UPDATE policies SET bytes = zeroblob(10000)")
        .execute(&mut conn)
        .await
        .unwrap();
    assert_eq!(changed.rows_affected(), 1);
    conn.close().await.unwrap();

    let err = store.policy_bytes(refs[0].candidate_id).await.unwrap_err();
    match &err {
        StoreError::Corrupt { path: p, detail, .. } => {
            assert_eq!(p, &path);
            assert!(detail.contains("sha256"), "{detail}");
        }
        other => panic!("expected Corrupt, got {other:?}"),
    }
    assert!(matches!(
        store.policy_bytes(55_555).await,
        Err(StoreError::NotFound {
            what: "candidate",
            id: 55_555
        })
    ));
}

#[tokio::test]
async fn cancel_study_cancels_open_jobs_in_one_go() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("x", 1)).await.unwrap();
    let other = store.create_study(&new_study("y", 1)).await.unwrap();
    store
        .start_generation(
            study,
            0,
            "{}",
            &[queued(1), queued(2), queued(3), infeasible(4)],
            2,
            0,
        )
        .await
        .unwrap();
    store
        .start_generation(other, 0, "{}", &[queued(1)], 2, 0)
        .await
        .unwrap();
    let done = store
        .claim_job("w", None, Some(study), 1, 100)
        .await
        .unwrap()
        .unwrap();
    store
        .complete_job(done.job_id, 1, None, None, &outcome(1, None), 2)
        .await
        .unwrap();
    let leased = store
        .claim_job("w", None, Some(study), 3, 100)
        .await
        .unwrap()
        .unwrap();

    store.cancel_study(study, 10).await.unwrap();
    let st = store.study(study).await.unwrap();
    assert_eq!((st.status, st.updated_at), (StudyStatus::Cancelled, 10));
    let cands = store.candidates(study, None).await.unwrap();
    let states: Vec<_> = cands.iter().map(|c| (c.status, c.job_state)).collect();
    assert_eq!(
        states,
        [
            (CandidateStatus::Evaluated, Some(JobState::Done)),
            (CandidateStatus::Cancelled, Some(JobState::Cancelled)),
            (CandidateStatus::Cancelled, Some(JobState::Cancelled)),
            (CandidateStatus::Infeasible, None),
        ]
    );
    assert!(matches!(
        store
            .complete_job(leased.job_id, 1, None, None, &outcome(1, None), 11)
            .await,
        Err(StoreError::LeaseLost { .. })
    ));
    assert!(
        store
            .claim_job("w", None, Some(study), 12, 100)
            .await
            .unwrap()
            .is_none()
    );
    // The other study is untouched.
    let j = store.claim_job("w", None, None, 12, 100).await.unwrap().unwrap();
    assert_eq!(j.study_id, other);
    // Cancelling again is a no-op; completing a cancelled study is refused.
    store.cancel_study(study, 13).await.unwrap();
    assert!(matches!(
        store
            .set_study_status(study, StudyStatus::Completed, None, 14)
            .await,
        Err(StoreError::InvalidState { .. })
    ));
    assert!(
        matches!(
            store
                .set_study_status(other, StudyStatus::Completed, None, 14)
                .await,
            Err(StoreError::InvalidState { .. })
        ),
        "a study with a leased job cannot complete"
    );
    store
        .set_study_status(other, StudyStatus::Failed, Some("out of memory"), 15)
        .await
        .unwrap();
    let o = store.study(other).await.unwrap();
    assert_eq!(
        (o.status, o.failure_reason.as_deref()),
        (StudyStatus::Failed, Some("out of memory"))
    );
    assert_eq!(
        store.candidate(j.candidate_id).await.unwrap().job_state,
        Some(JobState::Cancelled)
    );
    assert!(matches!(
        store.cancel_study(777, 1).await,
        Err(StoreError::NotFound {
            what: "study",
            id: 777
        })
    ));
}

#[tokio::test]
async fn rotor_tables_insert_or_ignore() {
    let store = Store::open_memory().await.unwrap();
    assert_eq!(store.rotor_table("abc").await.unwrap(), None);
    assert!(!store.has_rotor_table("abc").await.unwrap());
    assert!(store.put_rotor_table("abc", b"first", 1).await.unwrap());
    assert!(!store.put_rotor_table("abc", b"second", 2).await.unwrap());
    assert!(store.has_rotor_table("abc").await.unwrap());
    assert_eq!(
        store.rotor_table("abc").await.unwrap().as_deref(),
        Some(&b"first"[..])
    );
}

#[tokio::test]
async fn workers_register_once_by_name_and_are_seen() {
    let store = Store::open_memory().await.unwrap();
    let info = |gpu: Option<&str>| WorkerInfo {
        name: "gpu-1".into(),
        cores: Some(16),
        gpu: gpu.map(String::from),
        backend: Some("cpu".into()),
        version: Some("0.1.0".into()),
    };
    let w = store.register_worker(&info(None), 5).await.unwrap();
    assert_eq!(store.register_worker(&info(Some("H100")), 9).await.unwrap(), w);
    let row = store.worker(w).await.unwrap().unwrap();
    assert_eq!((row.registered_at, row.last_seen), (5, 9));
    assert_eq!(row.info, info(Some("H100")));
    assert_eq!(store.worker(w + 1).await.unwrap(), None);
    // The schema's CHECKs hold: a backend that is not cpu or gpu is refused.
    let mut bad = info(None);
    bad.name = "x".into();
    bad.backend = Some("tpu".into());
    assert!(store.register_worker(&bad, 30).await.is_err());
    assert_eq!(store.worker(w + 1).await.unwrap(), None);
}

#[tokio::test]
async fn a_lease_is_fenced_by_its_owner_as_well_as_its_attempt() {
    let store = Store::open_memory().await.unwrap();
    let id = store.create_study(&new_study("o", 5)).await.unwrap();
    store
        .start_generation(id, 0, "{}", &[queued(1), queued(2)], 3, 10)
        .await
        .unwrap();
    let job = store
        .claim_job("alice", None, None, 20, 1000)
        .await
        .unwrap()
        .unwrap();
    let before = store.candidates(id, None).await.unwrap();
    // Bob presents alice's job id and attempt: refused, nothing changes.
    let lost = |r: Result<(), StoreError>| assert!(matches!(r, Err(StoreError::LeaseLost { .. })), "{r:?}");
    lost(
        store
            .heartbeat(job.job_id, job.attempt, Some("bob"), None, 30, 1000)
            .await
            .map(drop)
            .map(drop),
    );
    lost(
        store
            .complete_job(job.job_id, job.attempt, Some("bob"), None, &outcome(1, None), 30)
            .await
            .map(drop),
    );
    lost(
        store
            .fail_job(job.job_id, job.attempt, Some("bob"), None, "x", Requeue::No, 30)
            .await
            .map(drop)
            .map(drop),
    );
    assert_eq!(store.candidates(id, None).await.unwrap(), before);
    let counts = store.job_counts().await.unwrap();
    assert_eq!(counts.iter().find(|(s, _)| *s == JobState::Leased).unwrap().1, 1);
    assert_eq!(counts.iter().find(|(s, _)| *s == JobState::Queued).unwrap().1, 1);
    assert_eq!(counts.len(), JobState::ALL.len());
    // Alice's own calls go through.
    assert_eq!(
        store
            .heartbeat(job.job_id, job.attempt, Some("alice"), None, 40, 1000)
            .await
            .unwrap(),
        1040
    );
    assert!(
        !store
            .fail_job(
                job.job_id,
                job.attempt,
                Some("alice"),
                None,
                "diverged",
                Requeue::No,
                50
            )
            .await
            .unwrap()
    );
    let counts = store.job_counts().await.unwrap();
    assert_eq!(counts.iter().find(|(s, _)| *s == JobState::Failed).unwrap().1, 1);
}

#[test]
fn status_strings_round_trip() {
    for s in StudyStatus::ALL {
        assert_eq!(s.as_str().parse::<StudyStatus>().unwrap(), *s);
    }
    for s in GenerationStatus::ALL {
        assert_eq!(s.as_str().parse::<GenerationStatus>().unwrap(), *s);
    }
    for s in CandidateStatus::ALL {
        assert_eq!(s.as_str().parse::<CandidateStatus>().unwrap(), *s);
    }
    for s in JobState::ALL {
        assert_eq!(s.as_str().parse::<JobState>().unwrap(), *s);
    }
    assert!("Running".parse::<StudyStatus>().is_err());
    assert_eq!(
        serde_json::to_string(&CandidateStatus::Infeasible).unwrap(),
        "\"infeasible\""
    );
}

#[tokio::test]
async fn missing_rows_are_not_found() {
    let store = Store::open_memory().await.unwrap();
    assert!(matches!(
        store.study(1).await,
        Err(StoreError::NotFound { what: "study", id: 1 })
    ));
    assert!(matches!(
        store.candidate(2).await,
        Err(StoreError::NotFound {
            what: "candidate",
            id: 2
        })
    ));
    assert!(matches!(
        store.generations(3).await,
        Err(StoreError::NotFound { .. })
    ));
    assert!(matches!(
        store.candidates(3, None).await,
        Err(StoreError::NotFound { .. })
    ));
    assert!(matches!(
        store.training_metrics(4).await,
        Err(StoreError::NotFound { .. })
    ));
}

#[tokio::test]
async fn release_leases_hands_back_one_studys_live_leases_only() {
    let store = Store::open_memory().await.unwrap();
    let s1 = store.create_study(&new_study("one", 1)).await.unwrap();
    let s2 = store.create_study(&new_study("two", 2)).await.unwrap();
    store
        .start_generation(s1, 0, "{}", &[queued(1)], 2, 0)
        .await
        .unwrap();
    store
        .start_generation(s2, 0, "{}", &[queued(1)], 2, 0)
        .await
        .unwrap();
    // Long leases that have not expired.
    let a = store
        .claim_job("A", None, Some(s1), 0, 1_000_000)
        .await
        .unwrap()
        .unwrap();
    let b = store
        .claim_job("B", None, Some(s2), 0, 1_000_000)
        .await
        .unwrap()
        .unwrap();
    assert!(store.expire_leases(10).await.unwrap().requeued.is_empty());
    let report = store.release_leases(s1, 10).await.unwrap();
    assert_eq!(report.requeued, vec![a.job_id]);
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(
        (c.status, c.job_state),
        (CandidateStatus::Queued, Some(JobState::Queued))
    );
    assert!(c.last_error.unwrap().contains("released"));
    // The old attempt is fenced off; the other study's lease is untouched.
    lost_1(
        store.heartbeat(a.job_id, 1, None, None, 11, 100).await.map(drop),
        a.job_id,
    );
    store
        .heartbeat(b.job_id, 1, None, None, 11, 1_000_000)
        .await
        .unwrap();
    let a2 = store
        .claim_job("A", None, Some(s1), 20, 100)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((a2.job_id, a2.attempt), (a.job_id, 2));
    // A release is not counted (the local runner's resume is its boot): released again past
    // its attempt limit of 2, the job is still requeued, nothing charged.
    let report = store.release_leases(s1, 30).await.unwrap();
    assert_eq!(report.requeued, vec![a.job_id]);
    let a3 = store
        .claim_job("A", None, Some(s1), 40, 100)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((a3.job_id, a3.attempt), (a.job_id, 3));
    let report = store.release_leases(s1, 50).await.unwrap();
    assert_eq!((report.requeued, report.failed), (vec![a.job_id], vec![]));
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(
        (c.status, c.job_state, c.attempt, c.charged_attempts),
        (CandidateStatus::Queued, Some(JobState::Queued), Some(3), Some(0))
    );
    let last = c.last_error.unwrap();
    assert!(
        last.contains("lease of attempt 3 released (owner A); not counted"),
        "{last}"
    );
}

#[tokio::test]
async fn a_schema_1_database_is_migrated_with_its_rows_kept() {
    let (dir, path) = tmp();
    // A database as a schema-1 build left it, with a worker row.
    let mig = dir.path().join("v1");
    std::fs::create_dir(&mig).unwrap();
    let first = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../migrations/0001_initial.sql");
    std::fs::copy(first, mig.join("0001_initial.sql")).unwrap();
    let migrator = sqlx::migrate::Migrator::new(mig.as_path()).await.unwrap();
    let opts = SqliteConnectOptions::new()
        .filename(&path)
        .create_if_missing(true);
    let mut conn = SqliteConnection::connect_with(&opts).await.unwrap();
    migrator.run(&mut conn).await.unwrap();
    sqlx::query("INSERT INTO workers (name, registered_at, last_seen) VALUES ('old-node', 1, 2)")
        .execute(&mut conn)
        .await
        .unwrap();
    // A study with a leased job (its second attempt), a requeued one and a done one.
    for sql in [
        "INSERT INTO studies (name, config_toml, config_json, seed, population, generations, \
         optimizer_state_json, created_at, updated_at) VALUES ('old', '', '{}', 1, 3, 1, '{}', 0, 0)",
        "INSERT INTO generations (study_id, idx, candidates, started_at) VALUES (1, 0, 3, 0)",
        "INSERT INTO candidates (study_id, generation, evo_id, genome_json, objectives_json, status, \
         created_at, updated_at) VALUES (1, 0, 1, '{}', NULL, 'running', 0, 0), \
         (1, 0, 2, '{}', NULL, 'queued', 0, 0), (1, 0, 3, '{}', '{\"m\":1.0}', 'evaluated', 0, 0)",
        "INSERT INTO jobs (candidate_id, study_id, state, attempt, max_attempts, lease_owner, \
         lease_expires_at, last_error, payload_json, created_at, updated_at) VALUES \
         (1, 1, 'leased', 2, 3, 'w', 100, 'lease of attempt 1 expired (owner v)', '{}', 0, 0), \
         (2, 1, 'queued', 1, 3, NULL, NULL, 'NaN', '{}', 0, 0), \
         (3, 1, 'done', 1, 3, NULL, NULL, NULL, '{}', 0, 0)",
    ] {
        sqlx::query(sql).execute(&mut conn).await.unwrap();
    }
    conn.close().await.unwrap();
    assert_eq!(migration_rows(&path).await, vec![1]);

    let store = Store::open(&path).await.unwrap();
    assert_eq!(store.info().await.unwrap().schema_version, known_schema_version());
    let w = store.worker(1).await.unwrap().unwrap();
    assert_eq!(
        (w.info.name.as_str(), w.info.cores, w.last_seen),
        ("old-node", None, 2)
    );
    // Every job kept, with its attempt and its charge as the old rule counted it (every claim,
    // less the one a leased or done job holds).
    let jobs: Vec<_> = store
        .candidates(1, None)
        .await
        .unwrap()
        .into_iter()
        .map(|c| {
            (
                c.job_id,
                c.job_state,
                c.attempt,
                c.charged_attempts,
                c.lease_owner,
                c.last_error,
            )
        })
        .collect();
    assert_eq!(
        jobs,
        [
            (
                Some(1),
                Some(JobState::Leased),
                Some(2),
                Some(1),
                Some("w".to_string()),
                Some("lease of attempt 1 expired (owner v)".to_string())
            ),
            (
                Some(2),
                Some(JobState::Queued),
                Some(1),
                Some(1),
                None,
                Some("NaN".to_string())
            ),
            (Some(3), Some(JobState::Done), Some(1), Some(0), None, None),
        ]
    );
    // The lease's holder is its last owner: it can still complete, and the store goes on.
    let row = store.job(1).await.unwrap();
    assert_eq!(row.last_owner.as_deref(), Some("w"));
    assert_eq!(row.completion(2, Some("w"), None), CompletionCheck::Open);
    let next = store.claim_job("x", None, None, 50, 100).await.unwrap().unwrap();
    assert_eq!((next.job_id, next.attempt), (2, 2));
}

#[tokio::test]
async fn a_long_training_curve_is_stored_whole_and_in_order() {
    let store = Store::open_memory().await.unwrap();
    let id = store.create_study(&new_study("curve", 5)).await.unwrap();
    store
        .start_generation(id, 0, "{}", &[queued(1)], 3, 10)
        .await
        .unwrap();
    let job = store.claim_job("w", None, None, 20, 1000).await.unwrap().unwrap();
    let mut o = outcome(1, None);
    // More lines than one INSERT carries, and not a multiple of it.
    o.metrics = (0..1203).map(|i| format!("{{\"update\":{i}}}")).collect();
    assert_eq!(
        store
            .complete_job(job.job_id, job.attempt, Some("w"), None, &o, 30)
            .await
            .unwrap(),
        Completion::Stored
    );
    assert_eq!(store.training_metrics(job.candidate_id).await.unwrap(), o.metrics);
    let policy = store.candidate(job.candidate_id).await.unwrap().policy_id;
    // Done is final: the same attempt completing again is answered as stored, and neither the
    // curve nor the policy is written twice; another owner is refused.
    let mut again = o.clone();
    again.metrics.truncate(3);
    again.policy = Some(b"a second policy".to_vec());
    assert_eq!(
        store
            .complete_job(job.job_id, job.attempt, Some("w"), None, &again, 40)
            .await
            .unwrap(),
        Completion::AlreadyStored
    );
    assert_eq!(store.training_metrics(job.candidate_id).await.unwrap(), o.metrics);
    assert_eq!(store.candidate(job.candidate_id).await.unwrap().policy_id, policy);
    assert!(matches!(
        store
            .complete_job(job.job_id, job.attempt, Some("x"), None, &o, 40)
            .await,
        Err(StoreError::LeaseLost { .. })
    ));
    assert!(matches!(
        store.complete_job(job.job_id + 1, 1, None, None, &o, 40).await,
        Err(StoreError::NotFound { .. })
    ));
}

#[tokio::test]
async fn a_database_locked_by_another_writer_is_a_transient_error() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    // Another process holds the write lock longer than this test's patience.
    let mut other = raw(&path).await;
    sqlx::query("PRAGMA busy_timeout = 0")
        .execute(&mut other)
        .await
        .unwrap();
    sqlx::query("BEGIN IMMEDIATE").execute(&mut other).await.unwrap();
    let quick = SqliteConnectOptions::new()
        .filename(&path)
        .busy_timeout(std::time::Duration::from_millis(50));
    let mut conn = SqliteConnection::connect_with(&quick).await.unwrap();
    let e = sqlx::query("BEGIN IMMEDIATE")
        .execute(&mut conn)
        .await
        .unwrap_err();
    let wrapped = StoreError::Sqlx {
        path: path.clone(),
        source: e,
    };
    assert!(wrapped.is_transient(), "{wrapped}");
    assert!(!StoreError::NotFound { what: "job", id: 1 }.is_transient());
    sqlx::query("ROLLBACK").execute(&mut other).await.unwrap();
    drop(store);
}

// ----- data operations -----

/// A study with one generation of three candidates, two of them completed (one with a policy).
async fn populated(store: &Store) -> i64 {
    let study = store.create_study(&new_study("ops", 7)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2), queued(3)], 3, 2_000)
        .await
        .unwrap();
    for i in 0..2u32 {
        let job = store
            .claim_job("w1", None, Some(study), 3_000, 60_000)
            .await
            .unwrap()
            .unwrap();
        let policy = (i == 0).then(|| b"policy bytes \x00\x01".to_vec());
        store
            .complete_job(job.job_id, job.attempt, None, None, &outcome(i, policy), 4_000)
            .await
            .unwrap();
    }
    study
}

#[tokio::test]
async fn a_read_only_handle_never_writes_creates_or_migrates() {
    let (dir, path) = tmp();
    // An empty file: refused by name, and still empty (a writing open would put a schema in).
    std::fs::write(&path, b"").unwrap();
    let err = Store::open_read_only(&path).await.unwrap_err();
    assert!(matches!(err, StoreError::Empty { .. }), "{err:?}");
    assert_eq!(std::fs::metadata(&path).unwrap().len(), 0);
    // A missing file is not created.
    let missing = dir.path().join("missing.db");
    assert!(matches!(
        Store::open_read_only(&missing).await,
        Err(StoreError::Io { .. })
    ));
    assert!(!missing.exists());

    std::fs::remove_file(&path).unwrap();
    let store = Store::open(&path).await.unwrap();
    let study = populated(&store).await;
    store.close().await;
    drop(store);
    wait_closed(&path);
    // The database file's bytes (its side files come and go with the pool's connections).
    let before = std::fs::read(&path).unwrap();
    let ro = Store::open_read_only(&path).await.unwrap();
    assert_eq!(ro.study(study).await.unwrap().name, "ops");
    assert_eq!(ro.candidates(study, None).await.unwrap().len(), 3);
    // A write through it is refused by SQLite, and changes nothing.
    let refused = ro.cancel_study(study, 9_000).await.unwrap_err();
    assert!(refused.to_string().contains("readonly"), "{refused}");
    ro.close().await;
    drop(ro);
    wait_closed(&path);
    assert!(
        std::fs::read(&path).unwrap() == before,
        "reading changed the file"
    );
}

#[tokio::test]
async fn a_reading_open_of_an_older_schema_is_refused_and_a_writing_one_keeps_a_copy() {
    let (dir, path) = tmp();
    // Schema 3: the migrations before 0004, with a study in it.
    let mig = dir.path().join("v3");
    std::fs::create_dir(&mig).unwrap();
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../migrations");
    for e in std::fs::read_dir(&real).unwrap() {
        let e = e.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        if name.as_str() < "0004" {
            std::fs::copy(e.path(), mig.join(&name)).unwrap();
        }
    }
    let migrator = sqlx::migrate::Migrator::new(mig.as_path()).await.unwrap();
    let opts = SqliteConnectOptions::new()
        .filename(&path)
        .create_if_missing(true);
    let mut conn = SqliteConnection::connect_with(&opts).await.unwrap();
    migrator.run(&mut conn).await.unwrap();
    sqlx::query(
        "INSERT INTO studies (name, config_toml, config_json, seed, population, generations, \
         optimizer_state_json, created_at, updated_at) VALUES ('three', '', '{}', 1, 3, 1, '{}', 0, 0)",
    )
    .execute(&mut conn)
    .await
    .unwrap();
    conn.close().await.unwrap();
    let original = std::fs::read(&path).unwrap();

    let err = Store::open_read_only(&path).await.unwrap_err();
    assert!(matches!(err, StoreError::OlderSchema { found: 3, .. }), "{err:?}");
    assert_eq!(std::fs::read(&path).unwrap(), original, "the refusal wrote");

    let store = Store::open(&path).await.unwrap();
    assert_eq!(store.info().await.unwrap().schema_version, known_schema_version());
    store.close().await;
    wait_closed(&path);
    // The copy is the file as schema 3 left it: its migrations, its study, and it opens as a
    // database in its own right.
    let copy = dir.path().join("flyby.db.schema-3.bak");
    assert!(copy.exists(), "no copy in {:?}", snapshot(dir.path()));
    assert_eq!(migration_rows(&copy).await, vec![1, 2, 3]);
    let mut c = raw(&copy).await;
    let name: String = sqlx::query_scalar("SELECT name FROM studies")
        .fetch_one(&mut c)
        .await
        .unwrap();
    assert_eq!(name, "three");
    c.close().await.unwrap();
    // Putting the copy back is the rollback: a second migration keeps a second copy.
    std::fs::copy(&copy, &path).unwrap();
    let _ = std::fs::remove_file(dir.path().join("flyby.db-wal"));
    let _ = std::fs::remove_file(dir.path().join("flyby.db-shm"));
    Store::open(&path).await.unwrap().close().await;
    assert!(dir.path().join("flyby.db.schema-3.1.bak").exists());
}

#[tokio::test]
async fn a_backup_taken_while_another_handle_writes_is_a_complete_consistent_database() {
    let (dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = populated(&store).await;
    // A second study being written while the copy is taken.
    let writer = {
        let store = store.clone();
        tokio::spawn(async move {
            for i in 0..50 {
                store
                    .create_study(&new_study(&format!("busy-{i}"), i))
                    .await
                    .unwrap();
            }
        })
    };
    let ro = Store::open_read_only(&path).await.unwrap();
    let out = dir.path().join("copy.db");
    ro.backup_to(&out).await.unwrap();
    writer.await.unwrap();
    // An existing target is refused and kept.
    let err = ro.backup_to(&out).await.unwrap_err();
    assert!(err.to_string().contains("exists"), "{err}");

    let copy = Store::open_read_only(&out).await.unwrap();
    let report = copy.check().await.unwrap();
    assert!(report.ok, "{report:?}");
    assert_eq!(report.policies_checked, 1);
    assert_eq!(report.schema_version, known_schema_version());
    // The copy holds what was committed before it: the first study, whole.
    let original = store.candidates(study, None).await.unwrap();
    let copied = copy.candidates(study, None).await.unwrap();
    assert_eq!(copied, original);
    let with_policy = original.iter().find(|c| c.policy_id.is_some()).unwrap();
    let (_, sha, bytes) = copy.policy_bytes(with_policy.id).await.unwrap();
    assert_eq!(bytes, b"policy bytes \x00\x01");
    assert_eq!(sha.len(), 64);
    // No WAL beside it: the copy is one file.
    copy.close().await;
    drop(copy);
    assert!(!dir.path().join("copy.db-wal").exists());
}

#[tokio::test]
async fn check_reports_a_policy_whose_bytes_changed_and_a_dangling_reference() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = populated(&store).await;
    assert!(store.check().await.unwrap().ok);
    let pid: i64 = {
        let c = store.candidates(study, None).await.unwrap();
        c.iter().find_map(|c| c.policy_id).unwrap()
    };
    store.close().await;
    let opts = SqliteConnectOptions::new().filename(&path).foreign_keys(false);
    let mut conn = SqliteConnection::connect_with(&opts).await.unwrap();
    sqlx::query("UPDATE policies SET bytes = X'00' WHERE id = ?")
        .bind(pid)
        .execute(&mut conn)
        .await
        .unwrap();
    // With foreign keys off on this connection: a candidate pointing at no policy.
    sqlx::query("UPDATE candidates SET policy_id = 999 WHERE policy_id IS NULL AND id = (SELECT min(id) FROM candidates WHERE policy_id IS NULL)")
        .execute(&mut conn)
        .await
        .unwrap();
    conn.close().await.unwrap();
    let report = Store::open_read_only(&path).await.unwrap().check().await.unwrap();
    assert!(!report.ok);
    assert!(
        report
            .problems
            .iter()
            .any(|p| p.contains(&format!("policy {pid}")) && p.contains("sha256")),
        "{:?}",
        report.problems
    );
    assert!(
        report
            .problems
            .iter()
            .any(|p| p.contains("candidates") && p.contains("policies")),
        "{:?}",
        report.problems
    );
}

#[tokio::test]
async fn the_writer_lock_refuses_a_second_writer_naming_the_holder_until_released() {
    let (_dir, path) = tmp();
    let first = Store::open_exclusive(&path, "flyby serve").await.unwrap();
    let err = Store::open_exclusive(&path, "flyby study resume")
        .await
        .unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, StoreError::Locked { .. }), "{err:?}");
    assert!(
        msg.contains("flyby serve") && msg.contains(&format!("pid {}", std::process::id())),
        "{msg}"
    );
    // Readers are not locked out.
    Store::open_read_only(&path).await.unwrap().close().await;
    // A clone keeps the lock; the last drop releases it.
    let clone = first.clone();
    first.close().await;
    drop(first);
    assert!(Store::open_exclusive(&path, "x").await.is_err());
    drop(clone);
    let again = Store::open_exclusive(&path, "flyby study resume").await.unwrap();
    again.close().await;
}

#[tokio::test]
async fn a_checkpoint_writes_the_log_back_and_truncates_it() {
    let (dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    populated(&store).await;
    for i in 0..20 {
        store.create_study(&new_study(&format!("s{i}"), i)).await.unwrap();
    }
    let wal = dir.path().join("flyby.db-wal");
    assert!(std::fs::metadata(&wal).unwrap().len() > 0);
    let c = store.checkpoint().await.unwrap();
    assert!(!c.busy, "{c:?}");
    assert_eq!(c.log_frames, c.checkpointed_frames);
    assert_eq!(std::fs::metadata(&wal).unwrap().len(), 0);
    // Nothing lost: the data are in the database file now.
    assert_eq!(store.list_studies().await.unwrap().len(), 21);
}

#[tokio::test]
async fn a_study_of_50000_candidates_lists_page_by_page() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store
        .create_study(&NewStudy {
            population: 25_000,
            ..new_study("big", 3)
        })
        .await
        .unwrap();
    // Two generations of 25,000 (no jobs: infeasible candidates are stored as they are).
    let gen_of =
        |g: u64| -> Vec<NewCandidate> { (0..25_000u64).map(|i| infeasible(g * 25_000 + i + 1)).collect() };
    store
        .start_generation(study, 0, "{}", &gen_of(0), 3, 1_000)
        .await
        .unwrap();
    store
        .finish_generation(study, 0, None, &[], "{}", Some((&gen_of(1), 3)), 1_500)
        .await
        .unwrap();
    let mut seen: Vec<i64> = Vec::new();
    let mut after = None;
    let mut pages = 0;
    loop {
        let page = store.candidates_page(study, None, after, 1_000).await.unwrap();
        assert!(page.len() <= 1_000);
        if page.is_empty() {
            break;
        }
        pages += 1;
        seen.extend(page.iter().map(|c| c.id));
        after = page.last().map(|c| c.id);
    }
    assert_eq!((pages, seen.len()), (50, 50_000));
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "ids in order, none twice");
    assert_eq!(
        seen,
        store
            .candidates(study, None)
            .await
            .unwrap()
            .iter()
            .map(|c| c.id)
            .collect::<Vec<_>>()
    );
    // A generation's pages hold only that generation.
    let last_gen = store.candidates_page(study, Some(1), None, 10_000).await.unwrap();
    assert_eq!(last_gen.len(), 10_000);
    assert!(last_gen.iter().all(|c| c.generation == 1));
    assert_eq!(last_gen[0].id, seen[25_000]);
    // Studies page the same way.
    let second = store.create_study(&new_study("small", 4)).await.unwrap();
    assert_eq!(
        store
            .list_studies_page(None, Some(study), 10)
            .await
            .unwrap()
            .iter()
            .map(|s| s.id)
            .collect::<Vec<_>>(),
        [second]
    );
}

#[tokio::test]
async fn a_lease_token_fences_every_call_of_its_attempt_and_results_record_who_made_them() {
    let store = Store::open_memory().await.unwrap();
    let study = store.create_study(&new_study("tokens", 1)).await.unwrap();
    store
        .create_study(&NewStudy {
            owner: Some("bob".to_string()),
            ..new_study("bobs", 2)
        })
        .await
        .unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2)], 3, 0)
        .await
        .unwrap();
    let (mine, other) = ("a".repeat(64), "b".repeat(64));
    let a = store
        .claim_job("w", Some(&mine), None, 0, 100)
        .await
        .unwrap()
        .unwrap();
    let lost = |r: Result<(), StoreError>| assert!(matches!(r, Err(StoreError::LeaseLost { .. })), "{r:?}");
    // The same worker name with another token (a second holder of the worker secret that
    // registered the same name) is refused by every call, and nothing changes.
    let before = store.job(a.job_id).await.unwrap();
    lost(
        store
            .heartbeat(a.job_id, 1, Some("w"), Some(&other), 10, 100)
            .await
            .map(drop),
    );
    lost(
        store
            .complete_job(a.job_id, 1, Some("w"), Some(&other), &outcome(1, None), 10)
            .await
            .map(drop),
    );
    lost(
        store
            .fail_job(a.job_id, 1, Some("w"), Some(&other), "forged", Requeue::No, 10)
            .await
            .map(drop),
    );
    assert_eq!(store.job(a.job_id).await.unwrap(), before);
    assert_eq!(
        before.completion(1, Some("w"), Some(&other)),
        CompletionCheck::Lost
    );
    assert_eq!(
        before.completion(1, Some("w"), Some(&mine)),
        CompletionCheck::Open
    );
    // The holder's token works, also after the lease expired and the job was requeued.
    store
        .heartbeat(a.job_id, 1, Some("w"), Some(&mine), 20, 100)
        .await
        .unwrap();
    assert_eq!(store.expire_leases(200).await.unwrap().requeued, vec![a.job_id]);
    let late = store.job(a.job_id).await.unwrap();
    assert_eq!(late.completion(1, Some("w"), Some(&other)), CompletionCheck::Lost);
    lost(
        store
            .complete_job(a.job_id, 1, Some("w"), Some(&other), &outcome(1, None), 210)
            .await
            .map(drop),
    );
    assert_eq!(
        store
            .complete_job(a.job_id, 1, Some("w"), Some(&mine), &outcome(3, None), 220)
            .await
            .unwrap(),
        Completion::Stored
    );
    let c = store.candidate(a.candidate_id).await.unwrap();
    assert_eq!(c.completed_by.as_deref(), Some("worker-3"));
    assert_eq!(c.worker_version.as_deref(), Some("0.0.0-test"));
    // A retry with the other token is not told it was stored.
    lost(
        store
            .complete_job(a.job_id, 1, Some("w"), Some(&other), &outcome(3, None), 230)
            .await
            .map(drop),
    );
    // A new claim replaces the token: the old one no longer fences the new attempt.
    let b = store
        .claim_job("w", Some(&other), None, 300, 100)
        .await
        .unwrap()
        .unwrap();
    lost(
        store
            .heartbeat(b.job_id, 1, Some("w"), Some(&mine), 310, 100)
            .await
            .map(drop),
    );
    store
        .heartbeat(b.job_id, 1, Some("w"), Some(&other), 310, 100)
        .await
        .unwrap();
    // Studies keep their owner, and a list can be one owner's.
    let all = store.list_studies_page(None, None, 10).await.unwrap();
    assert_eq!(
        all.iter().map(|s| s.owner.as_deref()).collect::<Vec<_>>(),
        [Some("alice"), Some("bob")]
    );
    let bobs = store.list_studies_page(Some("bob"), None, 10).await.unwrap();
    assert_eq!(bobs.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["bobs"]);
    assert_eq!(store.study(study).await.unwrap().owner.as_deref(), Some("alice"));
}

#[tokio::test]
async fn a_capped_file_refuses_growth_as_a_full_disk_and_keeps_what_it_has() {
    let (_dir, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("full", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2)], 3, 0)
        .await
        .unwrap();
    store.close().await;
    wait_closed(&path);
    // Capped below its size: the file may not grow at all.
    let store = Store::open_capped(&path, Some(4096)).await.unwrap();
    let job = store
        .claim_job("w", None, None, 10, 1_000)
        .await
        .unwrap()
        .unwrap();
    store
        .heartbeat(job.job_id, 1, None, None, 20, 1_000)
        .await
        .unwrap();
    let before = store.candidate(job.candidate_id).await.unwrap();
    let big = outcome(1, Some(vec![7u8; 1 << 20]));
    let err = store
        .complete_job(job.job_id, 1, None, None, &big, 30)
        .await
        .unwrap_err();
    assert!(err.is_transient(), "a full file is worth retrying: {err:?}");
    assert_eq!(
        store.candidate(job.candidate_id).await.unwrap(),
        before,
        "a refused write changed the file"
    );
    store.close().await;
    wait_closed(&path);
    // Room again: the same result is stored, the lease still held.
    let store = Store::open(&path).await.unwrap();
    assert_eq!(
        store
            .complete_job(job.job_id, 1, None, None, &big, 40)
            .await
            .unwrap(),
        Completion::Stored
    );
    assert_eq!(
        store.candidate(job.candidate_id).await.unwrap().status,
        CandidateStatus::Evaluated
    );
}

#[tokio::test]
async fn a_database_in_a_missing_folder_names_the_folder_and_creates_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-such-folder").join("flyby.db");
    for err in [
        Store::open(&path).await.unwrap_err(),
        Store::open_exclusive(&path, "test").await.unwrap_err(),
    ] {
        assert!(matches!(err, StoreError::NoFolder { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(
            msg.contains("no-such-folder") && msg.contains("does not exist"),
            "{msg}"
        );
    }
    assert!(!dir.path().join("no-such-folder").exists());
}

#[tokio::test]
async fn a_warm_start_and_the_steps_a_result_cost_are_stored_with_the_candidate() {
    let store = Store::open_memory().await.unwrap();
    let id = store.create_study(&new_study("warm", 5)).await.unwrap();
    store
        .start_generation(id, 0, "{}", &[queued(1)], 2, 10)
        .await
        .unwrap();
    let job = store.claim_job("w", None, None, 20, 1000).await.unwrap().unwrap();
    assert_eq!(
        store.candidate(job.candidate_id).await.unwrap().env_steps,
        None,
        "no result yet"
    );
    let policy = b"a policy file".to_vec();
    store
        .complete_job(
            job.job_id,
            job.attempt,
            Some("w"),
            None,
            &outcome(4, Some(policy.clone())),
            30,
        )
        .await
        .unwrap();
    let sha: String = Sha256::digest(&policy)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(
        store.policy_digests(id).await.unwrap(),
        vec![(job.candidate_id, sha.clone())]
    );
    let parent = store.candidate(job.candidate_id).await.unwrap();
    assert_eq!(parent.env_steps, Some(1004));
    assert_eq!(
        (parent.inherited_from, parent.inherited_policy_sha256),
        (None, None)
    );
    // The next generation's child records the relative it starts from.
    let child = NewCandidate {
        inherited_from: Some((job.candidate_id, sha.clone())),
        ..queued(2)
    };
    store
        .finish_generation(id, 0, None, &[], "{}", Some((&[child][..], 2)), 40)
        .await
        .unwrap();
    let rows = store.candidates(id, Some(1)).await.unwrap();
    assert_eq!(rows[0].inherited_from, Some(job.candidate_id));
    assert_eq!(rows[0].inherited_policy_sha256.as_deref(), Some(sha.as_str()));
    assert_eq!(
        store.policy_digests(id).await.unwrap().len(),
        1,
        "only stored policies"
    );
    // A digest that is not one is refused by the schema, and nothing is stored.
    let other = store.create_study(&new_study("bad", 6)).await.unwrap();
    let bad = NewCandidate {
        inherited_from: Some((job.candidate_id, "abc".into())),
        ..queued(1)
    };
    assert!(
        store
            .start_generation(other, 0, "{}", &[bad], 2, 50)
            .await
            .is_err()
    );
    assert!(store.generations(other).await.unwrap().is_empty());
    assert!(store.candidates(other, None).await.unwrap().is_empty());
}

/// A race in the store: a generation moves on to its next rung once, only when drained; the
/// kept job's attempt moves on so no delivery of the rung before completes the next; each
/// rung's result is stored once, the candidate's cost adds up over its rungs, its policy and
/// result are the last rung's, and its training lines follow on.
#[tokio::test]
async fn a_race_moves_on_once_and_each_rung_is_stored_once() {
    let (_d, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("race", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2)], 3, 2_000)
        .await
        .unwrap();
    let rung0 = |tag| JobOutcome {
        fidelity: Some(0.25),
        ..outcome(tag, Some(vec![tag as u8; 64]))
    };
    let a = store
        .claim_job("w", None, Some(study), 2_100, 60_000)
        .await
        .unwrap()
        .unwrap();
    // not drained: the race cannot move on
    let cands = store.candidates(study, Some(0)).await.unwrap();
    let (ca, cb) = (cands[0].id, cands[1].id);
    let early = store
        .advance_race(study, 0, 1, &[(ca, "{\"rung\":1}".into())], 2_150)
        .await;
    assert!(matches!(early, Err(StoreError::InvalidState { .. })), "{early:?}");
    assert_eq!(
        store
            .complete_job(a.job_id, a.attempt, None, None, &rung0(1), 2_200)
            .await
            .unwrap(),
        Completion::Stored
    );
    let b = store
        .claim_job("w", None, Some(study), 2_300, 60_000)
        .await
        .unwrap()
        .unwrap();
    store
        .complete_job(b.job_id, b.attempt, None, None, &rung0(2), 2_400)
        .await
        .unwrap();
    let rung_of = |rows: Vec<CandidateRow>| rows.iter().filter_map(|r| r.job_rung).max();
    assert_eq!(rung_of(store.candidates(study, Some(0)).await.unwrap()), Some(0));
    // only a candidate with a rung-0 result may move on, and only to rung 1
    assert!(
        store
            .advance_race(study, 0, 2, &[(ca, "{}".into())], 2_450)
            .await
            .is_err()
    );
    assert!(store.advance_race(study, 0, 1, &[], 2_450).await.is_err());
    assert!(
        store
            .advance_race(study, 0, 1, &[(999, "{}".into())], 2_450)
            .await
            .is_err()
    );
    assert_eq!(
        rung_of(store.candidates(study, Some(0)).await.unwrap()).unwrap(),
        0,
        "a refused move changes nothing"
    );
    assert!(
        store
            .advance_race(study, 0, 1, &[(ca, "{\"rung\":1}".into())], 2_500)
            .await
            .unwrap()
    );
    // a second orchestrator's move is a no-op
    assert!(
        !store
            .advance_race(study, 0, 1, &[(ca, "{\"rung\":1}".into())], 2_510)
            .await
            .unwrap()
    );
    assert_eq!(
        rung_of(store.candidates(study, Some(0)).await.unwrap()).unwrap(),
        1
    );
    let row = store.candidate(ca).await.unwrap();
    assert_eq!(
        (row.status, row.job_rung, row.rung, row.fidelity),
        (CandidateStatus::Queued, Some(1), Some(0), Some(0.25))
    );
    // the rung-0 attempt delivering again (a retry after a lost answer) is refused now
    let late = store
        .complete_job(a.job_id, a.attempt, None, None, &rung0(7), 2_550)
        .await;
    assert!(matches!(late, Err(StoreError::LeaseLost { .. })), "{late:?}");
    assert_eq!(store.rung_results(ca).await.unwrap().len(), 1);
    // rung 1: claimed with its new payload, completed at full fidelity
    let a1 = store
        .claim_job("w", None, Some(study), 2_600, 60_000)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((a1.candidate_id, a1.payload_json.as_str()), (ca, "{\"rung\":1}"));
    assert!(a1.attempt > a.attempt + 1);
    let full = JobOutcome {
        fidelity: Some(1.0),
        ..outcome(3, Some(vec![9u8; 80]))
    };
    store
        .complete_job(a1.job_id, a1.attempt, None, None, &full, 2_700)
        .await
        .unwrap();
    let rungs = store.rung_results(ca).await.unwrap();
    assert_eq!(
        rungs.iter().map(|r| (r.rung, r.fidelity)).collect::<Vec<_>>(),
        [(0, 0.25), (1, 1.0)]
    );
    assert_eq!(rungs[0].objectives_json, outcome(1, None).objectives_json);
    let row = store.candidate(ca).await.unwrap();
    assert_eq!(
        (row.status, row.rung, row.fidelity),
        (CandidateStatus::Evaluated, Some(1), Some(1.0))
    );
    assert_eq!(row.env_steps, Some(1001 + 1003));
    assert_eq!(
        row.objectives_json.as_deref(),
        Some(outcome(3, None).objectives_json.as_str())
    );
    let (_, sha, bytes) = store.policy_bytes(ca).await.unwrap();
    assert_eq!(bytes, vec![9u8; 80]);
    assert_eq!(rungs[1].policy_sha256.as_deref(), Some(sha.as_str()));
    assert_ne!(rungs[0].policy_sha256, rungs[1].policy_sha256);
    // the raced-out candidate keeps its rung-0 result
    let row = store.candidate(cb).await.unwrap();
    assert_eq!(
        (row.status, row.rung, row.fidelity),
        (CandidateStatus::Evaluated, Some(0), Some(0.25))
    );
    assert_eq!(store.rung_results(cb).await.unwrap().len(), 1);
    // both rungs' training lines, in order
    let lines = store.training_metrics(ca).await.unwrap();
    assert_eq!(lines.len(), 4);
}

/// A kept candidate whose next rung fails for good loses nothing: it stays evaluated with the
/// result, policy and fidelity of the rung it finished; the job is failed with the reason.
#[tokio::test]
async fn a_later_rung_that_fails_for_good_leaves_the_rung_before() {
    let (_d, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("race-fail", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1)], 2, 2_000)
        .await
        .unwrap();
    let c = finish_first_rung(&store, study, 1, vec![5u8; 64]).await;
    assert!(
        store
            .advance_race(study, 0, 1, &[(c, "{\"rung\":1}".into())], 2_300)
            .await
            .unwrap()
    );
    let j1 = store
        .claim_job("w", None, Some(study), 2_400, 60_000)
        .await
        .unwrap()
        .unwrap();
    let requeued = store
        .fail_job(
            j1.job_id,
            j1.attempt,
            None,
            None,
            "diverged at rung 1",
            Requeue::No,
            2_500,
        )
        .await
        .unwrap();
    assert!(!requeued);
    let row = store.candidate(c).await.unwrap();
    assert_eq!(row.status, CandidateStatus::Evaluated, "{row:?}");
    assert_eq!(
        (row.rung, row.fidelity, row.failure_reason.as_deref()),
        (Some(0), Some(0.5), None)
    );
    assert_eq!(
        row.objectives_json.as_deref(),
        Some(outcome(1, None).objectives_json.as_str())
    );
    assert_eq!(row.job_state, Some(JobState::Failed));
    assert_eq!(row.last_error.as_deref(), Some("diverged at rung 1"));
    assert_eq!(store.policy_bytes(c).await.unwrap().2, vec![5u8; 64]);
    assert_eq!(store.unfinished_candidates(study, 0).await.unwrap(), 0);
}

/// Cancelling a study mid-race loses nothing a candidate earned: a kept candidate waiting for
/// (or training) its next rung stays evaluated with the rung before's result and policy, its
/// job cancelled; the raced-out candidate is untouched. (A candidate that finished no rung
/// is cancelled, as in any study: `cancel_study_cancels_open_jobs_in_one_go`.)
#[tokio::test]
async fn a_study_cancelled_mid_race_keeps_the_finished_rungs() {
    let (_d, path) = tmp();
    let store = Store::open(&path).await.unwrap();
    let study = store.create_study(&new_study("race-cancel", 1)).await.unwrap();
    store
        .start_generation(study, 0, "{}", &[queued(1), queued(2), queued(3)], 2, 2_000)
        .await
        .unwrap();
    let mut done = Vec::new();
    for k in 0..3u8 {
        done.push(finish_first_rung(&store, study, u32::from(k) + 1, vec![k + 1; 64]).await);
    }
    let kept = [
        (done[0], "{\"rung\":1}".to_string()),
        (done[1], "{\"rung\":1}".to_string()),
    ];
    assert!(store.advance_race(study, 0, 1, &kept, 2_300).await.unwrap());
    // one kept candidate is training its next rung, the other waits in the queue
    let leased = store
        .claim_job("w", None, Some(study), 2_400, 60_000)
        .await
        .unwrap()
        .unwrap();
    store.cancel_study(study, 2_500).await.unwrap();
    for (k, &c) in done.iter().enumerate() {
        let row = store.candidate(c).await.unwrap();
        assert_eq!(row.status, CandidateStatus::Evaluated, "{row:?}");
        assert_eq!((row.rung, row.fidelity), (Some(0), Some(0.5)), "{row:?}");
        assert_eq!(store.policy_bytes(c).await.unwrap().2, vec![k as u8 + 1; 64]);
        let ended = if k < 2 {
            JobState::Cancelled
        } else {
            JobState::Done
        };
        assert_eq!(row.job_state, Some(ended), "{row:?}");
    }
    assert!(done[..2].contains(&leased.candidate_id));
    // the late delivery of the cancelled rung is refused and changes nothing
    let late = store
        .complete_job(
            leased.job_id,
            leased.attempt,
            None,
            None,
            &outcome(9, None),
            2_600,
        )
        .await;
    assert!(late.is_err(), "{late:?}");
    let row = store.candidate(leased.candidate_id).await.unwrap();
    assert_eq!(
        (row.status, row.fidelity),
        (CandidateStatus::Evaluated, Some(0.5))
    );
}
