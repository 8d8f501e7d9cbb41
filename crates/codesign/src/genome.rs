//! The evolving variables and how a genome changes the study's base vehicle.

use flyby_sim::VehicleSpec;
use flyby_sim::rotor::{ParametricBlade, limits};
use flyby_sim::{BladeKind, battery_catalogue, motor_catalogue};
use serde::{Deserialize, Serialize};

use crate::error::CodesignError;

/// Arm length range a genome may ask for, m (centre to motor axis). The vehicle itself only
/// needs a positive length that clears the rotors; this bounds the search to real airframes.
pub const ARM_LENGTH_M: (f64, f64) = (0.02, 1.5);

/// A variable a study can evolve.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gene {
    /// Centre-to-motor distance, m.
    ArmLengthM,
    /// Rotor tip radius, m (parametric blade).
    RotorRadiusM,
    /// Collective pitch added to the base blade's twist, degrees.
    PitchDeltaDeg,
    /// Chord multiplier on the base blade.
    ChordScale,
    /// Blades per rotor (integer).
    Blades,
    /// Index into the bundled motor catalogue (integer).
    Motor,
    /// Index into the bundled battery catalogue (integer).
    Battery,
}

impl Gene {
    pub const ALL: [Gene; 7] = [
        Gene::ArmLengthM,
        Gene::RotorRadiusM,
        Gene::PitchDeltaDeg,
        Gene::ChordScale,
        Gene::Blades,
        Gene::Motor,
        Gene::Battery,
    ];

    /// The name used in study files and exports.
    pub fn name(self) -> &'static str {
        match self {
            Gene::ArmLengthM => "arm_length_m",
            Gene::RotorRadiusM => "rotor_radius_m",
            Gene::PitchDeltaDeg => "pitch_delta_deg",
            Gene::ChordScale => "chord_scale",
            Gene::Blades => "blades",
            Gene::Motor => "motor",
            Gene::Battery => "battery",
        }
    }

    pub fn from_name(name: &str) -> Option<Gene> {
        Gene::ALL.into_iter().find(|g| g.name() == name)
    }

    pub fn is_integer(self) -> bool {
        matches!(self, Gene::Blades | Gene::Motor | Gene::Battery)
    }

    /// The range this gene's bounds must lie in, from the rule's one home (the rotor crate's
    /// limits, the catalogues' sizes).
    pub fn allowed(self) -> (f64, f64) {
        match self {
            Gene::ArmLengthM => ARM_LENGTH_M,
            Gene::RotorRadiusM => limits::PARAMETRIC_RADIUS_M,
            Gene::PitchDeltaDeg => limits::PITCH_DELTA_DEG,
            Gene::ChordScale => limits::CHORD_SCALE,
            Gene::Blades => (
                f64::from(*limits::BLADES.start()),
                f64::from(*limits::BLADES.end()),
            ),
            Gene::Motor => (0.0, motor_catalogue().len() as f64 - 1.0),
            Gene::Battery => (0.0, battery_catalogue().len() as f64 - 1.0),
        }
    }

    /// Checks a study's bounds for this gene; the error is the rule broken.
    pub fn check_bounds(self, lower: f64, upper: f64) -> Result<(), String> {
        if !(lower.is_finite() && upper.is_finite()) {
            return Err(format!(
                "bounds must be finite (got lower {lower}, upper {upper})"
            ));
        }
        if lower > upper {
            return Err(format!("lower bound {lower} is above upper bound {upper}"));
        }
        if self.is_integer() && (lower.fract() != 0.0 || upper.fract() != 0.0) {
            return Err(format!(
                "an integer gene needs integral bounds (got {lower}, {upper})"
            ));
        }
        let (lo, hi) = self.allowed();
        if lower < lo || upper > hi {
            let what = match self {
                Gene::Motor => format!("a motor catalogue index ({} entries)", motor_catalogue().len()),
                Gene::Battery => format!(
                    "a battery catalogue index ({} entries)",
                    battery_catalogue().len()
                ),
                _ => "the allowed range".to_string(),
            };
            return Err(format!(
                "bounds [{lower}, {upper}] must lie within [{lo}, {hi}], {what}"
            ));
        }
        Ok(())
    }
}

/// A genome's values by gene name (as stored and exported).
pub(crate) fn genome_map(
    genes: &[(Gene, f64, f64)],
    x: &[f64],
) -> serde_json::Map<String, serde_json::Value> {
    genes
        .iter()
        .zip(x)
        .map(|((g, _, _), v)| {
            let value = if g.is_integer() {
                serde_json::Value::from(*v as i64)
            } else {
                serde_json::Value::from(*v)
            };
            (g.name().to_string(), value)
        })
        .collect()
}

/// The base vehicle changed by a genome. Any rotor gene turns a measured blade into the
/// parametric blade built on the same base shape (whose other parameters then keep the base
/// blade's values).
pub(crate) fn apply(
    genes: &[(Gene, f64, f64)],
    x: &[f64],
    base: &VehicleSpec,
) -> Result<VehicleSpec, CodesignError> {
    if genes.len() != x.len() {
        return Err(CodesignError::invalid(
            "genome",
            "genes",
            format!("{} values for {} genes", x.len(), genes.len()),
        ));
    }
    let mut spec = base.clone();
    let rotor_gene = genes.iter().any(|(g, _, _)| {
        matches!(
            g,
            Gene::RotorRadiusM | Gene::PitchDeltaDeg | Gene::ChordScale | Gene::Blades
        )
    });
    if rotor_gene && spec.rotor.blade != BladeKind::Parametric {
        let b = ParametricBlade::apc_10x4_7();
        spec.rotor.blade = BladeKind::Parametric;
        spec.rotor.radius_m = Some(b.radius_m);
        spec.rotor.chord_scale = Some(b.chord_scale);
        spec.rotor.pitch_delta_deg = Some(b.pitch_delta_deg);
        spec.rotor.blades = Some(b.blades);
    }
    for ((g, _, _), &v) in genes.iter().zip(x) {
        match g {
            Gene::ArmLengthM => spec.arm_length_m = v,
            Gene::RotorRadiusM => spec.rotor.radius_m = Some(v),
            Gene::PitchDeltaDeg => spec.rotor.pitch_delta_deg = Some(v),
            Gene::ChordScale => spec.rotor.chord_scale = Some(v),
            Gene::Blades => spec.rotor.blades = Some(v as u32),
            Gene::Motor => spec.set_catalogue_motor(v as usize)?,
            Gene::Battery => spec.set_catalogue_battery(v as usize)?,
        }
    }
    spec.name = format!("{}-candidate", base.name);
    Ok(spec)
}
