//! Parsers and bad input: every error names the file, the line and the rule.

mod common;

use flyby_rotor::measured::{parse_static, parse_sweep, read_sweep, rpm_from_file_name};
use flyby_rotor::parse_polar;
use flyby_rotor::parse_uiuc_geometry;
use flyby_rotor::{Airfoil, BladeGeometry, Extension, Polar, Rotor, SolverOptions};

fn err(s: Result<impl std::fmt::Debug, flyby_rotor::RotorError>) -> String {
    s.unwrap_err().to_string()
}

#[test]
fn geometry_errors_name_file_line_and_rule() {
    let e = err(parse_uiuc_geometry(
        "r/R c/R beta\n0.15 0.1 20\n0.2 x 21\n",
        "g.txt",
    ));
    assert!(
        e.starts_with("g.txt:3:") && e.contains("'x' is not a finite number"),
        "{e}"
    );
    let e = err(parse_uiuc_geometry(
        "r/R c/R beta\n0.15 0.1 20\n0.15 0.1 21\n",
        "g.txt",
    ));
    assert!(e.starts_with("g.txt:3:") && e.contains("must increase"), "{e}");
    let e = err(parse_uiuc_geometry(
        "r/R c/R beta\n0.15 0.1 20\n0.2 -0.1 21\n",
        "g.txt",
    ));
    assert!(e.starts_with("g.txt:3:") && e.contains("negative"), "{e}");
    let e = err(parse_uiuc_geometry(
        "r/R c/R beta\n0.15 0.1 20\n0.2 0.1\n",
        "g.txt",
    ));
    assert!(e.starts_with("g.txt:3:") && e.contains("columns"), "{e}");
    let e = err(parse_uiuc_geometry("0.15 abc 20\n0.2 0.1 21\n", "g.txt"));
    assert!(e.starts_with("g.txt:1:"), "{e}");
    let e = err(parse_uiuc_geometry("r/R c/R beta\n", "g.txt"));
    assert!(e.contains("g.txt") && e.contains("no numeric rows"), "{e}");
    let e = err(BladeGeometry::from_uiuc_file(
        std::path::Path::new("/no/such/geom.txt"),
        0.1,
        2,
    ));
    assert!(e.contains("/no/such/geom.txt"), "{e}");
    let st = parse_uiuc_geometry(flyby_rotor::APC_10X4_7_GEOMETRY, "g").unwrap();
    assert!(BladeGeometry::new(st.clone(), 0.127, 0).is_err());
    assert_eq!(st.len(), 18);
}

#[test]
fn uiuc_measurements_parse_and_reject_bad_rows() {
    for p in common::sweeps("apcsf_10x4.7")
        .iter()
        .chain(&common::sweeps("da4002"))
    {
        let s = read_sweep(p).unwrap();
        assert!(s.points.len() >= 9 && s.rpm > 3000.0, "{}", p.display());
    }
    assert_eq!(
        rpm_from_file_name(std::path::Path::new("apcsf_10x4.7_kt0836_4014.txt")),
        Some(4014.0)
    );
    let e = err(parse_static("RPM CT CP\n2000 0.1 0.04\n1900 0.1 0.04\n", "s.txt"));
    assert!(e.starts_with("s.txt:3:") && e.contains("RPM"), "{e}");
    let e = err(parse_sweep(
        "J CT CP eta\n0.1 0.1 0.04 0.3\n0.2 nan? 0.04 0.3\n",
        "w.txt",
        5000.0,
    ));
    assert!(e.starts_with("w.txt:3:"), "{e}");
}

#[test]
fn xfoil_and_ccblade_polars_parse() {
    let xf = Polar::from_file(&common::data(
        "airfoils/naca4412__xfoil-polar-Ncrit9__Re100000__alpha_CL_CD_CDp_CM__xf-naca4412-il-100000.txt",
    ))
    .unwrap();
    assert_eq!(xf.reynolds, Some(100_000.0));
    assert_eq!(xf.alpha_deg.len(), 107);
    let cc = Polar::from_file(&common::data(
        "airfoils/naca4412__ccblade-jl-tutorial-polar-Re50000-with-rotation-viterna-extrapolated__alpha-rad_CL_CD__naca4412.dat",
    ))
    .unwrap();
    assert_eq!(cc.reynolds, Some(50_000.0));
    let (lo, hi) = cc.alpha_range();
    assert!((lo + 180.0).abs() < 1e-9 && (hi - 180.0).abs() < 1e-9);
    let py = Polar::from_file(&common::data(
        "airfoils/CLARKY__pybemt-xfoil-polar-Re500000__CLARKY.dat",
    ))
    .unwrap();
    assert_eq!(py.reynolds, Some(500_000.0));
    // A CCBlade polar already covering +-180 deg builds without extension.
    let af = Airfoil::from_polars("cc", &[cc], Extension::None).unwrap();
    let (l, d) = af.eval(0.05, 5e4);
    assert!(l.is_finite() && d > 0.0);
}

#[test]
fn polar_errors_name_file_line_and_rule() {
    let head = "alpha CL CD\n";
    let e = err(parse_polar(
        &format!("{head}0 0.4 0.02\n1 0.5 0.02\n0.5 0.6 0.02\n2 .7 .02\n3 .8 .02\n"),
        "p.txt",
    ));
    assert!(e.starts_with("p.txt:4:") && e.contains("increase"), "{e}");
    let e = err(parse_polar(&format!("{head}0 0.4 0.02\n1 0.5 -0.02\n"), "p.txt"));
    assert!(e.starts_with("p.txt:3:") && e.contains("cd"), "{e}");
    let e = err(parse_polar(&format!("{head}0 0.4 0.02\n1 0.5 zz\n"), "p.txt"));
    assert!(e.starts_with("p.txt:3:") && e.contains("zz"), "{e}");
    // A polar too narrow to extend past stall.
    let narrow = parse_polar(
        &format!("{head}-1 0.3 0.02\n0 0.4 0.02\n1 0.5 0.02\n2 .6 .02\n3 .7 .02\n"),
        "n.txt",
    )
    .unwrap();
    let e = err(Airfoil::from_polars(
        "n",
        std::slice::from_ref(&narrow),
        Extension::Viterna,
    ));
    assert!(e.contains("n.txt") && e.contains("-2..+6"), "{e}");
    // Without extension, a solve that needs other angles is an error, not a clamp.
    let af = Airfoil::from_polars("n", &[narrow], Extension::None).unwrap();
    let st = parse_uiuc_geometry(flyby_rotor::APC_10X4_7_GEOMETRY, "g").unwrap();
    let rotor = Rotor::new(
        BladeGeometry::new(st, 0.127, 2).unwrap(),
        af,
        SolverOptions::default(),
    )
    .unwrap();
    let e = err(rotor.solve(0.0, 600.0, 1.225));
    assert!(
        e.contains("polar covers alpha") && e.contains("needs alpha"),
        "{e}"
    );
    // Several polars must state their Reynolds numbers.
    let p = |re: &str| {
        parse_polar(
            &format!("{re}\n{head}-4 0 .02\n0 .4 .02\n4 .8 .02\n8 1.1 .03\n12 1.2 .06\n"),
            "r.txt",
        )
    };
    let a = p("Reynolds number 50000").unwrap();
    let b = p("no number here").unwrap();
    assert!(Airfoil::from_polars("x", &[a.clone(), b], Extension::Viterna).is_err());
    assert!(Airfoil::from_polars("x", &[a.clone(), a], Extension::Viterna).is_err());
}

#[test]
fn extension_is_continuous_and_covers_180_degrees() {
    for name in ["e63", "naca4412", "clarky"] {
        let af = Airfoil::builtin(name).unwrap();
        let mut prev: Option<(f64, f64)> = None;
        for i in -720..=720 {
            let a = (i as f64 * 0.25).to_radians();
            let (l, d) = af.eval(a, 1e5);
            assert!(l.is_finite() && d > 0.0 && l.abs() < 2.5 && d < 2.0, "{name} {i}");
            if let Some((pl, pd)) = prev {
                // No jumps larger than the data's own (XFOIL stall drops are <= 0.45).
                assert!(
                    (l - pl).abs() < 0.5 && (d - pd).abs() < 0.12,
                    "{name} at {} deg",
                    i as f64 * 0.25
                );
            }
            prev = Some((l, d));
        }
        // Flat plate at 90 deg: no lift, drag = cd_max.
        let (l, d) = af.eval(std::f64::consts::FRAC_PI_2, 1e5);
        assert!(l.abs() < 1e-9 && (d - flyby_rotor::CD_MAX).abs() < 1e-9);
    }
    // Interpolation in Re lies between the two polars.
    let af = Airfoil::builtin("naca4412").unwrap();
    let a = 2f64.to_radians();
    let (l50, _) = af.eval(a, 5e4);
    let (l100, _) = af.eval(a, 1e5);
    let (l70, _) = af.eval(a, 7e4);
    assert!((l70 - l50) * (l100 - l70) >= 0.0);
}
