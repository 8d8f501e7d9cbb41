//! The study commands' `--server` side and `flyby worker` without a server: what is refused
//! before any request (bad URLs naming the flag, `--server` with `--db`, `--backend gpu`, a bad
//! study file), and an unreachable server giving a clear error naming its URL after a few
//! seconds of retries, not a hang. The service itself is tested in service_cli.rs.

mod common;

use std::time::{Duration, Instant};

use common::{TinyStudy, closed_port, command, fails_with, flyby as flyby_in};

/// The tiny study of these tests: no battery gene, no periodic evaluation.
fn study() -> String {
    TinyStudy {
        search_seed: 1,
        eval_every: None,
        episodes: 4,
        battery: None,
        ..TinyStudy::new("remote-cli")
    }
    .toml()
}

#[test]
fn an_unreachable_server_is_a_clear_error_after_a_few_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("s.toml"), study()).unwrap();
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
        study().replace("population = 4", "population = 2"),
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
    std::fs::write(d.join("s.toml"), study()).unwrap();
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
    let out = command(d, &["worker", "--token", "t"])
        .env("FLYBY_SERVER", "ftp://h")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--server") && err.contains("http or https"),
        "{err}"
    );
    // ... and the message blames the variable, since no --server was given
    assert!(
        err.contains("from the environment variable FLYBY_SERVER; --server was not given"),
        "{err}"
    );
    // a --server on the command line is the flag's fault alone
    let out = command(d, &["worker", "--token", "t", "--server", "ftp://h"])
        .env("FLYBY_SERVER", "http://127.0.0.1:9")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && !err.contains("FLYBY_SERVER"), "{err}");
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
    let out = command(dir.path(), &["worker", "--help"])
        .env("FLYBY_WORKER_TOKEN", "very-secret-token-value")
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stdout).contains("very-secret"));
    let out = command(dir.path(), &["study", "list", "--help"])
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
        flyby_study::create_study(&store, &study(), "s.toml", "local", 1)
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

/// A flag's range in `--help` is the range its parser enforces: the help's `lo..=hi` for each
/// ranged worker flag is quoted back by the error for a value just outside it.
#[test]
fn the_worker_help_states_the_ranges_its_flags_enforce() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let help = command(d, &["worker", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout).to_string();
    for flag in ["--concurrency", "--batch"] {
        let at = help
            .find(&format!("{flag} <"))
            .unwrap_or_else(|| panic!("{flag} in\n{help}"));
        let text = &help[at..];
        let text = &text[..text[2..].find("\n      --").map_or(text.len(), |e| e + 2)];
        let range = text
            .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '='))
            .find(|w| w.contains("..="))
            .unwrap_or_else(|| panic!("{flag}: no range in its help:\n{text}"));
        let hi: u64 = range.split("..=").nth(1).unwrap().parse().unwrap();
        for bad in ["0".to_string(), (hi + 1).to_string()] {
            let out = command(
                d,
                &[
                    "worker",
                    "--server",
                    "http://127.0.0.1:9",
                    "--token",
                    "t",
                    flag,
                    &bad,
                ],
            )
            .output()
            .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                !out.status.success() && err.contains(range),
                "{flag} {bad}: help says {range}: {err}"
            );
        }
    }
}
