//! The motor, battery and feasibility model against independent computations: momentum
//! theory, hand-solved motor equations, energy / power by hand, and `Vehicle::from_spec`'s
//! accept / reject.

use flyby_sim::rotor::{ParametricBlade, Rotor, limits};
use flyby_sim::{BatteryModel, MotorModel, full_throttle};
use flyby_sim::{
    BladeKind, FeasibilityLimits, RotorSpec, USABLE_FRACTION, battery_catalogue, feasibility, motor_catalogue,
};
use flyby_sim::{Vehicle, VehicleSpec};

const RHO: f64 = 1.225;

fn rotor(radius_m: f64) -> Rotor {
    Rotor::parametric(&ParametricBlade {
        radius_m,
        ..ParametricBlade::default()
    })
    .unwrap()
}

/// omega with static thrust `t` (bisection on direct solves).
fn omega_for_thrust(r: &Rotor, t: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, r.omega_max());
    assert!(r.solve(0.0, hi, RHO).unwrap().thrust_n > t);
    for _ in 0..60 {
        let m = 0.5 * (lo + hi);
        if r.solve(0.0, m, RHO).unwrap().thrust_n < t {
            lo = m
        } else {
            hi = m
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn hover_power_falls_with_radius_and_stays_near_momentum_theory() {
    let t = 3.0; // N per rotor: a 1.2 kg quad
    let mut last = f64::INFINITY;
    for r in [0.08, 0.10, 0.127, 0.15] {
        let rot = rotor(r);
        let w = omega_for_thrust(&rot, t);
        let p = rot.solve(0.0, w, RHO).unwrap();
        assert!((p.thrust_n - t).abs() < 1e-6);
        let p_shaft = p.torque_nm * w;
        // ideal (momentum theory) induced power of the same thrust on the same disk
        let area = std::f64::consts::PI * r * r;
        let p_ideal = t.powf(1.5) / (2.0 * RHO * area).sqrt();
        let fm = p_ideal / p_shaft;
        assert!(
            (0.4..0.8).contains(&fm),
            "R = {r}: FM {fm:.3} (P {p_shaft:.2} W, ideal {p_ideal:.2} W)"
        );
        assert!(p_shaft < last, "R = {r}: {p_shaft:.2} W not below {last:.2} W");
        last = p_shaft;
    }
}

fn ideal_motor(kv: f64, r: f64, i0: f64) -> MotorModel {
    MotorModel {
        name: "test".into(),
        kv_rpm_per_v: kv,
        resistance_ohm: r,
        no_load_current_a: i0,
        max_current_a: 100.0,
        mass_kg: 0.05,
        source: String::new(),
    }
}

fn ideal_pack(cells: u32, r_int: f64) -> BatteryModel {
    BatteryModel {
        name: "test".into(),
        cells,
        capacity_mah: 1000.0,
        internal_resistance_ohm: r_int,
        mass_kg: 0.1,
        source: String::new(),
    }
}

#[test]
fn motor_equations_match_hand_computation() {
    let m = ideal_motor(1000.0, 0.1, 0.0);
    let kv = 1000.0 * 2.0 * std::f64::consts::PI / 60.0;
    assert!((m.kv_rad() - kv).abs() < 1e-12);
    assert!((m.kt_nm_per_a() * kv - 1.0).abs() < 1e-12);
    // stall current V / R, stall torque V / (R Kv_rad)
    assert!((m.current_a(11.1, 0.0) - 111.0).abs() < 1e-9);
    assert!((m.torque_nm(11.1, 0.0) - 111.0 / kv).abs() < 1e-12);
    // no load (i0 = 0, Q = 0): the speed is Kv V, current zero
    let b = ideal_pack(3, 0.0);
    let v = 3.0 * 3.7;
    let ft = full_throttle::<String>(&m, &b, 4, |_| Ok(0.0)).unwrap();
    assert!((ft.omega_rad_s - kv * v).abs() < 1e-6 * kv * v, "{ft:?}");
    assert!(ft.motor_current_a.abs() < 1e-6);
    // a linear load Q = c omega with i0 and pack sag: i = (V - w / Kv) / (R + 4 R_int),
    // (i - i0) / Kv = c w  =>  w = (V / R_eff - i0) / (Kv (c + 1 / (R_eff Kv^2)))
    let m = ideal_motor(920.0, 0.12, 0.4);
    let b = ideal_pack(3, 0.024);
    let c = 2.0e-4;
    let kv = m.kv_rad();
    let r_eff = 0.12 + 4.0 * 0.024;
    let w_hand = (v / r_eff - 0.4) / (kv * (c + 1.0 / (r_eff * kv * kv)));
    let ft = full_throttle::<String>(&m, &b, 4, |w| Ok(c * w)).unwrap();
    assert!(
        (ft.omega_rad_s - w_hand).abs() < 1e-6 * w_hand,
        "{} vs {w_hand}",
        ft.omega_rad_s
    );
    let i_hand = (v - w_hand / kv) / r_eff;
    assert!((ft.motor_current_a - i_hand).abs() < 1e-6 * i_hand);
    assert!((ft.battery_voltage_v - (v - 4.0 * i_hand * 0.024)).abs() < 1e-9);
    // the motor sees the sagged pack voltage
    assert!((m.torque_nm(ft.battery_voltage_v, ft.omega_rad_s) - c * ft.omega_rad_s).abs() < 1e-9);
    // a motor whose no-load current cannot flow is an error, not a NaN
    let dead = ideal_motor(920.0, 40.0, 0.4);
    assert!(full_throttle::<String>(&dead, &b, 4, |w| Ok(c * w)).is_err());
}

#[test]
fn a_larger_rotor_on_the_same_motor_turns_slower_and_the_torques_meet() {
    let m = motor_catalogue().by_name("2212-920kv").unwrap();
    let b = battery_catalogue().by_name("3s-3000").unwrap();
    let mut last = f64::INFINITY;
    for r in [0.10, 0.127, 0.15] {
        let rot = rotor(r);
        let ft = full_throttle::<String>(m, b, 4, |w| Ok(rot.solve(0.0, w, RHO).unwrap().torque_nm)).unwrap();
        let q_rotor = rot.solve(0.0, ft.omega_rad_s, RHO).unwrap().torque_nm;
        let q_motor = m.torque_nm(ft.battery_voltage_v, ft.omega_rad_s);
        assert!(
            (q_motor - q_rotor).abs() < 1e-6 * q_rotor,
            "R = {r}: {q_motor} vs {q_rotor}"
        );
        assert!(
            ft.omega_rad_s < last,
            "R = {r}: {} not below {last}",
            ft.omega_rad_s
        );
        last = ft.omega_rad_s;
    }
}

#[test]
fn default_vehicle_hover_power_and_endurance_by_hand() {
    let v = Vehicle::default_450();
    let d = &v.derived;
    let f = &d.feasibility;
    let m = v.motor().unwrap();
    let b = v.battery().unwrap();
    assert_eq!((m.name.as_str(), b.name.as_str()), ("2212-920kv", "3s-3000"));
    // 450 class, trains like the earlier default (T/W 2.5-3.5)
    assert!((1.2..=1.5).contains(&v.mass.total_kg), "{}", v.mass.total_kg);
    assert!(
        (2.5..=3.5).contains(&d.thrust_to_weight),
        "{}",
        d.thrust_to_weight
    );
    // hover electrical power by hand from the hover point
    let kv = 920.0 * 2.0 * std::f64::consts::PI / 60.0;
    let i = f.hover_torque_nm * kv + m.no_load_current_a;
    let v_m = f.hover_omega_rad_s / kv + i * m.resistance_ohm;
    let p_out = 4.0 * v_m * i;
    let v_oc = 3.0 * 3.7;
    let r = b.internal_resistance_ohm;
    let big_i = (v_oc - (v_oc * v_oc - 4.0 * r * p_out).sqrt()) / (2.0 * r);
    let p_el = p_out + big_i * big_i * r;
    let got = d.hover_electrical_power_w.unwrap();
    assert!((got - p_el).abs() < 1e-9 * p_el, "{got} vs {p_el}");
    assert!((got - v_oc * big_i).abs() < 1e-9 * p_el);
    assert!((d.hover_current_a.unwrap() - big_i).abs() < 1e-9);
    // electrical above shaft power (motor losses), at a plausible motor efficiency
    let eff = f.hover_shaft_power_w / got;
    assert!((0.6..0.95).contains(&eff), "efficiency {eff}");
    // endurance = usable energy / power
    let energy_j = 3.0 * 3600.0 * v_oc * USABLE_FRACTION;
    assert!((d.hover_endurance_min.unwrap() - energy_j / p_el / 60.0).abs() < 1e-9);
    // the full-throttle current is within the motor's limit and the speed is the loaded one
    let i_ft = d.full_throttle_current_a.unwrap();
    assert!(i_ft > 0.0 && i_ft <= m.max_current_a, "{i_ft}");
    let q_rotor = v
        .rotor()
        .solve(0.0, d.loaded_max_speed_rad_s, RHO)
        .unwrap()
        .torque_nm;
    let v_bat = v_oc - 4.0 * i_ft * r;
    assert!((m.torque_nm(v_bat, d.loaded_max_speed_rad_s) - q_rotor).abs() < 1e-6 * q_rotor);
    // the table-based derived values agree with the direct solves
    assert!((d.thrust_to_weight - f.thrust_to_weight).abs() < 1e-3 * f.thrust_to_weight);
    assert!((d.hover_power_w - f.hover_shaft_power_w).abs() < 1e-3 * f.hover_shaft_power_w);
}

fn parametric(spec: &mut VehicleSpec, radius_m: f64) {
    spec.rotor = RotorSpec {
        blade: BladeKind::Parametric,
        radius_m: Some(radius_m),
        chord_scale: Some(1.0),
        pitch_delta_deg: Some(0.0),
        blades: Some(2),
    };
}

#[test]
fn feasibility_margins_agree_with_from_spec_on_a_sweep() {
    let base = VehicleSpec::preset("quad450").unwrap();
    let lim = FeasibilityLimits::vehicle();
    let mut seen = [false; 4]; // which margins were positive somewhere
    let mut built = 0;
    for r in [0.10, 0.127, 0.15] {
        for arm in [0.13, 0.17, 0.2, 0.25] {
            for payload in [0.25, 4.0] {
                let mut spec = base.clone();
                parametric(&mut spec, r);
                spec.arm_length_m = arm;
                spec.mass.payload_kg = payload;
                let f = feasibility(&spec, &lim).unwrap();
                let g = f.margins.to_array();
                for k in 0..4 {
                    seen[k] |= g[k] > 0.0;
                }
                // independent: the clearance margin from the geometry
                let gap = arm * std::f64::consts::SQRT_2;
                assert!((f.margins.rotor_clearance - (2.0 * r / gap - 1.0)).abs() < 1e-12);
                let ok = Vehicle::from_spec(spec, "sweep");
                assert_eq!(
                    ok.is_ok(),
                    f.margins.feasible(),
                    "R {r}, arm {arm}, payload {payload}: {g:?} {ok:?}"
                );
                if let Err(e) = ok {
                    let e = e.to_string();
                    let field = if g[0] > 0.0 {
                        "arm_length_m"
                    } else if g[1] > 0.0 {
                        "motor"
                    } else if g[2] > 0.0 {
                        "thrust_to_weight"
                    } else {
                        "motor.max_current_a"
                    };
                    assert!(e.contains(field), "{e}");
                } else {
                    built += 1;
                }
            }
        }
    }
    assert!(built > 0);
    assert!(seen[0] && seen[2], "sweep must cover overlap and T/W: {seen:?}");
    // tip Mach: a fixed-speed motor just above / below the limit
    let mut spec = VehicleSpec::preset("crazyflie").unwrap();
    let w_lim = limits::omega_at_tip_mach(0.0225, limits::TIP_MACH_MAX);
    for (w, feasible) in [(w_lim * 1.001, false), (w_lim * 0.999, true)] {
        spec.motor.max_speed_rad_s = Some(w);
        let f = feasibility(&spec, &lim).unwrap();
        assert_eq!(f.margins.tip_mach <= 0.0, feasible);
        assert!((f.margins.tip_mach - (w / w_lim - 1.0)).abs() < 1e-9);
        let r = Vehicle::from_spec(spec.clone(), "mach");
        assert_eq!(r.is_ok(), feasible, "{r:?}");
        if let Err(e) = r {
            assert!(e.to_string().contains("motor.max_speed_rad_s") && e.to_string().contains("exceed"));
        }
    }
    // motor current: a larger prop on the default motor draws more than its 15 A
    let mut spec = base.clone();
    parametric(&mut spec, 0.16);
    spec.arm_length_m = 0.3;
    let f = feasibility(&spec, &lim).unwrap();
    assert!(f.margins.motor_current > 0.0, "{f:?}");
    let i = f.full_throttle_current_a.unwrap();
    assert!((f.margins.motor_current - (i / 15.0 - 1.0)).abs() < 1e-12);
    let e = Vehicle::from_spec(spec, "current").unwrap_err().to_string();
    assert!(e.contains("motor.max_current_a") && e.contains("15"), "{e}");
}

#[test]
fn invalid_input_is_an_error_not_a_margin() {
    let base = VehicleSpec::preset("quad450").unwrap();
    let lim = FeasibilityLimits::vehicle();
    let err = |s: &VehicleSpec| feasibility(s, &lim).unwrap_err().to_string();
    let mut s = base.clone();
    s.mass.payload_kg = -1.0;
    assert!(err(&s).contains("mass.payload_kg"));
    let mut s = base.clone();
    s.arm_length_m = f64::NAN;
    assert!(err(&s).contains("arm_length_m"));
    let mut s = base.clone();
    s.motor.catalogue = Some("9999-1kv".into());
    let e = err(&s);
    assert!(
        e.contains("motor.catalogue") && e.contains("9999-1kv") && e.contains("2212-920kv"),
        "{e}"
    );
    // a double definition of the battery mass
    let mut s = base.clone();
    s.mass.battery_kg = Some(0.3);
    assert!(err(&s).contains("mass.battery_kg"));
    // a fixed top speed together with a catalogue motor
    let mut s = base.clone();
    s.motor.max_speed_rad_s = Some(700.0);
    assert!(err(&s).contains("exactly one"));
    // out-of-range parametric pitch: the rotor crate's range, named
    let mut s = base.clone();
    parametric(&mut s, 0.127);
    s.rotor.pitch_delta_deg = Some(25.0);
    let e = err(&s);
    assert!(
        e.contains("rotor.pitch_delta_deg") && e.contains("[-20, 20]"),
        "{e}"
    );
    // invalid limits
    let bad = FeasibilityLimits {
        tip_mach_max: 0.9,
        ..FeasibilityLimits::vehicle()
    };
    assert!(
        feasibility(&base, &bad)
            .unwrap_err()
            .to_string()
            .contains("tip_mach_max")
    );
    // a stricter clearance and T/W floor only move the margins
    let strict = FeasibilityLimits {
        thrust_to_weight_min: 4.0,
        rotor_clearance_min: 0.5,
        ..FeasibilityLimits::vehicle()
    };
    let f = feasibility(&base, &strict).unwrap();
    let f1 = feasibility(&base, &lim).unwrap();
    assert!((f.margins.thrust_to_weight + 1.0 - 4.0 * (f1.margins.thrust_to_weight + 1.0)).abs() < 1e-12);
    assert!(f.margins.rotor_clearance > f1.margins.rotor_clearance);
    assert_eq!(f.thrust_to_weight, f1.thrust_to_weight);
}

#[test]
fn catalogues_are_valid_and_indexed() {
    let m = motor_catalogue();
    let b = battery_catalogue();
    assert!(m.len() >= 6 && b.len() >= 6);
    for (k, e) in m.entries().iter().enumerate() {
        assert_eq!(m.get(k).unwrap(), e);
        assert_eq!(m.index_of(&e.name).unwrap(), k);
        assert!(e.source.contains("typical published values"), "{}", e.name);
    }
    for (k, e) in b.entries().iter().enumerate() {
        assert_eq!(b.get(k).unwrap(), e);
        assert!(!e.source.is_empty());
    }
    let e = m.get(m.len()).unwrap_err().to_string();
    assert!(
        e.contains(&m.len().to_string()) && e.contains("out of range"),
        "{e}"
    );
    // a genome's integer picks an entry; the spec then names it and the mass comes with it
    let mut spec = VehicleSpec::preset("quad450").unwrap();
    spec.mass.motor_kg = Some(0.05); // ignored once a catalogue motor is set: cleared
    spec.set_catalogue_motor(m.index_of("2216-880kv").unwrap())
        .unwrap();
    spec.set_catalogue_battery(b.index_of("4s-1500").unwrap())
        .unwrap();
    assert_eq!(spec.motor_name().as_deref(), Some("2216-880kv"));
    assert_eq!(spec.battery_name().as_deref(), Some("4s-1500"));
    assert_eq!(spec.mass.motor_kg, None);
    let f = feasibility(&spec, &FeasibilityLimits::vehicle()).unwrap();
    assert!(f.hover_endurance_min.is_some());
    assert!(spec.set_catalogue_battery(b.len()).is_err());
}
