//! Runs the built `flyby evo bench` command: JSON shape, values that make sense against the
//! problem's known front, the plot, and bad input.

mod common;

use common::flyby_cmd as flyby;

#[test]
fn bench_json_has_the_issue_shape() {
    let out = flyby()
        .args([
            "evo",
            "bench",
            "--problem",
            "zdt1",
            "--pop",
            "40",
            "--generations",
            "60",
            "--seeds",
            "3",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
    keys.sort();
    assert_eq!(keys, ["problem", "ref", "runs"]);
    assert_eq!(v["problem"], "zdt1");
    assert_eq!(v["ref"], serde_json::json!([1.1, 1.1]));
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    for (i, r) in runs.iter().enumerate() {
        let mut keys: Vec<&str> = r.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(keys, ["cpu_s", "hv", "igd", "seed"]);
        assert_eq!(r["seed"].as_u64(), Some(i as u64));
        let (hv, igd, cpu) = (
            r["hv"].as_f64().unwrap(),
            r["igd"].as_f64().unwrap(),
            r["cpu_s"].as_f64().unwrap(),
        );
        // ZDT1's true front has HV 0.87667 with this reference; a short run gets part of the way.
        assert!(hv > 0.3 && hv < 0.87667, "hv {hv}");
        assert!(igd > 0.0 && igd < 0.5, "igd {igd}");
        assert!(cpu > 0.0 && cpu < 60.0, "cpu {cpu}");
    }
    // Same seeds, same results.
    let again = flyby()
        .args([
            "evo",
            "bench",
            "--problem",
            "zdt1",
            "--pop",
            "40",
            "--generations",
            "60",
            "--seeds",
            "3",
            "--json",
        ])
        .output()
        .unwrap();
    let w: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    for i in 0..3 {
        assert_eq!(v["runs"][i]["hv"], w["runs"][i]["hv"]);
    }
}

#[test]
fn bench_table_and_plot_for_a_three_objective_problem() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("dtlz2.svg");
    let out = flyby()
        .args([
            "evo",
            "bench",
            "--problem",
            "dtlz2",
            "--pop",
            "24",
            "--generations",
            "10",
            "--seeds",
            "2",
            "--plot",
        ])
        .arg(&plot)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("median") && text.contains("[1.1, 1.1, 1.1]"),
        "{text}"
    );
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.contains("<svg") && svg.contains("hypervolume by generation"));
}

#[test]
fn bench_rejects_bad_input() {
    let out = flyby()
        .args(["evo", "bench", "--problem", "nope"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown problem") && err.contains("zdt1"), "{err}");
    let out = flyby()
        .args(["evo", "bench", "--problem", "zdt1", "--pop", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--pop") && err.contains("2..=100000"), "{err}");
}
