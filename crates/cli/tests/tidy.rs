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

/// Numeric crates never depend on async runtimes, HTTP or SQL.
#[test]
fn numeric_crates_have_no_service_dependencies() {
    const NUMERIC: [&str; 6] = ["rotor", "sim", "rl", "evo", "codesign", "gpu"];
    const FORBIDDEN: [&str; 8] = [
        "tokio",
        "axum",
        "sqlx",
        "hyper",
        "reqwest",
        "tower",
        "flyby-store",
        "flyby-study",
    ];
    let mut checked = 0;
    for dir in crate_dirs() {
        let name = dir.file_name().unwrap().to_str().unwrap().to_string();
        if !NUMERIC.contains(&name.as_str()) {
            continue;
        }
        checked += 1;
        for dep in dependencies(&dir.join("Cargo.toml")) {
            assert!(
                !FORBIDDEN
                    .iter()
                    .any(|f| dep == *f || dep.starts_with(&format!("{f}-"))),
                "crates/{name} depends on {dep}, which numeric crates must not"
            );
        }
    }
    assert_eq!(
        checked,
        NUMERIC.len(),
        "every numeric crate was found and checked"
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

#[test]
fn the_client_reaches_the_server_over_http_only() {
    // Workers and remote commands never touch a database or link the server.
    let deps = dependencies(&workspace_root().join("crates/client/Cargo.toml"));
    for forbidden in ["flyby-store", "flyby-server", "sqlx", "axum"] {
        assert!(
            !deps.iter().any(|d| d == forbidden),
            "crates/client depends on {forbidden}: {deps:?}"
        );
    }
}
