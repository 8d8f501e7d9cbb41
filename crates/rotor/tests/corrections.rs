//! The optional section-data corrections against their defining formulas:
//! laminar drag scaling below the lowest polar, the attached lift line, the
//! rotational augmentation (zero where the section is attached) and the
//! Prandtl-Glauert factor.

use flyby_rotor::limits::SPEED_OF_SOUND;
use flyby_rotor::parse_uiuc_geometry;
use flyby_rotor::{
    APC_10X4_7_GEOMETRY, Airfoil, AnalyticAirfoil, BladeGeometry, LowReynolds, RotationalAugmentation, Rotor,
    SolverOptions,
};

fn apc(af: Airfoil, opt: SolverOptions) -> Rotor {
    let st = parse_uiuc_geometry(APC_10X4_7_GEOMETRY, "apc").unwrap();
    Rotor::new(BladeGeometry::new(st, 0.127, 2).unwrap(), af, opt).unwrap()
}

#[test]
fn laminar_drag_scales_as_re_to_the_minus_half_below_the_lowest_polar() {
    let af = Airfoil::builtin("e63").unwrap();
    let a = 4f64.to_radians();
    let (cl50, cd50) = af.eval(a, 5e4);
    for (re, ratio) in [
        (2.5e4, 2f64.sqrt()),
        (1.25e4, 2.0),
        (1e4, 5f64.sqrt()),
        (2e3, 5f64.sqrt()),
    ] {
        let (cl, cd, _, _) = af.eval_with(a, re, LowReynolds::LaminarDrag);
        assert_eq!(cl, cl50, "lift is not scaled");
        assert!((cd / cd50 - ratio).abs() < 1e-12, "Re {re}: {}", cd / cd50);
        let (_, cd_n, _, _) = af.eval_with(a, re, LowReynolds::Nearest);
        assert_eq!(cd_n, cd50);
    }
    // Inside the polars' range both modes are the ln-Re interpolation.
    let (_, cd1, _, _) = af.eval_with(a, 7e4, LowReynolds::LaminarDrag);
    assert_eq!(cd1, af.eval(a, 7e4).1);
    // The analytic airfoil has no Reynolds number: nothing to scale.
    let an = Airfoil::analytic(&AnalyticAirfoil::default()).unwrap();
    assert_eq!(
        an.eval_with(a, 1e3, LowReynolds::LaminarDrag).1,
        an.eval(a, 1e3).1
    );
}

#[test]
fn attached_lift_line_of_the_analytic_airfoil_is_its_definition() {
    let p = AnalyticAirfoil::default();
    let (a0, m) = Airfoil::analytic(&p).unwrap().linear_lift(1e5);
    assert!((a0 - p.alpha0_deg.to_radians()).abs() < 1e-9, "{a0}");
    assert!((m - p.cl_alpha).abs() < 1e-9, "{m}");
    // XFOIL E63: cambered, zero lift at a negative angle where the polar's cl = 0.
    let e63 = Airfoil::builtin("e63").unwrap();
    let (a0, m) = e63.linear_lift(1e5);
    assert!(a0 < 0.0 && m > 0.0, "{} deg, {m}", a0.to_degrees());
    assert!(e63.eval(a0, 1e5).0.abs() < 1e-9);
}

#[test]
fn rotational_augmentation_acts_only_past_the_linear_range() {
    let af = || Airfoil::analytic(&AnalyticAirfoil::default()).unwrap();
    let stall_deg = AnalyticAirfoil::default().alpha0_deg
        + (AnalyticAirfoil::default().cl_max / AnalyticAirfoil::default().cl_alpha).to_degrees();
    let off = SolverOptions {
        mach_correction: false,
        ..SolverOptions::default()
    };
    let omega = 6000.0 * std::f64::consts::PI / 30.0;
    for aug in [RotationalAugmentation::Snel, RotationalAugmentation::DuSelig] {
        let on = SolverOptions {
            augmentation: aug,
            ..off
        };
        // Cruise (J ~ 0.4): every element attached, so nothing changes.
        let v = 0.4 * 100.0 * 0.254;
        let (p0, l0) = apc(af(), off).solve_with_elements(v, omega, 1.225).unwrap();
        assert!(l0.iter().all(|e| e.alpha_deg < stall_deg && e.alpha_deg > -10.0));
        let p1 = apc(af(), on).solve(v, omega, 1.225).unwrap();
        assert!((p1.thrust_n / p0.thrust_n - 1.0).abs() < 1e-9, "{aug:?}");
        // Static: the stalled inboard elements gain lift, never above the line.
        let (_, l0) = apc(af(), off).solve_with_elements(0.0, omega, 1.225).unwrap();
        let (s1, l1) = apc(af(), on).solve_with_elements(0.0, omega, 1.225).unwrap();
        let stalled = l0.iter().filter(|e| e.alpha_deg > stall_deg + 1.0).count();
        assert!(stalled > 0, "static APC has stalled inboard sections");
        assert!(s1.thrust_n > apc(af(), off).solve(0.0, omega, 1.225).unwrap().thrust_n);
        for e in &l1 {
            let line = AnalyticAirfoil::default().cl_alpha
                * (e.alpha_deg - AnalyticAirfoil::default().alpha0_deg).to_radians();
            assert!(e.cl <= line.max(e.cl.min(1.2)) + 1e-9, "{aug:?} r {}", e.r_m);
        }
    }
}

#[test]
fn prandtl_glauert_scales_attached_lift_by_the_local_mach_number() {
    let p = AnalyticAirfoil::default();
    let rotor = apc(Airfoil::analytic(&p).unwrap(), SolverOptions::default());
    assert!(rotor.options().mach_correction, "on by default");
    let omega = 0.6 * SPEED_OF_SOUND / 0.127;
    let (_, loads) = rotor.solve_with_elements(0.0, omega, 1.225).unwrap();
    let mut checked = 0;
    for e in loads.iter().filter(|e| e.alpha_deg > -3.0 && e.alpha_deg < 6.0) {
        let m = omega * e.r_m / SPEED_OF_SOUND;
        let cl2d = p.cl_alpha * (e.alpha_deg - p.alpha0_deg).to_radians();
        assert!((e.cl - cl2d / (1.0 - m * m).sqrt()).abs() < 1e-9, "r {}", e.r_m);
        checked += 1;
    }
    assert!(checked > 10);
}
