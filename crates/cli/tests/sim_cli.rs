//! `flyby vehicle show --json` and `flyby sim rollout` end to end, checked against the file's
//! own numbers and the semi-implicit Euler free-fall closed form.

mod common;

use common::flyby_cmd as flyby;

fn vehicles() -> String {
    format!("{}/../../configs/vehicles", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn vehicle_show_json_reports_consistent_derived_quantities() {
    let out = flyby()
        .args([
            "vehicle",
            "show",
            &format!("{}/quad450.toml", vehicles()),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    let f = |k: &str| j[k].as_f64().unwrap_or_else(|| panic!("missing number {k}: {j}"));
    let m = f("mass_kg");
    assert!((1.2..=1.5).contains(&m), "450-class mass {m}");
    assert_eq!(j["layout"], "x");
    assert_eq!(f("arm_length_m"), 0.225);
    assert!((f("rotor_radius_m") - 0.127).abs() < 1e-9);
    let t_max = f("max_thrust_per_rotor_n");
    assert!((f("thrust_to_weight") - 4.0 * t_max / (m * 9.81)).abs() < 1e-9);
    assert!((f("hover_thrust_per_rotor_n") - m * 9.81 / 4.0).abs() < 1e-3);
    let w = f("hover_omega_rad_s");
    assert!(w > 0.0 && w < f("motor_max_speed_rad_s"));
    assert!((f("hover_rpm") - w * 60.0 / std::f64::consts::TAU).abs() < 1e-6);
    // the electrical model: loaded top speed, hover power and endurance
    assert_eq!(f("loaded_max_speed_rad_s"), f("motor_max_speed_rad_s"));
    let p_el = f("hover_electrical_power_w");
    assert!(p_el > f("hover_power_w"), "electrical {p_el} W above shaft power");
    // endurance = usable energy (3000 mAh x 3 x 3.7 V x 0.8) / power
    let e = 3.0 * 3.0 * 3.7 * 3600.0 * 0.8;
    assert!((f("hover_endurance_min") - e / p_el / 60.0).abs() < 1e-9, "{j}");
    assert_eq!(j["battery"]["name"], "3s-3000");
    assert!(f("hover_power_w") > 0.0 && f("torque_to_thrust_m") > 0.0);
    let i = j["inertia_kg_m2"].as_array().unwrap();
    assert_eq!(i.len(), 3);
    assert!(i[2].as_f64().unwrap() > i[0].as_f64().unwrap());
    // the bundled Crazyflie preset by name
    let out = flyby()
        .args(["vehicle", "show", "crazyflie", "--json"])
        .output()
        .unwrap();
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(j["mass_kg"].as_f64().unwrap() < 0.05);
    // a fixed-speed (legacy) motor has no electrical figures
    assert!(
        j["hover_electrical_power_w"].is_null() && j["hover_endurance_min"].is_null(),
        "{j}"
    );
    assert!(j["loaded_max_speed_rad_s"].as_f64().unwrap() > 0.0);
}

#[test]
fn vehicle_show_rejects_a_bad_file_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(format!("{}/quad450.toml", vehicles())).unwrap();
    let bad = dir.path().join("bad.toml");
    assert!(text.contains("payload_kg = 0.15"));
    std::fs::write(&bad, text.replace("payload_kg = 0.15", "payload_kg = -1.0")).unwrap();
    let out = flyby()
        .args(["vehicle", "show", bad.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("mass.payload_kg") && err.contains(">= 0"), "{err}");
    // an unknown preset lists the known ones
    let out = flyby().args(["vehicle", "show", "quad999"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("quad999") && err.contains("quad450") && err.contains("crazyflie"),
        "{err}"
    );
}

#[test]
fn rollout_writes_the_state_per_step_and_matches_free_fall() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("a.csv");
    let n = 50;
    let mut csv = String::from("T,tx,ty,tz\n");
    for _ in 0..n {
        csv.push_str("0,0,0,0\n");
    }
    std::fs::write(&actions, csv).unwrap();
    let states = dir.path().join("s.csv");
    let out = flyby()
        .args(["sim", "rollout", "--vehicle", "default", "--model", "ideal"])
        .args(["--init", "1,-2,20,0.5,0,3,0,0,0,0,0,0"])
        .args([
            "--actions",
            actions.to_str().unwrap(),
            "--out",
            states.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&states).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "x,y,z,vx,vy,vz,phi,theta,psi,p,q,r");
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), n + 1, "initial state plus one row per action");
    assert_eq!(
        rows[0],
        vec![1.0, -2.0, 20.0, 0.5, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    );
    let (g, dt) = (9.81, 0.02);
    for (k, r) in rows.iter().enumerate() {
        let kf = k as f64;
        let z = 20.0 + 3.0 * kf * dt - g * dt * dt * kf * (kf + 1.0) / 2.0;
        assert!((r[2] - z).abs() < 1e-4, "row {k}: z {} vs {z}", r[2]);
        assert!((r[5] - (3.0 - kf * g * dt)).abs() < 1e-4);
        assert!((r[0] - (1.0 + 0.5 * kf * dt)).abs() < 1e-5);
    }

    // the per-rotor model at hover throttle, from hover: stays put, every value finite
    let out = flyby()
        .args(["vehicle", "show", "default", "--json"])
        .output()
        .unwrap();
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let throttle =
        j["hover_thrust_per_rotor_n"].as_f64().unwrap() / j["max_thrust_per_rotor_n"].as_f64().unwrap();
    std::fs::write(&actions, format!("{throttle},0,0,0\n").repeat(100)).unwrap();
    let out = flyby()
        .args([
            "sim",
            "rollout",
            "--vehicle",
            "default",
            "--init",
            "0,0,3,0,0,0,0,0,0,0,0,0",
        ])
        .args([
            "--actions",
            actions.to_str().unwrap(),
            "--out",
            states.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&states).unwrap();
    let last: Vec<f64> = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    assert!(
        (last[2] - 3.0).abs() < 0.01 && last.iter().all(|x| x.is_finite()),
        "{last:?}"
    );
}

#[test]
fn rollout_rejects_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("a.csv");
    std::fs::write(&actions, "0.5,0,0\n").unwrap();
    let out_csv = dir.path().join("s.csv");
    let run = |init: &str| {
        flyby()
            .args(["sim", "rollout", "--vehicle", "default", "--init", init])
            .args([
                "--actions",
                actions.to_str().unwrap(),
                "--out",
                out_csv.to_str().unwrap(),
            ])
            .output()
            .unwrap()
    };
    let out = run("0,0,3,0,0,0,0,0,0,0,0,0");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("a.csv:1"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(&actions, "0.5,0,0,0\n").unwrap();
    let out = run("0,0,3");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("12 comma-separated"));
}

/// A vehicle that breaks a limit (the 450 quad on 4S: its motors would draw about 20 A at full
/// throttle, over their 15 A) is still shown, the broken limit marked, with exit status 3 and
/// the file named once in the error.
#[test]
fn vehicle_show_marks_a_broken_limit_and_exits_3() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(format!("{}/quad450.toml", vehicles())).unwrap();
    assert!(text.contains("catalogue = \"3s-3000\""));
    let hot = dir.path().join("hot.toml");
    std::fs::write(
        &hot,
        text.replace("catalogue = \"3s-3000\"", "catalogue = \"4s-3000\""),
    )
    .unwrap();
    let path = hot.to_str().unwrap();

    let out = flyby().args(["vehicle", "show", path]).output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let shown = String::from_utf8_lossy(&out.stdout);
    assert!(
        shown.contains("mass") && shown.contains("thrust-to-weight"),
        "{shown}"
    );
    let marked: Vec<&str> = shown.lines().filter(|l| l.contains("BREAKS")).collect();
    assert_eq!(marked.len(), 1, "{shown}");
    assert!(
        marked[0].contains("motor_current") && marked[0].contains("full throttle"),
        "{shown}"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches(path).count(), 1, "the path once: {err}");
    assert!(err.contains("motor_current"), "{err}");

    let out = flyby()
        .args(["vehicle", "show", path, "--json"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    assert!(j["mass_kg"].as_f64().unwrap() > 1.0, "{j}");
    let v = j["violations"].as_array().unwrap();
    assert_eq!(v.len(), 1, "{j}");
    assert_eq!(v[0]["limit"], "motor_current");
    assert_eq!(v[0]["kind"], "max");
    let (value, bound) = (v[0]["value"].as_f64().unwrap(), v[0]["bound"].as_f64().unwrap());
    assert_eq!(bound, 15.0, "{j}");
    assert!(value > bound, "{j}");
    assert_eq!(j["full_throttle_current_a"].as_f64().unwrap(), value);
    assert!(j["margins"]["motor_current"].as_f64().unwrap() > 0.0, "{j}");

    // A vehicle within its limits lists none, and exits 0.
    let out = flyby()
        .args(["vehicle", "show", "default", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(j["violations"], serde_json::json!([]));
}
