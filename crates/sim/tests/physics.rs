//! Dynamics against independent references: closed forms, hand-computed mass properties, the
//! rotor table itself and the paper's eq. 5.

use std::sync::OnceLock;

use flyby_sim::testing::{effectiveness, invert4};
use flyby_sim::{Dynamics, Layout, Model, RigidState, Vehicle, rotation_matrix};
use rand::{Rng, SeedableRng};

const DT: f64 = 0.02;
const G: f64 = 9.81;

fn quad() -> &'static Vehicle {
    static V: OnceLock<Vehicle> = OnceLock::new();
    V.get_or_init(Vehicle::default_450)
}

fn at_rest(z: f32, motors: [f32; 4]) -> RigidState {
    RigidState::from_state12(
        [1.0, -2.0, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        motors,
    )
}

#[test]
fn free_fall_matches_semi_implicit_euler_closed_form() {
    let dynm = Dynamics::new(quad(), Model::Ideal, DT);
    let (x0, z0, vx0, vz0) = (1.0f64, 100.0f64, 1.5f64, 2.0f64);
    let mut s = RigidState::from_state12(
        [
            x0 as f32, 0.0, z0 as f32, vx0 as f32, 0.0, vz0 as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ],
        [0.0; 4],
    );
    for n in 1..=200u32 {
        dynm.step(&mut s, [0.0, 0.0, 0.0, 0.0]);
        let nf = f64::from(n);
        // v_n = v0 - n g dt ; z_n = z0 + v0 n dt - g dt^2 n (n + 1) / 2
        let vz = vz0 - nf * G * DT;
        let z = z0 + vz0 * nf * DT - G * DT * DT * nf * (nf + 1.0) / 2.0;
        let x = x0 + vx0 * nf * DT;
        let tol = |scale: f64| 4.0 * nf * f64::from(f32::EPSILON) * scale.abs().max(1.0);
        assert!(
            (f64::from(s.vel[2]) - vz).abs() <= tol(vz),
            "step {n}: vz {} vs {vz}",
            s.vel[2]
        );
        assert!(
            (f64::from(s.pos[2]) - z).abs() <= tol(z),
            "step {n}: z {} vs {z}",
            s.pos[2]
        );
        assert!(
            (f64::from(s.pos[0]) - x).abs() <= tol(x),
            "step {n}: x {} vs {x}",
            s.pos[0]
        );
        assert_eq!(s.vel[0], vx0 as f32);
        assert_eq!(s.euler, [0.0; 3]);
    }
}

#[test]
fn ideal_hover_thrust_equal_to_weight_holds_altitude_exactly() {
    let dynm = Dynamics::new(quad(), Model::Ideal, DT);
    // T_max = 2 m g in the ideal model, so T = m g is a collective of exactly 0.5
    assert_eq!(dynm.hover_throttle(), 0.5);
    let mut s = at_rest(3.0, [0.0; 4]);
    for _ in 0..500 {
        dynm.step(&mut s, [0.5, 0.0, 0.0, 0.0]);
    }
    assert_eq!(s.pos, [1.0, -2.0, 3.0]);
    assert_eq!(s.vel, [0.0; 3]);
}

#[test]
fn bem_hover_speed_from_the_table_holds_altitude_within_1cm_for_10s() {
    let v = quad();
    let weight_per_rotor = v.mass.total_kg * G / 4.0;
    // hover speed straight from the rotor table's static row, by bisection
    let (mut lo, mut hi) = (0.0f64, v.derived.loaded_max_speed_rad_s);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if f64::from(v.table().lookup(0.0, mid as f32).0) < weight_per_rotor {
            lo = mid
        } else {
            hi = mid
        }
    }
    let w_hover = (0.5 * (lo + hi)) as f32;
    let dynm = Dynamics::new(v, Model::Bem, DT);
    // collective that asks each rotor for m g / 4
    let throttle = (weight_per_rotor / v.derived.max_thrust_per_rotor_n) as f32;
    let mut s = at_rest(3.0, [w_hover; 4]);
    let mut worst = 0.0f32;
    for _ in 0..500 {
        dynm.step(&mut s, [throttle, 0.0, 0.0, 0.0]);
        worst = worst.max((s.pos[2] - 3.0).abs());
        for w in s.motors {
            assert!(
                (w - w_hover).abs() < 1e-3 * w_hover,
                "rotor speed {w} drifted from hover {w_hover}"
            );
        }
    }
    assert!(worst < 0.01, "altitude drifted {worst} m in 10 s");
    assert!(
        s.pos[0] == 1.0 && s.pos[1] == -2.0,
        "hover must not drift sideways: {:?}",
        s.pos
    );
}

#[test]
fn pure_yaw_torque_gives_tau_over_izz() {
    let v = quad();
    let izz = v.mass.inertia_kg_m2[2];
    // ideal model: tau_z = a3 * tau_z_max applied directly
    let dynm = Dynamics::new(v, Model::Ideal, DT);
    let mut s = at_rest(3.0, [0.0; 4]);
    dynm.step(&mut s, [0.5, 0.0, 0.0, 0.6]);
    let expect = 0.6 * v.derived.torque_max_z_nm / izz * DT;
    assert!(
        (f64::from(s.rates[2]) - expect).abs() < 1e-6 * expect,
        "r {} vs {expect}",
        s.rates[2]
    );
    assert_eq!((s.rates[0], s.rates[1]), (0.0, 0.0));
    // yaw rate integrates into psi through W(Phi) = identity at zero roll and pitch
    assert!((s.euler[2] - s.rates[2] * DT as f32).abs() < 1e-9);

    // per-rotor model: the yaw torque is the sum of the rotors' drag torques from the table
    let dynm = Dynamics::new(v, Model::Bem, DT);
    let mut s = at_rest(3.0, dynm.hover_motors());
    dynm.step(&mut s, [dynm.hover_throttle(), 0.0, 0.0, 0.3]);
    let spin = [1.0, -1.0, 1.0, -1.0];
    let tau_z: f64 = (0..4)
        .map(|i| spin[i] * f64::from(v.table().lookup(0.0, s.motors[i]).1))
        .sum();
    assert!(
        tau_z > 0.0,
        "a positive yaw command must give a positive yaw torque"
    );
    let expect = tau_z / izz * DT;
    assert!(
        (f64::from(s.rates[2]) - expect).abs() < 1e-4 * expect,
        "r {} vs {expect}",
        s.rates[2]
    );
    assert!(
        s.rates[0].abs() < 1e-5 && s.rates[1].abs() < 1e-5,
        "yaw must not couple into roll/pitch: {:?}",
        s.rates
    );
}

#[test]
fn rotation_matrix_is_orthonormal_and_matches_known_rotations() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for _ in 0..1000 {
        let e = [
            rng.random_range(-3.1..3.1f32),
            rng.random_range(-1.5..1.5f32),
            rng.random_range(-3.1..3.1f32),
        ];
        let r = rotation_matrix(e);
        for i in 0..3 {
            for j in 0..3 {
                let d: f32 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((d - want).abs() < 1e-6, "R R^T [{i}][{j}] = {d} for {e:?}");
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        assert!((det - 1.0).abs() < 1e-5);
    }
    // roll +90 deg tilts body z toward world -y; pitch +90 deg toward world +x; yaw +90 maps x to y
    let r = rotation_matrix([std::f32::consts::FRAC_PI_2, 0.0, 0.0]);
    assert!((r[1][2] + 1.0).abs() < 1e-6 && r[2][2].abs() < 1e-6);
    let r = rotation_matrix([0.0, std::f32::consts::FRAC_PI_2, 0.0]);
    assert!((r[0][2] - 1.0).abs() < 1e-6);
    let r = rotation_matrix([0.0, 0.0, std::f32::consts::FRAC_PI_2]);
    assert!((r[1][0] - 1.0).abs() < 1e-6);

    // and along a tumbling trajectory with random actions no angle becomes NaN
    let dynm = Dynamics::new(quad(), Model::Bem, DT);
    let mut s = at_rest(50.0, dynm.hover_motors());
    for _ in 0..2000 {
        let a = [
            rng.random::<f32>(),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        ];
        dynm.step(&mut s, a);
        assert!(
            s.state12().iter().all(|x| x.is_finite()),
            "non-finite state {s:?}"
        );
        assert!(s.euler[1].abs() < std::f32::consts::FRAC_PI_2);
    }
}

#[test]
fn allocation_inverts_the_effectiveness_matrix_exactly() {
    for layout in [Layout::X, Layout::Plus] {
        let l = 0.2;
        let kappa = 0.016;
        let xy = layout.rotor_xy(l);
        let b = effectiveness(&xy, kappa);
        let a = invert4(&b).unwrap();
        for i in 0..4 {
            for j in 0..4 {
                let ab: f64 = (0..4).map(|k| a[i][k] * b[k][j]).sum();
                let ba: f64 = (0..4).map(|k| b[i][k] * a[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!(
                    (ab - want).abs() < 1e-12 && (ba - want).abs() < 1e-12,
                    "{layout:?} [{i}][{j}]"
                );
            }
        }
    }
    // the + layout reproduces the paper's eq. 5 term by term
    let (l, c) = (0.2, 0.016);
    let b = effectiveness(&Layout::Plus.rotor_xy(l), c);
    let eq5 = [
        [1.0, 1.0, 1.0, 1.0],
        [l, 0.0, -l, 0.0],
        [0.0, l, 0.0, -l],
        [c, -c, c, -c],
    ];
    for i in 0..4 {
        for j in 0..4 {
            assert!(
                (b[i][j] - eq5[i][j]).abs() < 1e-15,
                "B[{i}][{j}] = {} vs eq. 5 {}",
                b[i][j],
                eq5[i][j]
            );
        }
    }
    // the default vehicle's own matrices
    let v = quad();
    for i in 0..4 {
        for j in 0..4 {
            let ab: f64 = (0..4).map(|k| v.allocation[i][k] * v.effectiveness[k][j]).sum();
            assert!((ab - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
        }
    }
}

#[test]
fn mass_model_matches_hand_computation() {
    let v = quad();
    let m = &v.spec.mass;
    let l = v.spec.arm_length_m;
    assert_eq!(v.spec.layout, Layout::X);
    assert_eq!(
        v.rotor().radius(),
        m.reference_radius_m,
        "default rotor sits at the reference radius"
    );
    // the default's motor and battery masses come from the catalogue entries it names
    let motor_kg = v.motor().expect("the default has an electrical motor").mass_kg;
    let battery_kg = v.battery().expect("the default has a battery").mass_kg;
    assert_eq!(m.battery_kg, None);
    assert_eq!(m.motor_kg, None);
    let central = m.hub_kg + m.avionics_kg + battery_kg + m.payload_kg;
    let arm = m.arm_kg_per_m * l;
    let tip = motor_kg + m.rotor_kg;
    let total = central + 4.0 * (arm + tip);
    assert!((v.mass.total_kg - total).abs() < 1e-12);
    assert!((1.2..=1.5).contains(&total), "450-class all-up mass {total} kg");
    let [a, b, c] = m.body_size_m;
    // X layout: y^2 = x^2 = l^2 / 2 for every rotor
    let ixx = central * (b * b + c * c) / 12.0 + 4.0 * (l * l / 2.0) * (arm / 3.0 + tip);
    let iyy = central * (a * a + c * c) / 12.0 + 4.0 * (l * l / 2.0) * (arm / 3.0 + tip);
    let izz = central * (a * a + b * b) / 12.0 + 4.0 * l * l * (arm / 3.0 + tip);
    let i = v.mass.inertia_kg_m2;
    for (got, want) in [(i[0], ixx), (i[1], iyy), (i[2], izz)] {
        assert!((got - want).abs() < 1e-12 * want, "{got} vs {want}");
    }
    // a larger rotor makes blades heavier by (R / R_ref)^2; an electrical motor keeps its mass
    let mut spec = v.spec.clone();
    spec.rotor = flyby_sim::RotorSpec {
        blade: flyby_sim::BladeKind::Parametric,
        radius_m: Some(0.1524),
        chord_scale: Some(1.0),
        pitch_delta_deg: Some(0.0),
        blades: Some(2),
    };
    spec.arm_length_m = 0.26;
    // (the default 2212 motor would draw over its 15 A limit on a 12-inch prop: a 2814 here)
    let cat = flyby_sim::motor_catalogue();
    spec.set_catalogue_motor(cat.index_of("2814-700kv").unwrap())
        .unwrap();
    let big = Vehicle::from_spec(spec.clone(), "test").unwrap();
    let s2 = (0.1524f64 / 0.127).powi(2);
    assert_eq!(big.mass.motor_kg, cat.by_name("2814-700kv").unwrap().mass_kg);
    // a fixed-speed (legacy) motor's mass.motor_kg scales with (R / R_ref)^2
    spec.motor.catalogue = None;
    spec.motor.max_speed_rad_s = Some(600.0);
    spec.mass.motor_kg = Some(motor_kg);
    let legacy = Vehicle::from_spec(spec, "test").unwrap();
    assert!((legacy.mass.motor_kg - motor_kg * s2).abs() < 1e-12);
    assert!((big.mass.rotor_kg - m.rotor_kg * s2).abs() < 1e-12);
    assert!((big.mass.arm_kg - m.arm_kg_per_m * 0.26).abs() < 1e-12);
}

#[test]
fn derived_quantities_are_consistent_with_the_table() {
    let v = quad();
    let d = &v.derived;
    let (t_max, _) = v.table().lookup(0.0, d.loaded_max_speed_rad_s as f32);
    assert!((f64::from(t_max) - d.max_thrust_per_rotor_n).abs() < 1e-9);
    assert!((d.thrust_to_weight - 4.0 * d.max_thrust_per_rotor_n / (v.mass.total_kg * G)).abs() < 1e-12);
    assert!((d.hover_thrust_per_rotor_n - v.mass.total_kg * G / 4.0).abs() < 1e-4);
    let (t_h, q_h) = v.table().lookup(0.0, d.hover_omega_rad_s as f32);
    assert!((d.torque_to_thrust_m - f64::from(q_h) / f64::from(t_h)).abs() < 1e-9);
    assert!((d.hover_power_w - 4.0 * f64::from(q_h) * d.hover_omega_rad_s).abs() < 1e-6 * d.hover_power_w);
    // the inverted static thrust curve returns to the demanded thrust
    for k in 1..20 {
        let f = d.max_thrust_per_rotor_n as f32 * k as f32 / 20.0;
        let w = v.omega_for_thrust(f);
        let (t, _) = v.table().lookup(0.0, w);
        assert!((t - f).abs() < 2e-4 * f, "thrust demand {f} -> omega {w} -> {t}");
    }
}

/// Kinetic energy and |angular momentum| of body rates `w` (body frame, principal axes).
fn rotational_invariants(inertia: [f64; 3], w: [f32; 3]) -> (f64, f64) {
    let l: Vec<f64> = (0..3).map(|k| inertia[k] * f64::from(w[k])).collect();
    let e = 0.5 * (0..3).map(|k| l[k] * f64::from(w[k])).sum::<f64>();
    (e, l.iter().map(|x| x * x).sum::<f64>().sqrt())
}

/// Torque-free rotation (ideal model, zero torque commands) conserves kinetic energy and the
/// magnitude of the angular momentum exactly (Euler's equations). The integrator must keep
/// both bounded: forward Euler on the gyroscopic term grows the energy by ~27 % in 10 s on the
/// default quad and by ~280 % on the (symmetric) Crazyflie.
#[test]
fn torque_free_rotation_keeps_energy_and_angular_momentum() {
    for (v, w0) in [
        (Vehicle::default_450(), [1.0f32, 0.5, 3.0]),
        (Vehicle::crazyflie(), [1.0, 0.5, 5.0]),
    ] {
        let inertia = v.mass.inertia_kg_m2;
        let dynm = Dynamics::new(&v, Model::Ideal, DT);
        let mut s = RigidState::from_state12(
            [0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, w0[0], w0[1], w0[2]],
            [0.0; 4],
        );
        let (e0, l0) = rotational_invariants(inertia, s.rates);
        let (mut e_dev, mut l_dev) = (0.0f64, 0.0f64);
        for _ in 0..500 {
            dynm.step(&mut s, [0.5, 0.0, 0.0, 0.0]);
            let (e, l) = rotational_invariants(inertia, s.rates);
            e_dev = e_dev.max((e / e0 - 1.0).abs());
            l_dev = l_dev.max((l / l0 - 1.0).abs());
        }
        assert!(
            e_dev < 0.02 && l_dev < 0.02,
            "{inertia:?}: energy {e_dev}, |L| {l_dev}"
        );
    }
}

/// A spin about the axis of largest inertia is stable: a small wobble stays small.
#[test]
fn spin_about_the_major_axis_is_stable() {
    let v = Vehicle::default_450();
    let dynm = Dynamics::new(&v, Model::Ideal, DT);
    let mut s = RigidState::from_state12(
        [0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-4, 0.0, 20.0],
        [0.0; 4],
    );
    let mut wobble = 0.0f32;
    for _ in 0..500 {
        dynm.step(&mut s, [0.5, 0.0, 0.0, 0.0]);
        wobble = wobble.max(s.rates[0].hypot(s.rates[1]));
    }
    assert!(wobble < 1e-3, "wobble grew to {wobble} rad/s");
}
