//! Inputs outside the model's documented range are refused before any work, with the rule.

use flyby_rotor::parse_polar;
use flyby_rotor::{Rotor, RotorError, RotorTable, TableSpec, limits};

#[test]
fn operating_points_beyond_the_tip_mach_limit_are_refused() {
    let rotor = Rotor::apc_10x4_7();
    // 6000 rpm is well inside; 1e12 rpm is not.
    let ok = rotor
        .solve(5.0, 6000.0 * std::f64::consts::PI / 30.0, 1.225)
        .unwrap();
    assert!(ok.thrust_n > 0.0);
    let e = rotor
        .solve(0.0, 1e12 * std::f64::consts::PI / 30.0, 1.225)
        .unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, RotorError::Invalid { field: "omega", .. }), "{msg}");
    assert!(msg.contains("Mach"), "{msg}");
    // The limit is where the tip's relative speed reaches SOLVE_TIP_MACH_MAX.
    let r = rotor.radius();
    let w_lim = limits::SOLVE_TIP_MACH_MAX * 340.3 / r;
    assert!(rotor.solve(0.0, 0.99 * w_lim, 1.225).is_ok());
    assert!(rotor.solve(0.0, 1.01 * w_lim, 1.225).is_err());
}

#[test]
fn oversized_table_grids_are_refused_before_allocating() {
    let rotor = Rotor::apc_10x4_7();
    let d = TableSpec::for_rotor(&rotor);
    let t = std::time::Instant::now();
    for spec in [
        TableSpec {
            dv_fine: 1e-300,
            ..d.clone()
        },
        TableSpec {
            dv_fine: 1e-4,
            dv_coarse: 1e-4,
            ..d.clone()
        },
        TableSpec {
            omega_cells: 4096,
            dv_fine: 0.0025,
            ..d.clone()
        },
    ] {
        let Err(e) = RotorTable::build(&rotor, &spec) else {
            panic!("{spec:?} was built");
        };
        let msg = e.to_string();
        assert!(
            msg.contains("limit") && (msg.contains("nodes") || msg.contains("rows")),
            "{msg}"
        );
    }
    assert!(t.elapsed().as_secs_f64() < 1.0, "refused before any solve");
    assert!(d.validate().is_ok());
}

#[test]
fn polars_with_a_non_positive_reynolds_number_are_refused() {
    let xfoil = "\n Mach =   0.000     Re =     0.000 e 6     Ncrit =   9.000\n\n  alpha    CL        CD       CDp       CM\n ------ -------- --------- --------- --------\n -4.000  -0.2000   0.01200   0.00500  -0.0500\n  0.000   0.2000   0.01000   0.00400  -0.0500\n  4.000   0.6000   0.01200   0.00500  -0.0500\n  8.000   0.9000   0.01800   0.00900  -0.0500\n 12.000   1.0500   0.03500   0.02000  -0.0500\n";
    let e = parse_polar(xfoil, "zero.txt").unwrap_err().to_string();
    assert!(e.contains("zero.txt:2") && e.contains("Reynolds"), "{e}");
    let ok = xfoil.replace("0.000 e 6", "0.100 e 6");
    if let Err(e) = parse_polar(&ok, "ok.txt") {
        panic!("{e}");
    }
    let ccblade =
        "NACA test\n-5e4\n0.0\n-0.1 -0.4 0.02\n0.0 0.2 0.01\n0.1 0.8 0.02\n0.2 1.1 0.04\n0.3 1.2 0.08\n";
    let e = parse_polar(ccblade, "neg.dat").unwrap_err().to_string();
    assert!(e.contains("neg.dat:2") && e.contains("Reynolds"), "{e}");
}

#[test]
fn a_file_level_parse_error_names_no_line_zero() {
    let e = RotorError::Parse {
        file: "f.txt".into(),
        line: 0,
        field: "rows".into(),
        rule: "no data".into(),
    };
    assert_eq!(e.to_string(), "f.txt: rows: no data");
    let e = RotorError::Parse {
        file: "f.txt".into(),
        line: 3,
        field: "cl".into(),
        rule: "not a number".into(),
    };
    assert_eq!(e.to_string(), "f.txt:3: cl: not a number");
}
