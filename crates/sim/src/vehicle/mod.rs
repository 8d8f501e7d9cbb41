//! Vehicle morphology (what a TOML file or the co-design genome describes) and the quantities
//! derived from it once: rotor lookup table, mass and inertia, allocation matrix, thrust and
//! torque limits, hover trim, and with an electrical motor and battery the loaded top speed,
//! hover power and endurance.
//!
//! Code map: `mod.rs` (file format, [`Vehicle`]), [`feasibility`] (every rule, constraint
//! margins without tables), [`power`] (DC motor, battery, catalogues), [`cache`]
//! ([`TableCache`]), [`mass`], [`layout`].

mod cache;
mod feasibility;
#[cfg_attr(not(feature = "testing"), allow(unreachable_pub))]
pub(crate) mod layout;
mod mass;
mod power;

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::rotor_api::{Rotor, RotorTable};
pub use cache::{TableCache, TableKey};
pub use feasibility::{Feasibility, FeasibilityLimits, Margins, feasibility};
pub use layout::Layout;
pub use mass::MassProperties;
pub use power::{
    BATTERIES_TOML, BatteryModel, Catalogue, FullThrottle, HoverElectrical, MOTORS_TOML, MotorModel,
    USABLE_FRACTION, battery_catalogue, full_throttle, motor_catalogue,
};
pub(crate) use power::{ESC_EFFICIENCY, pack_current_a};

/// Standard gravity used everywhere in the simulator, m/s^2.
pub(crate) const GRAVITY: f64 = 9.81;
/// Air density, kg/m^3.
pub(crate) const RHO: f64 = 1.225;

/// The default 450-class quad with APC 10x4.7 SF rotors (`configs/vehicles/quad450.toml`).
pub const DEFAULT_450_TOML: &str = include_str!("../../../../configs/vehicles/quad450.toml");
/// A Crazyflie 2.x class micro quad (`configs/vehicles/crazyflie.toml`).
pub const CRAZYFLIE_TOML: &str = include_str!("../../../../configs/vehicles/crazyflie.toml");

/// Bundled vehicles by name ([`VehicleSpec::preset`], [`Vehicle::preset`]): `quad450` (alias
/// `default`) and `crazyflie`.
pub const PRESETS: [(&str, &str); 3] = [
    ("quad450", DEFAULT_450_TOML),
    ("default", DEFAULT_450_TOML),
    ("crazyflie", CRAZYFLIE_TOML),
];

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

/// `[motor]`: the speed response plus exactly one of
/// - `max_speed_rad_s`: a fixed top speed (legacy; no electrical figures, `mass.motor_kg`
///   required and scaled with the rotor radius);
/// - `catalogue = "NAME"`: a motor of `configs/catalogue/motors.toml`;
/// - the inline electrical motor: `kv_rpm_per_v`, `resistance_ohm`, `no_load_current_a`,
///   `max_current_a`, `mass_kg` (all five).
///
/// With an electrical motor the top speed is the loaded one on the `[battery]` (required),
/// and `mass.motor_kg` must be omitted (the motor's mass is its own).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorSpec {
    /// Fixed maximum rotor speed, rad/s (legacy motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_speed_rad_s: Option<f64>,
    /// Idle (minimum) rotor speed while armed, rad/s.
    pub min_speed_rad_s: f64,
    /// First-order time constant of the speed response (paper eq. 6), s.
    pub time_constant_s: f64,
    /// Name of a motor catalogue entry.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub catalogue: Option<String>,
    /// Speed constant, rpm/V (inline electrical motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kv_rpm_per_v: Option<f64>,
    /// Winding resistance, ohm (inline electrical motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resistance_ohm: Option<f64>,
    /// No-load current, A (inline electrical motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub no_load_current_a: Option<f64>,
    /// Maximum continuous current, A (inline electrical motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_current_a: Option<f64>,
    /// Motor mass, kg (inline electrical motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_kg: Option<f64>,
}

/// `[battery]` (optional): `catalogue = "NAME"` (`configs/catalogue/batteries.toml`) or the
/// inline pack `cells`, `capacity_mah`, `internal_resistance_ohm` and its mass either as
/// `mass_kg` here or as `mass.battery_kg` (exactly one). A catalogue pack carries its mass,
/// so `mass.battery_kg` must then be omitted. Without `[battery]`, `mass.battery_kg` is
/// required and there are no electrical figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatterySpec {
    /// Name of a battery catalogue entry.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub catalogue: Option<String>,
    /// Cells in series (S count).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cells: Option<u32>,
    /// Rated capacity, mAh.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capacity_mah: Option<f64>,
    /// Pack internal resistance, ohm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub internal_resistance_ohm: Option<f64>,
    /// Pack mass, kg.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_kg: Option<f64>,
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
    /// Battery pack, kg: required without a `[battery]` that gives the mass, omitted with one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery_kg: Option<f64>,
    pub payload_kg: f64,
    /// One fixed-speed (legacy) motor at the reference rotor radius, kg (scaled with
    /// `(R / reference_radius_m)^2`); must be omitted with an electrical motor.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motor_kg: Option<f64>,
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
    /// The battery (optional; required with an electrical motor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery: Option<BatterySpec>,
    pub mass: MassSpec,
}

impl VehicleSpec {
    /// Parses a TOML vehicle description; `origin` names it in errors (usually the path).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<VehicleSpec, SimError> {
        toml::from_str(text).map_err(|e| SimError::from_toml(origin, text, e))
    }

    /// A bundled vehicle by name ([`PRESETS`]: `quad450` or `default`, `crazyflie`); an
    /// unknown name is an error listing the known ones.
    pub fn preset(name: &str) -> Result<VehicleSpec, SimError> {
        let text = preset_text(name)?;
        VehicleSpec::from_toml_str(text, &format!("embedded:{name}"))
    }

    /// Checks every rule of the spec that needs no rotor solve (names, ranges, the motor, the
    /// battery, the mass model); errors name `origin` and the field.
    pub fn check(&self, origin: &str) -> Result<(), SimError> {
        feasibility::resolve(self, origin).map(|_| ())
    }

    /// The key its rotor's table is kept under in a [`TableCache`] (and a store), without
    /// building the table.
    pub fn rotor_table_key(&self) -> Result<TableKey, SimError> {
        Ok(TableKey::for_rotor(&feasibility::resolve(self, "vehicle")?.rotor))
    }

    /// Checks that `bytes` are this vehicle's rotor table, as a server must before it keeps an
    /// upload others will fly on: at most the size the largest allowed table has, the rotor's
    /// geometry and its default grid (so `key` is [`VehicleSpec::rotor_table_key`]), intact
    /// (content hash), and `samples` grid nodes drawn with `seed` (plus the largest) equal to
    /// fresh BEM solves ([`RotorTable::verify_nodes`]). Errors name the rule.
    pub fn verify_rotor_table(
        &self,
        key: &TableKey,
        bytes: &[u8],
        samples: usize,
        seed: u64,
    ) -> Result<(), SimError> {
        // a header of a few hundred bytes, a grid block, then two f32 per node
        let most = 4096 + 8 * crate::rotor_api::limits::MAX_TABLE_NODES;
        let bad = |rule: String| SimError::invalid("table bytes", "rotor table", rule);
        if bytes.len() > most {
            return Err(bad(format!(
                "{} bytes, more than the largest table allowed ({most})",
                bytes.len()
            )));
        }
        let rotor = feasibility::resolve(self, "vehicle")?.rotor;
        if TableKey::for_rotor(&rotor) != *key {
            return Err(bad(format!("{key} is not this vehicle's rotor table")));
        }
        let table = crate::rotor_api::RotorTable::from_bytes(bytes, Some(&rotor)).map_err(|source| {
            SimError::Rotor {
                origin: "table bytes".into(),
                source,
            }
        })?;
        if TableKey::new(table.geometry_hash(), table.spec()) != *key {
            return Err(bad("the table's grid is not the rotor's default grid".into()));
        }
        table
            .verify_nodes(&rotor, samples, seed)
            .map_err(|source| SimError::Rotor {
                origin: "table bytes".into(),
                source,
            })
    }

    /// Replaces the motor by motor catalogue entry `index` (a genome's integer), keeping the
    /// speed response (`min_speed_rad_s`, `time_constant_s`); clears `mass.motor_kg` (the
    /// catalogue motor has its own mass). Errors name the index and the catalogue size.
    pub fn set_catalogue_motor(&mut self, index: usize) -> Result<(), SimError> {
        let m = motor_catalogue().get(index)?;
        self.motor = MotorSpec {
            catalogue: Some(m.name.clone()),
            min_speed_rad_s: self.motor.min_speed_rad_s,
            time_constant_s: self.motor.time_constant_s,
            max_speed_rad_s: None,
            kv_rpm_per_v: None,
            resistance_ohm: None,
            no_load_current_a: None,
            max_current_a: None,
            mass_kg: None,
        };
        self.mass.motor_kg = None;
        Ok(())
    }

    /// Replaces the battery by battery catalogue entry `index`; clears `mass.battery_kg`.
    pub fn set_catalogue_battery(&mut self, index: usize) -> Result<(), SimError> {
        let b = battery_catalogue().get(index)?;
        self.battery = Some(BatterySpec {
            catalogue: Some(b.name.clone()),
            ..BatterySpec::default()
        });
        self.mass.battery_kg = None;
        Ok(())
    }

    /// Whether the motor is electrical (a catalogue entry or inline), i.e. not a fixed top
    /// speed. Does not check the spec (see [`VehicleSpec::motor_model`]).
    pub fn is_electrical(&self) -> bool {
        self.motor.max_speed_rad_s.is_none()
    }

    /// The motor's catalogue name, `"inline"` for an inline electrical motor, `None` for a
    /// fixed-speed motor.
    pub fn motor_name(&self) -> Option<String> {
        match (&self.motor.catalogue, self.motor.kv_rpm_per_v) {
            (Some(n), _) => Some(n.clone()),
            (None, Some(_)) => Some("inline".into()),
            _ => None,
        }
    }

    /// The battery's catalogue name, `"inline"` for an inline pack, `None` without one.
    pub fn battery_name(&self) -> Option<String> {
        self.battery
            .as_ref()
            .map(|b| b.catalogue.clone().unwrap_or_else(|| "inline".into()))
    }

    /// The electrical motor this spec describes (catalogue entry or inline), `None` for a
    /// fixed-speed motor; errors for an unknown entry or an incomplete / double definition.
    pub fn motor_model(&self) -> Result<Option<MotorModel>, SimError> {
        feasibility::resolve_motor(self, &self.name)
    }

    /// The battery this spec describes, `None` without `[battery]` (an inline pack whose
    /// mass is `mass.battery_kg` has it filled in).
    pub fn battery_model(&self) -> Result<Option<BatteryModel>, SimError> {
        Ok(
            feasibility::resolve_battery(self, &self.name)?.map(|(mut b, own_mass)| {
                if !own_mass {
                    b.mass_kg = self.mass.battery_kg.unwrap_or(0.0);
                }
                b
            }),
        )
    }
}

fn preset_text(name: &str) -> Result<&'static str, SimError> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| {
            SimError::invalid(
                name,
                "vehicle",
                format!(
                    "unknown vehicle preset `{name}` (known: {}; or a path to a .toml file)",
                    PRESETS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
                ),
            )
        })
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
    /// Top rotor speed the dynamics use (static, full throttle): the loaded speed of an
    /// electrical motor on its battery, or the fixed `motor.max_speed_rad_s`, rad/s.
    pub loaded_max_speed_rad_s: f64,
    /// Tip Mach number at that speed.
    pub tip_mach: f64,
    /// Power drawn from the battery cells at hover (motors plus the pack's I^2 R loss), W;
    /// `None` for a fixed-speed motor.
    pub hover_electrical_power_w: Option<f64>,
    /// Pack current at hover, A.
    pub hover_current_a: Option<f64>,
    /// Hover endurance on the usable energy (capacity x nominal voltage x 0.8), minutes.
    pub hover_endurance_min: Option<f64>,
    /// Current of one motor at full throttle (loaded top speed, sagging pack), A.
    pub full_throttle_current_a: Option<f64>,
    /// Everything [`feasibility`] computed (margins with the default limits, direct BEM
    /// numbers; the table-based values above can differ from them by the table's
    /// interpolation error, about 1e-4).
    pub feasibility: Feasibility,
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
    table_hash: String,
    motor: Option<MotorModel>,
    battery: Option<BatteryModel>,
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
        Vehicle::preset("quad450").expect("embedded quad450.toml is valid (tested)")
    }

    /// The bundled Crazyflie-class preset.
    pub fn crazyflie() -> Vehicle {
        Vehicle::preset("crazyflie").expect("embedded crazyflie.toml is valid (tested)")
    }

    /// A bundled vehicle by name ([`PRESETS`]); an unknown name lists the known ones.
    pub fn preset(name: &str) -> Result<Vehicle, SimError> {
        let file = if name == "default" { "quad450" } else { name };
        Vehicle::from_toml_str(preset_text(name)?, &format!("embedded:{file}.toml"))
    }

    /// A preset name ([`PRESETS`]) or a vehicle file: anything ending in `.toml`, containing a
    /// path separator, or naming an existing file is read as a file.
    pub fn load(name_or_path: &str) -> Result<Vehicle, SimError> {
        let p = Path::new(name_or_path);
        if PRESETS.iter().any(|(n, _)| *n == name_or_path) {
            return Vehicle::preset(name_or_path);
        }
        if name_or_path.ends_with(".toml") || name_or_path.contains(std::path::MAIN_SEPARATOR) || p.is_file()
        {
            return Vehicle::from_file(p);
        }
        Vehicle::preset(name_or_path)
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

    /// Validates a morphology and derives everything the dynamics need, taking the rotor
    /// table from the process default cache ([`TableCache::global`]; built if absent).
    pub fn from_spec(spec: VehicleSpec, origin: &str) -> Result<Vehicle, SimError> {
        Vehicle::from_spec_with(spec, origin, TableCache::global())
    }

    /// [`Vehicle::from_spec`] with the rotor table taken from (or built into) `tables`.
    ///
    /// The rules are [`feasibility`]'s with its default limits: invalid input is its error,
    /// and a positive margin (rotors overlap, tip Mach above 0.7 at the top speed,
    /// thrust-to-weight below 1, full-throttle current above the motor's limit) is an error
    /// naming the field with the numbers. Then: idle thrust below hover, the table built.
    pub fn from_spec_with(spec: VehicleSpec, origin: &str, tables: &TableCache) -> Result<Vehicle, SimError> {
        let bad = |field: &str, rule: String| SimError::invalid(origin, field, rule);
        let res = feasibility::resolve(&spec, origin)?;
        let lim = FeasibilityLimits::vehicle();
        let feas = feasibility::evaluate(&spec, &res, &lim, origin)?;
        if let Some(e) = feasibility::first_violation(&res, &feas, &lim, origin) {
            return Err(e);
        }
        let mo = &spec.motor;
        let w_top = feas.loaded_max_speed_rad_s;
        if mo.min_speed_rad_s >= w_top {
            return Err(bad(
                "motor.min_speed_rad_s",
                format!("must be below the top speed {w_top:.1} rad/s"),
            ));
        }
        let feasibility::Resolved {
            rotor,
            drive,
            mass,
            rotor_xy,
        } = res;

        let ((table, sim_table), table_hash) = tables.tables_for(&rotor).map_err(|e| match e {
            Some(source) => SimError::Rotor {
                origin: origin.to_string(),
                source,
            },
            None => bad("rotor", "the rotor table's grid is inconsistent".into()),
        })?;
        let table_wmax = f64::from(table.omega_max());
        let static_thrust = |w: f64| f64::from(table.lookup(0.0, w as f32).0);
        let t_max = static_thrust(w_top);
        let weight = mass.total_kg * GRAVITY;
        let tw = 4.0 * t_max / weight;
        let t_hover = weight / 4.0;
        let w_hover = bisect(|w| static_thrust(w) - t_hover, mo.min_speed_rad_s, w_top);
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
                let w = bisect(|w| static_thrust(w) - target, 0.0, w_top);
                w.clamp(mo.min_speed_rad_s, w_top) as f32
            })
            .collect();

        let (motor, battery) = match drive {
            feasibility::Drive::Electric { motor, battery } => (Some(motor), Some(battery)),
            feasibility::Drive::Fixed { .. } => (None, None),
        };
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
            loaded_max_speed_rad_s: w_top,
            tip_mach: feas.tip_mach,
            hover_electrical_power_w: feas.hover_electrical_power_w,
            hover_current_a: feas.hover_current_a,
            hover_endurance_min: feas.hover_endurance_min,
            full_throttle_current_a: feas.full_throttle_current_a,
            feasibility: feas,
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
            table_hash,
            motor,
            battery,
            inverse_omega: inverse_omega.into(),
        })
    }

    /// The bytes of this vehicle's rotor table ([`RotorTable::to_bytes`]), e.g. for a store
    /// to persist a table it had to build; [`TableCache::insert_bytes`] takes them back.
    pub fn table_bytes(&self) -> Vec<u8> {
        self.table.to_bytes()
    }

    /// Content hash of the rotor table ([`RotorTable::content_hash`]).
    pub fn table_hash(&self) -> &str {
        &self.table_hash
    }

    /// The electrical motor (`None` for a fixed-speed motor).
    pub fn motor(&self) -> Option<&MotorModel> {
        self.motor.as_ref()
    }

    /// The battery (`None` without `[battery]` or with a fixed-speed motor).
    pub fn battery(&self) -> Option<&BatteryModel> {
        self.battery.as_ref()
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
