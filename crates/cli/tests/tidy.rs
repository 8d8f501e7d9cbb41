//! Tidy checks over the workspace itself: the architecture rules that the
//! compiler cannot see.

use std::path::{Path, PathBuf};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap()
}

fn crate_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(workspace_root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("Cargo.toml").is_file())
        .collect();
    dirs.sort();
    dirs
}

fn dependencies(manifest: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(manifest).unwrap();
    let value: toml::Value = toml::from_str(&text).unwrap();
    let mut names = Vec::new();
    for table in ["dependencies", "dev-dependencies", "build-dependencies"] {
        if let Some(t) = value.get(table).and_then(|t| t.as_table()) {
            names.extend(t.keys().cloned());
        }
    }
    names
}

/// Only flyby-gpu talks to a GPU: no other crate depends on wgpu.
#[test]
fn only_the_gpu_crate_depends_on_wgpu() {
    let mut found = Vec::new();
    for dir in crate_dirs() {
        let name = dir.file_name().unwrap().to_str().unwrap().to_string();
        if dependencies(&dir.join("Cargo.toml"))
            .iter()
            .any(|d| d == "wgpu" || d.starts_with("wgpu-"))
        {
            found.push(name);
        }
    }
    assert_eq!(found, ["gpu"], "crates depending on wgpu");
}

/// The workspace's dependency graph as `cargo metadata` resolves it: each package's name and
/// the names of what it builds against (normal and build edges; dev-dependencies do not ship).
fn dependency_graph() -> std::collections::BTreeMap<String, Vec<String>> {
    // This machine's target: dependencies of other platforms (wasm's, say) are not linked here.
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = std::process::Command::new(rustc)
        .arg("-vV")
        .output()
        .expect("rustc -vV runs");
    let version = String::from_utf8(version.stdout).unwrap();
    let host = version
        .lines()
        .find_map(|l| l.strip_prefix("host: "))
        .expect("rustc -vV names the host")
        .to_string();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--locked",
            "--filter-platform",
            &host,
        ])
        .current_dir(workspace_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let name_of: std::collections::BTreeMap<&str, &str> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
        .collect();
    let mut graph: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    for node in meta["resolve"]["nodes"].as_array().unwrap() {
        let deps = node["deps"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| {
                d["dep_kinds"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|k| k["kind"].as_str() != Some("dev"))
            })
            .map(|d| name_of[d["pkg"].as_str().unwrap()].to_string());
        graph
            .entry(name_of[node["id"].as_str().unwrap()].to_string())
            .or_default()
            .extend(deps);
    }
    graph
}

/// Every package `from` reaches over the graph, with one path to each (for the message).
fn reachable(
    graph: &std::collections::BTreeMap<String, Vec<String>>,
    from: &str,
) -> std::collections::BTreeMap<String, Vec<String>> {
    let mut paths = std::collections::BTreeMap::new();
    let mut todo = vec![vec![from.to_string()]];
    while let Some(path) = todo.pop() {
        let last = path.last().unwrap().clone();
        for d in graph.get(&last).into_iter().flatten() {
            if !paths.contains_key(d) && d != from {
                let mut p = path.clone();
                p.push(d.clone());
                paths.insert(d.clone(), p.clone());
                todo.push(p);
            }
        }
    }
    paths
}

/// Fails naming the path when `from` reaches any package named in `forbidden` (or one whose
/// name starts with it and a dash).
fn assert_never_reaches(
    graph: &std::collections::BTreeMap<String, Vec<String>>,
    from: &str,
    forbidden: &[&str],
) {
    assert!(graph.contains_key(from), "{from} is not in the workspace graph");
    for (pkg, path) in reachable(graph, from) {
        for f in forbidden {
            assert!(
                pkg != *f && !pkg.starts_with(&format!("{f}-")),
                "{from} reaches {pkg}, which it must not: {}",
                path.join(" -> ")
            );
        }
    }
}

/// Numeric crates never depend, directly or through anything, on async runtimes, HTTP or SQL.
#[test]
fn numeric_crates_have_no_service_dependencies() {
    let graph = dependency_graph();
    for name in [
        "flyby-rotor",
        "flyby-sim",
        "flyby-rl",
        "flyby-evo",
        "flyby-codesign",
        "flyby-gpu",
    ] {
        assert_never_reaches(
            &graph,
            name,
            &[
                "tokio",
                "axum",
                "sqlx",
                "hyper",
                "reqwest",
                "tower",
                "flyby-store",
                "flyby-study",
                "flyby-worker",
                "flyby-server",
            ],
        );
    }
}

/// The tidy check itself sees a path through the graph, not only a direct edge.
#[test]
fn the_graph_check_follows_paths() {
    let graph = dependency_graph();
    let from_cli = reachable(&graph, "flyby-cli");
    assert!(
        from_cli.contains_key("sqlx"),
        "the CLI reaches sqlx through flyby-store"
    );
    assert!(
        from_cli["sqlx"].len() > 2,
        "sqlx is no direct dependency of the CLI: {:?}",
        from_cli["sqlx"]
    );
}

/// Only the evolution crate is independent of the rest: it must not pull in
/// the simulator or the learner.
#[test]
fn evo_depends_on_no_other_flyby_crate() {
    let deps = dependencies(&workspace_root().join("crates/evo/Cargo.toml"));
    assert!(
        deps.iter().all(|d| !d.starts_with("flyby-")),
        "flyby-evo deps: {deps:?}"
    );
}

/// ARCHITECTURE.md has a section for every crate.
#[test]
fn architecture_names_every_crate() {
    let arch = std::fs::read_to_string(workspace_root().join("ARCHITECTURE.md")).unwrap();
    for dir in crate_dirs() {
        let name = dir.file_name().unwrap().to_str().unwrap();
        assert!(
            arch.contains(&format!("(crates/{name})")),
            "ARCHITECTURE.md has no section for crates/{name}"
        );
    }
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Only the store crate holds SQL: no other crate depends on sqlx or writes a statement.
#[test]
fn only_the_store_holds_sql() {
    let statements = [
        "sqlx::",
        "SELECT ",
        "INSERT INTO",
        "UPDATE jobs",
        "DELETE FROM",
        "CREATE TABLE",
    ];
    for dir in crate_dirs() {
        let name = dir.file_name().unwrap().to_str().unwrap().to_string();
        if name == "store" {
            continue;
        }
        let deps = dependencies(&dir.join("Cargo.toml"));
        assert!(!deps.iter().any(|d| d == "sqlx"), "crates/{name} depends on sqlx");
        let mut files = Vec::new();
        rust_files(&dir.join("src"), &mut files);
        for f in files {
            let text = std::fs::read_to_string(&f).unwrap();
            for st in statements {
                assert!(
                    !text.contains(st),
                    "{} contains `{st}`: SQL belongs in crates/store",
                    f.display()
                );
            }
        }
    }
}

/// Workers and remote commands reach the server over HTTP only: nothing they link, directly or
/// through anything, holds a database or the server.
#[test]
fn the_client_reaches_the_server_over_http_only() {
    let graph = dependency_graph();
    for name in ["flyby-client", "flyby-worker", "flyby-api"] {
        assert_never_reaches(
            &graph,
            name,
            &["flyby-store", "flyby-study", "flyby-server", "sqlx", "axum"],
        );
    }
}
