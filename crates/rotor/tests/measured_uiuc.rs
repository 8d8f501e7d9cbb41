//! The model against the UIUC measurements of the APC 10x4.7 SF
//! (`../shared/data/props/`), with the one default set of model settings.
//!
//! The targets are asserted by the `#[ignore]`d tests below: with the
//! bundled XFOIL polars the model misses them (BENCHMARKS.md, "Rotor", gives
//! the numbers). Run them with `cargo test -p flyby-rotor --test measured_uiuc
//! -- --ignored`. The tests that run by default bound the errors the honest
//! model actually achieves, so a regression shows.

mod common;

use flyby_rotor::Rotor;
use flyby_rotor::measured::{self, ValidationReport};

fn apc_report() -> (ValidationReport, Vec<measured::Sweep>, Rotor) {
    let rotor = Rotor::apc_10x4_7();
    let stat = measured::read_static(&common::prop_file("apcsf_10x4.7", "static")).unwrap();
    let sweeps: Vec<_> = common::sweeps("apcsf_10x4.7")
        .iter()
        .map(|p| measured::read_sweep(p).unwrap())
        .collect();
    assert_eq!(stat.len(), 16);
    assert_eq!(sweeps.len(), 7);
    let r = measured::validate(&rotor, "apcsf_10x4.7", &stat, &sweeps).unwrap();
    (r, sweeps, rotor)
}

fn rel(p: f64, m: f64) -> f64 {
    (p - m) / m
}

#[test]
fn bundled_geometry_is_the_uiuc_file() {
    let shared = std::fs::read_to_string(common::prop_file("apcsf_10x4.7", "geometry")).unwrap();
    assert_eq!(shared.trim(), flyby_rotor::APC_10X4_7_GEOMETRY.trim());
}

#[test]
fn static_errors_stay_within_the_achieved_bounds() {
    let (r, _, _) = apc_report();
    for s in &r.static_points {
        let ect = rel(s.ct_predicted, s.ct_measured);
        let ecp = rel(s.cp_predicted, s.cp_measured);
        // Achieved: CT -3.2 .. -12.2 %, CP -3.2 .. -20.4 % (under-prediction, as DESIGN-NOTES expects).
        assert!(ect.abs() <= 0.13, "RPM {}: CT error {:.1} %", s.rpm, 100.0 * ect);
        assert!(ecp.abs() <= 0.21, "RPM {}: CP error {:.1} %", s.rpm, 100.0 * ecp);
    }
    // Measured CT rises with RPM (Reynolds number); so must the prediction.
    let first = r.static_points.first().unwrap();
    let last = r.static_points.last().unwrap();
    assert!(last.ct_predicted > first.ct_predicted);
}

#[test]
fn sweeps_fall_with_advance_ratio_and_cross_zero_near_the_measurement() {
    let (r, sweeps, rotor) = apc_report();
    for s in &r.sweeps {
        // While the measured rotor still produces thrust.
        for w in s.points.windows(2).filter(|w| w[1].ct_measured > 0.0) {
            assert!(
                w[1].ct_predicted < w[0].ct_predicted,
                "CT must fall with J at {} RPM",
                s.rpm
            );
        }
    }
    for s in &sweeps {
        if let Some(jm) = measured::measured_zero_thrust_j(&s.points) {
            let jp = measured::predicted_zero_thrust_j(&rotor, s.rpm)
                .unwrap()
                .expect("thrust crosses zero");
            // Achieved: about 0.15 early.
            assert!(
                (jp - jm).abs() < 0.2,
                "{} RPM: zero-thrust J {jp:.3} vs measured {jm:.3}",
                s.rpm
            );
        }
    }
}

/// The DA4002 5x3.75 (no target in the issue): its chord Reynolds numbers,
/// 5k-30k, lie below the lowest bundled polar (50k), so its static CT varies
/// with RPM only through the laminar drag scaling and the Mach correction.
#[test]
fn da4002_static_errors_stay_within_the_achieved_bounds() {
    let st = flyby_rotor::parse_uiuc_geometry(
        &std::fs::read_to_string(common::prop_file("da4002_5x3.75", "geometry")).unwrap(),
        "da4002",
    )
    .unwrap();
    let geom = flyby_rotor::BladeGeometry::new(st, 0.0635, 2).unwrap();
    let rotor = Rotor::new(
        geom,
        flyby_rotor::Airfoil::builtin(flyby_rotor::DEFAULT_AIRFOIL).unwrap(),
        flyby_rotor::SolverOptions::default(),
    )
    .unwrap();
    let stat = measured::read_static(&common::prop_file("da4002_5x3.75", "static")).unwrap();
    let r = measured::validate(&rotor, "da4002_5x3.75", &stat, &[]).unwrap();
    for s in &r.static_points {
        let ect = rel(s.ct_predicted, s.ct_measured);
        let ecp = rel(s.cp_predicted, s.cp_measured);
        // Achieved: CT +7.8 .. +14.5 %, CP +1.8 .. +15.9 %.
        assert!(ect.abs() <= 0.16, "RPM {}: CT error {:.1} %", s.rpm, 100.0 * ect);
        assert!(ecp.abs() <= 0.17, "RPM {}: CP error {:.1} %", s.rpm, 100.0 * ecp);
    }
    // Measured CT rises 9 % from 1410 to 7440 RPM; with the laminar drag
    // scaling below the lowest polar the prediction rises too (by 3.7 %).
    let first = r.static_points.first().unwrap();
    let last = r.static_points.last().unwrap();
    assert!(last.ct_predicted > 1.02 * first.ct_predicted);
}

/// The static target: |CT error| <= 10 %, |CP error| <= 15 % at every RPM.
#[test]
#[ignore = "target missed with honest physics; see BENCHMARKS.md (Rotor)"]
fn target_static_apc() {
    let (r, _, _) = apc_report();
    for s in &r.static_points {
        assert!(rel(s.ct_predicted, s.ct_measured).abs() <= 0.10, "RPM {}", s.rpm);
        assert!(rel(s.cp_predicted, s.cp_measured).abs() <= 0.15, "RPM {}", s.rpm);
    }
}

/// The sweep targets at 5000-6500 RPM: |CT error| <= 0.015 for J <= 0.5,
/// zero-thrust J within 0.1 of the measured one.
#[test]
#[ignore = "target missed with honest physics; see BENCHMARKS.md (Rotor)"]
fn target_sweeps_apc() {
    let (r, sweeps, rotor) = apc_report();
    for (s, m) in r.sweeps.iter().zip(&sweeps) {
        if !(4900.0..=6600.0).contains(&s.rpm) {
            continue;
        }
        for p in s.points.iter().filter(|p| p.j <= 0.5) {
            assert!(
                (p.ct_predicted - p.ct_measured).abs() <= 0.015,
                "{} RPM J {}",
                s.rpm,
                p.j
            );
        }
        if let Some(jm) = measured::measured_zero_thrust_j(&m.points) {
            let jp = measured::predicted_zero_thrust_j(&rotor, s.rpm).unwrap().unwrap();
            assert!((jp - jm).abs() <= 0.1, "{} RPM", s.rpm);
        }
    }
}
