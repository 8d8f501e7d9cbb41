//! What a GPU port of [`BatchEnv`](super::BatchEnv) needs, as plain numbers: the vehicle's
//! constants, nominal parameters and rotor table in the kernel's own form, the task's
//! runtime (levels, targets, gates, thresholds, bounds, spawn ranges), the step and the
//! random-stream key. Every value is the one the CPU kernel uses (the same f32 bits), so a
//! port that repeats the CPU's operations in the same order reproduces its results.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{BatchEnv, DomainRandomization, EnvConfig, TaskRt, check_setup};
use crate::dynamics::{Consts, Model, Nominal, Params};
use crate::error::SimError;
use crate::task::{Task, TaskKind};
use crate::vehicle::{INV_SEGMENTS, Vehicle};

/// Per-environment physical parameters (nominal, or drawn per episode under domain
/// randomisation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpuParams {
    pub mass_inv: f32,
    /// Ideal model: acceleration at full thrust, 2 g m_nominal / m.
    pub ideal_acc_max: f32,
    pub inertia: [f32; 3],
    pub inertia_inv: [f32; 3],
    /// 1 - exp(-dt / tau_motor).
    pub motor_alpha: f32,
    pub thrust_scale: f32,
}

impl From<Params> for GpuParams {
    fn from(p: Params) -> GpuParams {
        GpuParams {
            mass_inv: p.mass_inv,
            ideal_acc_max: p.ideal_acc_max,
            inertia: p.inertia,
            inertia_inv: p.inertia_inv,
            motor_alpha: p.motor_alpha,
            thrust_scale: p.thrust_scale,
        }
    }
}

/// The simulator's rotor table (`dynamics/table.rs`): `n_v x n_omega` nodes, node (i, j) at
/// index `i * n_omega + j` of `thrust` (N) and `torque` (N m). Lookup at (v, w): v clamped
/// to [v0, v3]; x = (v - v0) inv_coarse below v1, base1 + (v - v1) inv_fine below v2, else
/// base2 + (v - v2) inv_coarse; x clamped to [0, x_max], i = clamp(i32(x), 0, i_max);
/// y = clamp(clamp(w, 0, omega_max) inv_domega, 0, y_max), j = clamp(i32(y), 0, j_max);
/// bilinear in (x - i, y - j): `a = p00 + ty (p01 - p00)`, `b = p10 + ty (p11 - p10)`,
/// `a + tx (b - a)` with p01 the next omega node and p10 the next v node.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuTable {
    pub v0: f32,
    pub v1: f32,
    pub v2: f32,
    pub v3: f32,
    pub inv_coarse: f32,
    pub inv_fine: f32,
    pub base1: f32,
    pub base2: f32,
    pub x_max: f32,
    pub i_max: i32,
    pub y_max: f32,
    pub j_max: i32,
    pub n_v: usize,
    pub n_omega: usize,
    pub inv_domega: f32,
    pub omega_max: f32,
    pub thrust: Vec<f32>,
    pub torque: Vec<f32>,
}

/// One vehicle's constants in the kernel's form.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuVehicle {
    /// Allocation matrix (rotor thrusts from [T, tau_x, tau_y, tau_z]), row i = rotor i.
    pub alloc: [[f32; 4]; 4],
    /// Rotor hub positions (x, y), m.
    pub xy: [[f32; 2]; 4],
    /// Spin directions (+1 / -1).
    pub spin: [f32; 4],
    pub t_max_total: f32,
    pub tau_xy_max: f32,
    pub tau_z_max: f32,
    pub f_max: f32,
    pub inv_f_max: f32,
    pub hover_omega: f32,
    pub g: f32,
    /// Parameters of an episode without randomisation.
    pub nominal: GpuParams,
    /// Nominal mass, kg, inertia, kg m^2, and motor time constant, s (randomised per episode:
    /// `Nominal::params` in f64 on the CPU).
    pub mass_kg: f64,
    pub inertia_kg_m2: [f64; 3],
    pub motor_tau_s: f64,
    pub table: GpuTable,
    /// The inverted static thrust curve: omega at u = sqrt(T / T_max) = j / segments,
    /// `inverse_segments + 1` values; lookup `u = min(sqrt(max(t, 0)), 1)`, x = u segments,
    /// k = clamp(i32(x), 0, segments - 1), `a + (x - k) (b - a)`.
    pub inverse_omega: Vec<f32>,
    pub inverse_segments: usize,
}

/// A gate of a level (opening already scaled).
#[derive(Clone, Debug, PartialEq)]
pub struct GpuGate {
    pub c: [f32; 3],
    pub n: [f32; 3],
    pub ey: [f32; 3],
    pub ez: [f32; 3],
    pub half_w: f32,
    pub half_h: f32,
}

/// A curriculum level.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuLevel {
    /// Waypoints or gate centres (empty for reach: the target is drawn per episode).
    pub targets: Vec<[f32; 3]>,
    pub gates: Vec<GpuGate>,
    pub threshold: f32,
    pub w_base: f32,
    pub alpha: f32,
    pub special: bool,
    pub success: f32,
}

/// The task's runtime values (after the config's overrides: episode length, spawn scale).
#[derive(Clone, Debug, PartialEq)]
pub struct GpuTask {
    pub kind: TaskKind,
    pub levels: Vec<GpuLevel>,
    /// T_max, steps.
    pub t_max: u32,
    pub v_opt: f32,
    pub b_final: f32,
    pub h_target: f32,
    pub crash_penalty: f32,
    pub bmin: [f32; 3],
    pub bmax: [f32; 3],
    pub cos_tilt_max: f32,
    pub max_rate2: f32,
    pub reach_d: f32,
    pub hold_r: f32,
    pub hold_v: f32,
    pub hold_steps: u32,
    pub spawn_c: [f32; 3],
    pub spawn_pos: f32,
    pub spawn_vel: f32,
    pub spawn_tilt: f32,
    pub spawn_yaw: f32,
    pub spawn_rate: f32,
}

/// Everything a GPU port of one agent's [`BatchEnv`] needs.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuImage {
    pub vehicle: GpuVehicle,
    pub task: GpuTask,
    pub model: Model,
    /// Integration step, s.
    pub dt: f32,
    pub randomization: DomainRandomization,
    /// Whether any physical parameter is randomised (else every episode uses `nominal`).
    pub dr_on: bool,
}

/// The 256-bit ChaCha8 key of the random streams of a [`BatchEnv`] seeded with `seed`, as
/// eight little-endian words (`ChaCha8Rng::seed_from_u64(seed).get_seed()`). Episode `e` of
/// env `k` draws from stream (nonce) `k` at word position `e * 2^32` (block `e * 2^28`); a
/// uniform f32 in [0, 1) is `(word >> 8) * 2^-24`; reset draws, in order: four
/// randomisation factors `U(-1, 1)` when randomisation is on, the position, velocity and
/// rate balls (rejection in the unit cube, only for a positive radius), tilt, azimuth,
/// yaw, reach heading.
pub fn rng_key(seed: u64) -> [u32; 8] {
    let s = ChaCha8Rng::seed_from_u64(seed).get_seed();
    std::array::from_fn(|i| u32::from_le_bytes([s[4 * i], s[4 * i + 1], s[4 * i + 2], s[4 * i + 3]]))
}

impl GpuImage {
    /// The image of `BatchEnv::new(vehicle, task, cfg, ..)`; refuses what that refuses.
    pub fn new(vehicle: &Vehicle, task: &Task, cfg: &EnvConfig) -> Result<GpuImage, SimError> {
        let dr_on = check_setup(task, cfg)?;
        let consts = Consts::new(vehicle);
        let nominal = Nominal::new(vehicle, cfg.dt);
        Ok(GpuImage {
            vehicle: vehicle_image(&consts, &nominal),
            task: task_image(&TaskRt::new(task, cfg)),
            model: cfg.model,
            dt: cfg.dt as f32,
            randomization: cfg.randomization.clone(),
            dr_on,
        })
    }
}

impl BatchEnv {
    /// This environment's [`GpuImage`].
    pub fn gpu_image(&self) -> GpuImage {
        GpuImage {
            vehicle: vehicle_image(&self.consts, &self.nominal),
            task: task_image(&self.task),
            model: self.cfg.model,
            dt: self.cfg.dt as f32,
            randomization: self.cfg.randomization.clone(),
            dr_on: self.dr_on,
        }
    }
}

fn vehicle_image(c: &Consts, n: &Nominal) -> GpuVehicle {
    let t = &c.table;
    GpuVehicle {
        alloc: c.alloc,
        xy: c.xy,
        spin: c.spin,
        t_max_total: c.t_max_total,
        tau_xy_max: c.tau_xy_max,
        tau_z_max: c.tau_z_max,
        f_max: c.f_max,
        inv_f_max: c.inv_f_max,
        hover_omega: c.hover_omega,
        g: c.g,
        nominal: n.params(1.0, 1.0, 1.0, 1.0).into(),
        mass_kg: n.mass_kg,
        inertia_kg_m2: n.inertia,
        motor_tau_s: n.motor_tau_s,
        table: GpuTable {
            v0: t.v0,
            v1: t.v1,
            v2: t.v2,
            v3: t.v3,
            inv_coarse: t.inv_coarse,
            inv_fine: t.inv_fine,
            base1: t.base1,
            base2: t.base2,
            x_max: t.x_max,
            i_max: t.i_max,
            y_max: t.y_max,
            j_max: t.j_max,
            n_v: t.thrust.len() / t.n_omega,
            n_omega: t.n_omega,
            inv_domega: t.inv_domega,
            omega_max: t.omega_max,
            thrust: t.thrust.clone(),
            torque: t.torque.clone(),
        },
        inverse_omega: c.inv.to_vec(),
        inverse_segments: INV_SEGMENTS,
    }
}

fn task_image(t: &TaskRt) -> GpuTask {
    GpuTask {
        kind: t.kind,
        levels: t
            .levels
            .iter()
            .map(|l| GpuLevel {
                targets: l.targets.clone(),
                gates: l
                    .gates
                    .iter()
                    .map(|g| GpuGate {
                        c: g.c,
                        n: g.n,
                        ey: g.ey,
                        ez: g.ez,
                        half_w: g.half_w,
                        half_h: g.half_h,
                    })
                    .collect(),
                threshold: l.threshold,
                w_base: l.w_base,
                alpha: l.alpha,
                special: l.special,
                success: l.success,
            })
            .collect(),
        t_max: t.t_max,
        v_opt: t.v_opt,
        b_final: t.b_final,
        h_target: t.h_target,
        crash_penalty: t.crash_penalty,
        bmin: t.bmin,
        bmax: t.bmax,
        cos_tilt_max: t.cos_tilt_max,
        max_rate2: t.max_rate2,
        reach_d: t.reach_d,
        hold_r: t.hold_r,
        hold_v: t.hold_v,
        hold_steps: t.hold_steps,
        spawn_c: t.spawn_c,
        spawn_pos: t.spawn_pos,
        spawn_vel: t.spawn_vel,
        spawn_tilt: t.spawn_tilt,
        spawn_yaw: t.spawn_yaw,
        spawn_rate: t.spawn_rate,
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, RngCore, SeedableRng};

    #[test]
    fn the_key_drives_the_same_stream() {
        // the image's key, stream and word position give the words the env's generator gives
        let key = super::rng_key(42);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        let bytes = rng.get_seed();
        assert_eq!(key[0].to_le_bytes(), bytes[..4]);
        rng.set_stream(3);
        rng.set_word_pos(5u128 << 32);
        let a: f32 = rng.random();
        let mut b = rand_chacha::ChaCha8Rng::from_seed(bytes);
        b.set_stream(3);
        b.set_word_pos(5u128 << 32);
        let w = b.next_u32();
        assert_eq!(a, (w >> 8) as f32 * (1.0 / (1u32 << 24) as f32));
    }
}
