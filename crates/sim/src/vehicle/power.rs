//! DC motor and battery model, and the motor and battery catalogues.
//!
//! **Motor** (brushless DC, the usual three-constant model): speed constant `Kv` (rpm/V,
//! `Kv_rad = Kv 2 pi / 60` in rad/s/V, torque constant `Kt = 1 / Kv_rad` N m/A), winding
//! resistance `R`, no-load current `i0`. At terminal voltage `V` and speed `omega`:
//! `i = (V - omega / Kv_rad) / R`, shaft torque `Q_m = (i - i0) / Kv_rad`.
//!
//! **Battery**: `cells` in series at [`CELL_NOMINAL_V`] (3.7 V) each, pack internal resistance
//! `R_int`: terminal voltage `V = cells 3.7 - I R_int` for a pack current `I`. Usable energy
//! `capacity x nominal voltage x` [`USABLE_FRACTION`] (0.8: LiPo packs are not discharged
//! below about 20 %).
//!
//! **ESC**: ideal (lossless, [`ESC_EFFICIENCY`] = 1): at duty `d` the motor sees `d V` and the
//! battery gives `d I_motor`, so battery power = motor input power.
//!
//! **Full throttle** (`d = 1`, all `n` motors at the same speed): the pack voltage sags with
//! the current of every motor, `V = V_oc - n i R_int`, so `i = (V_oc - omega / Kv_rad) /
//! (R + n R_int)` exactly; the loaded top speed is the root of `Q_m(omega) = Q_rotor(omega)`
//! (static rotor torque), bracketed by 0 (stall: `Q_m > 0 = Q_rotor`) and the no-load speed
//! (`Q_m = 0 < Q_rotor`), found by the Illinois variant of regula falsi.
//!
//! **Hover**: per motor `i = Q_h Kv_rad + i0`, `V_m = omega_h / Kv_rad + i R`, input power
//! `V_m i`; the pack gives `P = n V_m i` at its terminals with current `I` solving
//! `(V_oc - I R_int) I = P`; electrical hover power (from the cells) `V_oc I = P + I^2 R_int`;
//! endurance `usable energy / electrical power` (minutes).

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::error::SimError;

/// Nominal LiPo cell voltage, V.
pub(crate) const CELL_NOMINAL_V: f64 = 3.7;
/// Share of the rated capacity that is used (LiPo packs are not discharged below ~20 %).
pub const USABLE_FRACTION: f64 = 0.8;
/// ESC efficiency: the ESC is modelled as lossless.
pub(crate) const ESC_EFFICIENCY: f64 = 1.0;

/// The bundled motor catalogue (`configs/catalogue/motors.toml`).
pub const MOTORS_TOML: &str = include_str!("../../../../configs/catalogue/motors.toml");
/// The bundled battery catalogue (`configs/catalogue/batteries.toml`).
pub const BATTERIES_TOML: &str = include_str!("../../../../configs/catalogue/batteries.toml");

/// A brushless DC motor (inline in a vehicle file or a catalogue entry).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorModel {
    /// Catalogue name (`"inline"` for a motor given in a vehicle file).
    pub name: String,
    /// Speed constant, rpm/V.
    pub kv_rpm_per_v: f64,
    /// Winding resistance, ohm.
    pub resistance_ohm: f64,
    /// No-load current, A.
    pub no_load_current_a: f64,
    /// Maximum continuous current, A.
    pub max_current_a: f64,
    /// Motor mass, kg.
    pub mass_kg: f64,
    /// Where the values come from.
    #[serde(default)]
    pub source: String,
}

/// A LiPo pack (inline in a vehicle file or a catalogue entry).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryModel {
    /// Catalogue name (`"inline"` for a pack given in a vehicle file).
    pub name: String,
    /// Cells in series (S count).
    pub cells: u32,
    /// Rated capacity, mAh.
    pub capacity_mah: f64,
    /// Pack internal resistance, ohm.
    pub internal_resistance_ohm: f64,
    /// Pack mass, kg.
    pub mass_kg: f64,
    /// Where the values come from.
    #[serde(default)]
    pub source: String,
}

fn check(origin: &str, field: &str, v: f64, positive: bool) -> Result<(), SimError> {
    let ok = v.is_finite() && if positive { v > 0.0 } else { v >= 0.0 };
    if ok {
        Ok(())
    } else {
        let rule = if positive { "> 0" } else { ">= 0" };
        Err(SimError::invalid(
            origin,
            field,
            format!("must be {rule} (got {v})"),
        ))
    }
}

impl MotorModel {
    /// Speed constant in rad/s per volt (`1 / Kt`).
    pub fn kv_rad(&self) -> f64 {
        self.kv_rpm_per_v * std::f64::consts::TAU / 60.0
    }

    /// Torque constant, N m/A.
    pub fn kt_nm_per_a(&self) -> f64 {
        1.0 / self.kv_rad()
    }

    /// Current at terminal voltage `volts` and speed `omega_rad_s`, A.
    pub fn current_a(&self, volts: f64, omega_rad_s: f64) -> f64 {
        (volts - omega_rad_s / self.kv_rad()) / self.resistance_ohm
    }

    /// Shaft torque at terminal voltage `volts` and speed `omega_rad_s`, N m.
    pub fn torque_nm(&self, volts: f64, omega_rad_s: f64) -> f64 {
        (self.current_a(volts, omega_rad_s) - self.no_load_current_a) / self.kv_rad()
    }

    /// Checks every value (`prefix` names the section in errors, e.g. `motor`).
    pub fn validate(&self, origin: &str, prefix: &str) -> Result<(), SimError> {
        check(origin, &format!("{prefix}.kv_rpm_per_v"), self.kv_rpm_per_v, true)?;
        check(
            origin,
            &format!("{prefix}.resistance_ohm"),
            self.resistance_ohm,
            true,
        )?;
        check(
            origin,
            &format!("{prefix}.no_load_current_a"),
            self.no_load_current_a,
            false,
        )?;
        check(
            origin,
            &format!("{prefix}.max_current_a"),
            self.max_current_a,
            true,
        )?;
        check(origin, &format!("{prefix}.mass_kg"), self.mass_kg, false)?;
        if self.no_load_current_a >= self.max_current_a {
            return Err(SimError::invalid(
                origin,
                &format!("{prefix}.no_load_current_a"),
                format!(
                    "must be below max_current_a ({} A >= {} A)",
                    self.no_load_current_a, self.max_current_a
                ),
            ));
        }
        Ok(())
    }
}

impl BatteryModel {
    /// Open-circuit (nominal) pack voltage, V.
    pub fn nominal_voltage_v(&self) -> f64 {
        f64::from(self.cells) * CELL_NOMINAL_V
    }

    /// Usable energy, J (`capacity x nominal voltage x USABLE_FRACTION`).
    pub fn usable_energy_j(&self) -> f64 {
        self.capacity_mah * 1e-3 * 3600.0 * self.nominal_voltage_v() * USABLE_FRACTION
    }

    /// Checks every value (`prefix` names the section in errors, e.g. `battery`).
    pub fn validate(&self, origin: &str, prefix: &str) -> Result<(), SimError> {
        if !(1..=24).contains(&self.cells) {
            return Err(SimError::invalid(
                origin,
                &format!("{prefix}.cells"),
                format!("must lie in 1..=24 (got {})", self.cells),
            ));
        }
        check(origin, &format!("{prefix}.capacity_mah"), self.capacity_mah, true)?;
        check(
            origin,
            &format!("{prefix}.internal_resistance_ohm"),
            self.internal_resistance_ohm,
            false,
        )?;
        check(origin, &format!("{prefix}.mass_kg"), self.mass_kg, false)
    }
}

/// The operating point at full throttle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FullThrottle {
    /// Loaded top speed (static rotor), rad/s.
    pub omega_rad_s: f64,
    /// Current of one motor, A.
    pub motor_current_a: f64,
    /// Pack current (all motors), A.
    pub battery_current_a: f64,
    /// Pack terminal voltage under that current, V.
    pub battery_voltage_v: f64,
    /// Motor (= rotor) torque, N m.
    pub torque_nm: f64,
}

/// Electrical figures at hover.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HoverElectrical {
    /// Current of one motor, A.
    pub motor_current_a: f64,
    /// Voltage at one motor's terminals, V.
    pub motor_voltage_v: f64,
    /// Pack current, A.
    pub battery_current_a: f64,
    /// Pack terminal voltage, V.
    pub battery_voltage_v: f64,
    /// Power drawn from the cells (motor inputs plus the pack's I^2 R loss), W.
    pub electrical_power_w: f64,
    /// Usable energy over electrical power, minutes.
    pub endurance_min: f64,
}

/// Loaded top speed at full throttle of `n_motors` identical motors on one pack, where the
/// motor torque meets `rotor_torque(omega)` (N m, increasing from 0 at omega = 0). Errors of
/// `rotor_torque` are passed on; a motor that cannot turn at all (`i0 (R + n R_int) >= V`)
/// is an error naming the motor.
pub fn full_throttle<E: From<String>>(
    motor: &MotorModel,
    battery: &BatteryModel,
    n_motors: u32,
    mut rotor_torque: impl FnMut(f64) -> Result<f64, E>,
) -> Result<FullThrottle, E> {
    let n = f64::from(n_motors);
    let v_oc = battery.nominal_voltage_v();
    let r_eff = motor.resistance_ohm + n * battery.internal_resistance_ohm;
    let kv = motor.kv_rad();
    let current = |w: f64| (v_oc - w / kv) / r_eff;
    let q_motor = |w: f64| (current(w) - motor.no_load_current_a) / kv;
    // no-load speed: Q_m = 0
    let w_nl = kv * (v_oc - motor.no_load_current_a * r_eff);
    if w_nl.is_nan() || w_nl <= 0.0 {
        return Err(E::from(format!(
            "motor {}: the no-load current {} A through {r_eff:.4} ohm uses up the pack's {v_oc:.2} V",
            motor.name, motor.no_load_current_a
        )));
    }
    let mut f = |w: f64| -> Result<f64, E> { Ok(q_motor(w) - rotor_torque(w)?) };
    let w = illinois(&mut f, 0.0, w_nl, 1e-10 * w_nl)?;
    let i = current(w);
    Ok(FullThrottle {
        omega_rad_s: w,
        motor_current_a: i,
        battery_current_a: n * i,
        battery_voltage_v: v_oc - n * i * battery.internal_resistance_ohm,
        torque_nm: q_motor(w),
    })
}

/// Current a pack of open-circuit voltage `v_oc` and internal resistance `r_ohm` delivers to a
/// load drawing `p_out` W at its terminals: the smaller root of `(v_oc - I r) I = p_out` (the
/// larger is the far side of the maximum-power point); `None` beyond the maximum power
/// `v_oc^2 / 4r`. The electrical power drawn from the cells is then `v_oc I`, the terminal
/// power plus the `I^2 r` lost inside the pack (its sag).
pub(crate) fn pack_current_a(v_oc: f64, r_ohm: f64, p_out: f64) -> Option<f64> {
    if r_ohm > 0.0 {
        let disc = v_oc * v_oc - 4.0 * r_ohm * p_out;
        if disc < 0.0 {
            return None;
        }
        Some(2.0 * p_out / (v_oc + disc.sqrt()))
    } else {
        Some(p_out / v_oc)
    }
}

/// Electrical hover figures for `n_motors` motors each turning at `omega_rad_s` against the
/// rotor torque `torque_nm`; `None` when the pack cannot deliver that power (the motor would
/// need more than the sagging pack voltage): such a vehicle cannot hover.
pub(super) fn hover_electrical(
    motor: &MotorModel,
    battery: &BatteryModel,
    n_motors: u32,
    omega_rad_s: f64,
    torque_nm: f64,
) -> Option<HoverElectrical> {
    let n = f64::from(n_motors);
    let i = torque_nm * motor.kv_rad() + motor.no_load_current_a;
    let v_m = omega_rad_s / motor.kv_rad() + i * motor.resistance_ohm;
    let p_out = n * v_m * i / ESC_EFFICIENCY;
    let v_oc = battery.nominal_voltage_v();
    let r = battery.internal_resistance_ohm;
    let big_i = pack_current_a(v_oc, r, p_out)?;
    let v_bat = v_oc - big_i * r;
    if v_m > v_bat || p_out.is_nan() || p_out <= 0.0 {
        return None;
    }
    let p_elec = v_oc * big_i;
    Some(HoverElectrical {
        motor_current_a: i,
        motor_voltage_v: v_m,
        battery_current_a: big_i,
        battery_voltage_v: v_bat,
        electrical_power_w: p_elec,
        endurance_min: battery.usable_energy_j() / p_elec / 60.0,
    })
}

/// Root of `f` on `[a, b]` with `f(a) > 0 > f(b)` (or the reverse) by the Illinois variant
/// of regula falsi; stops when the bracket is narrower than `tol` or `f` is exactly 0.
pub(crate) fn illinois<E: From<String>>(
    f: &mut impl FnMut(f64) -> Result<f64, E>,
    mut a: f64,
    mut b: f64,
    tol: f64,
) -> Result<f64, E> {
    let (mut fa, mut fb) = (f(a)?, f(b)?);
    if fa == 0.0 {
        return Ok(a);
    }
    if fb == 0.0 {
        return Ok(b);
    }
    if fa.signum() == fb.signum() || !(fa.is_finite() && fb.is_finite()) {
        return Err(E::from(format!("no sign change on [{a}, {b}] (f = {fa}, {fb})")));
    }
    let mut side = 0i8;
    for _ in 0..200 {
        let c = (a * fb - b * fa) / (fb - fa);
        let c = if c.is_finite() && c > a.min(b) && c < a.max(b) {
            c
        } else {
            0.5 * (a + b)
        };
        let fc = f(c)?;
        if fc == 0.0 || (b - a).abs() < tol {
            return Ok(c);
        }
        if fc.signum() == fb.signum() {
            b = c;
            fb = fc;
            if side == -1 {
                fa *= 0.5;
            }
            side = -1;
        } else {
            a = c;
            fa = fc;
            if side == 1 {
                fb *= 0.5;
            }
            side = 1;
        }
        if (b - a).abs() < tol {
            return Ok(0.5 * (a + b));
        }
    }
    Ok(0.5 * (a + b))
}

/// A list of catalogue entries, with lookup by index (a genome's integer) and by name.
#[derive(Debug)]
pub struct Catalogue<T> {
    what: &'static str,
    entries: Vec<T>,
}

/// Entries have a name.
pub trait Named {
    fn name(&self) -> &str;
}
impl Named for MotorModel {
    fn name(&self) -> &str {
        &self.name
    }
}
impl Named for BatteryModel {
    fn name(&self) -> &str {
        &self.name
    }
}

impl<T: Named> Catalogue<T> {
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Always false for the bundled catalogues (tested).
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// All entries in file order.
    pub fn entries(&self) -> &[T] {
        &self.entries
    }

    /// Entry `index` (0-based, file order); an out-of-range index is an error naming it and
    /// the count.
    pub fn get(&self, index: usize) -> Result<&T, SimError> {
        self.entries.get(index).ok_or_else(|| {
            SimError::invalid(
                &format!("{} catalogue", self.what),
                "index",
                format!(
                    "{index} is out of range: the catalogue has {} entries (0..={})",
                    self.len(),
                    self.len().saturating_sub(1)
                ),
            )
        })
    }

    /// Entry by name; an unknown name is an error listing the known ones.
    pub fn by_name(&self, name: &str) -> Result<&T, SimError> {
        self.index_of(name).map(|i| &self.entries[i])
    }

    /// Index of the entry with this name.
    pub fn index_of(&self, name: &str) -> Result<usize, SimError> {
        self.entries.iter().position(|e| e.name() == name).ok_or_else(|| {
            SimError::invalid(
                &format!("{} catalogue", self.what),
                "catalogue",
                format!(
                    "unknown {} `{name}` (known: {})",
                    self.what,
                    self.names().join(", ")
                ),
            )
        })
    }

    /// Entry names in file order.
    pub fn names(&self) -> Vec<&str> {
        self.entries.iter().map(|e| e.name()).collect()
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MotorFile {
    motor: Vec<MotorModel>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BatteryFile {
    battery: Vec<BatteryModel>,
}

/// Parses and checks a motor catalogue (the format of `configs/catalogue/motors.toml`).
pub(super) fn parse_motor_catalogue(text: &str, origin: &str) -> Result<Catalogue<MotorModel>, SimError> {
    let f: MotorFile = toml::from_str(text).map_err(|e| SimError::from_toml(origin, text, e))?;
    for (k, m) in f.motor.iter().enumerate() {
        m.validate(origin, &format!("motor[{k}]"))?;
    }
    unique(origin, "motor", f.motor.iter().map(|m| m.name.as_str()))?;
    Ok(Catalogue {
        what: "motor",
        entries: f.motor,
    })
}

/// Parses and checks a battery catalogue (the format of `configs/catalogue/batteries.toml`).
pub(super) fn parse_battery_catalogue(text: &str, origin: &str) -> Result<Catalogue<BatteryModel>, SimError> {
    let f: BatteryFile = toml::from_str(text).map_err(|e| SimError::from_toml(origin, text, e))?;
    for (k, b) in f.battery.iter().enumerate() {
        b.validate(origin, &format!("battery[{k}]"))?;
    }
    unique(origin, "battery", f.battery.iter().map(|b| b.name.as_str()))?;
    Ok(Catalogue {
        what: "battery",
        entries: f.battery,
    })
}

fn unique<'a>(origin: &str, what: &str, names: impl Iterator<Item = &'a str>) -> Result<(), SimError> {
    let mut seen = std::collections::BTreeSet::new();
    for (k, n) in names.enumerate() {
        if n.trim().is_empty() || n == "inline" || !seen.insert(n) {
            return Err(SimError::invalid(
                origin,
                &format!("{what}[{k}].name"),
                format!("`{n}` must be non-empty, not `inline`, and unique"),
            ));
        }
    }
    Ok(())
}

/// The bundled motor catalogue (parsed once; `configs/catalogue/motors.toml`).
pub fn motor_catalogue() -> &'static Catalogue<MotorModel> {
    static C: OnceLock<Catalogue<MotorModel>> = OnceLock::new();
    C.get_or_init(|| {
        parse_motor_catalogue(MOTORS_TOML, "embedded:catalogue/motors.toml")
            .expect("the bundled motor catalogue is valid (tested)")
    })
}

/// The bundled battery catalogue (parsed once; `configs/catalogue/batteries.toml`).
pub fn battery_catalogue() -> &'static Catalogue<BatteryModel> {
    static C: OnceLock<Catalogue<BatteryModel>> = OnceLock::new();
    C.get_or_init(|| {
        parse_battery_catalogue(BATTERIES_TOML, "embedded:catalogue/batteries.toml")
            .expect("the bundled battery catalogue is valid (tested)")
    })
}
