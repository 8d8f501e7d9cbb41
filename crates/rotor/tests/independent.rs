//! Against a second implementation: an independent Python BEM written from the equations
//! (`crates/rotor/scripts/bem_independent.py`: its own element placement, polar reading and
//! extension, Ning residual, dense root scan with scipy's brentq, outermost root) on the APC
//! 10x4.7 SF with the analytic airfoil and with the bundled E63 polars, hover to windmilling.
//! Its outputs are stored in `tests/data/independent_bem.json`; the script regenerates them.

mod common;

use flyby_rotor::parse_uiuc_geometry;
use flyby_rotor::{Airfoil, AnalyticAirfoil, BladeGeometry, LowReynolds, Rotor, SolverOptions};

#[derive(serde::Deserialize)]
struct Case {
    airfoil: String,
    v: f64,
    rpm: f64,
    thrust_n: f64,
    torque_nm: f64,
}

#[derive(serde::Deserialize)]
struct Reference {
    cases: Vec<Case>,
}

#[test]
fn solve_matches_an_independent_bem_implementation() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/independent_bem.json"
    ))
    .unwrap();
    let reference: Reference = serde_json::from_str(&text).unwrap();
    let geom_path = common::prop_file("apcsf_10x4.7", "geometry");
    let stations =
        parse_uiuc_geometry(&std::fs::read_to_string(&geom_path).unwrap(), "apc geometry").unwrap();
    // The reference has no Mach or low-Re corrections (nearest polar outside the Re range).
    let options = SolverOptions {
        mach_correction: false,
        low_reynolds: LowReynolds::Nearest,
        elements: 40,
        ..SolverOptions::default()
    };
    let rotor = |af: Airfoil| {
        Rotor::new(
            BladeGeometry::new(stations.clone(), 0.127, 2).unwrap(),
            af,
            options,
        )
        .unwrap()
    };
    let analytic = rotor(Airfoil::analytic(&AnalyticAirfoil::default()).unwrap());
    let e63 = rotor(Airfoil::builtin("e63").unwrap());
    assert_eq!(reference.cases.len(), 16);
    for c in &reference.cases {
        let r = match c.airfoil.as_str() {
            "analytic" => &analytic,
            "e63" => &e63,
            other => panic!("unknown airfoil {other}"),
        };
        let p = r.solve(c.v, c.rpm * std::f64::consts::PI / 30.0, 1.225).unwrap();
        let dt = (p.thrust_n - c.thrust_n) / c.thrust_n;
        let dq = (p.torque_nm - c.torque_nm) / c.torque_nm;
        // The analytic section is tabulated on flyby's 0.25 deg grid (<= 0.02 % in torque).
        assert!(
            dt.abs() < 5e-4 && dq.abs() < 5e-4,
            "{} V {} rpm {}: T {} vs {} ({:+.4} %), Q {} vs {} ({:+.4} %)",
            c.airfoil,
            c.v,
            c.rpm,
            p.thrust_n,
            c.thrust_n,
            100.0 * dt,
            p.torque_nm,
            c.torque_nm,
            100.0 * dq
        );
    }
}
