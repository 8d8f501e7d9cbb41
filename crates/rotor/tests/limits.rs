//! The parametric blade's one check uses the documented ranges of `flyby_rotor::limits`, and
//! the default table ends at the documented tip Mach limit.

use flyby_rotor::{
    ParametricBlade, Rotor, TableSpec,
    limits::{self, SPEED_OF_SOUND},
};

type Setter = fn(&mut ParametricBlade, f64);

fn with(f: impl FnOnce(&mut ParametricBlade)) -> Result<(), String> {
    let mut b = ParametricBlade::default();
    f(&mut b);
    b.validate().map_err(|e| e.to_string())
}

#[test]
fn parametric_validate_accepts_the_documented_ends_and_nothing_beyond() {
    let cases: [(&str, (f64, f64), Setter); 3] = [
        ("radius_m", limits::PARAMETRIC_RADIUS_M, |b, v| b.radius_m = v),
        ("chord_scale", limits::CHORD_SCALE, |b, v| b.chord_scale = v),
        ("pitch_delta_deg", limits::PITCH_DELTA_DEG, |b, v| {
            b.pitch_delta_deg = v
        }),
    ];
    for (field, (lo, hi), set) in cases {
        assert!(with(|b| set(b, lo)).is_ok(), "{field} = {lo}");
        assert!(with(|b| set(b, hi)).is_ok(), "{field} = {hi}");
        for bad in [
            lo - 1e-9 * lo.abs().max(1.0),
            hi + 1e-9 * hi.abs().max(1.0),
            f64::NAN,
        ] {
            let e = with(|b| set(b, bad)).unwrap_err();
            assert!(e.contains(field) && e.contains(&format!("[{lo}, {hi}]")), "{e}");
        }
    }
    for n in 0..8u32 {
        let r = with(|b| b.blades = n);
        assert_eq!(r.is_ok(), limits::BLADES.contains(&n), "{n} blades: {r:?}");
    }
    assert!(limits::contains((1.0, 2.0), 1.5) && !limits::contains((1.0, 2.0), f64::NAN));
    assert_eq!(limits::describe((0.02, 0.5), "m"), "must lie in [0.02, 0.5] m");
    assert_eq!(ParametricBlade::apc_10x4_7(), ParametricBlade::default());
}

#[test]
fn default_table_and_rotor_top_speed_are_the_tip_mach_limit() {
    for r in [0.05, 0.127, 0.3] {
        let rotor = Rotor::parametric(&ParametricBlade {
            radius_m: r,
            ..ParametricBlade::default()
        })
        .unwrap();
        let w = TableSpec::for_rotor(&rotor).omega_max;
        // independent: tip speed = M a
        assert!((w * r - limits::TIP_MACH_MAX * SPEED_OF_SOUND).abs() < 1e-9);
        assert_eq!(w, rotor.omega_max());
        assert!((limits::tip_mach(r, w) - limits::TIP_MACH_MAX).abs() < 1e-12);
    }
    assert!(limits::measured_radius_ok(5.0) && !limits::measured_radius_ok(0.005));
}
