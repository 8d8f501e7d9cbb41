//! TEMPORARY stand-in for the flyby-rotor API (contracts.md) until that crate lands.
#![allow(dead_code)]

#[derive(Debug, thiserror::Error)]
#[error("rotor: {0}")]
pub struct RotorError(pub String);

#[derive(Clone, Debug)]
pub struct Rotor {
    r: f64,
    b: u32,
}
pub struct ParametricBlade {
    pub radius_m: f64,
    pub chord_scale: f64,
    pub pitch_delta_deg: f64,
    pub blades: u32,
}
pub struct Performance {
    pub thrust_n: f64,
    pub torque_nm: f64,
    pub power_w: f64,
    pub ct: f64,
    pub cp: f64,
    pub efficiency: f64,
}
impl Rotor {
    pub fn apc_10x4_7() -> Rotor {
        Rotor { r: 0.127, b: 2 }
    }
    pub fn parametric(p: &ParametricBlade) -> Result<Rotor, RotorError> {
        Ok(Rotor {
            r: p.radius_m,
            b: p.blades,
        })
    }
    pub fn radius(&self) -> f64 {
        self.r
    }
    pub fn blades(&self) -> u32 {
        self.b
    }
    pub fn solve(&self, v: f64, omega: f64, rho: f64) -> Result<Performance, RotorError> {
        let (t, q) = analytic(self.r, v, omega, rho);
        Ok(Performance {
            thrust_n: t,
            torque_nm: q,
            power_w: q * omega,
            ct: 0.0,
            cp: 0.0,
            efficiency: 0.0,
        })
    }
}
fn analytic(r: f64, v: f64, omega: f64, rho: f64) -> (f64, f64) {
    let n = omega / (2.0 * std::f64::consts::PI);
    let d = 2.0 * r;
    if n <= 0.0 {
        return (0.0, 0.0);
    }
    let j = v / (n * d);
    let ct = 0.11 * (1.0 - j / 0.6);
    let cp = 0.045 * (1.0 - 0.5 * j / 0.6);
    (
        ct * rho * n * n * d.powi(4),
        cp * rho * n * n * d.powi(5) / (2.0 * std::f64::consts::PI),
    )
}
pub struct TableSpec {
    omega_max: f64,
}
impl TableSpec {
    pub fn for_rotor(r: &Rotor) -> TableSpec {
        TableSpec {
            omega_max: 0.7 * 340.0 / r.r,
        }
    }
}
pub struct RotorTable {
    r: f64,
    omega_max: f32,
}
impl RotorTable {
    pub fn build(rotor: &Rotor, spec: &TableSpec) -> Result<RotorTable, RotorError> {
        Ok(RotorTable {
            r: rotor.r,
            omega_max: spec.omega_max as f32,
        })
    }
    #[inline]
    pub fn lookup(&self, v: f32, omega: f32) -> (f32, f32) {
        let v = v.clamp(-10.0, 30.0);
        let omega = omega.clamp(0.0, self.omega_max);
        let (t, q) = analytic(self.r, v as f64, omega as f64, 1.225);
        (t as f32, q as f32)
    }
    pub fn omega_max(&self) -> f32 {
        self.omega_max
    }
    pub fn v_range(&self) -> (f32, f32) {
        (-10.0, 30.0)
    }
}
