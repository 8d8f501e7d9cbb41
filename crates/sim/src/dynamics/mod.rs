//! Quadrotor dynamics: the paper's eqs. 1-5 integrated by semi-implicit Euler, driven either by
//! the per-rotor model (allocation -> inverted static thrust curve -> first-order motor lag ->
//! BEM table lookup with each rotor's axial inflow) or by the paper's direct "ideal" model.
//!
//! Frames: world z up (gravity -z), body FLU (x forward, y left, z up, thrust along +z).
//! Euler angles ZYX: `R = Rz(psi) Ry(theta) Rx(phi)` (eq. 3). The kernel functions are generic
//! over `lanes::Real` and branch-free: `f32` for one vehicle (`Dynamics`, the scalar remainder)
//! and `F8` for eight environments at once in the batched step, with identical results per lane.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

mod actions;
pub use actions::parse_actions;
pub(crate) mod table;

use crate::error::SimError;
use crate::fastmath;
use crate::lanes::Real;
use crate::vehicle::{GRAVITY, Vehicle, inverse_lookup, layout::SPIN};
use table::SimTable;

/// Which force model turns actions into forces and moments.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// Per-rotor model with BEM tables and motor lag (the default).
    #[default]
    Bem,
    /// The paper's direct model: T = a0 * 2 m g and tau = a * tau_max applied to the body.
    Ideal,
}

impl std::str::FromStr for Model {
    type Err = String;
    fn from_str(s: &str) -> Result<Model, String> {
        match s {
            "bem" => Ok(Model::Bem),
            "ideal" => Ok(Model::Ideal),
            _ => Err(format!("unknown model `{s}` (expected bem or ideal)")),
        }
    }
}

/// |theta| is kept below this (pi/2 - 0.01) so that W(Phi) (eq. 4) stays finite.
pub const THETA_LIMIT: f32 = std::f32::consts::FRAC_PI_2 - 0.01;

/// Body rates saturate at +-this (rad/s, about 16 rev/s; real multirotors stay below ~40):
/// keeps the explicit update of eq. 2 bounded for a vehicle tumbling under random torques.
pub const RATE_LIMIT: f32 = 100.0;

/// Largest |x|, |y|, |z| of a state given from outside (`flyby sim rollout --init`), m.
pub(crate) const MAX_POSITION_M: f32 = 1.0e4;
/// Largest |vx|, |vy|, |vz| of a state given from outside, m/s.
pub(crate) const MAX_SPEED_M_S: f32 = 1.0e3;
/// Largest |phi| and |psi| of a state given from outside, rad (two turns; the step wraps
/// them into [-pi, pi]). |theta| must stay below [`THETA_LIMIT`] and every body rate within
/// [`RATE_LIMIT`].
pub const MAX_ANGLE_RAD: f32 = 2.0 * std::f32::consts::TAU;

/// Names of the 12 components of [`RigidState::state12`], with their units.
pub(crate) const STATE12_NAMES: [(&str, &str); 12] = [
    ("x", "m"),
    ("y", "m"),
    ("z", "m"),
    ("vx", "m/s"),
    ("vy", "m/s"),
    ("vz", "m/s"),
    ("phi", "rad"),
    ("theta", "rad"),
    ("psi", "rad"),
    ("p", "rad/s"),
    ("q", "rad/s"),
    ("r", "rad/s"),
];

/// Vehicle constants in the form the kernel uses.
#[derive(Clone)]
pub(crate) struct Consts {
    pub alloc: [[f32; 4]; 4],
    pub xy: [[f32; 2]; 4],
    pub spin: [f32; 4],
    pub t_max_total: f32,
    pub tau_xy_max: f32,
    pub tau_z_max: f32,
    pub f_max: f32,
    pub inv_f_max: f32,
    pub hover_omega: f32,
    pub g: f32,
    pub table: Arc<SimTable>,
    pub inv: Arc<[f32]>,
    /// The electrical drive (motor and pack), when the vehicle has one.
    pub elec: Option<Electric>,
}

/// Motor and pack constants for the per-step electrical power (the same model as
/// `vehicle::power::hover_electrical`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Electric {
    /// Speed constant, rad/s per V, and its inverse.
    pub kv: f32,
    pub inv_kv: f32,
    /// Winding resistance, ohm; no-load current, A.
    pub r_motor: f32,
    pub i0: f32,
    /// 1 / ESC efficiency.
    pub inv_esc: f32,
    /// Pack open-circuit voltage, V, internal resistance, ohm, usable energy, J.
    pub v_oc: f64,
    pub r_pack: f64,
    pub usable_energy_j: f64,
}

impl Electric {
    /// Power the ESCs draw (W) for rotors at speeds `w` (rad/s) against shaft torques `q`
    /// (N m): per motor `i = Q kv + i0`, `V = w / kv + i R`, `V i` (never negative: the ESCs do
    /// not regenerate), summed and divided by the ESC efficiency.
    #[inline(always)]
    pub(crate) fn esc_input_w<R: Real>(&self, w: &[R; 4], q: &[R; 4]) -> R {
        let sp = R::splat;
        let mut p = sp(0.0);
        for k in 0..4 {
            let i = q[k] * sp(self.kv) + sp(self.i0);
            let v = w[k] * sp(self.inv_kv) + i * sp(self.r_motor);
            p = p + (v * i).max(sp(0.0));
        }
        p * sp(self.inv_esc)
    }

    /// Power drawn from the cells (W) for an ESC input of `p_esc` W, with the pack's sag; at the
    /// pack's maximum power when more is asked (the pack cannot deliver more).
    pub(crate) fn pack_power_w(&self, p_esc: f64) -> f64 {
        let i = crate::vehicle::pack_current_a(self.v_oc, self.r_pack, p_esc)
            .unwrap_or(self.v_oc / (2.0 * self.r_pack));
        self.v_oc * i
    }
}

impl Consts {
    pub(crate) fn new(v: &Vehicle) -> Consts {
        let d = &v.derived;
        Consts {
            alloc: v.allocation.map(|r| r.map(|x| x as f32)),
            xy: v.rotor_xy.map(|r| r.map(|x| x as f32)),
            spin: SPIN.map(|s| s as f32),
            t_max_total: (4.0 * d.max_thrust_per_rotor_n) as f32,
            tau_xy_max: d.torque_max_xy_nm as f32,
            tau_z_max: d.torque_max_z_nm as f32,
            f_max: d.max_thrust_per_rotor_n as f32,
            inv_f_max: (1.0 / d.max_thrust_per_rotor_n) as f32,
            hover_omega: d.hover_omega_rad_s as f32,
            g: GRAVITY as f32,
            table: v.sim_table.clone(),
            inv: v.inverse_omega.clone(),
            elec: v.motor().zip(v.battery()).map(|(m, b)| Electric {
                kv: m.kv_rad() as f32,
                inv_kv: (1.0 / m.kv_rad()) as f32,
                r_motor: m.resistance_ohm as f32,
                i0: m.no_load_current_a as f32,
                inv_esc: (1.0 / crate::vehicle::ESC_EFFICIENCY) as f32,
                v_oc: b.nominal_voltage_v(),
                r_pack: b.internal_resistance_ohm,
                usable_energy_j: b.usable_energy_j(),
            }),
        }
    }
}

/// Per-environment physical parameters (differ only under domain randomisation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Params {
    pub mass_inv: f32,
    /// Ideal model: acceleration at full thrust, 2 g m_nominal / m.
    pub ideal_acc_max: f32,
    pub inertia: [f32; 3],
    pub inertia_inv: [f32; 3],
    /// 1 - exp(-dt / tau_motor): exact discretisation of eq. 6 over one step.
    pub motor_alpha: f32,
    pub thrust_scale: f32,
}

/// Nominal physical quantities from which per-episode parameters are drawn.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Nominal {
    pub mass_kg: f64,
    pub inertia: [f64; 3],
    pub motor_tau_s: f64,
    pub dt: f64,
}

impl Nominal {
    pub(crate) fn new(v: &Vehicle, dt: f64) -> Nominal {
        Nominal {
            mass_kg: v.mass.total_kg,
            inertia: v.mass.inertia_kg_m2,
            motor_tau_s: v.spec.motor.time_constant_s,
            dt,
        }
    }

    /// Parameters with the given multipliers (all 1 = nominal).
    pub(crate) fn params(
        &self,
        mass_scale: f64,
        inertia_scale: f64,
        tau_scale: f64,
        thrust_scale: f64,
    ) -> Params {
        let m = self.mass_kg * mass_scale;
        let i = self.inertia.map(|x| x * inertia_scale);
        Params {
            mass_inv: (1.0 / m) as f32,
            ideal_acc_max: (2.0 * GRAVITY * self.mass_kg / m) as f32,
            inertia: i.map(|x| x as f32),
            inertia_inv: i.map(|x| (1.0 / x) as f32),
            motor_alpha: (1.0 - (-self.dt / (self.motor_tau_s * tau_scale)).exp()) as f32,
            thrust_scale: thrust_scale as f32,
        }
    }
}

/// The 12-dim rigid-body state of eq. 1 plus the four rotor speeds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RigidState {
    /// World position, m.
    pub pos: [f32; 3],
    /// World velocity, m/s.
    pub vel: [f32; 3],
    /// Roll, pitch, yaw (ZYX), rad.
    pub euler: [f32; 3],
    /// Body rates p, q, r, rad/s.
    pub rates: [f32; 3],
    /// Rotor speeds, rad/s (unused by the ideal model).
    pub motors: [f32; 4],
}

impl RigidState {
    /// From `[x, y, z, vx, vy, vz, phi, theta, psi, p, q, r]`.
    pub fn from_state12(s: [f32; 12], motors: [f32; 4]) -> RigidState {
        RigidState {
            pos: [s[0], s[1], s[2]],
            vel: [s[3], s[4], s[5]],
            euler: [s[6], s[7], s[8]],
            rates: [s[9], s[10], s[11]],
            motors,
        }
    }

    /// Checks a state given from outside against the model's documented range: every
    /// component finite, |position| <= [`MAX_POSITION_M`], |velocity| <= [`MAX_SPEED_M_S`],
    /// |phi|, |psi| <= [`MAX_ANGLE_RAD`], |theta| < [`THETA_LIMIT`], |rates| <= [`RATE_LIMIT`],
    /// rotor speeds finite and >= 0. The error names the component, its value and the range.
    pub fn check_range(&self, origin: &str) -> Result<(), SimError> {
        let s = self.state12();
        for (k, &v) in s.iter().enumerate() {
            let (name, unit) = STATE12_NAMES[k];
            let (ok, rule) = match k {
                0..=2 => (
                    v.abs() <= MAX_POSITION_M,
                    format!("must lie in [-{MAX_POSITION_M}, {MAX_POSITION_M}] {unit}"),
                ),
                3..=5 => (
                    v.abs() <= MAX_SPEED_M_S,
                    format!("must lie in [-{MAX_SPEED_M_S}, {MAX_SPEED_M_S}] {unit}"),
                ),
                7 => (
                    v.abs() < THETA_LIMIT,
                    format!(
                        "|theta| must be below {THETA_LIMIT} {unit} (pi/2 - 0.01: the Euler-rate singularity)"
                    ),
                ),
                6 | 8 => (
                    v.abs() <= MAX_ANGLE_RAD,
                    format!("must lie in [-{MAX_ANGLE_RAD:.4}, {MAX_ANGLE_RAD:.4}] {unit} (two turns)"),
                ),
                _ => (
                    v.abs() <= RATE_LIMIT,
                    format!("must lie in [-{RATE_LIMIT}, {RATE_LIMIT}] {unit}"),
                ),
            };
            if !ok {
                return Err(SimError::invalid(origin, name, format!("{v} {unit}: {rule}")));
            }
        }
        for (k, &m) in self.motors.iter().enumerate() {
            if !(m.is_finite() && m >= 0.0) {
                return Err(SimError::invalid(
                    origin,
                    &format!("motors[{k}]"),
                    format!("{m} rad/s: must be finite and >= 0"),
                ));
            }
        }
        Ok(())
    }

    /// The first non-finite component (name from [`STATE12_NAMES`], or `motors[k]`).
    pub fn first_non_finite(&self) -> Option<String> {
        let s = self.state12();
        if let Some(k) = s.iter().position(|v| !v.is_finite()) {
            return Some(STATE12_NAMES[k].0.to_string());
        }
        self.motors
            .iter()
            .position(|v| !v.is_finite())
            .map(|k| format!("motors[{k}]"))
    }

    pub fn state12(&self) -> [f32; 12] {
        let (p, v, e, w) = (self.pos, self.vel, self.euler, self.rates);
        [
            p[0], p[1], p[2], v[0], v[1], v[2], e[0], e[1], e[2], w[0], w[1], w[2],
        ]
    }
}

/// sin and cos of the three Euler angles.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Trig<R = f32> {
    pub sf: R,
    pub cf: R,
    pub st: R,
    pub ct: R,
    pub sp: R,
    pub cp: R,
}

impl<R: Real> Trig<R> {
    #[inline(always)]
    pub(crate) fn of(e: [R; 3]) -> Trig<R> {
        let (sf, cf) = fastmath::sin_cos(e[0]);
        let (st, ct) = fastmath::sin_cos(e[1]);
        let (sp, cp) = fastmath::sin_cos(e[2]);
        Trig {
            sf,
            cf,
            st,
            ct,
            sp,
            cp,
        }
    }
}

/// Rotation matrix body -> world of eq. 3.
pub fn rotation_matrix(euler: [f32; 3]) -> [[f32; 3]; 3] {
    let Trig {
        sf,
        cf,
        st,
        ct,
        sp,
        cp,
    } = Trig::of(euler);
    [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]
}

/// Third column of R: the body z axis in world coordinates.
#[inline(always)]
pub(crate) fn body_z<R: Real>(t: &Trig<R>) -> (R, R, R) {
    (
        t.cp * t.st * t.cf + t.sp * t.sf,
        t.sp * t.st * t.cf - t.cp * t.sf,
        t.ct * t.cf,
    )
}

/// Clips an action to T in [0, 1], torques in [-1, 1]; NaN becomes the lower bound
/// (`max` ignores NaN where `clamp` would propagate it).
#[inline(always)]
pub(crate) fn clip<R: Real>(a: [R; 4]) -> [R; 4] {
    let (z, o, m) = (R::splat(0.0), R::splat(1.0), R::splat(-1.0));
    [
        a[0].max(z).min(o),
        a[1].max(m).min(o),
        a[2].max(m).min(o),
        a[3].max(m).min(o),
    ]
}

/// Per-rotor model, actuator half: clipped action -> allocation -> rotor thrust demands
/// (clipped to [0, T_max]) -> speed commands from the inverted static thrust curve ->
/// first-order lag (exact over one step).
#[inline(always)]
pub(crate) fn motor_step<R: Real>(a: [R; 4], motors: &mut [R; 4], c: &Consts, alpha: R) {
    let sp = R::splat;
    let u = [
        a[0] * sp(c.t_max_total),
        a[1] * sp(c.tau_xy_max),
        a[2] * sp(c.tau_xy_max),
        a[3] * sp(c.tau_z_max),
    ];
    for (i, m) in motors.iter_mut().enumerate() {
        let al = c.alloc[i];
        let f = (sp(al[0]) * u[0] + sp(al[1]) * u[1] + sp(al[2]) * u[2] + sp(al[3]) * u[3])
            .max(sp(0.0))
            .min(sp(c.f_max));
        let w_cmd = inverse_lookup(&c.inv, f * sp(c.inv_f_max));
        *m = *m + alpha * (w_cmd - *m);
    }
}

/// Per-rotor model, aerodynamic half: each rotor's axial inflow (body velocity plus
/// omega x r, along body z) -> table thrust and drag torque -> specific force along body z
/// (N/kg), body moments (N m) and each rotor's shaft torque (N m, what its motor delivers).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn rotor_forces<R: Real>(
    vel: [R; 3],
    p: R,
    q: R,
    t: &Trig<R>,
    motors: &[R; 4],
    c: &Consts,
    thrust_scale: R,
    mass_inv: R,
) -> (R, [R; 3], [R; 4]) {
    let sp = R::splat;
    let (r13, r23, r33) = body_z(t);
    let vbz = r13 * vel[0] + r23 * vel[1] + r33 * vel[2];
    let mut fz = sp(0.0);
    let mut tau = [sp(0.0); 3];
    let mut shaft = [sp(0.0); 4];
    for (i, &w) in motors.iter().enumerate() {
        let [x, y] = c.xy[i];
        let v_ax = vbz + p * sp(y) - q * sp(x);
        let (ti, qi) = c.table.lookup(v_ax, w);
        let (ti, qi) = (ti * thrust_scale, qi * thrust_scale);
        fz = fz + ti;
        tau[0] = tau[0] + sp(y) * ti;
        tau[1] = tau[1] - sp(x) * ti;
        tau[2] = tau[2] + sp(c.spin[i]) * qi;
        shaft[i] = qi;
    }
    (fz * mass_inv, tau, shaft)
}

/// The paper's direct model: T = a0 T_max with T_max = 2 m g, tau = a tau_max.
#[inline(always)]
pub(crate) fn ideal_forces<R: Real>(a: [R; 4], c: &Consts, ideal_acc_max: R, thrust_scale: R) -> (R, [R; 3]) {
    let (k, sp) = (thrust_scale, R::splat);
    (
        a[0] * ideal_acc_max * k,
        [
            a[1] * sp(c.tau_xy_max) * k,
            a[2] * sp(c.tau_xy_max) * k,
            a[3] * sp(c.tau_z_max) * k,
        ],
    )
}

/// One semi-implicit Euler step of eqs. 2-4: velocity from the specific thrust `acc` (N/kg,
/// along body z) and gravity, then position from the new velocity; body rates from the
/// moments (diagonal inertia, gyroscopic term included; p, q, r updated in sequence, each from
/// the latest values of the others), then Euler angles from the new rates
/// through W(Phi) of the current angles, with |theta| kept below THETA_LIMIT and the rates
/// within RATE_LIMIT.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn integrate<R: Real>(
    pos: &mut [R; 3],
    vel: &mut [R; 3],
    euler: &mut [R; 3],
    rates: &mut [R; 3],
    acc: R,
    tau: [R; 3],
    inertia: [R; 3],
    inertia_inv: [R; 3],
    t: &Trig<R>,
    g: f32,
    dt: f32,
) {
    let sp = R::splat;
    let dt = sp(dt);
    let (r13, r23, r33) = body_z(t);
    vel[0] = vel[0] + r13 * acc * dt;
    vel[1] = vel[1] + r23 * acc * dt;
    vel[2] = vel[2] + (r33 * acc - sp(g)) * dt;
    for k in 0..3 {
        pos[k] = pos[k] + vel[k] * dt;
    }
    let [p, q, r] = *rates;
    let [ix, iy, iz] = inertia;
    let [jx, jy, jz] = inertia_inv;
    // Each rate from the latest values of the others (p, then q, then r). All three from
    // the old rates (forward Euler) would multiply |(p, q)| of a spinning symmetric body by
    // sqrt(1 + (lambda dt)^2) every step, lambda = (Iz - Ix) r / Ix: energy grows without
    // bound and even a spin about the major axis turns unstable. The sequential update is
    // area-preserving on that rotation (determinant 1), so the precession stays bounded.
    let p1 = p + (tau[0] - (iz - iy) * q * r) * jx * dt;
    let q1 = q + (tau[1] - (ix - iz) * r * p1) * jy * dt;
    let r1 = r + (tau[2] - (iy - ix) * p1 * q1) * jz * dt;
    let lim = sp(RATE_LIMIT);
    let (p1, q1, r1) = (
        p1.max(-lim).min(lim),
        q1.max(-lim).min(lim),
        r1.max(-lim).min(lim),
    );
    *rates = [p1, q1, r1];
    let ct = t.ct.max(sp(0.009_999_833));
    let tt = t.st / ct;
    let dphi = p1 + t.sf * tt * q1 + t.cf * tt * r1;
    let dth = t.cf * q1 - t.sf * r1;
    let dpsi = (t.sf * q1 + t.cf * r1) / ct;
    euler[0] = wrap_pi(euler[0] + dphi * dt);
    euler[1] = (euler[1] + dth * dt).max(sp(-THETA_LIMIT)).min(sp(THETA_LIMIT));
    euler[2] = wrap_pi(euler[2] + dpsi * dt);
}

/// One full step of one vehicle (the same functions the batched environment runs).
#[inline(always)]
pub(crate) fn step_kernel<const BEM: bool>(
    s: &mut RigidState,
    action: [f32; 4],
    c: &Consts,
    prm: &Params,
    t: &Trig,
    dt: f32,
) {
    let a = clip::<f32>(action);
    let (acc, tau) = if BEM {
        motor_step(a, &mut s.motors, c, prm.motor_alpha);
        let (acc, tau, _) = rotor_forces(
            s.vel,
            s.rates[0],
            s.rates[1],
            t,
            &s.motors,
            c,
            prm.thrust_scale,
            prm.mass_inv,
        );
        (acc, tau)
    } else {
        ideal_forces(a, c, prm.ideal_acc_max, prm.thrust_scale)
    };
    integrate(
        &mut s.pos,
        &mut s.vel,
        &mut s.euler,
        &mut s.rates,
        acc,
        tau,
        prm.inertia,
        prm.inertia_inv,
        t,
        c.g,
        dt,
    );
}

/// Wraps an angle into [-pi, pi] (whole turns removed; identity inside the interval).
#[inline(always)]
fn wrap_pi<R: Real>(x: R) -> R {
    use std::f32::consts::TAU;
    let k = fastmath::round_even(x * R::splat(1.0 / TAU));
    x - k * R::splat(TAU)
}

/// One vehicle stepped on its own: what `flyby sim rollout` and the physics tests use. It runs
/// exactly the kernel of the batched environment.
#[derive(Clone)]
pub struct Dynamics {
    consts: Consts,
    params: Params,
    model: Model,
    dt: f32,
}

impl Dynamics {
    /// Nominal parameters (no randomisation), step `dt` seconds.
    pub fn new(vehicle: &Vehicle, model: Model, dt: f64) -> Dynamics {
        Dynamics {
            consts: Consts::new(vehicle),
            params: Nominal::new(vehicle, dt).params(1.0, 1.0, 1.0, 1.0),
            model,
            dt: dt as f32,
        }
    }

    /// Rotor speeds at hover trim, rad/s.
    pub fn hover_motors(&self) -> [f32; 4] {
        [self.consts.hover_omega; 4]
    }

    /// Normalised collective that asks for m g of thrust (the hover throttle).
    pub fn hover_throttle(&self) -> f32 {
        match self.model {
            Model::Bem => self.consts.g / (self.params.mass_inv * self.consts.t_max_total),
            Model::Ideal => 0.5,
        }
    }

    /// [`Dynamics::step`] that refuses to go on from a state that is no longer finite:
    /// `step` (the number of this step, for the message) is reported with the first
    /// non-finite component. The state is left as the step computed it.
    pub fn step_checked(&self, s: &mut RigidState, action: [f32; 4], step: usize) -> Result<(), SimError> {
        if let Some(c) = action.iter().position(|a| !a.is_finite()) {
            return Err(SimError::NonFinite {
                step,
                what: format!("action component {c} ({})", action[c]),
            });
        }
        self.step(s, action);
        match s.first_non_finite() {
            Some(what) => Err(SimError::NonFinite {
                step,
                what: format!("state `{what}`"),
            }),
            None => Ok(()),
        }
    }

    /// Advances one step of `dt` with a raw action `[T, tx, ty, tz]` (clipped).
    pub fn step(&self, s: &mut RigidState, action: [f32; 4]) {
        let t = Trig::of(s.euler);
        match self.model {
            Model::Bem => step_kernel::<true>(s, action, &self.consts, &self.params, &t, self.dt),
            Model::Ideal => step_kernel::<false>(s, action, &self.consts, &self.params, &t, self.dt),
        }
    }
}
