//! The study commands' `--server` side and `flyby worker` without a server: what is refused
//! before any request (bad URLs naming the flag, `--server` with `--db`, `--backend gpu`, a bad
//! study file), and an unreachable server giving a clear error naming its URL after a few
//! seconds of retries, not a hang. The service itself is tested in service_cli.rs.

use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn flyby_in(dir: &std::path::Path, args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_flyby"));
    cmd.args(args).current_dir(dir);
    for (k, _) in std::env::vars_os() {
        if k.to_string_lossy().starts_with("FLYBY_") {
            cmd.env_remove(k);
        }
    }
    cmd.output().unwrap()
}

fn fails_with(dir: &std::path::Path, args: &[&str], needles: &[&str]) -> String {
    let out = flyby_in(dir, args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} succeeded: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    err
}

/// A loopback port nothing listens on.
fn closed_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

const STUDY: &str = r#"
name = "remote-cli"
[search]
population = 4
generations = 2
seed = 1
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 4096
envs = 32
[evaluation]
episodes = 4
seed = 5
[[genome]]
name = "arm_length_m"
lower = 0.17
upper = 0.32
[[objective]]
name = "mean_return"
direction = "maximize"
[[objective]]
name = "hover_endurance_min"
direction = "maximize"
"#;

#[test]
fn an_unreachable_server_is_a_clear_error_after_a_few_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("s.toml"), STUDY).unwrap();
    let url = format!("http://127.0.0.1:{}", closed_port());
    let started = Instant::now();
    let err = fails_with(
        d,
        &["study", "submit", "s.toml", "--server", &url, "--token", "t"],
        &[&url, "did not answer", "cannot connect"],
    );
    let took = started.elapsed();
    assert!(took < Duration::from_secs(20), "took {took:?}: {err}");
    // One error, not a line per try.
    assert_eq!(err.lines().count(), 1, "{err}");
    // The reading commands give up the same way.
    for args in [
        vec!["study", "list", "--server", &url],
        vec!["study", "show", "1", "--server", &url],
        vec!["pareto", "export", "1", "--server", &url],
    ] {
        fails_with(d, &args, &[&url, "did not answer"]);
    }
}

#[test]
fn a_bad_study_file_is_refused_before_anything_is_sent() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(
        d.join("bad.toml"),
        STUDY.replace("population = 4", "population = 2"),
    )
    .unwrap();
    let url = format!("http://127.0.0.1:{}", closed_port());
    let started = Instant::now();
    let err = fails_with(
        d,
        &["study", "submit", "bad.toml", "--server", &url],
        &["search.population"],
    );
    assert!(!err.contains("did not answer"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(5));
    fails_with(
        d,
        &["study", "submit", "missing.toml", "--server", &url],
        &["missing.toml"],
    );
}

#[test]
fn server_and_db_together_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for args in [
        vec!["study", "list", "--db", "x.db", "--server", "http://127.0.0.1:1"],
        vec![
            "study",
            "show",
            "1",
            "--server",
            "http://127.0.0.1:1",
            "--db",
            "x.db",
        ],
        vec![
            "study",
            "watch",
            "1",
            "--server",
            "http://127.0.0.1:1",
            "--db",
            "x.db",
        ],
        vec![
            "study",
            "cancel",
            "1",
            "--server",
            "http://127.0.0.1:1",
            "--db",
            "x.db",
        ],
        vec![
            "pareto",
            "export",
            "1",
            "--server",
            "http://127.0.0.1:1",
            "--db",
            "x.db",
        ],
        vec![
            "pareto",
            "plot",
            "1",
            "--out",
            "p.svg",
            "--server",
            "http://127.0.0.1:1",
            "--db",
            "x.db",
        ],
        vec![
            "policy",
            "export",
            "1",
            "--out",
            "p.st",
            "--server",
            "http://127.0.0.1:1",
            "--db",
            "x.db",
        ],
    ] {
        fails_with(d, &args, &["--db", "--server", "cannot be used with"]);
    }
    assert!(!d.join("x.db").exists());
}

#[test]
fn bad_server_urls_are_refused_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("s.toml"), STUDY).unwrap();
    for (url, rule) in [
        ("localhost:8080", "http or https"),
        ("ftp://h/", "http or https"),
        ("http://", "not a URL"),
        ("http://u:p@h/", "user name or password"),
        ("http://h/?x=1", "query"),
    ] {
        fails_with(d, &["study", "list", "--server", url], &["--server", rule]);
        fails_with(
            d,
            &["study", "submit", "s.toml", "--server", url],
            &["--server", rule],
        );
        fails_with(
            d,
            &["worker", "--server", url, "--token", "t"],
            &["--server", rule],
        );
    }
    // The worker reads the URL from FLYBY_SERVER too, checked the same way.
    let out = Command::new(env!("CARGO_BIN_EXE_flyby"))
        .args(["worker", "--token", "t"])
        .env("FLYBY_SERVER", "ftp://h")
        .env_remove("FLYBY_WORKER_TOKEN")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--server") && err.contains("http or https"),
        "{err}"
    );
}

#[test]
fn the_worker_refuses_what_it_cannot_do_before_it_connects() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let url = format!("http://127.0.0.1:{}", closed_port());
    let started = Instant::now();
    fails_with(
        d,
        &[
            "worker",
            "--server",
            &url,
            "--token",
            "t",
            "--backend",
            "gpu",
            "--gpu-adapter",
            "no-such-gpu-xyz",
        ],
        &["--backend", "no GPU adapter", "no-such-gpu-xyz"],
    );
    assert!(started.elapsed() < Duration::from_secs(5));
    fails_with(
        d,
        &["worker", "--server", &url, "--token", "t", "--backend", "tpu"],
        &["--backend", "tpu"],
    );
    fails_with(
        d,
        &["worker", "--server", &url, "--token", "t", "--concurrency", "0"],
        &["--concurrency", "1..=256"],
    );
    fails_with(
        d,
        &["worker", "--server", &url, "--token", "t", "--concurrency", "257"],
        &["--concurrency", "1..=256"],
    );
    for bad in ["0", "257", "-1"] {
        fails_with(
            d,
            &["worker", "--server", &url, "--token", "t", "--batch", bad],
            &["--batch", "1..=256"],
        );
    }
    fails_with(
        d,
        &["worker", "--server", &url, "--token", "t", "--grace-s", "-1"],
        &["--grace-s"],
    );
    fails_with(
        d,
        &["worker", "--server", &url, "--token", "t", "--name", "a b"],
        &["worker name", "a b"],
    );
    fails_with(d, &["worker", "--server", &url], &["--token"]);
    fails_with(d, &["worker", "--token", "t"], &["--server"]);
}

#[test]
fn service_help_names_the_environment() {
    let dir = tempfile::tempdir().unwrap();
    let help = |sub: &str| {
        let out = flyby_in(dir.path(), &[sub, "--help"]);
        assert!(out.status.success());
        String::from_utf8(out.stdout).unwrap()
    };
    let serve = help("serve");
    for v in [
        "FLYBY_USER_TOKEN",
        "FLYBY_WORKER_TOKEN",
        "FLYBY_LOG",
        "FLYBY_LOG_FORMAT",
    ] {
        assert!(serve.contains(v), "serve --help lacks {v}:\n{serve}");
    }
    for f in ["--config", "--listen", "--db", "--log-format"] {
        assert!(serve.contains(f), "serve --help lacks {f}");
    }
    let worker = help("worker");
    for v in [
        "FLYBY_SERVER",
        "FLYBY_WORKER_TOKEN",
        "FLYBY_LOG",
        "FLYBY_LOG_FORMAT",
    ] {
        assert!(worker.contains(v), "worker --help lacks {v}:\n{worker}");
    }
    for f in [
        "--server",
        "--token",
        "--backend",
        "--concurrency",
        "--name",
        "--grace-s",
        "--log-format",
    ] {
        assert!(worker.contains(f), "worker --help lacks {f}");
    }
    // The token's value is never shown, even when it is set.
    let out = Command::new(env!("CARGO_BIN_EXE_flyby"))
        .args(["worker", "--help"])
        .env("FLYBY_WORKER_TOKEN", "very-secret-token-value")
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stdout).contains("very-secret"));
    let out = Command::new(env!("CARGO_BIN_EXE_flyby"))
        .args(["study", "list", "--help"])
        .env("FLYBY_USER_TOKEN", "very-secret-token-value")
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stdout).contains("very-secret"));
}

#[test]
fn local_cancel_and_watch_work_on_a_database() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Reading commands still never create a database.
    fails_with(d, &["study", "watch", "1", "--db", "none.db"], &["none.db"]);
    fails_with(d, &["study", "cancel", "1", "--db", "none.db"], &["none.db"]);
    assert!(!d.join("none.db").exists());
    // A study created and cancelled locally: watch ends at once, non-zero, saying so.
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let store = flyby_store::Store::open(&d.join("s.db")).await.unwrap();
        flyby_study::create_study(&store, STUDY, "s.toml", 1)
            .await
            .unwrap();
    });
    let out = flyby_in(d, &["study", "cancel", "1", "--db", "s.db", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v, serde_json::json!({"id": 1, "status": "cancelled"}));
    let out = flyby_in(d, &["study", "watch", "1", "--db", "s.db", "--json"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("study 1 cancelled"));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"], "cancelled");
}
