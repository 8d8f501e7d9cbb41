//! Mass and inertia from where the masses sit.
//!
//! Model (body frame FLU: x forward, y left, z up; rotors in the z = 0 plane):
//! - central masses (hub plate, avionics, battery, payload) form one uniform cuboid of
//!   `body_size_m` centred at the origin;
//! - each arm is a thin uniform rod from the centre to the motor, mass `arm_kg_per_m * l`
//!   (frame mass grows with arm length);
//! - each motor and rotor is a point mass at the arm tip; the rotor grows with rotor size as
//!   `(R / reference_radius_m)^2 * chord_scale * blades / 2` (blade area); a fixed-speed
//!   (legacy) motor's `mass.motor_kg` scales with `(R / reference_radius_m)^2` too, an
//!   electrical motor (catalogue or inline) has its own mass, whatever the rotor.
//!
//! Products of inertia vanish for the symmetric X and + layouts, so the tensor is diagonal.

use serde::Serialize;

/// Mass breakdown and diagonal inertia tensor of a vehicle.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MassProperties {
    /// Total mass, kg.
    pub total_kg: f64,
    /// Central cuboid (hub, avionics, battery, payload), kg.
    pub central_kg: f64,
    /// One arm, kg.
    pub arm_kg: f64,
    /// One motor, kg.
    pub motor_kg: f64,
    /// One rotor (all its blades), kg.
    pub rotor_kg: f64,
    /// Principal moments of inertia [Ixx, Iyy, Izz], kg m^2.
    pub inertia_kg_m2: [f64; 3],
}

/// Inputs of the mass model, already validated.
pub(crate) struct MassInputs<'a> {
    pub central_kg: f64,
    pub body_size_m: [f64; 3],
    pub arm_kg_per_m: f64,
    pub arm_length_m: f64,
    pub motor_kg_ref: f64,
    /// Whether `motor_kg_ref` scales with `(R / reference_radius_m)^2` (the legacy
    /// fixed-speed motor) or is the motor's own mass (an electrical motor).
    pub motor_scales: bool,
    pub rotor_kg_ref: f64,
    pub reference_radius_m: f64,
    pub radius_m: f64,
    pub chord_scale: f64,
    pub blades: u32,
    /// Rotor positions (x, y) in the body frame, m.
    pub rotor_xy: &'a [[f64; 2]; 4],
}

pub(crate) fn mass_properties(m: &MassInputs<'_>) -> MassProperties {
    let s2 = (m.radius_m / m.reference_radius_m).powi(2);
    let motor_kg = if m.motor_scales {
        m.motor_kg_ref * s2
    } else {
        m.motor_kg_ref
    };
    let rotor_kg = m.rotor_kg_ref * s2 * m.chord_scale * f64::from(m.blades) / 2.0;
    let arm_kg = m.arm_kg_per_m * m.arm_length_m;
    let [a, b, c] = m.body_size_m;
    let mc = m.central_kg;
    let mut i = [
        mc * (b * b + c * c) / 12.0,
        mc * (a * a + c * c) / 12.0,
        mc * (a * a + b * b) / 12.0,
    ];
    let tip = motor_kg + rotor_kg;
    for &[x, y] in m.rotor_xy {
        // thin rod from the origin to (x, y): I = m L^2 / 3 scaled by the direction cosines
        i[0] += arm_kg * y * y / 3.0 + tip * y * y;
        i[1] += arm_kg * x * x / 3.0 + tip * x * x;
        i[2] += arm_kg * (x * x + y * y) / 3.0 + tip * (x * x + y * y);
    }
    MassProperties {
        total_kg: mc + 4.0 * (arm_kg + tip),
        central_kg: mc,
        arm_kg,
        motor_kg,
        rotor_kg,
        inertia_kg_m2: i,
    }
}
