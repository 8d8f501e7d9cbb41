//! `flyby train`, `flyby eval` and `flyby bench train` end to end, with tiny budgets.

mod common;

use common::{flyby_anywhere as flyby, text};

#[test]
fn train_then_eval_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let pol = dir.path().join("hover.safetensors");
    let pol_s = pol.to_str().unwrap();
    let plot = dir.path().join("curves.svg");
    let out = flyby(&[
        "train",
        "--task",
        "hover",
        "--steps",
        "2048",
        "--envs",
        "16",
        "--seed",
        "3",
        "--out",
        pol_s,
        "--plot",
        plot.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "train failed: {}", text(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["steps"], 2048);
    assert!(pol.exists() && plot.exists());
    let metrics = std::fs::read_to_string(dir.path().join("hover.safetensors.metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // No --config: the hover recipe (configs/train/hover.toml, 32-step rollouts), so
    // 16 envs x 32 steps = 512 samples an update, four updates.
    assert_eq!(lines.len(), 4);
    assert!(summary["config"].as_str().unwrap().contains("hover"));
    assert_eq!(lines[0]["level"], 0);
    assert!(lines[0]["loss"].as_f64().unwrap().is_finite());

    let ev = flyby(&[
        "eval",
        "--policy",
        pol_s,
        "--task",
        "hover",
        "--episodes",
        "8",
        "--json",
    ]);
    assert!(ev.status.success(), "eval failed: {}", text(&ev.stderr));
    let j: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
    let mut keys: Vec<&str> = j.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    let mut want = vec!["episodes", "mean_length"];
    for k in [
        "energy_per_lap_wh",
        "flight_endurance_min",
        "lap_time_s",
        "max_tilt_deg",
        "mean_return",
        "mission_energy_wh",
        "position_rmse_m",
        "success_rate",
    ] {
        want.push(k);
    }
    let stderr: Vec<String> = want[2..].iter().map(|k| format!("{k}_stderr")).collect();
    want.extend(stderr.iter().map(|s| s.as_str()));
    want.sort();
    assert_eq!(keys, want);
    // hover on the default (electrical) quad: energy metered, no laps
    assert!(j["mission_energy_wh"].as_f64().unwrap() > 0.0, "{j}");
    assert!(j["flight_endurance_min"].as_f64().unwrap() > 0.0, "{j}");
    assert!(j["position_rmse_m_stderr"].as_f64().unwrap() >= 0.0, "{j}");
    assert!(
        j["lap_time_s"].is_null() && j["energy_per_lap_wh"].is_null(),
        "{j}"
    );
    assert_eq!(j["episodes"], 8);
    let len = j["mean_length"].as_f64().unwrap();
    assert!((1.0..=500.0).contains(&len), "{len}");
    // deterministic evaluation
    let ev2 = flyby(&[
        "eval",
        "--policy",
        pol_s,
        "--task",
        "hover",
        "--episodes",
        "8",
        "--json",
    ]);
    assert_eq!(ev.stdout, ev2.stdout);
    // a policy for 16 observations evaluated on a task: fine; a corrupt file: clear error
    let bad = dir.path().join("bad.safetensors");
    let mut bytes = std::fs::read(&pol).unwrap();
    let k = bytes.len() - 5;
    bytes[k] ^= 0x11;
    std::fs::write(&bad, &bytes).unwrap();
    let ev = flyby(&["eval", "--policy", bad.to_str().unwrap(), "--task", "hover"]);
    assert!(!ev.status.success());
    assert!(text(&ev.stderr).contains("corrupt"), "{}", text(&ev.stderr));
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let pol = dir.path().join("p.safetensors");
    let pol_s = pol.to_str().unwrap();
    let out = flyby(&["train", "--task", "no-such-task", "--steps", "10", "--out", pol_s]);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("no-such-task"),
        "{}",
        text(&out.stderr)
    );

    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "learning_rate = 1e-3\nminibatchez = 4\n").unwrap();
    let out = flyby(&[
        "train",
        "--task",
        "hover",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        pol_s,
    ]);
    assert!(!out.status.success());
    let e = text(&out.stderr);
    assert!(e.contains("minibatchez") && e.contains("bad.toml"), "{e}");

    std::fs::write(&cfg, "clip = 0.0\n").unwrap();
    let out = flyby(&[
        "train",
        "--task",
        "hover",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        pol_s,
    ]);
    assert!(text(&out.stderr).contains("`clip`"), "{}", text(&out.stderr));

    let out = flyby(&["train", "--task", "hover", "--lr", "-1", "--out", pol_s]);
    assert!(
        text(&out.stderr).contains("--lr") && text(&out.stderr).contains("> 0"),
        "{}",
        text(&out.stderr)
    );

    let out = flyby(&[
        "eval",
        "--policy",
        dir.path().join("missing.safetensors").to_str().unwrap(),
        "--task",
        "hover",
    ]);
    assert!(!out.status.success() && text(&out.stderr).contains("missing.safetensors"));
}

#[test]
fn shipped_training_configs_are_valid() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/train");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            flyby_rl::TrainConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 1);
}

#[test]
fn bench_train_reports_json() {
    let out = flyby(&[
        "bench",
        "train",
        "--env",
        "point-mass",
        "--envs",
        "16",
        "--rollout-steps",
        "16",
        "--updates",
        "1",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(j["samples_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(
        j["flop_per_sample"].as_f64().unwrap(),
        2.0 * (6.0 * 160.0 + 3.0 * 25600.0 + 160.0 * 4.0)
            + 4.0 * 2.0 * 3.0 * (6.0 * 160.0 + 3.0 * 25600.0 + 160.0 * 4.0)
            - 4.0 * 2.0 * 6.0 * 160.0
    );
}

#[test]
fn experiment_runs_every_variant_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("tiny.toml");
    std::fs::write(
        &cfg,
        "num_envs = 16\nrollout_steps = 16\nhidden = 32\nlayers = 2\n",
    )
    .unwrap();
    let out = flyby(&[
        "experiment",
        "entropy",
        "--seeds",
        "2",
        "--steps",
        "512",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let labels: Vec<&str> = j["variants"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["variant"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["ent 0.001", "ent 0.006", "ent 0.01", "ent 0.1"]);
    for v in j["variants"].as_array().unwrap() {
        let success = v["final_success_rate"].as_f64().unwrap();
        assert!(
            (0.0..=1.0).contains(&success),
            "a success rate is a fraction: {v}"
        );
        if let Some(length) = v["final_mean_length"].as_f64() {
            assert!(length >= 1.0, "{v}");
        }
    }
    assert!(dir.path().join("entropy.svg").exists());
    let runs = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .to_string_lossy()
                .ends_with(".metrics.jsonl")
        })
        .count();
    assert_eq!(runs, 8);
    let out = flyby(&["experiment", "nope"]);
    assert!(!out.status.success() && text(&out.stderr).contains("unknown experiment"));
}

/// Output files are checked before training and never clobbered by a failed or interrupted run.
#[test]
fn failed_or_interrupted_training_leaves_existing_files_alone() {
    let dir = tempfile::tempdir().unwrap();
    let pol = dir.path().join("keep.safetensors");
    let pol_s = pol.to_str().unwrap();
    let good = b"an existing policy the user wants to keep";
    std::fs::write(&pol, good).unwrap();
    let metrics = dir.path().join("keep.safetensors.metrics.jsonl");
    std::fs::write(&metrics, b"old metrics\n").unwrap();

    // An unknown plot format is refused before any training.
    let t = std::time::Instant::now();
    let out = flyby(&[
        "train",
        "--task",
        "hover",
        "--out",
        pol_s,
        "--plot",
        dir.path().join("c.gif").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains(".svg or .png"),
        "{}",
        text(&out.stderr)
    );
    assert!(
        t.elapsed().as_secs_f64() < 20.0,
        "the check must come before training"
    );
    assert_eq!(std::fs::read(&pol).unwrap(), good);
    assert!(!dir.path().join("c.gif").exists());

    // --out naming a directory: refused, nothing left behind.
    let sub = dir.path().join("adir");
    std::fs::create_dir(&sub).unwrap();
    let out = flyby(&[
        "train",
        "--task",
        "hover",
        "--steps",
        "512",
        "--envs",
        "16",
        "--out",
        sub.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("is a directory"),
        "{}",
        text(&out.stderr)
    );
    assert_eq!(std::fs::read_dir(&sub).unwrap().count(), 0);

    // SIGTERM mid-training: exit non-zero, the old policy and metrics stay as they were, no
    // temporary file is left.
    let child = common::command(dir.path(), &[])
        .args([
            "train",
            "--task",
            "hover",
            "--steps",
            "50000000",
            "--envs",
            "32",
            "--checkpoint-every",
            "1",
            "--out",
            pol_s,
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let ckpt = dir.path().join("keep.safetensors.checkpoint.safetensors");
    let start = std::time::Instant::now();
    while !ckpt.exists() && start.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let pid = child.id().to_string();
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "an interrupted run must not exit 0");
    let err = text(&out.stderr);
    assert!(err.contains("interrupted") && err.contains("checkpoint"), "{err}");
    assert_eq!(std::fs::read(&pol).unwrap(), good, "SIGTERM replaced the policy");
    assert_eq!(std::fs::read(&metrics).unwrap(), b"old metrics\n");
    assert!(ckpt.exists(), "the checkpoint is kept under its own name");
    flyby_rl::Policy::load(&ckpt).expect("the checkpoint is a whole policy file");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// Two runs writing into one folder at once do not share temporary files.
#[test]
fn concurrent_runs_in_one_folder_both_succeed() {
    let dir = tempfile::tempdir().unwrap();
    let spawn = |name: &str| {
        common::command(dir.path(), &[])
            .args([
                "train",
                "--task",
                "hover",
                "--steps",
                "4096",
                "--envs",
                "16",
                "--checkpoint-every",
                "1",
                "--out",
                name,
            ])
            .output()
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| spawn("run.safetensors").unwrap());
        let b = s.spawn(|| spawn("run.safetensors").unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    assert!(a.status.success(), "{}", text(&a.stderr));
    assert!(b.status.success(), "{}", text(&b.stderr));
    flyby_rl::Policy::load(&dir.path().join("run.safetensors")).unwrap();
}
