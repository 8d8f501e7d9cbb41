//! Issue 12 end to end for `flyby sim`, `flyby bench sim`, `flyby evo bench` and `flyby rotor`:
//! negative numbers after a flag are values whose error names the flag and its rule, NaN and
//! infinity are refused, sizes are checked before work starts (no abort, no hang), a rollout
//! outside the model's range fails without writing its output.

mod common;

use common::flyby_anywhere as flyby;

fn fails_with(args: &[&str], needles: &[&str]) {
    common::fails_with(common::scratch(), args, needles);
}

#[test]
fn rollout_outside_the_model_range_fails_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("a.csv");
    std::fs::write(&actions, "T,tx,ty,tz\n0.5,0,0,0\n0.5,0,0,0\n").unwrap();
    let out = dir.path().join("out.csv");
    let run = |init: &str| {
        flyby(&[
            "sim",
            "rollout",
            "--vehicle",
            "default",
            "--model",
            "ideal",
            "--init",
            init,
            "--actions",
            actions.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    for (init, needle) in [
        ("0,0,3,0,0,0,1e20,0,0,0,0,0", "phi"),
        ("0,0,3,0,0,0,0,0,-1e20,0,0,0", "psi"),
        ("0,0,3,1e30,0,0,0,0,0,0,0,0", "vx"),
        ("0,0,3,0,0,0,0,0,0,0,0,1e6", "`r`"),
        ("0,0,3,0,0,0,0,0,0,0,0,NaN", "`r`"),
    ] {
        let o = run(init);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains("--init") && err.contains(needle),
            "{init}: {err}"
        );
        assert!(!out.exists(), "{init}: an output file was written");
    }
    let o = run("0,0,3,0,0,0,0.1,0,0,0,0,0");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 4);
    // an action row with a NaN says which value is wrong
    std::fs::write(&actions, "0.5,0,0,0\n0.5,NaN,0,0\n").unwrap();
    let o = run("0,0,3,0,0,0,0,0,0,0,0,0");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("a.csv:2:") && err.contains("tx = `NaN` is not a finite number"),
        "{err}"
    );
    // the OS error is printed once
    let o = flyby(&[
        "sim",
        "rollout",
        "--vehicle",
        "default",
        "--init",
        "0,0,3,0,0,0,0,0,0,0,0,0",
        "--actions",
        dir.path().join("missing.csv").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}

#[test]
fn bench_sim_budgets_are_checked_first() {
    fails_with(
        &["bench", "sim", "--seconds", "nan"],
        &["--seconds", "finite number > 0"],
    );
    fails_with(
        &["bench", "sim", "--seconds", "inf"],
        &["--seconds", "finite number > 0"],
    );
    fails_with(
        &["bench", "sim", "--seconds", "1e9", "--envs", "8"],
        &["--seconds", "3600"],
    );
    fails_with(
        &["bench", "sim", "--envs", "-4"],
        &["--envs", "must be a positive integer"],
    );
    fails_with(
        &["bench", "sim", "--envs", "10000000000"],
        &["--envs", "1048576", "GB"],
    );
    fails_with(
        &["bench", "sim", "--threads", "0"],
        &["--threads", "positive integer"],
    );
}

#[test]
fn evo_bench_sizes_and_seeds_are_checked_first() {
    let zdt = [
        "evo",
        "bench",
        "--problem",
        "zdt1",
        "--generations",
        "2",
        "--pop",
        "4",
    ];
    let with =
        |extra: &[&'static str]| -> Vec<&str> { zdt.iter().copied().chain(extra.iter().copied()).collect() };
    fails_with(
        &with(&["--first-seed", "18446744073709551615", "--seeds", "2"]),
        &["--first-seed", "exceed"],
    );
    fails_with(&with(&["--seeds", "0"]), &["--seeds", "1..=10000"]);
    fails_with(
        &with(&["--front-points", "0"]),
        &["--front-points", "2..=1000000"],
    );
    fails_with(&with(&["--seed-typo"]), &["--seed-typo"]);
    fails_with(&with(&["--first-seed", "-1"]), &["--first-seed", "integer >= 0"]);
    fails_with(
        &["evo", "bench", "--problem", "zdt1", "--pop", "100000000000"],
        &["--pop", "2..=100000"],
    );
    fails_with(
        &[
            "evo",
            "bench",
            "--problem",
            "zdt1",
            "--pop",
            "100000",
            "--generations",
            "1000000",
        ],
        &["evaluations", "limit"],
    );
    // the last seed may be u64::MAX itself
    let out = flyby(&with(&[
        "--first-seed",
        "18446744073709551615",
        "--seeds",
        "1",
        "--json",
    ]));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn rotor_flags_take_negative_numbers_and_refuse_non_finite_ones() {
    fails_with(
        &["rotor", "solve", "--rpm", "-5000"],
        &["--rpm", "finite number >= 0"],
    );
    fails_with(
        &["rotor", "solve", "--rpm", "nan"],
        &["--rpm", "finite number >= 0"],
    );
    fails_with(&["rotor", "solve", "--omega", "inf"], &["--omega"]);
    fails_with(
        &["rotor", "solve", "--rpm", "5000", "--rho", "-1"],
        &["--rho", "> 0"],
    );
    fails_with(
        &["rotor", "solve", "--rpm", "5000", "--v", "nan"],
        &["--v", "finite"],
    );
    fails_with(
        &["rotor", "solve", "--rpm", "5000", "--elements", "0"],
        &["--elements"],
    );
    fails_with(
        &["rotor", "table", "--check", "--check-v-min", "nan"],
        &["--check-v-min", "finite"],
    );
    fails_with(&["rotor", "table", "--seed", "-1"], &["--seed", "integer >= 0"]);
    fails_with(&["rotor", "table", "--dv-fine", "1e-300"], &["nodes", "limit"]);
    fails_with(
        &["rotor", "table", "--omega-cells", "4096", "--dv-fine", "0.0025"],
        &["nodes", "limit"],
    );
    // An operating point outside the model: refused, not reported as 2.6e17 N.
    fails_with(&["rotor", "solve", "--rpm", "1e12"], &["omega", "Mach"]);
    fails_with(&["rotor", "table", "--dv-coarse", "0"], &["--dv-coarse", "> 0"]);
    fails_with(&["rotor", "table", "--omega-cells", "-3"], &["--omega-cells"]);
}
