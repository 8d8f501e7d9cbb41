//! Every rule of a vehicle description, and the physical constraints as numbers.
//!
//! [`feasibility`] checks a [`VehicleSpec`] (invalid input, such as a negative mass, NaN, an
//! unknown catalogue entry or a double definition, is an `Err`) and returns each constraint's
//! margin `g` (`g <= 0` feasible), normalised as `required / available - 1` so that 0.1 means
//! "10 % short" for every constraint:
//! - `rotor_clearance`: `2 R (1 + c) / gap - 1`, with `gap` the distance of neighbouring hubs
//!   and `c` the clearance the caller asks for as a fraction of the rotor diameter;
//! - `tip_mach`: `M_tip / M_max - 1` at the top speed;
//! - `thrust_to_weight`: `floor / (T/W) - 1`, `T/W = 4 T(omega_top) / (m g)`;
//! - `motor_current`: full-throttle current / the motor's limit - 1 (0 for a fixed-speed
//!   motor, which has no current).
//!
//! It builds no lookup table: the rotor is solved directly (BEM, V = 0) at the few speeds the
//! loaded top speed, the thrust-to-weight and the hover point need (about 30 solves).
//! [`crate::Vehicle::from_spec`] calls the same function with [`FeasibilityLimits::vehicle`]
//! (T/W >= 1, no extra clearance, tip Mach 0.7) and turns a positive margin into the error
//! naming the field, so the two never disagree.

use serde::{Deserialize, Serialize};

use super::mass::{self, MassProperties};
use super::power::{self, BatteryModel, FullThrottle, HoverElectrical, MotorModel};
use super::{BladeKind, GRAVITY, RHO, VehicleSpec};
use crate::error::SimError;
use crate::rotor_api::{ParametricBlade, Rotor, limits};

/// The caller's constraint levels: the vehicle's own ([`FeasibilityLimits::vehicle`], what
/// [`crate::Vehicle::from_spec`] checks) or a study's ([`FeasibilityLimits::study`]: a study
/// file's `[constraints]` section is this type, with the same keys).
///
/// Deserialising (a study file's `[constraints]`: unknown keys refused) fills a missing key
/// from [`FeasibilityLimits::study`]. [`FeasibilityLimits::check`] is the one rule for both.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default = "FeasibilityLimits::study")]
pub struct FeasibilityLimits {
    /// Thrust-to-weight floor at the loaded top speed (>= 1).
    pub thrust_to_weight_min: f64,
    /// Gap between neighbouring rotor disks as a fraction of the rotor diameter, in [0, 10].
    pub rotor_clearance_min: f64,
    /// Highest tip Mach number at the loaded top speed, in (0, [`limits::TIP_MACH_MAX`]] (the
    /// rotor tables stop there).
    pub tip_mach_max: f64,
}

impl FeasibilityLimits {
    /// The vehicle's own limits: T/W >= 1, no extra clearance, tip Mach
    /// [`limits::TIP_MACH_MAX`].
    pub const fn vehicle() -> FeasibilityLimits {
        FeasibilityLimits {
            thrust_to_weight_min: 1.0,
            rotor_clearance_min: 0.0,
            tip_mach_max: limits::TIP_MACH_MAX,
        }
    }

    /// A study's defaults (a study file's `[constraints]` keys when absent): T/W >= 1.5, 5 %
    /// of a rotor diameter between neighbouring disks, tip Mach [`limits::TIP_MACH_MAX`].
    pub const fn study() -> FeasibilityLimits {
        FeasibilityLimits {
            thrust_to_weight_min: 1.5,
            rotor_clearance_min: 0.05,
            tip_mach_max: limits::TIP_MACH_MAX,
        }
    }

    /// The rule of the three levels: `Err((key, rule))` for the first one outside its range,
    /// `key` being the field's name (a study file's key under `[constraints]`).
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let t = self.thrust_to_weight_min;
        if !(t.is_finite() && t >= 1.0) {
            return Err(("thrust_to_weight_min", format!("must be >= 1 (got {t})")));
        }
        let c = self.rotor_clearance_min;
        if !(c.is_finite() && (0.0..=10.0).contains(&c)) {
            return Err((
                "rotor_clearance_min",
                format!("must lie in [0, 10] rotor diameters (got {c})"),
            ));
        }
        let m = self.tip_mach_max;
        let mach_max = limits::TIP_MACH_MAX;
        if !(m.is_finite() && m > 0.0 && m <= mach_max) {
            return Err(("tip_mach_max", format!("must lie in (0, {mach_max}] (got {m})")));
        }
        Ok(())
    }

    fn validate(&self) -> Result<(), SimError> {
        self.check()
            .map_err(|(field, rule)| SimError::invalid("feasibility limits", field, rule))
    }
}

/// Constraint margins, `g <= 0` feasible, each `required / available - 1`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Margins {
    pub rotor_clearance: f64,
    pub tip_mach: f64,
    pub thrust_to_weight: f64,
    /// 0 for a fixed-speed (legacy) motor.
    pub motor_current: f64,
}

impl Margins {
    /// Names, in the order of [`Margins::to_array`].
    pub const NAMES: [&'static str; 4] = ["rotor_clearance", "tip_mach", "thrust_to_weight", "motor_current"];

    pub fn to_array(&self) -> [f64; 4] {
        [
            self.rotor_clearance,
            self.tip_mach,
            self.thrust_to_weight,
            self.motor_current,
        ]
    }

    /// Every margin `<= 0`.
    pub fn feasible(&self) -> bool {
        self.to_array().iter().all(|g| *g <= 0.0)
    }
}

/// Margins and the physical numbers behind them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Feasibility {
    pub margins: Margins,
    /// Total mass, kg.
    pub mass_kg: f64,
    /// Overall span over the rotor disks, `2 (arm_length_m + R)`, m.
    pub span_m: f64,
    /// Rotor tip radius, m.
    pub rotor_radius_m: f64,
    pub blades: u32,
    /// Distance between neighbouring rotor hubs, m.
    pub hub_distance_m: f64,
    /// Top rotor speed (static, full throttle): the loaded one of an electrical motor, the
    /// fixed `motor.max_speed_rad_s` otherwise, rad/s.
    pub loaded_max_speed_rad_s: f64,
    /// Tip Mach number at that speed.
    pub tip_mach: f64,
    /// Static thrust of one rotor at the top speed (direct BEM solve), N.
    pub max_thrust_per_rotor_n: f64,
    /// `4 T_max / (m g)`.
    pub thrust_to_weight: f64,
    /// Static rotor speed giving `m g / 4` (may exceed the top speed when T/W < 1), rad/s.
    pub hover_omega_rad_s: f64,
    /// Rotor torque at hover, N m.
    pub hover_torque_nm: f64,
    /// Total shaft power at hover, `4 Q omega`, W.
    pub hover_shaft_power_w: f64,
    /// Power drawn from the cells at hover (motors plus the pack's I^2 R), W; `None` without
    /// an electrical motor and battery, or when the pack cannot deliver it.
    pub hover_electrical_power_w: Option<f64>,
    /// Pack current at hover, A.
    pub hover_current_a: Option<f64>,
    /// Hover endurance on the usable energy, minutes.
    pub hover_endurance_min: Option<f64>,
    /// Current of one motor at full throttle, A.
    pub full_throttle_current_a: Option<f64>,
    /// The motor's continuous current limit, A.
    pub max_current_a: Option<f64>,
    /// The full-throttle operating point (electrical motors).
    pub full_throttle: Option<FullThrottle>,
    /// The hover operating point (electrical motors).
    pub hover: Option<HoverElectrical>,
}

/// How the rotor is driven.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Drive {
    /// Legacy: a fixed top speed, no electrical model.
    Fixed { max_speed_rad_s: f64 },
    /// DC motor on a battery.
    Electric {
        motor: MotorModel,
        battery: BatteryModel,
    },
}

/// A spec with every rule that needs no solve checked.
pub(crate) struct Resolved {
    pub rotor: Rotor,
    pub drive: Drive,
    pub mass: MassProperties,
    pub rotor_xy: [[f64; 2]; 4],
}

fn bad(origin: &str, field: &str, rule: impl Into<String>) -> SimError {
    SimError::invalid(origin, field, rule)
}

fn positive(origin: &str, field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(origin, field, format!("must be > 0 (got {v})")))
    }
}

fn non_negative(origin: &str, field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(bad(origin, field, format!("must be >= 0 (got {v})")))
    }
}

/// The electrical motor of a spec: `None` for a fixed-speed motor.
pub(crate) fn resolve_motor(spec: &VehicleSpec, origin: &str) -> Result<Option<MotorModel>, SimError> {
    let mo = &spec.motor;
    let inline = [
        ("motor.kv_rpm_per_v", mo.kv_rpm_per_v),
        ("motor.resistance_ohm", mo.resistance_ohm),
        ("motor.no_load_current_a", mo.no_load_current_a),
        ("motor.max_current_a", mo.max_current_a),
        ("motor.mass_kg", mo.mass_kg),
    ];
    let any_inline = inline.iter().any(|(_, v)| v.is_some());
    let kinds = [mo.max_speed_rad_s.is_some(), mo.catalogue.is_some(), any_inline];
    if kinds.iter().filter(|k| **k).count() != 1 {
        return Err(bad(
            origin,
            "motor",
            "give exactly one of: max_speed_rad_s (fixed top speed), catalogue = \"NAME\", or the \
             inline electrical motor (kv_rpm_per_v, resistance_ohm, no_load_current_a, max_current_a, mass_kg)",
        ));
    }
    if let Some(name) = &mo.catalogue {
        let m = power::motor_catalogue()
            .by_name(name)
            .map_err(|e| bad(origin, "motor.catalogue", e.to_string()))?;
        return Ok(Some(m.clone()));
    }
    if !any_inline {
        return Ok(None);
    }
    let mut v = [0.0; 5];
    for (k, (field, value)) in inline.iter().enumerate() {
        v[k] = value.ok_or_else(|| bad(origin, field, "required with an inline electrical motor"))?;
    }
    let m = MotorModel {
        name: "inline".into(),
        kv_rpm_per_v: v[0],
        resistance_ohm: v[1],
        no_load_current_a: v[2],
        max_current_a: v[3],
        mass_kg: v[4],
        source: String::new(),
    };
    m.validate(origin, "motor")?;
    Ok(Some(m))
}

/// The battery of a spec, with `mass_kg` = 0 when its mass is given as `mass.battery_kg`.
pub(crate) fn resolve_battery(
    spec: &VehicleSpec,
    origin: &str,
) -> Result<Option<(BatteryModel, bool)>, SimError> {
    let Some(b) = &spec.battery else {
        return Ok(None);
    };
    let inline = b.cells.is_some()
        || b.capacity_mah.is_some()
        || b.internal_resistance_ohm.is_some()
        || b.mass_kg.is_some();
    match (&b.catalogue, inline) {
        (Some(_), true) => Err(bad(
            origin,
            "battery",
            "give either catalogue = \"NAME\" or the inline pack (cells, capacity_mah, \
             internal_resistance_ohm, mass_kg), not both",
        )),
        (Some(name), false) => {
            let m = power::battery_catalogue()
                .by_name(name)
                .map_err(|e| bad(origin, "battery.catalogue", e.to_string()))?;
            Ok(Some((m.clone(), true)))
        }
        (None, _) => {
            let need = |f: &str, v: Option<f64>| {
                v.ok_or_else(|| {
                    bad(
                        origin,
                        f,
                        "required with an inline battery (or give catalogue = \"NAME\")",
                    )
                })
            };
            let cells = b.cells.ok_or_else(|| {
                bad(
                    origin,
                    "battery.cells",
                    "required with an inline battery (or give catalogue = \"NAME\")",
                )
            })?;
            let m = BatteryModel {
                name: "inline".into(),
                cells,
                capacity_mah: need("battery.capacity_mah", b.capacity_mah)?,
                internal_resistance_ohm: need("battery.internal_resistance_ohm", b.internal_resistance_ohm)?,
                mass_kg: b.mass_kg.unwrap_or(0.0),
                source: String::new(),
            };
            m.validate(origin, "battery")?;
            Ok(Some((m, b.mass_kg.is_some())))
        }
    }
}

/// Every rule that needs no rotor solve; builds the rotor and the mass model.
pub(crate) fn resolve(spec: &VehicleSpec, origin: &str) -> Result<Resolved, SimError> {
    if spec.name.trim().is_empty() {
        return Err(bad(origin, "name", "must not be empty"));
    }
    positive(origin, "arm_length_m", spec.arm_length_m)?;
    let m = &spec.mass;
    non_negative(origin, "mass.hub_kg", m.hub_kg)?;
    non_negative(origin, "mass.arm_kg_per_m", m.arm_kg_per_m)?;
    non_negative(origin, "mass.avionics_kg", m.avionics_kg)?;
    if let Some(b) = m.battery_kg {
        non_negative(origin, "mass.battery_kg", b)?;
    }
    non_negative(origin, "mass.payload_kg", m.payload_kg)?;
    if let Some(k) = m.motor_kg {
        non_negative(origin, "mass.motor_kg", k)?;
    }
    non_negative(origin, "mass.rotor_kg", m.rotor_kg)?;
    positive(origin, "mass.reference_radius_m", m.reference_radius_m)?;
    for (k, v) in m.body_size_m.iter().enumerate() {
        positive(origin, &format!("mass.body_size_m[{k}]"), *v)?;
    }
    let mo = &spec.motor;
    non_negative(origin, "motor.min_speed_rad_s", mo.min_speed_rad_s)?;
    positive(origin, "motor.time_constant_s", mo.time_constant_s)?;

    let motor = resolve_motor(spec, origin)?;
    let battery = resolve_battery(spec, origin)?;
    // masses: the motor's from the electrical motor, else mass.motor_kg (scaled)
    let (motor_kg, motor_scales) = match (&motor, m.motor_kg) {
        (Some(_), Some(_)) => {
            return Err(bad(
                origin,
                "mass.motor_kg",
                "must be omitted with an electrical motor (its mass is motor.mass_kg or the catalogue's)",
            ));
        }
        (Some(em), None) => (em.mass_kg, false),
        (None, Some(k)) => (k, true),
        (None, None) => {
            return Err(bad(
                origin,
                "mass.motor_kg",
                "missing field: required with a fixed-speed motor (motor.max_speed_rad_s)",
            ));
        }
    };
    let battery_kg = match (&battery, m.battery_kg) {
        (Some((_, true)), Some(_)) => {
            return Err(bad(
                origin,
                "mass.battery_kg",
                "must be omitted when [battery] gives the pack's mass (catalogue or battery.mass_kg)",
            ));
        }
        (Some((b, true)), None) => b.mass_kg,
        (_, Some(k)) => k,
        (_, None) => {
            return Err(bad(
                origin,
                "mass.battery_kg",
                "missing field `battery_kg`: required unless [battery] gives the pack's mass \
                 (catalogue = \"NAME\" or battery.mass_kg)",
            ));
        }
    };
    let drive = match (motor, battery) {
        (Some(motor), Some((mut battery, _))) => {
            battery.mass_kg = battery_kg;
            Drive::Electric { motor, battery }
        }
        (Some(_), None) => {
            return Err(bad(
                origin,
                "battery",
                "an electrical motor needs a [battery] section (catalogue = \"NAME\" or cells, \
                 capacity_mah, internal_resistance_ohm) for its voltage",
            ));
        }
        (None, _) => {
            let w = mo
                .max_speed_rad_s
                .expect("resolve_motor: fixed motor has max_speed_rad_s");
            positive(origin, "motor.max_speed_rad_s", w)?;
            if mo.min_speed_rad_s >= w {
                return Err(bad(
                    origin,
                    "motor.min_speed_rad_s",
                    "must be below motor.max_speed_rad_s",
                ));
            }
            Drive::Fixed { max_speed_rad_s: w }
        }
    };

    let r = &spec.rotor;
    let rotor = match r.blade {
        BladeKind::Apc10x47 => {
            for (f, given) in [
                ("rotor.radius_m", r.radius_m.is_some()),
                ("rotor.chord_scale", r.chord_scale.is_some()),
                ("rotor.pitch_delta_deg", r.pitch_delta_deg.is_some()),
                ("rotor.blades", r.blades.is_some()),
            ] {
                if given {
                    return Err(bad(origin, f, "only allowed with blade = \"parametric\""));
                }
            }
            Rotor::apc_10x4_7()
        }
        BladeKind::Parametric => {
            let need = |f: &str, v: Option<f64>| {
                v.ok_or_else(|| bad(origin, f, "required with blade = \"parametric\""))
            };
            let blade = ParametricBlade {
                radius_m: need("rotor.radius_m", r.radius_m)?,
                chord_scale: need("rotor.chord_scale", r.chord_scale)?,
                pitch_delta_deg: need("rotor.pitch_delta_deg", r.pitch_delta_deg)?,
                blades: r
                    .blades
                    .ok_or_else(|| bad(origin, "rotor.blades", "required with blade = \"parametric\""))?,
            };
            positive(origin, "rotor.radius_m", blade.radius_m)?;
            positive(origin, "rotor.chord_scale", blade.chord_scale)?;
            // the one check of the parametric ranges lives in the rotor crate
            if let Err(e) = blade.validate() {
                let (field, rule) = match &e {
                    flyby_rotor::RotorError::Invalid { field, rule, value } => {
                        (format!("rotor.{field}"), format!("{rule} (got {value})"))
                    }
                    other => ("rotor".to_string(), other.to_string()),
                };
                return Err(bad(origin, &field, rule));
            }
            Rotor::parametric(&blade).map_err(|source| SimError::Rotor {
                origin: origin.to_string(),
                source,
            })?
        }
    };
    let rotor_xy = spec.layout.rotor_xy(spec.arm_length_m);
    let mass = mass::mass_properties(&mass::MassInputs {
        central_kg: m.hub_kg + m.avionics_kg + battery_kg + m.payload_kg,
        body_size_m: m.body_size_m,
        arm_kg_per_m: m.arm_kg_per_m,
        arm_length_m: spec.arm_length_m,
        motor_kg_ref: motor_kg,
        motor_scales,
        rotor_kg_ref: m.rotor_kg,
        reference_radius_m: m.reference_radius_m,
        radius_m: rotor.radius(),
        chord_scale: r.chord_scale.unwrap_or(1.0),
        blades: rotor.blades(),
        rotor_xy: &rotor_xy,
    });
    if mass.total_kg.is_nan() || mass.total_kg <= 0.0 {
        return Err(bad(origin, "mass", "total mass must be > 0"));
    }
    Ok(Resolved {
        rotor,
        drive,
        mass,
        rotor_xy,
    })
}

/// Static thrust and torque of the rotor at `omega` (direct BEM solve, V = 0). Beyond the
/// solve's range (tip Mach [`limits::SOLVE_TIP_MACH_MAX`]) the curve is continued as
/// `omega^2` from the last point the model holds (constant CT and CQ): only a design whose tip
/// Mach margin is already violated gets there, and the continuation keeps its other margins
/// finite and monotone for the search, instead of turning the genome into an error.
fn static_tq(rotor: &Rotor, omega: f64, origin: &str) -> Result<(f64, f64), SimError> {
    let w_model = limits::omega_at_tip_mach(rotor.radius(), limits::SOLVE_TIP_MACH_MAX) * (1.0 - 1e-9);
    let w = omega.min(w_model);
    let p = rotor.solve(0.0, w, RHO).map_err(|source| SimError::Rotor {
        origin: origin.to_string(),
        source,
    })?;
    let k = if omega > w { (omega / w).powi(2) } else { 1.0 };
    Ok((p.thrust_n * k, p.torque_nm * k))
}

/// Wraps a root-finder message as an error of the spec.
struct RootError(SimError);
impl From<String> for RootError {
    fn from(s: String) -> Self {
        RootError(SimError::invalid("vehicle", "motor", s))
    }
}
impl From<SimError> for RootError {
    fn from(e: SimError) -> Self {
        RootError(e)
    }
}

/// [`feasibility`] on an already resolved spec.
pub(crate) fn evaluate(
    spec: &VehicleSpec,
    res: &Resolved,
    lim: &FeasibilityLimits,
    origin: &str,
) -> Result<Feasibility, SimError> {
    lim.validate()?;
    let rotor = &res.rotor;
    let radius = rotor.radius();
    let weight = res.mass.total_kg * GRAVITY;
    let hub_distance = spec.layout.neighbour_distance(spec.arm_length_m);
    let clearance = 2.0 * radius * (1.0 + lim.rotor_clearance_min) / hub_distance - 1.0;

    let (w_top, full) = match &res.drive {
        Drive::Fixed { max_speed_rad_s } => (*max_speed_rad_s, None),
        Drive::Electric { motor, battery } => {
            let ft = power::full_throttle(motor, battery, 4, |w| {
                static_tq(rotor, w, origin).map(|p| p.1).map_err(RootError)
            })
            .map_err(|e: RootError| match e.0 {
                SimError::Invalid { field, rule, .. } => SimError::invalid(origin, &field, rule),
                other => other,
            })?;
            (ft.omega_rad_s, Some(ft))
        }
    };
    if w_top.is_nan() || w_top <= 0.0 {
        return Err(bad(
            origin,
            "motor",
            format!("top speed {w_top} rad/s must be > 0"),
        ));
    }
    let tip_mach = limits::tip_mach(radius, w_top);
    let (t_max, _) = static_tq(rotor, w_top, origin)?;
    let tw = 4.0 * t_max / weight;
    if !tw.is_finite() {
        return Err(bad(origin, "thrust_to_weight", format!("is not finite ({tw})")));
    }
    // hover: static thrust = weight / 4, searched beyond the top speed if T/W < 1
    let t_hover = weight / 4.0;
    let mut hi = w_top;
    let mut t_hi = t_max;
    for _ in 0..12 {
        if t_hi >= t_hover {
            break;
        }
        hi *= 1.5;
        t_hi = static_tq(rotor, hi, origin)?.0;
    }
    if t_hi < t_hover {
        return Err(bad(
            origin,
            "thrust_to_weight",
            format!("the rotor gives {t_hi:.3} N at {hi:.0} rad/s, below the hover thrust {t_hover:.3} N"),
        ));
    }
    let w_hover = power::illinois(
        &mut |w| -> Result<f64, RootError> { Ok(static_tq(rotor, w, origin)?.0 - t_hover) },
        0.0,
        hi,
        1e-9 * hi,
    )
    .map_err(|e| e.0)?;
    let (_, q_hover) = static_tq(rotor, w_hover, origin)?;
    let hover = match &res.drive {
        Drive::Electric { motor, battery } => power::hover_electrical(motor, battery, 4, w_hover, q_hover),
        Drive::Fixed { .. } => None,
    };
    let (motor_current, max_current) = match (&res.drive, &full) {
        (Drive::Electric { motor, .. }, Some(ft)) => (
            ft.motor_current_a / motor.max_current_a - 1.0,
            Some(motor.max_current_a),
        ),
        _ => (0.0, None),
    };
    Ok(Feasibility {
        margins: Margins {
            rotor_clearance: clearance,
            tip_mach: tip_mach / lim.tip_mach_max - 1.0,
            thrust_to_weight: lim.thrust_to_weight_min / tw.max(1e-12) - 1.0,
            motor_current,
        },
        mass_kg: res.mass.total_kg,
        span_m: 2.0 * (spec.arm_length_m + radius),
        rotor_radius_m: radius,
        blades: rotor.blades(),
        hub_distance_m: hub_distance,
        loaded_max_speed_rad_s: w_top,
        tip_mach,
        max_thrust_per_rotor_n: t_max,
        thrust_to_weight: tw,
        hover_omega_rad_s: w_hover,
        hover_torque_nm: q_hover,
        hover_shaft_power_w: 4.0 * q_hover * w_hover,
        hover_electrical_power_w: hover.map(|h| h.electrical_power_w),
        hover_current_a: hover.map(|h| h.battery_current_a),
        hover_endurance_min: hover.map(|h| h.endurance_min),
        full_throttle_current_a: full.map(|f| f.motor_current_a),
        max_current_a: max_current,
        full_throttle: full,
        hover,
    })
}

/// Checks `spec` and returns its constraint margins and physical numbers without building
/// lookup tables (see the module docs). `Err` for invalid input (a negative mass, NaN, an
/// unknown catalogue entry, a double definition, invalid limits); a design that is valid but
/// infeasible is `Ok` with a positive margin.
pub fn feasibility(spec: &VehicleSpec, limits: &FeasibilityLimits) -> Result<Feasibility, SimError> {
    let origin = spec.name.as_str();
    let res = resolve(spec, origin)?;
    evaluate(spec, &res, limits, origin)
}

/// The error [`crate::Vehicle::from_spec`] gives for the first positive margin (clearance,
/// tip Mach, thrust-to-weight, motor current), naming the field with the numbers.
pub(crate) fn first_violation(
    res: &Resolved,
    f: &Feasibility,
    lim: &FeasibilityLimits,
    origin: &str,
) -> Option<SimError> {
    let g = &f.margins;
    let radius = f.rotor_radius_m;
    if g.rotor_clearance > 0.0 {
        let need = 2.0 * radius * (1.0 + lim.rotor_clearance_min);
        return Some(bad(
            origin,
            "arm_length_m",
            format!(
                "rotors overlap: neighbouring hubs are {:.4} m apart but two rotors of radius {radius:.4} m need at least {need:.4} m (arm_length_m >= {:.4})",
                f.hub_distance_m,
                need / std::f64::consts::SQRT_2
            ),
        ));
    }
    if g.tip_mach > 0.0 {
        let w_lim = limits::omega_at_tip_mach(radius, lim.tip_mach_max);
        return Some(match &res.drive {
            Drive::Fixed { .. } => bad(
                origin,
                "motor.max_speed_rad_s",
                format!(
                    "{:.1} rad/s must not exceed the rotor table's top speed {w_lim:.1} rad/s (tip Mach {})",
                    f.loaded_max_speed_rad_s, lim.tip_mach_max
                ),
            ),
            Drive::Electric { motor, .. } => bad(
                origin,
                "motor",
                format!(
                    "the loaded top speed {:.1} rad/s of motor {} (tip Mach {:.3}) must not exceed {w_lim:.1} rad/s (tip Mach {})",
                    f.loaded_max_speed_rad_s, motor.name, f.tip_mach, lim.tip_mach_max
                ),
            ),
        });
    }
    if g.thrust_to_weight > 0.0 {
        return Some(bad(
            origin,
            "thrust_to_weight",
            format!(
                "must be >= {}: 4 x {:.3} N static thrust at the top speed {:.1} rad/s vs weight {:.3} N gives {:.3}",
                lim.thrust_to_weight_min,
                f.max_thrust_per_rotor_n,
                f.loaded_max_speed_rad_s,
                f.mass_kg * GRAVITY,
                f.thrust_to_weight
            ),
        ));
    }
    if g.motor_current > 0.0 {
        return Some(bad(
            origin,
            "motor.max_current_a",
            format!(
                "full-throttle current {:.2} A per motor exceeds the motor's limit {:.2} A",
                f.full_throttle_current_a.unwrap_or(f64::NAN),
                f.max_current_a.unwrap_or(f64::NAN)
            ),
        ));
    }
    None
}
