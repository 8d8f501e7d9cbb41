//! Vehicle morphology (what a TOML file or the co-design genome describes) and the quantities
//! derived from it once: rotor lookup table, mass and inertia, allocation matrix, thrust and
//! torque limits, hover trim.

pub mod layout;
pub mod mass;

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::rotor_api::{ParametricBlade, Rotor, RotorTable, TableSpec};
pub use layout::Layout;
pub use mass::MassProperties;

/// Standard gravity used everywhere in the simulator, m/s^2.
pub const GRAVITY: f64 = 9.81;
/// Air density, kg/m^3.
pub const RHO: f64 = 1.225;

/// The default 450-class quad with APC 10x4.7 SF rotors (`configs/vehicles/quad450.toml`).
pub const DEFAULT_450_TOML: &str = include_str!("../../../../configs/vehicles/quad450.toml");
/// A Crazyflie 2.x class micro quad (`configs/vehicles/crazyflie.toml`).
pub const CRAZYFLIE_TOML: &str = include_str!("../../../../configs/vehicles/crazyflie.toml");

/// Which blade the rotor uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BladeKind {
    /// The measured UIUC APC 10x4.7 Slow Flyer geometry, unscaled.
    #[serde(rename = "apc-10x4.7")]
    Apc10x47,
    /// The rotor crate's parametric blade (base geometry scaled to radius/chord/pitch).
    #[serde(rename = "parametric")]
    Parametric,
}

/// `[rotor]`: the blade.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotorSpec {
    pub blade: BladeKind,
    /// Tip radius, m (parametric only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    /// Chord multiplier on the base blade (parametric only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chord_scale: Option<f64>,
    /// Collective pitch added to the base twist, degrees (parametric only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pitch_delta_deg: Option<f64>,
    /// Blade count (parametric only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blades: Option<u32>,
}

/// `[motor]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorSpec {
    /// Maximum rotor speed, rad/s.
    pub max_speed_rad_s: f64,
    /// Idle (minimum) rotor speed while armed, rad/s.
    pub min_speed_rad_s: f64,
    /// First-order time constant of the speed response (paper eq. 6), s.
    pub time_constant_s: f64,
}

/// `[mass]`: the mass model's inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MassSpec {
    /// Centre plates and standoffs, kg.
    pub hub_kg: f64,
    /// Arm mass per metre of arm, kg/m (each of four arms).
    pub arm_kg_per_m: f64,
    /// Flight controller, ESCs, receiver, wiring, kg.
    pub avionics_kg: f64,
    pub battery_kg: f64,
    pub payload_kg: f64,
    /// One motor at the reference rotor radius, kg.
    pub motor_kg: f64,
    /// One two-bladed rotor at the reference radius and chord scale 1, kg.
    pub rotor_kg: f64,
    /// Rotor radius at which `motor_kg` and `rotor_kg` hold, m.
    pub reference_radius_m: f64,
    /// Size [x, y, z] of the central cuboid holding hub, avionics, battery and payload, m.
    pub body_size_m: [f64; 3],
}

/// A complete morphology, as read from `configs/vehicles/*.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    pub name: String,
    pub layout: Layout,
    /// Centre-to-motor distance, m.
    pub arm_length_m: f64,
    pub rotor: RotorSpec,
    pub motor: MotorSpec,
    pub mass: MassSpec,
}

impl VehicleSpec {
    /// Parses a TOML vehicle description; `origin` names it in errors (usually the path).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<VehicleSpec, SimError> {
        toml::from_str(text).map_err(|e| SimError::from_toml(origin, text, e))
    }
}

/// Quantities derived once per morphology.
#[derive(Clone, Debug, Serialize)]
pub struct Derived {
    /// Static thrust of one rotor at the motor's maximum speed, N.
    pub max_thrust_per_rotor_n: f64,
    /// Rotor drag torque over thrust at hover (the mixer's yaw coefficient), m.
    pub torque_to_thrust_m: f64,
    /// Static rotor speed that gives m g / 4 per rotor, rad/s.
    pub hover_omega_rad_s: f64,
    /// Thrust per rotor at hover, N.
    pub hover_thrust_per_rotor_n: f64,
    /// Total shaft power at hover (4 Q omega), W.
    pub hover_power_w: f64,
    /// 4 T_max / (m g).
    pub thrust_to_weight: f64,
    /// Roll/pitch torque that a unit command asks for (reachable at half collective), N m.
    pub torque_max_xy_nm: f64,
    /// Yaw torque that a unit command asks for, N m.
    pub torque_max_z_nm: f64,
    /// Top speed of the rotor table grid (tip Mach limit), rad/s.
    pub table_omega_max_rad_s: f64,
}

/// Number of segments of the inverted static thrust curve.
pub(crate) const INV_SEGMENTS: usize = 1024;

/// A validated vehicle with everything the dynamics need.
#[derive(Clone)]
pub struct Vehicle {
    pub spec: VehicleSpec,
    /// Where the spec came from (file path or "embedded:...").
    pub origin: String,
    pub mass: MassProperties,
    pub derived: Derived,
    /// Rotor hub positions (x, y) in the body frame, m.
    pub rotor_xy: [[f64; 2]; 4],
    /// Effectiveness matrix B: rotor thrusts -> [T, tau_x, tau_y, tau_z].
    pub effectiveness: [[f64; 4]; 4],
    /// Allocation matrix A = B^-1: [T, tau_x, tau_y, tau_z] -> rotor thrusts.
    pub allocation: [[f64; 4]; 4],
    rotor: Arc<Rotor>,
    table: Arc<RotorTable>,
    pub(crate) sim_table: Arc<crate::dynamics::table::SimTable>,
    /// omega at u = sqrt(T / T_max) = j / INV_SEGMENTS on the static (V = 0) curve.
    pub(crate) inverse_omega: Arc<[f32]>,
}

impl std::fmt::Debug for Vehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Vehicle")
            .field("origin", &self.origin)
            .field("spec", &self.spec)
            .field("mass", &self.mass)
            .field("derived", &self.derived)
            .finish_non_exhaustive()
    }
}

impl Vehicle {
    /// The bundled 450-class quad with APC 10x4.7 rotors (no files needed).
    pub fn default_450() -> Vehicle {
        Vehicle::from_toml_str(DEFAULT_450_TOML, "embedded:quad450.toml")
            .expect("embedded quad450.toml is valid (tested)")
    }

    /// The bundled Crazyflie-class preset.
    pub fn crazyflie() -> Vehicle {
        Vehicle::from_toml_str(CRAZYFLIE_TOML, "embedded:crazyflie.toml")
            .expect("embedded crazyflie.toml is valid (tested)")
    }

    /// Loads and validates a vehicle file.
    pub fn from_file(path: &Path) -> Result<Vehicle, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Vehicle::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates a vehicle description.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Vehicle, SimError> {
        Vehicle::from_spec(VehicleSpec::from_toml_str(text, origin)?, origin)
    }

    /// Validates a morphology and derives everything the dynamics need (builds the BEM table).
    pub fn from_spec(spec: VehicleSpec, origin: &str) -> Result<Vehicle, SimError> {
        let bad = |field: &str, rule: String| SimError::invalid(origin, field, rule);
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be > 0 (got {v})")))
            }
        };
        let non_negative = |field: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, format!("must be >= 0 (got {v})")))
            }
        };
        if spec.name.trim().is_empty() {
            return Err(bad("name", "must not be empty".into()));
        }
        positive("arm_length_m", spec.arm_length_m)?;
        let m = &spec.mass;
        non_negative("mass.hub_kg", m.hub_kg)?;
        non_negative("mass.arm_kg_per_m", m.arm_kg_per_m)?;
        non_negative("mass.avionics_kg", m.avionics_kg)?;
        non_negative("mass.battery_kg", m.battery_kg)?;
        non_negative("mass.payload_kg", m.payload_kg)?;
        non_negative("mass.motor_kg", m.motor_kg)?;
        non_negative("mass.rotor_kg", m.rotor_kg)?;
        positive("mass.reference_radius_m", m.reference_radius_m)?;
        for (k, v) in m.body_size_m.iter().enumerate() {
            positive(&format!("mass.body_size_m[{k}]"), *v)?;
        }
        let mo = &spec.motor;
        positive("motor.max_speed_rad_s", mo.max_speed_rad_s)?;
        non_negative("motor.min_speed_rad_s", mo.min_speed_rad_s)?;
        if mo.min_speed_rad_s >= mo.max_speed_rad_s {
            return Err(bad(
                "motor.min_speed_rad_s",
                "must be below motor.max_speed_rad_s".into(),
            ));
        }
        positive("motor.time_constant_s", mo.time_constant_s)?;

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
                        return Err(bad(f, "only allowed with blade = \"parametric\"".into()));
                    }
                }
                Rotor::apc_10x4_7()
            }
            BladeKind::Parametric => {
                let need = |f: &str, v: Option<f64>| {
                    v.ok_or_else(|| bad(f, "required with blade = \"parametric\"".into()))
                };
                let radius_m = need("rotor.radius_m", r.radius_m)?;
                let chord_scale = need("rotor.chord_scale", r.chord_scale)?;
                let pitch_delta_deg = need("rotor.pitch_delta_deg", r.pitch_delta_deg)?;
                let blades = r
                    .blades
                    .ok_or_else(|| bad("rotor.blades", "required with blade = \"parametric\"".into()))?;
                positive("rotor.radius_m", radius_m)?;
                positive("rotor.chord_scale", chord_scale)?;
                if !pitch_delta_deg.is_finite() || pitch_delta_deg.abs() > 30.0 {
                    return Err(bad(
                        "rotor.pitch_delta_deg",
                        format!("must lie in [-30, 30] (got {pitch_delta_deg})"),
                    ));
                }
                if !(2..=4).contains(&blades) {
                    return Err(bad("rotor.blades", format!("must lie in 2..=4 (got {blades})")));
                }
                Rotor::parametric(&ParametricBlade {
                    radius_m,
                    chord_scale,
                    pitch_delta_deg,
                    blades,
                })
                .map_err(|source| SimError::Rotor {
                    origin: origin.to_string(),
                    source,
                })?
            }
        };
        let radius = rotor.radius();
        let chord_scale = r.chord_scale.unwrap_or(1.0);
        let blades = rotor.blades();

        // rotors must not overlap their neighbours
        let gap = spec.layout.neighbour_distance(spec.arm_length_m);
        if gap <= 2.0 * radius {
            return Err(bad(
                "arm_length_m",
                format!(
                    "rotors overlap: neighbouring hubs are {gap:.4} m apart but two rotors of radius {radius:.4} m need more than {:.4} m (arm_length_m > {:.4})",
                    2.0 * radius,
                    2.0 * radius / std::f64::consts::SQRT_2
                ),
            ));
        }

        let rotor_xy = spec.layout.rotor_xy(spec.arm_length_m);
        let mass = mass::mass_properties(&mass::MassInputs {
            central_kg: m.hub_kg + m.avionics_kg + m.battery_kg + m.payload_kg,
            body_size_m: m.body_size_m,
            arm_kg_per_m: m.arm_kg_per_m,
            arm_length_m: spec.arm_length_m,
            motor_kg_ref: m.motor_kg,
            rotor_kg_ref: m.rotor_kg,
            reference_radius_m: m.reference_radius_m,
            radius_m: radius,
            chord_scale,
            blades,
            rotor_xy: &rotor_xy,
        });
        if mass.total_kg <= 0.0 {
            return Err(bad("mass", "total mass must be > 0".into()));
        }

        let (table, sim_table) = cached_tables(&rotor).map_err(|e| match e {
            Some(source) => SimError::Rotor {
                origin: origin.to_string(),
                source,
            },
            None => bad("rotor", "the rotor table's grid is inconsistent".into()),
        })?;
        let table_wmax = f64::from(table.omega_max());
        if mo.max_speed_rad_s > table_wmax * (1.0 + 1e-6) {
            return Err(bad(
                "motor.max_speed_rad_s",
                format!("must not exceed the rotor table's top speed {table_wmax:.1} rad/s (tip Mach 0.7)"),
            ));
        }
        let static_thrust = |w: f64| f64::from(table.lookup(0.0, w as f32).0);
        let t_max = static_thrust(mo.max_speed_rad_s);
        let weight = mass.total_kg * GRAVITY;
        let tw = 4.0 * t_max / weight;
        if tw.is_nan() || tw < 1.0 {
            return Err(bad(
                "thrust_to_weight",
                format!(
                    "must be >= 1: 4 x {t_max:.3} N static thrust at motor.max_speed_rad_s vs weight {weight:.3} N gives {tw:.3}"
                ),
            ));
        }
        let t_hover = weight / 4.0;
        let w_hover = bisect(
            |w| static_thrust(w) - t_hover,
            mo.min_speed_rad_s,
            mo.max_speed_rad_s,
        );
        let (t_h, q_h) = table.lookup(0.0, w_hover as f32);
        let (t_h, q_h) = (f64::from(t_h), f64::from(q_h));
        if !(t_h > 0.0 && q_h > 0.0) {
            return Err(bad(
                "rotor",
                format!("table gives non-positive hover thrust/torque ({t_h}, {q_h})"),
            ));
        }
        if static_thrust(mo.min_speed_rad_s) > t_hover {
            return Err(bad(
                "motor.min_speed_rad_s",
                "idle thrust alone exceeds the hover thrust".into(),
            ));
        }
        let kappa = q_h / t_h;
        let effectiveness = layout::effectiveness(&rotor_xy, kappa);
        let allocation = layout::invert4(&effectiveness)
            .ok_or_else(|| bad("layout", "allocation matrix is singular".into()))?;
        let torque_max_xy_nm = rotor_xy.iter().map(|p| p[1].abs()).sum::<f64>() * t_max / 2.0;
        let torque_max_z_nm = 4.0 * kappa * t_max / 2.0;

        // inverted static thrust curve: omega(u), u = sqrt(T / T_max) on a uniform grid
        let inverse_omega: Vec<f32> = (0..=INV_SEGMENTS)
            .map(|j| {
                let u = j as f64 / INV_SEGMENTS as f64;
                let target = u * u * t_max;
                let w = bisect(|w| static_thrust(w) - target, 0.0, mo.max_speed_rad_s);
                w.clamp(mo.min_speed_rad_s, mo.max_speed_rad_s) as f32
            })
            .collect();

        let derived = Derived {
            max_thrust_per_rotor_n: t_max,
            torque_to_thrust_m: kappa,
            hover_omega_rad_s: w_hover,
            hover_thrust_per_rotor_n: t_h,
            hover_power_w: 4.0 * q_h * w_hover,
            thrust_to_weight: tw,
            torque_max_xy_nm,
            torque_max_z_nm,
            table_omega_max_rad_s: table_wmax,
        };
        tracing::debug!(origin, ?derived, "vehicle built");
        Ok(Vehicle {
            spec,
            origin: origin.to_string(),
            mass,
            derived,
            rotor_xy,
            effectiveness,
            allocation,
            rotor: Arc::new(rotor),
            sim_table,
            table,
            inverse_omega: inverse_omega.into(),
        })
    }

    /// The rotor (blade + airfoil) the tables were built from.
    pub fn rotor(&self) -> &Rotor {
        &self.rotor
    }

    /// The rotor's BEM lookup table, shared by every environment of this vehicle.
    pub fn table(&self) -> &RotorTable {
        &self.table
    }

    /// Rotor speed command for a thrust demand (inverse of the static thrust curve), rad/s.
    pub fn omega_for_thrust(&self, thrust_n: f32) -> f32 {
        inverse_lookup(
            &self.inverse_omega,
            thrust_n * (1.0 / self.derived.max_thrust_per_rotor_n as f32),
        )
    }
}

type Tables = (Arc<RotorTable>, Arc<crate::dynamics::table::SimTable>);

/// BEM tables by rotor geometry hash and grid: co-design builds many vehicles that share a
/// rotor, and a table takes about a second to solve. At most 32 entries are kept.
fn cached_tables(rotor: &Rotor) -> Result<Tables, Option<flyby_rotor::RotorError>> {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static CACHE: OnceLock<Mutex<HashMap<String, Tables>>> = OnceLock::new();
    let spec = TableSpec::for_rotor(rotor);
    let key = format!("{}|{spec:?}", rotor.geometry_hash());
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(t) = cache.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
        return Ok(t.clone());
    }
    let table = RotorTable::build(rotor, &spec).map_err(Some)?;
    let sim = crate::dynamics::table::SimTable::new(&table).ok_or(None)?;
    let entry = (Arc::new(table), Arc::new(sim));
    let mut map = cache.lock().unwrap_or_else(|e| e.into_inner());
    if map.len() >= 32 {
        map.clear();
    }
    map.insert(key, entry.clone());
    Ok(entry)
}

/// omega(u) with u = sqrt(T / T_max), linear in u between grid points.
#[inline(always)]
pub(crate) fn inverse_lookup<R: crate::lanes::Real>(inv: &[f32], t_over_tmax: R) -> R {
    let u = t_over_tmax.max(R::splat(0.0)).sqrt().min(R::splat(1.0));
    let x = u * R::splat(INV_SEGMENTS as f32);
    let k = R::i_clamp(x.to_i(), 0, INV_SEGMENTS as i32 - 1);
    let fr = x - R::i_to_f(k);
    debug_assert!(inv.len() == INV_SEGMENTS + 1);
    // SAFETY: 0 <= k <= INV_SEGMENTS - 1 by the clamp and `inv` always holds INV_SEGMENTS + 1
    // values (built in `Vehicle::from_spec`); unchecked loads let the batched step vectorise.
    let (a, b) = unsafe { (R::gather(inv, k, 0), R::gather(inv, k, 1)) };
    a + fr * (b - a)
}

/// Smallest root of an increasing function on [lo, hi] by bisection (clamped to the ends).
fn bisect(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    if f(lo) >= 0.0 {
        return lo;
    }
    if f(hi) <= 0.0 {
        return hi;
    }
    let (mut a, mut b) = (lo, hi);
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        if f(m) < 0.0 { a = m } else { b = m }
    }
    0.5 * (a + b)
}
