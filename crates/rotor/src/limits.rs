//! The one home of the rotor crate's documented parameter ranges.
//!
//! - Parametric (co-design) blade: [`PARAMETRIC_RADIUS_M`], [`CHORD_SCALE`],
//!   [`PITCH_DELTA_DEG`], [`BLADES`]. [`ParametricBlade::validate`] is the only check of
//!   these; callers (the simulator's vehicle files, a co-design genome's bounds) read the same
//!   constants instead of keeping their own ranges.
//! - Measured blades (a UIUC geometry file given with its own radius): [`MEASURED_RADIUS_M`]
//!   (lower end exclusive) and [`MEASURED_BLADES`], deliberately wider (any real prop from a
//!   micro prop to a 10 m rotor), checked by `BladeGeometry::new` and `Rotor::new`.
//! - [`TIP_MACH_MAX`]: the tip Mach number at which a default lookup table ends
//!   ([`crate::TableSpec::for_rotor`], [`crate::Rotor::omega_max`]); a vehicle whose rotor
//!   would turn faster violates it.
//!
//! Real ranges are `(min, max)` pairs, closed at both ends unless stated; [`contains`] and
//! [`describe`] give the check and the rule text of an error message.
//!
//! [`ParametricBlade::validate`]: crate::ParametricBlade::validate

use std::ops::RangeInclusive;

/// Speed of sound at sea level (ISA, 15 C), m/s: the tip-Mach rules below and the BEM
/// solver's compressibility correction read it.
pub const SPEED_OF_SOUND: f64 = 340.3;

/// Tip radius of the parametric blade, m (about a 1.6-inch to a 39-inch prop).
pub const PARAMETRIC_RADIUS_M: (f64, f64) = (0.02, 0.5);
/// Multiplier on every station's chord of the parametric blade.
pub const CHORD_SCALE: (f64, f64) = (0.25, 4.0);
/// Constant pitch change added to the parametric blade's twist, degrees.
pub const PITCH_DELTA_DEG: (f64, f64) = (-20.0, 20.0);
/// Blade count of the parametric blade.
pub const BLADES: RangeInclusive<u32> = 2..=4;

/// Tip radius of a measured blade geometry, m: `0.005 < R <= 5` (lower end exclusive, see
/// [`measured_radius_ok`]).
pub const MEASURED_RADIUS_M: (f64, f64) = (0.005, 5.0);
/// Blade count of a measured blade geometry.
pub const MEASURED_BLADES: RangeInclusive<u32> = 1..=12;

/// Highest tip Mach number of a rotor (speed of sound [`SPEED_OF_SOUND`]):
/// the top of every default lookup table and a vehicle constraint (a faster rotor is
/// infeasible, never extrapolated).
pub const TIP_MACH_MAX: f64 = 0.7;

/// `min <= v <= max` with `v` finite (NaN is never contained).
pub fn contains(range: (f64, f64), v: f64) -> bool {
    v.is_finite() && range.0 <= v && v <= range.1
}

/// `"must lie in [min, max] unit"`: the rule text of an error message (`unit` may be empty).
pub fn describe(range: (f64, f64), unit: &str) -> String {
    let sep = if unit.is_empty() { "" } else { " " };
    format!("must lie in [{}, {}]{sep}{unit}", range.0, range.1)
}

/// `"must lie in min..=max"` for an integer range.
pub fn describe_int(range: &RangeInclusive<u32>) -> String {
    format!("must lie in {}..={}", range.start(), range.end())
}

/// The measured-geometry radius rule, `0.005 < radius_m <= 5` m.
pub fn measured_radius_ok(radius_m: f64) -> bool {
    radius_m.is_finite() && radius_m > MEASURED_RADIUS_M.0 && radius_m <= MEASURED_RADIUS_M.1
}

/// Rotor speed at which a tip of radius `radius_m` reaches `mach`, rad/s.
pub fn omega_at_tip_mach(radius_m: f64, mach: f64) -> f64 {
    mach * SPEED_OF_SOUND / radius_m
}

/// Tip Mach number of a rotor of radius `radius_m` turning at `omega_rad_s` (hover, no
/// inflow).
pub fn tip_mach(radius_m: f64, omega_rad_s: f64) -> f64 {
    omega_rad_s * radius_m / SPEED_OF_SOUND
}

/// Most nodes (V rows x omega columns) of a lookup table: each node is one BEM solve (about
/// 0.15 ms), so 10^6 nodes take a few CPU minutes. The default grid has 13,545.
pub const MAX_TABLE_NODES: usize = 1_000_000;

/// Highest tip Mach number of an operating point the solve accepts: the relative speed at the
/// tip, `sqrt(V^2 + (omega R)^2)`, against the speed of sound. Prandtl-Glauert is capped at
/// Mach 0.9 and transonic sections are outside the model, so faster points are refused
/// instead of being reported (`rotor solve --rpm 1e12` gave 2.6e17 N before).
pub const SOLVE_TIP_MACH_MAX: f64 = 0.95;
