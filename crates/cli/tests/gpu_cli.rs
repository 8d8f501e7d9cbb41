//! The GPU backend through the CLI, on Mesa's software Vulkan (lavapipe; CI has no hardware
//! GPU), with tiny budgets:
//!
//! - `flyby train --backend gpu --gpu-adapter lavapipe` writes a policy `flyby eval` loads;
//! - `--backend gpu` without an adapter name fails on a machine with only lavapipe (and says
//!   how to ask for it), `--backend auto` trains on the CPU, an unknown adapter is named;
//! - `flyby bench gpu` and `flyby bench train --backend gpu` report both / the GPU's figures;
//! - `flyby study run --backend gpu` trains every feasible candidate and stores a sane front;
//! - a `flyby worker --backend gpu` whose device is lost (FLYBY_GPU_FAULT_AFTER_SUBMITS) stops
//!   on its own and hands its job back with the reason; a CPU worker then finishes the study.
//!
//! Every wait is bounded; every process is killed when its handle drops.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use common::{Server, TinyStudy, USER, spawn, text, wait_for};
use serde_json::Value;

/// A small training configuration (32 envs x 16 steps = 512 samples an update, 4 updates).
const SMALL_TRAIN: &str = r#"
num_envs = 32
rollout_steps = 16
hidden = 32
layers = 2
total_steps = 2048
normalize_obs = true
log_std_init = -1.0
"#;

/// The tiny study of these tests: one training seed of 2,048 steps, no periodic evaluation.
fn tiny_study(name: &str, generations: u32) -> String {
    TinyStudy {
        generations,
        steps: 2048,
        training_seeds: Some(1),
        eval_every: None,
        episodes: 8,
        ..TinyStudy::new(name)
    }
    .toml()
}

/// lavapipe uses every core and the tests share two: one at a time.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    common::heavy()
}

/// A `flyby` command (see `common::command`) with the user token.
fn command(dir: &Path, args: &[&str]) -> Command {
    let mut c = common::command(dir, args);
    c.env("FLYBY_USER_TOKEN", USER);
    c
}

fn flyby(dir: &Path, args: &[&str]) -> Output {
    common::flyby_as_user(dir, args)
}

fn ok_json(what: &str, out: &Output) -> Value {
    common::json_of(what, out)
}

fn small_config(dir: &Path) -> PathBuf {
    let p = dir.join("small.toml");
    std::fs::write(&p, SMALL_TRAIN).unwrap();
    p
}

fn positive(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite() && x > 0.0, "{what} = {x}");
    x
}

// ----------------------------------------------------------------------------- tests

#[test]
fn train_on_lavapipe_writes_a_policy_that_eval_loads() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let pol = d.join("hover-gpu.safetensors");
    let pol_s = pol.to_str().unwrap();
    let out = flyby(
        d,
        &[
            "train",
            "--task",
            "hover",
            "--backend",
            "gpu",
            "--gpu-adapter",
            "lavapipe",
            "--config",
            cfg.to_str().unwrap(),
            "--seed",
            "3",
            "--out",
            pol_s,
            "--json",
        ],
    );
    let s = ok_json("flyby train --backend gpu", &out);
    assert_eq!(s["backend"], "gpu", "{s}");
    let adapter = s["adapter"].as_str().unwrap_or_else(|| panic!("no adapter: {s}"));
    assert!(adapter.contains("llvmpipe"), "{adapter}");
    assert!(adapter.contains("software rasterizer"), "{adapter}");
    assert_eq!(s["steps"], 2048, "{s}");
    assert_eq!(s["updates"], 4, "{s}");
    assert!(pol.exists());
    let metrics = std::fs::read_to_string(d.join("hover-gpu.safetensors.metrics.jsonl")).unwrap();
    let lines: Vec<Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4, "{metrics}");
    for l in &lines {
        assert!(l["loss"].as_f64().is_some_and(f64::is_finite), "{l}");
    }
    assert!(
        !d.join("hover-gpu.safetensors.checkpoint.safetensors").exists(),
        "the checkpoint was left behind"
    );

    let ev = flyby(
        d,
        &[
            "eval",
            "--policy",
            pol_s,
            "--task",
            "hover",
            "--episodes",
            "8",
            "--json",
        ],
    );
    let j = ok_json("flyby eval of the GPU-trained policy", &ev);
    assert_eq!(j["episodes"], 8, "{j}");
    assert!(j["mean_return"].as_f64().is_some_and(f64::is_finite), "{j}");
    let len = j["mean_length"].as_f64().unwrap();
    assert!((1.0..=500.0).contains(&len), "{j}");
    let sr = j["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&sr), "{j}");
}

#[test]
fn backend_choice_without_a_hardware_gpu() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = small_config(d);
    let cfg_s = cfg.to_str().unwrap();
    let pol = d.join("p.safetensors");
    let pol_s = pol.to_str().unwrap();
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train", "--task", "hover", "--config", cfg_s, "--steps", "512", "--out", pol_s, "--json",
        ];
        args.extend_from_slice(extra);
        flyby(d, &args)
    };

    // `gpu` with no adapter named: only lavapipe here, which is never picked unasked.
    let out = train(&["--backend", "gpu"]);
    let e = text(&out.stderr);
    assert!(!out.status.success(), "trained without a hardware GPU:\n{e}");
    assert!(e.contains("--backend"), "{e}");
    assert!(e.contains("no hardware GPU"), "{e}");
    assert!(
        e.contains("--gpu-adapter lavapipe") && e.contains("FLYBY_GPU_ADAPTER=lavapipe"),
        "{e}"
    );
    assert!(out.stdout.is_empty(), "{}", text(&out.stdout));
    assert!(!pol.exists(), "a failed run wrote its output");

    // `auto` with no adapter named: the CPU.
    let s = ok_json("flyby train --backend auto", &train(&["--backend", "auto"]));
    assert_eq!(s["backend"], "cpu", "{s}");
    assert!(s["adapter"].is_null(), "{s}");
    assert!(pol.exists());
    // ... and the default is `auto`.
    let s = ok_json("flyby train (default backend)", &train(&[]));
    assert_eq!(s["backend"], "cpu", "{s}");

    // An adapter named through the environment: `auto` opens it.
    let out = command(
        d,
        &[
            "train",
            "--task",
            "hover",
            "--config",
            cfg_s,
            "--steps",
            "512",
            "--out",
            pol_s,
            "--json",
            "--backend",
            "auto",
        ],
    )
    .env("FLYBY_GPU_ADAPTER", "lavapipe")
    .output()
    .unwrap();
    let s = ok_json("flyby train --backend auto, FLYBY_GPU_ADAPTER=lavapipe", &out);
    assert_eq!(s["backend"], "gpu", "{s}");
    assert!(s["adapter"].as_str().unwrap().contains("llvmpipe"), "{s}");

    // An adapter that is not there is named, with what is.
    let out = train(&["--backend", "gpu", "--gpu-adapter", "no-such-gpu"]);
    let e = text(&out.stderr);
    assert!(!out.status.success(), "{e}");
    assert!(e.contains("--backend") && e.contains("no-such-gpu"), "{e}");
    assert!(e.contains("adapters present") && e.contains("llvmpipe"), "{e}");
}

#[test]
fn bench_gpu_reports_both_backends() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let common = [
        "bench",
        "gpu",
        "--gpu-adapter",
        "lavapipe",
        "--seconds",
        "0.3",
        "--train-envs",
        "32",
        "--rollout-steps",
        "16",
        "--updates",
        "1",
    ];
    let mut args = common.to_vec();
    args.extend(["--envs", "160,1024", "--agents", "1,2", "--json"]);
    let out = flyby(d, &args);
    let r = ok_json("flyby bench gpu --json", &out);
    assert!(r["adapter"].as_str().unwrap().contains("llvmpipe"), "{r}");
    assert_eq!(r["software"], true, "{r}");
    assert_eq!(r["task"], "hover", "{r}");
    let env = r["env"].as_array().unwrap();
    assert_eq!(
        env.iter()
            .map(|e| e["envs"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        [160, 1024],
        "{r}"
    );
    for e in env {
        positive(&e["cpu_steps_per_s"], "cpu_steps_per_s");
        positive(&e["gpu_steps_per_s"], "gpu_steps_per_s");
    }
    let train = r["train"].as_array().unwrap();
    assert_eq!(
        train
            .iter()
            .map(|t| t["agents"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        [1, 2],
        "{r}"
    );
    for t in train {
        assert_eq!(t["cpu"]["backend"], "cpu", "{t}");
        assert_eq!(t["gpu"]["backend"], "gpu", "{t}");
        for b in ["cpu", "gpu"] {
            positive(&t[b]["samples_per_s"], "samples_per_s");
            assert_eq!(t[b]["agents"], t["agents"], "{t}");
            assert_eq!(t[b]["envs_per_agent"], 32, "{t}");
            assert_eq!(t[b]["rollout_steps"], 16, "{t}");
        }
    }
    let e = text(&out.stderr);
    assert!(e.contains("note: a software rasterizer"), "{e}");

    // The text form: the table and the note.
    let mut args = common.to_vec();
    args.extend(["--envs", "160", "--agents", "1"]);
    let out = flyby(d, &args);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let t = text(&out.stdout);
    assert!(t.contains("software rasterizer, not GPU performance"), "{t}");
    assert!(t.contains("| env steps/s | N | CPU | GPU | GPU / CPU |"), "{t}");
    assert!(t.contains("| | 160 |"), "{t}");
    assert!(t.contains("| training samples/s |"), "{t}");
    assert!(t.contains("| | 1 x 32 x 16 |"), "{t}");
}

#[test]
fn bench_train_on_the_gpu() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let out = flyby(
        dir.path(),
        &[
            "bench",
            "train",
            "--backend",
            "gpu",
            "--gpu-adapter",
            "lavapipe",
            "--agents",
            "2",
            "--envs",
            "32",
            "--rollout-steps",
            "16",
            "--updates",
            "1",
            "--json",
        ],
    );
    let j = ok_json("flyby bench train --backend gpu", &out);
    assert_eq!(j["backend"], "gpu", "{j}");
    assert_eq!(j["agents"], 2, "{j}");
    assert_eq!(j["envs_per_agent"], 32, "{j}");
    assert_eq!(j["env"], "hover", "{j}");
    assert!(j["adapter"].as_str().unwrap().contains("llvmpipe"), "{j}");
    positive(&j["samples_per_s"], "samples_per_s");
}

#[test]
fn study_run_on_the_gpu_trains_every_feasible_candidate() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("tiny.toml"), tiny_study("tiny-gpu", 2)).unwrap();
    let done = ok_json(
        "flyby study run --backend gpu",
        &flyby(
            d,
            &[
                "study",
                "run",
                "tiny.toml",
                "--db",
                "gpu.db",
                "--backend",
                "gpu",
                "--gpu-adapter",
                "lavapipe",
                "--json",
            ],
        ),
    );
    assert_eq!(done["status"], "completed", "{done}");
    assert_eq!(done["generations_completed"], 2, "{done}");
    let shown = ok_json(
        "flyby study show",
        &flyby(d, &["study", "show", "1", "--db", "gpu.db", "--json"]),
    );
    assert_eq!(shown["status"], "completed", "{shown}");
    let counts = shown["candidates"].as_object().unwrap();
    for (state, n) in counts {
        assert!(
            matches!(state.as_str(), "evaluated" | "infeasible") || n == 0,
            "candidates left {state}: {shown}"
        );
    }
    let evaluated = counts.get("evaluated").and_then(Value::as_u64).unwrap_or(0);
    assert!(evaluated >= 1, "{shown}");

    // Every candidate, from the database: feasible ones trained once, with a policy.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let rows = rt.block_on(async {
        let store = flyby_store::Store::open(&d.join("gpu.db")).await.unwrap();
        store.candidates(1, None).await.unwrap()
    });
    assert_eq!(rows.len() as u64, 8, "4 candidates x 2 generations");
    let mut evaluated_ids = Vec::new();
    for r in &rows {
        match r.status.as_str() {
            "evaluated" => {
                assert!(r.policy_id.is_some(), "{r:?}");
                assert_eq!(r.job_state.map(|s| s.as_str()), Some("done"), "{r:?}");
                assert_eq!(r.attempt, Some(1), "{r:?}");
                let o: Value = serde_json::from_str(r.objectives_json.as_deref().unwrap()).unwrap();
                assert!(o["mean_return"].as_f64().is_some_and(f64::is_finite), "{r:?}");
                positive(&o["hover_endurance_min"], "hover_endurance_min");
                evaluated_ids.push(r.id);
            }
            "infeasible" => assert!(r.job_id.is_none(), "{r:?}"),
            other => panic!("candidate left {other}: {r:?}"),
        }
    }
    assert_eq!(evaluated_ids.len() as u64, evaluated);

    // The front: non-empty, evaluated candidates only, none dominating another.
    let front = ok_json(
        "flyby pareto export",
        &flyby(
            d,
            &["pareto", "export", "1", "--db", "gpu.db", "--format", "json"],
        ),
    );
    let members = front["front"].as_array().unwrap();
    assert!(!members.is_empty(), "{front}");
    let objs: Vec<(f64, f64)> = members
        .iter()
        .map(|m| {
            assert!(evaluated_ids.contains(&m["candidate"].as_i64().unwrap()), "{m}");
            assert!(m["policy_id"].as_i64().is_some(), "{m}");
            (
                m["objectives"]["mean_return"].as_f64().unwrap(),
                m["objectives"]["hover_endurance_min"].as_f64().unwrap(),
            )
        })
        .collect();
    for (i, a) in objs.iter().enumerate() {
        for (j, b) in objs.iter().enumerate() {
            let dominates = b.0 >= a.0 && b.1 >= a.1 && (b.0 > a.0 || b.1 > a.1);
            assert!(!(i != j && dominates), "front member {j} dominates {i}: {front}");
        }
    }
}

#[test]
fn a_gpu_worker_whose_device_is_lost_hands_its_job_back() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let server = Server::start(d);
    let id = server.submit(&tiny_study("tiny-gpu-fault", 1));
    let mut gpu = spawn(
        d,
        &[
            "worker",
            "--server",
            &server.url,
            "--name",
            "gpu-doomed",
            "--backend",
            "gpu",
            "--gpu-adapter",
            "lavapipe",
            "--grace-s",
            "5",
        ],
        &[("FLYBY_GPU_FAULT_AFTER_SUBMITS", "5")],
        "gpu-worker.log",
    );
    // The fault is fatal for the worker: it stops on its own.
    let status = gpu.wait_exit(Duration::from_secs(120)).unwrap_or_else(|| {
        panic!(
            "the GPU worker did not stop after its device was lost:\n{}\n--- server\n{}",
            gpu.log(),
            server.proc.log()
        )
    });
    let log = gpu.log();
    eprintln!("GPU worker exited with {status}");
    // A failed exit, so that a supervisor (systemd `Restart=on-failure`) sees it.
    assert!(
        !status.success(),
        "a worker stopped by its GPU exits with an error:\n{log}"
    );
    assert!(
        log.contains("the worker stopped after handing its jobs back"),
        "{log}"
    );
    assert!(log.contains("FLYBY_GPU_FAULT_AFTER_SUBMITS"), "{log}");
    assert!(log.contains("GPU failed"), "{log}");
    assert!(log.contains("backend=gpu"), "{log}");

    // Its job is back in the queue with the reason, not left leased.
    let list = server.get(&format!("/v1/studies/{id}/candidates"));
    let cands = list["candidates"].as_array().unwrap();
    for c in cands {
        assert_ne!(
            c["job_state"],
            "leased",
            "a job left leased: {c}\n--- GPU worker\n{log}\n--- server\n{}",
            server.proc.log()
        );
    }
    // The worker claimed the whole generation and trained it as one cohort: every job it held
    // carries the fault and is back in the queue, unclaimed.
    let jobs: Vec<&Value> = cands.iter().filter(|c| !c["job_state"].is_null()).collect();
    assert!(!jobs.is_empty(), "{list}");
    assert!(log.contains("as one cohort on the GPU"), "{log}");
    let hit: Vec<&Value> = jobs
        .iter()
        .copied()
        .filter(|c| {
            c["last_error"]
                .as_str()
                .is_some_and(|e| e.contains("injected by FLYBY_GPU_FAULT_AFTER_SUBMITS"))
        })
        .collect();
    assert_eq!(
        hit.len(),
        jobs.len(),
        "every job of the cohort should carry the fault: {list}"
    );
    for faulted in &hit {
        assert_eq!(faulted["job_state"], "queued", "{faulted}");
        assert_eq!(faulted["status"], "queued", "{faulted}");
        assert_eq!(faulted["attempt"], 1, "{faulted}");
        assert!(faulted["lease_owner"].is_null(), "{faulted}");
    }
    let faulted_ids: Vec<Value> = hit.iter().map(|c| c["id"].clone()).collect();

    // A CPU worker finishes the study, the faulted candidate on its second attempt.
    let cpu = spawn(
        d,
        &[
            "worker",
            "--server",
            &server.url,
            "--name",
            "cpu-survivor",
            "--backend",
            "cpu",
            "--grace-s",
            "5",
        ],
        &[],
        "cpu-worker.log",
    );
    wait_for(
        "the CPU worker to finish the study",
        Duration::from_secs(120),
        &[&cpu, &server.proc],
        || server.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let list = server.get(&format!("/v1/studies/{id}/candidates"));
    for c in list["candidates"].as_array().unwrap() {
        match c["status"].as_str().unwrap() {
            "evaluated" => {
                assert_eq!(c["job_state"], "done", "{c}");
                assert!(c["policy_id"].as_i64().is_some(), "{c}");
                assert_eq!(c["lease_owner"], Value::Null, "{c}");
                // The faulted jobs on their second attempt.
                let second = faulted_ids.contains(&c["id"]);
                assert_eq!(c["attempt"], if second { 2 } else { 1 }, "{c}");
            }
            "infeasible" => assert!(c["job_state"].is_null(), "{c}"),
            other => panic!("candidate left {other}: {c}"),
        }
    }
}

/// The (generation, genome, objectives) of each front member, for comparing two runs.
fn front_members(front: &Value) -> Vec<(u64, String, String)> {
    let mut m: Vec<(u64, String, String)> = front["front"]
        .as_array()
        .unwrap_or_else(|| panic!("no front: {front}"))
        .iter()
        .map(|m| {
            (
                m["generation"].as_u64().unwrap(),
                m["genome"].to_string(),
                m["objectives"].to_string(),
            )
        })
        .collect();
    m.sort();
    m
}

#[test]
fn a_remote_gpu_worker_trains_each_generation_as_one_cohort_like_the_local_run() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let study = tiny_study("tiny-gpu-remote", 2);
    std::fs::write(d.join("tiny.toml"), &study).unwrap();
    let local = ok_json(
        "flyby study run --backend gpu",
        &flyby(
            d,
            &[
                "study",
                "run",
                "tiny.toml",
                "--db",
                "local.db",
                "--backend",
                "gpu",
                "--gpu-adapter",
                "lavapipe",
                "--json",
            ],
        ),
    );
    assert_eq!(local["status"], "completed", "{local}");
    let local_front = ok_json(
        "flyby pareto export",
        &flyby(
            d,
            &["pareto", "export", "1", "--db", "local.db", "--format", "json"],
        ),
    );

    let server = Server::start(d);
    let id = server.submit(&study);
    let worker = spawn(
        d,
        &[
            "worker",
            "--server",
            &server.url,
            "--name",
            "gpu-cohort",
            "--backend",
            "gpu",
            "--gpu-adapter",
            "lavapipe",
            "--grace-s",
            "5",
        ],
        &[],
        "gpu-worker.log",
    );
    wait_for(
        "the GPU worker to finish the study",
        Duration::from_secs(300),
        &[&worker, &server.proc],
        || server.get(&format!("/v1/studies/{id}"))["status"] == "completed",
    );
    let remote_front = server.get(&format!("/v1/studies/{id}/pareto"));
    assert_eq!(
        front_members(&remote_front),
        front_members(&local_front),
        "remote front {remote_front}\nlocal front {local_front}"
    );

    // One cohort a generation, each holding every job the generation trained.
    let log = worker.log();
    let cohorts: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("as one cohort on the GPU"))
        .collect();
    assert_eq!(cohorts.len(), 2, "one cohort per generation:\n{log}");
    let list = server.get(&format!("/v1/studies/{id}/candidates"));
    for g in 0..2u64 {
        let trained = list["candidates"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["generation"] == g && c["status"] == "evaluated")
            .count();
        assert!(
            cohorts[g as usize].contains(&format!("training {trained} job(s)")),
            "generation {g} trained {trained} candidates: {}",
            cohorts[g as usize]
        );
    }
}

/// Racing with warm starts on the GPU: each rung of a generation trains as one cohort (fresh
/// and warm-started agents with their own budgets side by side), rung by rung; checked
/// against the CPU path on the same study: generation 0 (the same genomes on both) trains
/// the same rung-0 budgets, the same number of candidates trains on, and every kept
/// candidate's cost is its two rungs'.
#[test]
fn a_raced_study_with_warm_starts_trains_rung_by_rung_as_cohorts_on_the_gpu() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let study = TinyStudy {
        generations: 2,
        steps: 2048,
        training_seeds: Some(1),
        eval_every: None,
        episodes: 8,
        inherit: Some("parent"),
        racing: Some("{ rungs = [0.5], keep = 0.5 }"),
        ..TinyStudy::new("tiny-gpu-race")
    }
    .toml();
    std::fs::write(d.join("race.toml"), study).unwrap();
    let run = |db: &str, gpu: bool| {
        let mut args = vec!["study", "run", "race.toml", "--db", db, "--json"];
        if gpu {
            args.extend(["--backend", "gpu", "--gpu-adapter", "lavapipe"]);
        }
        let out = command(d, &args)
            .env("FLYBY_LOG", "flyby_worker=info")
            .output()
            .unwrap();
        let done = ok_json("flyby study run (race)", &out);
        assert_eq!(done["status"], "completed", "{done}");
        text(&out.stderr)
    };
    let log = run("gpu.db", true);
    run("cpu.db", false);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (gpu, cpu) = rt.block_on(async {
        let mut out = Vec::new();
        for db in ["gpu.db", "cpu.db"] {
            let store = flyby_store::Store::open(&d.join(db)).await.unwrap();
            let mut rows = Vec::new();
            for r in store.candidates(1, None).await.unwrap() {
                let rungs = store.rung_results(r.id).await.unwrap();
                rows.push((r, rungs));
            }
            out.push(rows);
        }
        (out.remove(0), out.remove(0))
    });
    let gen0 =
        |rows: &[(flyby_store::CandidateRow, Vec<flyby_store::RungResultRow>)]| -> Vec<(u64, Option<u64>)> {
            rows.iter()
                .filter(|(r, _)| r.generation == 0)
                .map(|(r, rungs)| (r.evo_id, rungs.first().and_then(|x| x.env_steps)))
                .collect()
        };
    assert_eq!(gen0(&gpu), gen0(&cpu));
    for rows in [&gpu, &cpu] {
        let trained: Vec<_> = rows
            .iter()
            .filter(|(r, _)| r.generation == 0 && !r.status.as_str().eq("infeasible"))
            .collect();
        let kept = trained.iter().filter(|(_, rungs)| rungs.len() == 2).count();
        assert_eq!(kept, trained.len().div_ceil(2));
        for (r, rungs) in rows.iter() {
            if r.status.as_str() == "evaluated" {
                assert_eq!(
                    r.env_steps,
                    Some(rungs.iter().map(|x| x.env_steps.unwrap()).sum()),
                    "{r:?}"
                );
                assert_eq!(
                    r.fidelity,
                    Some(if rungs.len() == 2 { 1.0 } else { 0.5 }),
                    "{r:?}"
                );
            }
        }
    }
    // every rung of every generation as one cohort: one cohort line per rung at least
    let cohorts = log.matches("as one cohort on the GPU").count();
    assert!(cohorts >= 4, "{cohorts} cohorts:\n{log}");
    assert!(
        gpu.iter().any(|(r, _)| r.inherited_from.is_some()),
        "no warm start on the GPU"
    );
}
