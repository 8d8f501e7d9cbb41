//! `flyby study`, `flyby pareto`, `flyby policy` as a user runs them: a real process killed with
//! SIGKILL mid-generation resumes to the same front as an uninterrupted run, with every
//! candidate evaluated exactly once; exports, plots and policies come out of the database.

mod common;

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::{TinyStudy, front_key, ok_json as ok};

fn flyby(args: &[&str], dir: &Path) -> std::process::Output {
    common::flyby(dir, args)
}

/// Runs `flyby study run|resume` on `db` until `when` holds for `study <report> 1 --json`
/// (`show` or `candidates`), then kills it with SIGKILL; the report that held.
fn kill_when(
    d: &Path,
    args: &[&str],
    db: &str,
    report: &str,
    what: &str,
    when: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let mut full: Vec<&str> = args.to_vec();
    full.extend(["--db", db]);
    let mut child = common::command(d, &full)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut seen = None;
    while start.elapsed() < Duration::from_secs(300) {
        std::thread::sleep(Duration::from_millis(30));
        if !d.join(db).exists() {
            continue;
        }
        let out = flyby(&["study", report, "1", "--db", db, "--json"], d);
        if !out.status.success() {
            continue; // not created yet
        }
        let list: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        if when(&list) {
            seen = Some(list);
            break;
        }
    }
    child.kill().unwrap(); // SIGKILL (also on a timeout, so no process is left behind)
    child.wait().unwrap();
    seen.unwrap_or_else(|| panic!("the run never reached: {what}"))
}

/// Racing within a generation (with warm starts): killed once while generation 0's race is
/// at its second rung and again while generation 1's inheriting children race, the resumed
/// study gives the uninterrupted run's front, candidate for candidate (fidelity, rung, cost,
/// objectives), with each rung's result stored once; the kept candidates are the rung's
/// non-dominated ones.
#[test]
fn sigkill_mid_race_then_resume_gives_the_same_front_with_each_rung_trained_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    TinyStudy {
        inherit: Some("parent"),
        racing: Some("{ rungs = [0.5], keep = 0.5 }"),
        steps: 8192,
        ..TinyStudy::new("tiny-race")
    }
    .write(d, "race.toml");
    let done = ok(&flyby(
        &["study", "run", "race.toml", "--db", "ref.db", "--json"],
        d,
    ));
    assert_eq!(done["status"], "completed");
    assert_eq!(done["racing"]["rungs"], serde_json::json!([0.5, 1.0]));
    let reference = ok(&flyby(
        &["pareto", "export", "1", "--db", "ref.db", "--format", "json"],
        d,
    ));
    assert!(!reference["front"].as_array().unwrap().is_empty());

    let training = |c: &serde_json::Value| {
        c["generation"] == 0
            && c["rung"] == 1
            && ["queued", "running"].contains(&c["status"].as_str().unwrap())
    };
    let at = kill_when(
        d,
        &["study", "run", "race.toml"],
        "cut.db",
        "candidates",
        "generation 0 at rung 1",
        |l| l["candidates"].as_array().unwrap().iter().any(training),
    );
    assert!(
        at["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["generation"] == 0),
        "{at}"
    );
    let again = kill_when(
        d,
        &["study", "resume", "1"],
        "cut.db",
        "candidates",
        "generation 1 racing",
        |l| {
            l["candidates"]
                .as_array()
                .unwrap()
                .iter()
                .any(|c| c["generation"] == 1 && c["status"] == "evaluated")
        },
    );
    assert!(
        again["candidates"]
            .as_array()
            .unwrap()
            .iter()
            // the race had not finished: no child holds its last rung's result yet (both
            // children's first rung may have ended, the race not yet moved on)
            .all(|c| !(c["generation"] == 1 && c["rung"] == 1 && c["status"] == "evaluated")),
        "killed too late: {again}"
    );
    let resumed = ok(&flyby(&["study", "resume", "1", "--db", "cut.db", "--json"], d));
    assert_eq!(resumed["status"], "completed");
    let after = ok(&flyby(
        &["pareto", "export", "1", "--db", "cut.db", "--format", "json"],
        d,
    ));
    assert_eq!(front_key(&after), front_key(&reference));
    let per = |db: &str| -> Vec<String> {
        let l = ok(&flyby(&["study", "candidates", "1", "--db", db, "--json"], d));
        l["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| {
                format!(
                    "{} {} {} {} {} {} {}",
                    c["evo_id"],
                    c["status"],
                    c["objectives"],
                    c["fidelity"],
                    c["rung"],
                    c["env_steps"],
                    c["inherited_from"]["candidate"]
                )
            })
            .collect()
    };
    assert_eq!(per("ref.db"), per("cut.db"));
    let shown = |db: &str| ok(&flyby(&["study", "show", "1", "--db", db, "--json"], d));
    assert_eq!(
        shown("ref.db")["env_steps_total"],
        shown("cut.db")["env_steps_total"]
    );

    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let a = flyby_store::Store::open(&d.join("ref.db")).await.unwrap();
        let b = flyby_store::Store::open(&d.join("cut.db")).await.unwrap();
        let rows = b.candidates(1, None).await.unwrap();
        let mut full_any = false;
        for g in 0..2 {
            let trained: Vec<_> = rows
                .iter()
                .filter(|r| r.generation == g && r.status == flyby_store::CandidateStatus::Evaluated)
                .collect();
            assert!(!trained.is_empty());
            let mut kept = Vec::new();
            let mut out = Vec::new();
            for r in &trained {
                let rungs = b.rung_results(r.id).await.unwrap();
                // each rung once, in order, the same as the uninterrupted run's
                let strip = |v: Vec<flyby_store::RungResultRow>| -> Vec<_> {
                    v.into_iter()
                        .map(|x| {
                            (
                                x.rung,
                                x.fidelity,
                                x.objectives_json,
                                x.env_steps,
                                x.policy_sha256,
                            )
                        })
                        .collect()
                };
                let ref_row = a
                    .candidates(1, Some(g))
                    .await
                    .unwrap()
                    .into_iter()
                    .find(|x| x.evo_id == r.evo_id)
                    .unwrap();
                assert_eq!(
                    strip(rungs.clone()),
                    strip(a.rung_results(ref_row.id).await.unwrap())
                );
                assert_eq!(
                    rungs.iter().map(|x| x.rung).collect::<Vec<_>>(),
                    (0..rungs.len() as u32).collect::<Vec<_>>()
                );
                // the candidate's cost is its rungs' cost; its result is its last rung's
                assert_eq!(
                    r.env_steps,
                    Some(rungs.iter().map(|x| x.env_steps.unwrap()).sum())
                );
                assert_eq!(
                    r.objectives_json.as_deref(),
                    Some(rungs.last().unwrap().objectives_json.as_str())
                );
                let first: serde_json::Value = serde_json::from_str(&rungs[0].objectives_json).unwrap();
                match rungs.len() {
                    2 => {
                        assert_eq!(r.fidelity, Some(1.0));
                        kept.push(first);
                    }
                    1 => {
                        assert_eq!(r.fidelity, Some(0.5));
                        out.push(first);
                    }
                    n => panic!("{n} rungs: {r:?}"),
                }
            }
            // ceil(keep * n) train on
            assert_eq!(kept.len(), trained.len().div_ceil(2), "generation {g}");
            full_any |= !kept.is_empty();
            // no candidate raced out at rung 0 dominates a kept one there (both maximised)
            let dominates = |x: &serde_json::Value, y: &serde_json::Value| {
                let k = ["mean_return", "hover_endurance_min"];
                k.iter().all(|k| x[k].as_f64() >= y[k].as_f64())
                    && k.iter().any(|k| x[k].as_f64() > y[k].as_f64())
            };
            for o in &out {
                assert!(
                    !kept.iter().any(|k| dominates(o, k)),
                    "{o} dominates a kept candidate"
                );
            }
        }
        assert!(full_any);
    });
}

#[test]
fn sigkill_mid_generation_then_resume_gives_the_same_front() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Children start from their nearer parent's policy: the choice is bred into the jobs, so
    // a resumed study trains the same children from the same policies.
    TinyStudy {
        inherit: Some("parent"),
        ..TinyStudy::new("tiny-cli")
    }
    .write(d, "tiny.toml");

    // Uninterrupted reference run (default database name in the working directory).
    let done = ok(&flyby(&["study", "run", "tiny.toml", "--json"], d));
    assert_eq!(done["status"], "completed");
    assert_eq!(done["generations_completed"], 2);
    assert_eq!(done["population"], 4);
    assert!(d.join("flyby.db").exists());
    let reference = ok(&flyby(&["pareto", "export", "1", "--format", "json"], d));
    assert!(!reference["front"].as_array().unwrap().is_empty());

    // The same study, killed with SIGKILL once a candidate of the first generation is stored.
    let at = kill_when(
        d,
        &["study", "run", "tiny.toml"],
        "cut.db",
        "show",
        "a candidate stored",
        |s| s["candidates"]["evaluated"].as_u64().unwrap_or(0) >= 1,
    );
    assert_eq!(at["status"], "running", "killed too late: {at}");
    assert!(at["generations_completed"].as_u64().unwrap() < 2);

    // Resumed, and killed again while generation 1 (the inheriting children) trains.
    let again = kill_when(
        d,
        &["study", "resume", "1"],
        "cut.db",
        "show",
        "generation 1 bred",
        |s| s["generations_completed"].as_u64() >= Some(1),
    );
    assert_eq!(again["status"], "running", "killed too late: {again}");
    assert!(again["inherited"].as_u64().unwrap() > 0, "{again}");

    let resumed = ok(&flyby(&["study", "resume", "1", "--db", "cut.db", "--json"], d));
    assert_eq!(resumed["status"], "completed");
    assert_eq!(resumed["candidates_evaluated"], 8);
    let after = ok(&flyby(
        &["pareto", "export", "1", "--db", "cut.db", "--format", "json"],
        d,
    ));
    assert_eq!(front_key(&after), front_key(&reference));
    // The same children inherited the same policies, at the same cost.
    let shown = |db: &str| ok(&flyby(&["study", "show", "1", "--db", db, "--json"], d));
    let (a, b) = (shown("flyby.db"), shown("cut.db"));
    assert_eq!(
        (a["inherited"].clone(), a["env_steps_total"].clone()),
        (b["inherited"].clone(), b["env_steps_total"].clone())
    );
    assert!(a["inherited"].as_u64().unwrap() > 0);
    // Candidate by candidate: what each started from, and what it cost.
    let per = |db: &str| -> Vec<(serde_json::Value, serde_json::Value)> {
        let l = ok(&flyby(&["study", "candidates", "1", "--db", db, "--json"], d));
        l["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c["inherited_from"].clone(), c["env_steps"].clone()))
            .collect()
    };
    let (pa, pb) = (per("flyby.db"), per("cut.db"));
    assert_eq!(pa, pb);
    assert!(
        pa.iter()
            .any(|(from, _)| from["policy_sha256"].as_str().is_some_and(|s| s.len() == 64))
    );

    // Every candidate evaluated exactly once: 8 rows, one policy for each evaluated one, and no
    // job claimed more than once per run: the run was killed twice, so a job in training at
    // both kills was claimed before each kill and once after, three times.
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let store = flyby_store::Store::open(&d.join("cut.db")).await.unwrap();
        let rows = store.candidates(1, None).await.unwrap();
        assert_eq!(rows.len(), 8);
        let mut evo_ids: Vec<u64> = rows.iter().map(|r| r.evo_id).collect();
        evo_ids.dedup();
        assert_eq!(evo_ids.len(), 8);
        for r in &rows {
            assert_eq!(
                r.policy_id.is_some(),
                r.status == flyby_store::CandidateStatus::Evaluated,
                "{r:?}"
            );
            assert!(r.attempt.unwrap_or(0) <= 3, "{r:?}");
        }
    });

    // Listing, CSV, plot and a stored policy that `flyby eval` accepts.
    let list = ok(&flyby(&["study", "list", "--db", "cut.db", "--json"], d));
    assert_eq!(list["studies"][0]["name"], "tiny-cli");
    let csv = flyby(
        &[
            "pareto",
            "export",
            "1",
            "--db",
            "cut.db",
            "--format",
            "csv",
            "--out",
            "front.csv",
        ],
        d,
    );
    ok(&csv);
    let text = std::fs::read_to_string(d.join("front.csv")).unwrap();
    assert_eq!(text.lines().count(), 1 + after["front"].as_array().unwrap().len());
    ok(&flyby(
        &["pareto", "plot", "1", "--db", "cut.db", "--out", "front.svg"],
        d,
    ));
    assert!(
        std::fs::read_to_string(d.join("front.svg"))
            .unwrap()
            .contains("<svg")
    );
    let cand = after["front"][0]["candidate"].as_i64().unwrap().to_string();
    ok(&flyby(
        &[
            "policy",
            "export",
            &cand,
            "--db",
            "cut.db",
            "--out",
            "p.safetensors",
        ],
        d,
    ));
    let ev = ok(&flyby(
        &[
            "eval",
            "--policy",
            "p.safetensors",
            "--task",
            "hover",
            "--episodes",
            "4",
            "--json",
        ],
        d,
    ));
    assert!(ev["success_rate"].as_f64().is_some());
}

#[test]
fn bad_study_input_is_refused_before_the_database_is_touched() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    TinyStudy {
        population: 2,
        ..TinyStudy::new("tiny-cli")
    }
    .write(d, "bad.toml");
    let out = flyby(&["study", "run", "bad.toml", "--db", "x.db"], d);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("search.population"), "{err}");
    assert!(
        !d.join("x.db").exists(),
        "a refused study must not create a database"
    );
    // A file that is not a FlyBy database is refused and left as it was.
    std::fs::write(d.join("notes.db"), b"just some text, not sqlite at all").unwrap();
    TinyStudy::new("tiny-cli").write(d, "ok.toml");
    let out = flyby(&["study", "run", "ok.toml", "--db", "notes.db"], d);
    assert!(!out.status.success());
    assert_eq!(
        std::fs::read(d.join("notes.db")).unwrap(),
        b"just some text, not sqlite at all"
    );
    // Reading commands never create a database.
    let out = flyby(&["study", "list", "--db", "none.db"], d);
    assert!(!out.status.success());
    assert!(!d.join("none.db").exists());
}

#[test]
fn compare_trains_the_baseline_like_a_candidate_and_says_who_dominates_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut s = TinyStudy::new("tiny-compare");
    s.generations = 1;
    s.write(d, "tiny.toml");
    ok(&flyby(&["study", "run", "tiny.toml", "--json"], d));
    let export = ok(&flyby(&["pareto", "export", "1", "--format", "json"], d));
    // every front member carries a standard error per objective: the vehicle's own is exact
    for m in export["front"].as_array().unwrap() {
        let se = &m["objective_stderr"];
        assert_eq!(se["hover_endurance_min"], 0.0, "{m}");
        assert!(se["mean_return"].as_f64().unwrap() > 0.0, "12 episodes vary: {m}");
    }
    let r = ok(&flyby(
        &[
            "study",
            "compare",
            "1",
            "--baseline",
            "quad450",
            "--json",
            "--plot",
            "cmp.svg",
        ],
        d,
    ));
    let base = &r["objectives"];
    assert!(base["mean_return"].as_f64().unwrap().is_finite(), "{r}");
    assert!(base["hover_endurance_min"].as_f64().unwrap() > 0.0, "{r}");
    // the verdicts, recomputed here from the numbers (both objectives are maximised)
    let members = r["members"].as_array().unwrap();
    assert_eq!(members.len(), export["front"].as_array().unwrap().len());
    let mut dominating = 0;
    for m in members {
        let o = &m["objectives"];
        let cmp = |k: &str| o[k].as_f64().unwrap().total_cmp(&base[k].as_f64().unwrap());
        let (a, b) = (cmp("mean_return"), cmp("hover_endurance_min"));
        use std::cmp::Ordering::*;
        let dominates = a != Less && b != Less && (a == Greater || b == Greater);
        assert_eq!(m["dominates"].as_bool().unwrap(), dominates, "{m} vs {base}");
        dominating += usize::from(dominates);
    }
    assert_eq!(r["dominating"], dominating);
    // the baseline's own mission verdict (this tiny study's success_min is 0: every rate flies)
    let success = r["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&success), "{r}");
    assert_eq!(r["flies_mission"], true, "{r}");
    let svg = std::fs::read_to_string(d.join("cmp.svg")).unwrap();
    assert!(svg.contains("baseline quad450"), "the plot marks the baseline");
    // a baseline that is neither a preset nor a file: named in the error
    let bad = flyby(&["study", "compare", "1", "--baseline", "nope-450"], d);
    assert!(!bad.status.success());
    assert!(
        common::text(&bad.stderr).contains("--baseline `nope-450`"),
        "{}",
        common::text(&bad.stderr)
    );
}

/// Every file of `dir` (not its folders) with its size and a hash of its bytes, sorted by name.
/// Left out: SQLite's `-shm` (the WAL index, which every reader may rewrite) and an empty
/// `-wal` (no data: SQLite creates one for each connection and removes it only when the last
/// connection closing finds no other, which connections closing at once can each miss).
fn files(dir: &Path) -> Vec<(String, usize, u64)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let empty = e.metadata().map(|m| m.len() == 0).unwrap_or(false);
            !(name.ends_with("-shm") || (name.ends_with("-wal") && empty))
        })
        .map(|e| {
            let bytes = std::fs::read(e.path()).unwrap();
            let mut h = std::collections::hash_map::DefaultHasher::new();
            std::hash::Hash::hash(&bytes, &mut h);
            let name = e.file_name().to_string_lossy().into_owned();
            (name, bytes.len(), std::hash::Hasher::finish(&h))
        })
        .collect();
    v.sort();
    v
}

#[test]
fn no_output_overwrites_an_input_and_reading_commands_never_write() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let study = TinyStudy {
        generations: 1,
        ..TinyStudy::new("tiny-safe")
    };
    study.write(d, "tiny.toml");
    let done = ok(&flyby(
        &["study", "run", "tiny.toml", "--db", "s.db", "--json"],
        d,
    ));
    assert_eq!(done["status"], "completed");
    let front = ok(&flyby(
        &["pareto", "export", "1", "--db", "s.db", "--format", "json"],
        d,
    ));
    let cand = front["front"][0]["candidate"].as_i64().unwrap().to_string();
    std::fs::hard_link(d.join("s.db"), d.join("alias.db")).unwrap();
    std::fs::create_dir(d.join("sub")).unwrap();
    let before = files(d);

    // The database, however spelt (another path to it, a hard link, its WAL), and the study
    // file are refused as outputs, naming what they are.
    for out in ["s.db", "./s.db", "sub/../s.db", "alias.db", "s.db-wal"] {
        common::fails_with(
            d,
            &["policy", "export", &cand, "--db", "s.db", "--out", out],
            &[&format!("--out {out}: is the database s.db"), "give another path"],
        );
        common::fails_with(
            d,
            &["pareto", "export", "1", "--db", "s.db", "--out", out],
            &["is the database s.db"],
        );
    }
    common::fails_with(
        d,
        &["pareto", "plot", "1", "--db", "s.db", "--out", "s.db"],
        &["is the database s.db"],
    );
    common::fails_with(
        d,
        &[
            "study",
            "run",
            "tiny.toml",
            "--db",
            "t.db",
            "--export",
            "tiny.toml",
        ],
        &["--export tiny.toml: is an input tiny.toml"],
    );
    common::fails_with(
        d,
        &["study", "resume", "1", "--db", "s.db", "--plot", "./s.db"],
        &["is the database s.db"],
    );
    assert!(!d.join("t.db").exists(), "a refused run created its database");

    // Reading commands leave every file as it was.
    ok(&flyby(&["study", "list", "--db", "s.db", "--json"], d));
    ok(&flyby(&["study", "show", "1", "--db", "s.db", "--json"], d));
    ok(&flyby(
        &["pareto", "export", "1", "--db", "alias.db", "--format", "csv"],
        d,
    ));
    ok(&flyby(&["db", "check", "--db", "s.db", "--json"], d));
    assert_eq!(files(d), before, "a refused or reading command changed a file");
    ok(&flyby(
        &[
            "policy",
            "export",
            &cand,
            "--db",
            "s.db",
            "--out",
            "sub/p.safetensors",
        ],
        d,
    ));
    assert!(d.join("sub/p.safetensors").exists());
    assert_eq!(files(d), before);

    // An empty file is not given a schema by a reading command.
    std::fs::write(d.join("empty.db"), b"").unwrap();
    for args in [
        &["study", "list", "--db", "empty.db"][..],
        &["study", "show", "1", "--db", "empty.db"],
        &["pareto", "export", "1", "--db", "empty.db"],
        &["db", "check", "--db", "empty.db"],
    ] {
        common::fails_with(d, args, &["empty.db holds no FlyBy database yet"]);
    }
    assert_eq!(std::fs::metadata(d.join("empty.db")).unwrap().len(), 0);
    assert!(!d.join("empty.db-wal").exists());

    // A log filter that does not parse is an error naming the variable, for every command.
    for args in [
        &["study", "list", "--db", "s.db"][..],
        &["vehicle", "show", "default"],
    ] {
        let out = common::command(d, args)
            .env("FLYBY_LOG", "flyby=loud")
            .output()
            .unwrap();
        let err = common::text(&out.stderr);
        assert!(!out.status.success(), "{args:?}: {err}");
        assert!(
            err.contains("FLYBY_LOG=\"flyby=loud\" is not a log filter"),
            "{err}"
        );
    }
}

/// `flyby bench study` in two sittings (one study seed each, written with `--out`) joined by
/// `--combine` gives the one-sitting report of both seeds run by run: the same steps, fronts
/// and hypervolumes, against the same derived reference point; reports that would count a run
/// twice, or are of another study, are refused by name.
#[test]
fn bench_sittings_combined_match_one_sitting_of_both_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    TinyStudy::new("tiny-bench").write(d, "s.toml");
    let bench = |seeds: &str, out: &str| {
        ok(&flyby(
            &[
                "bench",
                "study",
                "s.toml",
                "--settings",
                "none,parent",
                "--seeds",
                seeds,
                "--backend",
                "cpu",
                "--workers",
                "1",
                "--out",
                out,
                "--json",
            ],
            d,
        ))
    };
    bench("1", "a.json");
    bench("2", "b.json");
    let all = bench("1,2", "all.json");
    let joined = ok(&flyby(
        &["bench", "study", "s.toml", "--combine", "a.json,b.json", "--json"],
        d,
    ));
    let key = |r: &serde_json::Value| {
        let mut runs: Vec<String> = r["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| {
                format!(
                    "{} {} {} {} {} {} {}",
                    x["setting"],
                    x["seed"],
                    x["env_steps"],
                    x["trained"],
                    x["front_size"],
                    x["hypervolume"],
                    x["feasible"]
                )
            })
            .collect();
        runs.sort();
        runs
    };
    assert_eq!(all["runs"].as_array().unwrap().len(), 4);
    assert!(
        all["runs"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["hypervolume"].as_f64().unwrap() > 0.0)
    );
    assert_eq!(joined["reference"], all["reference"]);
    assert_eq!(key(&joined), key(&all));
    let names = |r: &serde_json::Value| -> Vec<String> {
        r["summary"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["setting"].to_string())
            .collect()
    };
    assert_eq!(names(&joined), names(&all));
    assert_eq!(
        joined["summary"][1]["median_hypervolume"],
        all["summary"][1]["median_hypervolume"]
    );

    let refused = |args: &[&str], says: &str| {
        let out = flyby(args, d);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
    };
    refused(
        &["bench", "study", "s.toml", "--combine", "a.json,all.json"],
        "`none` with study seed 1 is in two reports",
    );
    refused(
        &["bench", "study", "s.toml", "--combine", "a.json", "--seeds", "3"],
        "cannot be used with",
    );
    TinyStudy::new("another").write(d, "other.toml");
    refused(
        &["bench", "study", "other.toml", "--combine", "a.json"],
        "is a report of study `tiny-bench`",
    );
    std::fs::write(d.join("junk.json"), "{}").unwrap();
    refused(
        &["bench", "study", "s.toml", "--combine", "junk.json"],
        "is not a `flyby bench study --out` report",
    );
}
