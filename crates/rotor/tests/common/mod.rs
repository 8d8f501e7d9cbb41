//! Shared helpers for the rotor integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// The reference data: `../shared/data` beside the checkout when it is there (CI), else the
/// copy in the repo's `tests/data` (a fresh clone).
fn data_root() -> PathBuf {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if shared.is_dir() {
        shared
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data")
    }
}

pub(crate) fn data(rel: &str) -> PathBuf {
    data_root().join(rel)
}

pub(crate) fn prop_file(prefix: &str, contains: &str) -> PathBuf {
    let dir = data("props");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy().into_owned();
            n.starts_with(prefix) && n.contains(contains)
        })
        .collect();
    v.sort();
    assert_eq!(
        v.len(),
        1,
        "exactly one {prefix}*{contains}* in {}",
        dir.display()
    );
    v.pop().unwrap()
}

pub(crate) fn sweeps(prefix: &str) -> Vec<PathBuf> {
    let dir = data("props");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy().into_owned();
            n.starts_with(prefix) && n.contains("Jsweep")
        })
        .collect();
    v.sort();
    v
}

pub(crate) const RPM_TO_RAD: f64 = std::f64::consts::PI / 30.0;
