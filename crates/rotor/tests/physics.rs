//! Physics checks against independent references: momentum theory (figure of
//! merit below 1), convergence over the whole operating envelope, limits.

mod common;

use flyby_rotor::{Airfoil, AnalyticAirfoil, BladeGeometry, ParametricBlade, Rotor, SolverOptions};

const RHO: f64 = 1.225;

fn figure_of_merit(rotor: &Rotor, omega: f64) -> f64 {
    let p = rotor.solve(0.0, omega, RHO).unwrap();
    assert!(p.thrust_n > 0.0 && p.power_w > 0.0, "{p:?}");
    p.thrust_n.powf(1.5) / (p.power_w * (2.0 * RHO * rotor.disk_area()).sqrt())
}

#[test]
fn static_figure_of_merit_below_one_for_every_blade_and_speed() {
    for blades in 2..=4 {
        for (chord_scale, pitch) in [(0.6, -5.0), (1.0, 0.0), (1.5, 6.0)] {
            for radius in [0.06, 0.127, 0.2] {
                let rotor = Rotor::parametric(&ParametricBlade {
                    radius_m: radius,
                    chord_scale,
                    pitch_delta_deg: pitch,
                    blades,
                })
                .unwrap();
                for frac in [0.1, 0.3, 0.6, 1.0] {
                    let fm = figure_of_merit(&rotor, frac * rotor.omega_max());
                    assert!(
                        fm > 0.2 && fm < 1.0,
                        "FM {fm} for B={blades} c={chord_scale} R={radius} {frac}"
                    );
                }
            }
        }
    }
}

#[test]
fn no_nan_and_no_failure_over_the_envelope() {
    for rotor in [
        Rotor::apc_10x4_7(),
        Rotor::parametric(&ParametricBlade {
            radius_m: 0.09,
            chord_scale: 1.6,
            pitch_delta_deg: 8.0,
            blades: 4,
        })
        .unwrap(),
    ] {
        let wmax = rotor.omega_max();
        for i in 0..=40 {
            let v = -10.0 + i as f64;
            for k in 0..=20 {
                let w = wmax * k as f64 / 20.0;
                let p = rotor
                    .solve(v, w, RHO)
                    .unwrap_or_else(|e| panic!("V {v} omega {w}: {e}"));
                for x in [p.thrust_n, p.torque_nm, p.power_w, p.ct, p.cp, p.efficiency, p.j] {
                    assert!(x.is_finite(), "V {v} omega {w}: {p:?}");
                }
            }
        }
    }
}

#[test]
fn zero_inflow_is_exact_and_continuous() {
    let rotor = Rotor::apc_10x4_7();
    let w = 600.0;
    let p0 = rotor.solve(0.0, w, RHO).unwrap();
    for dv in [1e-4, -1e-4] {
        let p = rotor.solve(dv, w, RHO).unwrap();
        assert!(
            (p.thrust_n - p0.thrust_n).abs() < 1e-3 * p0.thrust_n,
            "{dv}: {} vs {}",
            p.thrust_n,
            p0.thrust_n
        );
    }
    // Still air and a still rotor: no load.
    let p = rotor.solve(0.0, 0.0, RHO).unwrap();
    assert_eq!((p.thrust_n, p.torque_nm), (0.0, 0.0));
}

#[test]
fn thrust_scales_with_omega_squared_and_density() {
    // At V = 0, CT varies only through the Reynolds number: T(2w)/T(w) near 4.
    let rotor = Rotor::apc_10x4_7();
    let a = rotor.solve(0.0, 400.0, RHO).unwrap();
    let b = rotor.solve(0.0, 800.0, RHO).unwrap();
    let ratio = b.thrust_n / a.thrust_n;
    assert!(ratio > 3.8 && ratio < 4.4, "{ratio}");
    // Momentum: induced power alone T^1.5/sqrt(2 rho A) is a lower bound of shaft power.
    let ideal = b.thrust_n.powf(1.5) / (2.0 * RHO * rotor.disk_area()).sqrt();
    assert!(b.power_w > ideal);
}

#[test]
fn parametric_blade_changes_act_in_the_physical_direction() {
    let base = Rotor::apc_10x4_7();
    let w = 700.0;
    let t = |r: &Rotor| r.solve(0.0, w, RHO).unwrap().thrust_n;
    let t0 = t(&base);
    let more_pitch = Rotor::parametric(&ParametricBlade {
        pitch_delta_deg: 4.0,
        ..ParametricBlade::default()
    })
    .unwrap();
    let wider = Rotor::parametric(&ParametricBlade {
        chord_scale: 1.3,
        ..ParametricBlade::default()
    })
    .unwrap();
    let three = Rotor::parametric(&ParametricBlade {
        blades: 3,
        ..ParametricBlade::default()
    })
    .unwrap();
    assert!(t(&more_pitch) > t0 && t(&wider) > t0 && t(&three) > t0);
    for bad in [
        ParametricBlade {
            blades: 1,
            ..ParametricBlade::default()
        },
        ParametricBlade {
            blades: 5,
            ..ParametricBlade::default()
        },
        ParametricBlade {
            blades: 0,
            ..ParametricBlade::default()
        },
        ParametricBlade {
            chord_scale: -1.0,
            ..ParametricBlade::default()
        },
        ParametricBlade {
            radius_m: f64::NAN,
            ..ParametricBlade::default()
        },
    ] {
        assert!(Rotor::parametric(&bad).is_err(), "{bad:?}");
    }
}

#[test]
fn invalid_operating_points_are_errors() {
    let r = Rotor::apc_10x4_7();
    assert!(r.solve(f64::NAN, 100.0, RHO).is_err());
    assert!(r.solve(0.0, -1.0, RHO).is_err());
    assert!(r.solve(0.0, 100.0, 0.0).is_err());
}

#[test]
fn analytic_airfoil_rotor_solves_and_respects_momentum() {
    let stations = flyby_rotor::parse_uiuc_geometry(flyby_rotor::APC_10X4_7_GEOMETRY, "g").unwrap();
    let geom = BladeGeometry::new(stations, 0.127, 2).unwrap();
    let af = Airfoil::analytic(&AnalyticAirfoil::default()).unwrap();
    let rotor = Rotor::new(geom, af, SolverOptions::default()).unwrap();
    let fm = figure_of_merit(&rotor, 600.0);
    assert!(fm > 0.3 && fm < 1.0, "{fm}");
    // Climb reduces thrust at fixed speed (propeller working state).
    let t0 = rotor.solve(0.0, 600.0, RHO).unwrap().thrust_n;
    let t1 = rotor.solve(8.0, 600.0, RHO).unwrap().thrust_n;
    assert!(t1 < t0);
}

#[test]
fn element_loads_integrate_to_the_totals() {
    let r = Rotor::apc_10x4_7();
    let (p, loads) = r.solve_with_elements(5.0, 700.0, RHO).unwrap();
    assert_eq!(loads.len(), r.options().elements);
    let t: f64 = loads.iter().map(|l| l.thrust_per_m * l.dr_m).sum();
    let q: f64 = loads.iter().map(|l| l.torque_per_m * l.dr_m).sum();
    assert!((t - p.thrust_n).abs() < 1e-9 * p.thrust_n.abs().max(1.0));
    assert!((q - p.torque_nm).abs() < 1e-9 * p.torque_nm.abs().max(1.0));
    // Prandtl's factor falls towards the tip.
    assert!(loads.last().unwrap().loss_factor < loads[loads.len() / 2].loss_factor);
}
