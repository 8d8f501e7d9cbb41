//! The batched environment: N vehicles stepped together.
//!
//! State is structure-of-arrays, split into fixed chunks of [`CHUNK`] environments; rayon runs
//! chunks in parallel. Inside a chunk the physics and reward passes run eight lanes at a time
//! (`lanes::F8`, AVX2 when the CPU has it) and the remainder one lane at a time through the same
//! generic source; waypoint/gate events, resets and observation writes go lane by lane. Every
//! environment owns its random stream (ChaCha8: seed, stream = env index, word position =
//! episode number x 2^32) and touches nothing shared, so results are bit-identical for any
//! thread count and for an environment alone or inside a larger batch.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dynamics::{
    Consts, Model, Nominal, Params, RigidState, Trig, clip, ideal_forces, integrate, motor_step, rotor_forces,
};
use crate::error::SimError;
use crate::lanes::{F8, Real, W};
use crate::reward;
use crate::task::{MAX_EPISODE_STEPS, Task, TaskKind};
use crate::vehicle::Vehicle;
use crate::{ACT_DIM, OBS_DIM};

mod image;
pub use image::{GpuGate, GpuImage, GpuLevel, GpuParams, GpuTable, GpuTask, GpuVehicle, rng_key};

/// Environments per chunk (the unit of parallel work).
pub const CHUNK: usize = 128;

/// Largest number of environments of one [`BatchEnv`] (2^20, about 0.3 GB of state and step
/// buffers); see [`BatchEnv::memory_estimate`].
pub const MAX_ENVS: usize = 1 << 20;
/// Largest [`DomainRandomization::init_scale`].
pub const MAX_INIT_SCALE: f64 = 10.0;

/// Domain randomisation, drawn per episode per environment; everything off by default.
/// Fractions are half-widths: a value is scaled by U(1 - f, 1 + f).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DomainRandomization {
    pub mass_frac: f64,
    pub inertia_frac: f64,
    pub motor_tau_frac: f64,
    /// Scales rotor thrust and torque (BEM) or the applied thrust and torques (ideal).
    pub thrust_frac: f64,
    /// Multiplies the task's spawn ranges (position, velocity, tilt, yaw, rates); 1 = as the task says.
    pub init_scale: f64,
}

impl Default for DomainRandomization {
    fn default() -> Self {
        DomainRandomization {
            mass_frac: 0.0,
            inertia_frac: 0.0,
            motor_tau_frac: 0.0,
            thrust_frac: 0.0,
            init_scale: 1.0,
        }
    }
}

/// Environment configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub model: Model,
    /// Integration step, s (the paper: 0.02).
    pub dt: f64,
    /// Overrides the task's episode length (T_max, steps).
    pub episode_steps: Option<u32>,
    pub randomization: DomainRandomization,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            model: Model::Bem,
            dt: 0.02,
            episode_steps: None,
            randomization: DomainRandomization::default(),
        }
    }
}

impl EnvConfig {
    /// Checks every field against its documented range: `dt` in (0, 0.1] s, `episode_steps`
    /// in 1..=[`MAX_EPISODE_STEPS`], randomisation fractions in [0, 0.9), `init_scale` in
    /// [0, [`MAX_INIT_SCALE`]]. `origin` names where the settings came from in the error.
    pub fn validate(&self, origin: &str) -> Result<(), SimError> {
        let bad = |field: &str, rule: String| SimError::invalid(origin, field, rule);
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.1) {
            return Err(bad("dt", format!("must lie in (0, 0.1] s (got {})", self.dt)));
        }
        if let Some(n) = self.episode_steps
            && !(1..=MAX_EPISODE_STEPS).contains(&n)
        {
            return Err(bad(
                "episode_steps",
                format!("must lie in 1..={MAX_EPISODE_STEPS} (got {n})"),
            ));
        }
        let d = &self.randomization;
        for (name, f) in [
            ("randomization.mass_frac", d.mass_frac),
            ("randomization.inertia_frac", d.inertia_frac),
            ("randomization.motor_tau_frac", d.motor_tau_frac),
            ("randomization.thrust_frac", d.thrust_frac),
        ] {
            if !(0.0..0.9).contains(&f) {
                return Err(bad(name, format!("must lie in [0, 0.9) (got {f})")));
            }
        }
        if !(d.init_scale.is_finite() && (0.0..=MAX_INIT_SCALE).contains(&d.init_scale)) {
            return Err(bad(
                "randomization.init_scale",
                format!("must lie in [0, {MAX_INIT_SCALE}] (got {})", d.init_scale),
            ));
        }
        Ok(())
    }
}

/// What one `step` produced; reuse one across steps to avoid allocation.
#[derive(Default, Debug, Clone)]
pub struct StepOutput {
    /// Observations AFTER auto-reset of finished envs, num_envs * OBS_DIM.
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    /// Crash or success end (no bootstrap).
    pub terminated: Vec<bool>,
    /// Time limit (bootstrap).
    pub truncated: Vec<bool>,
    /// Episodes that ended during this step, in env order.
    pub finished: Vec<EpisodeSummary>,
}

/// Episode bookkeeping of one environment ([`BatchEnv::env_episode`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EnvEpisode {
    /// Steps taken in the current episode.
    pub t: u32,
    /// Index of the current target (waypoint or gate).
    pub target_index: u32,
    pub level: u32,
    /// Consecutive steps inside the hover hold region.
    pub hold: u32,
    /// Episodes started so far (the random stream position of the next one).
    pub episodes: u32,
    /// Return of the current episode so far.
    pub episode_return: f32,
}

/// One finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeSummary {
    pub env: usize,
    pub episode_return: f32,
    pub length: u32,
    pub success: bool,
    pub level: usize,
    /// Whether the episode ended in a crash (ground, tilt, rate, bounds).
    pub crashed: bool,
    /// The last observation of the episode (before the reset), for bootstrapping truncations.
    pub final_obs: [f32; OBS_DIM],
}

#[derive(Clone, Debug)]
struct GateRt {
    c: [f32; 3],
    n: [f32; 3],
    ey: [f32; 3],
    ez: [f32; 3],
    half_w: f32,
    half_h: f32,
}

#[derive(Clone, Debug)]
struct LevelRt {
    targets: Vec<[f32; 3]>,
    gates: Vec<GateRt>,
    threshold: f32,
    w_base: f32,
    alpha: f32,
    special: bool,
    success: f32,
}

#[derive(Clone, Debug)]
struct TaskRt {
    kind: TaskKind,
    levels: Vec<LevelRt>,
    t_max: u32,
    v_opt: f32,
    b_final: f32,
    h_target: f32,
    crash_penalty: f32,
    bmin: [f32; 3],
    bmax: [f32; 3],
    cos_tilt_max: f32,
    max_rate2: f32,
    reach_d: f32,
    hold_r: f32,
    hold_v: f32,
    hold_steps: u32,
    spawn_c: [f32; 3],
    spawn_pos: f32,
    spawn_vel: f32,
    spawn_tilt: f32,
    spawn_yaw: f32,
    spawn_rate: f32,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl TaskRt {
    fn new(task: &Task, cfg: &EnvConfig) -> TaskRt {
        let s = &task.spec;
        let f3 = |a: [f64; 3]| a.map(|x| x as f32);
        let levels = s
            .level
            .iter()
            .map(|l| {
                let gates = match l.gates {
                    Some(n) => s.gate[..n]
                        .iter()
                        .map(|g| {
                            let (sy, cy) = g.yaw_deg.to_radians().sin_cos();
                            let (sp, cp) = g.pitch_deg.to_radians().sin_cos();
                            let n = [cy * cp, sy * cp, sp];
                            let ey = [-sy, cy, 0.0];
                            // ez = n x ey
                            let ez = [
                                n[1] * ey[2] - n[2] * ey[1],
                                n[2] * ey[0] - n[0] * ey[2],
                                n[0] * ey[1] - n[1] * ey[0],
                            ];
                            let k = l.opening_scale.unwrap_or(1.0);
                            GateRt {
                                c: f3(g.center_m),
                                n: f3(n),
                                ey: f3(ey),
                                ez: f3(ez),
                                half_w: (0.5 * g.width_m * k) as f32,
                                half_h: (0.5 * g.height_m * k) as f32,
                            }
                        })
                        .collect(),
                    None => Vec::new(),
                };
                let targets = if gates.is_empty() {
                    l.waypoints.iter().map(|w| f3(*w)).collect()
                } else {
                    gates.iter().map(|g: &GateRt| g.c).collect()
                };
                LevelRt {
                    targets,
                    gates,
                    threshold: l.waypoint_threshold_m as f32,
                    w_base: l.waypoint_reward as f32,
                    alpha: l.progress_scale as f32,
                    special: l.special,
                    success: l.success_threshold as f32,
                }
            })
            .collect();
        let hold = s.hold.clone();
        let k = cfg.randomization.init_scale;
        TaskRt {
            kind: s.kind,
            levels,
            t_max: cfg.episode_steps.unwrap_or(s.episode_steps),
            v_opt: s.v_opt_m_s as f32,
            b_final: s.final_bonus as f32,
            h_target: s.height_target_m as f32,
            crash_penalty: s.crash_penalty as f32,
            bmin: f3(s.bounds_min_m),
            bmax: f3(s.bounds_max_m),
            cos_tilt_max: s.max_tilt_deg.to_radians().cos() as f32,
            max_rate2: (s.max_rate_rad_s * s.max_rate_rad_s) as f32,
            reach_d: s.reach_distance_m.unwrap_or(0.0) as f32,
            hold_r: hold.as_ref().map_or(0.0, |h| h.radius_m as f32),
            hold_v: hold.as_ref().map_or(0.0, |h| h.speed_m_s as f32),
            hold_steps: hold.as_ref().map_or(1, |h| h.steps),
            spawn_c: f3(s.spawn.center_m),
            spawn_pos: (s.spawn.pos_radius_m * k) as f32,
            spawn_vel: (s.spawn.vel_radius_m_s * k) as f32,
            spawn_tilt: (s.spawn.tilt_max_deg.to_radians() * k).min(s.max_tilt_deg.to_radians() * 0.99)
                as f32,
            spawn_yaw: (s.spawn.yaw_max_deg.to_radians() * k).min(std::f64::consts::PI) as f32,
            spawn_rate: (s.spawn.rate_max_rad_s * k) as f32,
        }
    }
}

/// Shared read-only context of one step.
struct Ctx<'a> {
    c: &'a Consts,
    task: &'a TaskRt,
    nominal: &'a Nominal,
    dr: &'a DomainRandomization,
    dr_on: bool,
    nominal_params: Params,
    base_rng: &'a ChaCha8Rng,
    level: usize,
    dt: f32,
}

macro_rules! chunk_struct {
    ($($f:ident),* $(,)?) => {
        /// Structure-of-arrays state of up to CHUNK environments.
        #[derive(Clone)]
        struct Chunk {
            base: usize,
            len: usize,
            $($f: Vec<f32>,)*
            t: Vec<u32>,
            wpi: Vec<u32>,
            level: Vec<u32>,
            hold: Vec<u32>,
            /// Episodes started so far (selects the random stream position of the next one).
            episodes: Vec<u32>,
            finished: Vec<EpisodeSummary>,
        }

        impl Chunk {
            fn zeroed(base: usize, len: usize) -> Chunk {
                Chunk {
                    base,
                    len,
                    $($f: vec![0.0; len],)*
                    t: vec![0; len],
                    wpi: vec![0; len],
                    level: vec![0; len],
                    hold: vec![0; len],
                    episodes: vec![0; len],
                    finished: Vec::new(),
                }
            }
        }
    };
}

// Fields, in groups: rigid body (eq. 1) and rotor speeds; per-episode physical parameters (domain randomisation); per-episode level
// parameters (Table II) and the special-term switch (0 or 1); current target and episode
// return. The scratch of one step lives on the stack (`Scratch`).
#[rustfmt::skip]
chunk_struct!(
    px, py, pz, vx, vy, vz, phi, theta, psi, wp, wq, wr, m0, m1, m2, m3,
    mass_inv, acc_max, ix, iy, iz, jx, jy, jz, alpha, tscale,
    l_alpha, l_thr, l_wbase, l_special,
    tgx, tgy, tgz, ret,
);

/// Per-step intermediate values of one chunk (on the stack, so they never travel to memory).
struct Scratch {
    /// Position before the step.
    ox: [f32; CHUNK],
    oy: [f32; CHUNK],
    oz: [f32; CHUNK],
    /// Per-step reward terms (before bonuses and penalties).
    rew: [f32; CHUNK],
    /// Distance to the target after the step.
    dcur: [f32; CHUNK],
    /// Speed after the step.
    spd: [f32; CHUNK],
    /// cos(phi) cos(theta) after the step.
    tilt: [f32; CHUNK],
    flags: [u8; CHUNK],
}

impl Scratch {
    fn new() -> Scratch {
        Scratch {
            ox: [0.0; CHUNK],
            oy: [0.0; CHUNK],
            oz: [0.0; CHUNK],
            rew: [0.0; CHUNK],
            dcur: [0.0; CHUNK],
            spd: [0.0; CHUNK],
            tilt: [0.0; CHUNK],
            flags: [0; CHUNK],
        }
    }
}

/// Flag bits written by the vectorised reward pass.
const F_REACHED: u8 = 1;
const F_CRASH: u8 = 2;
const F_HOLD: u8 = 4;
const F_TIMEOUT: u8 = 8;

impl Chunk {
    fn new(base: usize, len: usize, ctx: &Ctx<'_>) -> Chunk {
        let mut ch = Chunk::zeroed(base, len);
        for i in 0..len {
            ch.reset_lane(i, ctx);
        }
        ch
    }

    fn load(&self, i: usize) -> RigidState {
        RigidState {
            pos: [self.px[i], self.py[i], self.pz[i]],
            vel: [self.vx[i], self.vy[i], self.vz[i]],
            euler: [self.phi[i], self.theta[i], self.psi[i]],
            rates: [self.wp[i], self.wq[i], self.wr[i]],
            motors: [self.m0[i], self.m1[i], self.m2[i], self.m3[i]],
        }
    }

    fn store(&mut self, i: usize, s: &RigidState) {
        [self.px[i], self.py[i], self.pz[i]] = s.pos;
        [self.vx[i], self.vy[i], self.vz[i]] = s.vel;
        [self.phi[i], self.theta[i], self.psi[i]] = s.euler;
        [self.wp[i], self.wq[i], self.wr[i]] = s.rates;
        [self.m0[i], self.m1[i], self.m2[i], self.m3[i]] = s.motors;
    }

    fn set_params(&mut self, i: usize, p: &Params) {
        self.mass_inv[i] = p.mass_inv;
        self.acc_max[i] = p.ideal_acc_max;
        [self.ix[i], self.iy[i], self.iz[i]] = p.inertia;
        [self.jx[i], self.jy[i], self.jz[i]] = p.inertia_inv;
        self.alpha[i] = p.motor_alpha;
        self.tscale[i] = p.thrust_scale;
    }

    /// Starts a new episode in lane i: level, parameters, initial state, first target.
    fn reset_lane(&mut self, i: usize, ctx: &Ctx<'_>) {
        let task = ctx.task;
        // episode e of env k draws from ChaCha8(seed), stream k, word position e * 2^32: no
        // per-env generator state to keep in memory, and independent of batch and threads
        let mut rng = ctx.base_rng.clone();
        rng.set_stream((self.base + i) as u64);
        rng.set_word_pos(u128::from(self.episodes[i]) << 32);
        self.episodes[i] = self.episodes[i].wrapping_add(1);
        let mut u = |lo: f32, hi: f32| lo + (hi - lo) * rng.random::<f32>();
        let level = ctx.level.min(task.levels.len() - 1);
        let params = if ctx.dr_on {
            let d = ctx.dr;
            let mut s = |f: f64| 1.0 + f64::from(u(-1.0, 1.0)) * f;
            let (ms, is, ts, th) = (
                s(d.mass_frac),
                s(d.inertia_frac),
                s(d.motor_tau_frac),
                s(d.thrust_frac),
            );
            ctx.nominal.params(ms, is, ts, th)
        } else {
            ctx.nominal_params
        };
        let mut ball = |r: f32| -> [f32; 3] {
            if r <= 0.0 {
                return [0.0; 3];
            }
            loop {
                let x = [u(-1.0, 1.0), u(-1.0, 1.0), u(-1.0, 1.0)];
                if dot(x, x) <= 1.0 {
                    return x.map(|c| c * r);
                }
            }
        };
        let dp = ball(task.spawn_pos);
        let dv = ball(task.spawn_vel);
        let dw = ball(task.spawn_rate);
        let tilt = u(0.0, task.spawn_tilt);
        let az = u(0.0, std::f32::consts::TAU);
        let yaw = u(-task.spawn_yaw, task.spawn_yaw);
        let heading = u(0.0, std::f32::consts::TAU);
        let (st, ct) = tilt.sin_cos();
        let (sa, ca) = az.sin_cos();
        let phi = (-st * sa).clamp(-1.0, 1.0).asin();
        let theta = (st * ca).atan2(ct);
        let c = task.spawn_c;
        let w = ctx.c.hover_omega;
        let s = RigidState {
            pos: [c[0] + dp[0], c[1] + dp[1], c[2] + dp[2]],
            vel: dv,
            euler: [phi, theta, yaw],
            rates: dw,
            motors: [w; 4],
        };
        self.store(i, &s);
        self.set_params(i, &params);
        let lv = &task.levels[level];
        self.l_alpha[i] = lv.alpha;
        self.l_thr[i] = lv.threshold;
        self.l_wbase[i] = lv.w_base;
        self.l_special[i] = if lv.special { 1.0 } else { 0.0 };
        let target = match task.kind {
            TaskKind::Reach => {
                let (sh, chh) = heading.sin_cos();
                [c[0] + task.reach_d * chh, c[1] + task.reach_d * sh, c[2]]
            }
            _ => lv.targets[0],
        };
        [self.tgx[i], self.tgy[i], self.tgz[i]] = target;
        self.t[i] = 0;
        self.wpi[i] = 0;
        self.hold[i] = 0;
        self.level[i] = level as u32;
        self.ret[i] = 0.0;
    }

    fn write_obs(&self, i: usize, o: &mut [f32]) {
        let p = [self.px[i], self.py[i], self.pz[i]];
        let d = sub([self.tgx[i], self.tgy[i], self.tgz[i]], p);
        let inv = 1.0 / (dot(d, d).sqrt() + reward::EPS);
        o[..OBS_DIM].copy_from_slice(&[
            p[0],
            p[1],
            p[2],
            self.vx[i],
            self.vy[i],
            self.vz[i],
            self.phi[i],
            self.theta[i],
            self.psi[i],
            self.wp[i],
            self.wq[i],
            self.wr[i],
            d[0] * inv,
            d[1] * inv,
            d[2] * inv,
            self.wpi[i] as f32,
        ]);
    }

    /// Dynamics and attitude trig of every lane: groups of 8 lanes through the wide kernel,
    /// the remainder through the scalar one (same operations, same bits).
    #[inline(always)]
    fn physics<const BEM: bool>(&mut self, ctx: &Ctx<'_>, actions: &[f32], scr: &mut Scratch) {
        let n = self.len;
        let Chunk {
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            phi,
            theta,
            psi,
            wp,
            wq,
            wr,
            m0,
            m1,
            m2,
            m3,
            mass_inv,
            acc_max,
            ix,
            iy,
            iz,
            jx,
            jy,
            jz,
            alpha,
            tscale,
            ..
        } = self;
        let mut sl = PhysSlices {
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            phi,
            theta,
            psi,
            wp,
            wq,
            wr,
            m0,
            m1,
            m2,
            m3,
            mass_inv,
            acc_max,
            ix,
            iy,
            iz,
            jx,
            jy,
            jz,
            alpha,
            tscale,
            tilt: &mut scr.tilt,
            ox: &mut scr.ox,
            oy: &mut scr.oy,
            oz: &mut scr.oz,
        };
        let act = &actions[..n * ACT_DIM];
        let np = (!ctx.dr_on).then_some(&ctx.nominal_params);
        let mut i = 0;
        while i + W <= n {
            sl.lane::<F8, BEM>(i, ctx.c, act, ctx.dt, np);
            i += W;
        }
        while i < n {
            sl.lane::<f32, BEM>(i, ctx.c, act, ctx.dt, np);
            i += 1;
        }
    }

    /// The per-step reward terms (eqs. 14-18, 21-23) of every lane, 8 lanes at a time, and the
    /// reach / hold / crash / timeout flags; the rare events are handled afterwards lane by lane.
    #[inline(always)]
    fn rewards(&mut self, ctx: &Ctx<'_>, scr: &mut Scratch) {
        let n = self.len;
        let task = ctx.task;
        let Chunk {
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            wp,
            wq,
            wr,
            l_alpha,
            l_thr,
            l_special,
            tgx,
            tgy,
            tgz,
            t,
            ..
        } = self;
        let Scratch {
            ox,
            oy,
            oz,
            rew,
            dcur,
            spd,
            tilt,
            flags,
        } = scr;
        let (ox, oy, oz): (&[f32], &[f32], &[f32]) = (ox, oy, oz);
        #[inline(always)]
        #[allow(clippy::too_many_arguments)]
        fn lanes<R: Real>(
            i: usize,
            s: [&[f32]; 17],
            rew: &mut [f32],
            dcur: &mut [f32],
            spd: &mut [f32],
            v_opt: f32,
            h_target: f32,
        ) {
            let ld = |k: usize| R::load(s[k], i);
            let (r, d, v) = reward::step_reward(
                [ld(0), ld(1), ld(2)],
                [ld(3), ld(4), ld(5)],
                [ld(6), ld(7), ld(8)],
                [ld(9), ld(10), ld(11)],
                ld(12),
                ld(13),
                v_opt,
                h_target,
            );
            r.store(rew, i);
            d.store(dcur, i);
            v.store(spd, i);
        }
        let src: [&[f32]; 17] = [
            ox, oy, oz, px, py, pz, vx, vy, vz, tgx, tgy, tgz, l_alpha, l_special, wp, wq, wr,
        ];
        let mut i = 0;
        while i + W <= n {
            lanes::<F8>(i, src, rew, dcur, spd, task.v_opt, task.h_target);
            i += W;
        }
        while i < n {
            lanes::<f32>(i, src, rew, dcur, spd, task.v_opt, task.h_target);
            i += 1;
        }
        let (bmin, bmax) = (task.bmin, task.bmax);
        for i in 0..n {
            let (x, y, z) = (px[i], py[i], pz[i]);
            let ti = t[i] + 1;
            t[i] = ti;
            let inside =
                x > bmin[0] && x < bmax[0] && y > bmin[1] && y < bmax[1] && z > bmin[2] && z < bmax[2];
            let w2 = wp[i] * wp[i] + wq[i] * wq[i] + wr[i] * wr[i];
            // NaN anywhere fails `inside` or the rate / tilt / speed comparisons: a crash
            let sane =
                inside && w2 <= task.max_rate2 && tilt[i] >= task.cos_tilt_max && spd[i] < f32::INFINITY;
            let (d_curr, speed) = (dcur[i], spd[i]);
            let reached = d_curr < l_thr[i];
            let hold = d_curr < task.hold_r && speed < task.hold_v;
            flags[i] = ((reached as u8) * F_REACHED)
                | ((!sane as u8) * F_CRASH)
                | ((hold as u8) * F_HOLD)
                | (((ti >= task.t_max) as u8) * F_TIMEOUT);
        }
    }

    /// Waypoint and gate progress, bonuses, success, termination, summaries and resets.
    #[allow(clippy::too_many_arguments)]
    fn events(
        &mut self,
        ctx: &Ctx<'_>,
        scr: &Scratch,
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        let task = ctx.task;
        for i in 0..self.len {
            let f = scr.flags[i];
            let mut r = scr.rew[i];
            let t = self.t[i];
            let lvl = &task.levels[self.level[i] as usize];
            let wpi = self.wpi[i] as usize;
            let reached = match task.kind {
                TaskKind::Hover => {
                    if f & F_HOLD != 0 {
                        self.hold[i] += 1;
                        r += lvl.w_base / task.hold_steps as f32;
                    } else {
                        self.hold[i] = 0;
                    }
                    false
                }
                TaskKind::Waypoints | TaskKind::Reach => f & F_REACHED != 0,
                TaskKind::Gates => gate_passed(
                    &lvl.gates[wpi],
                    [scr.ox[i], scr.oy[i], scr.oz[i]],
                    [self.px[i], self.py[i], self.pz[i]],
                ),
            };
            let mut success = false;
            // the observation pass wrote this lane before its target changed or it was reset
            let mut dirty = false;
            if reached {
                let n = if task.kind == TaskKind::Reach {
                    1
                } else {
                    lvl.targets.len()
                };
                let is_final = wpi + 1 >= n;
                let (tf, tmax) = (t as f32, task.t_max as f32);
                let w_r = reward::waypoint_weight(lvl.w_base, task.b_final, is_final);
                r += reward::r_waypoint(w_r, reward::time_factor(tf, tmax));
                if is_final {
                    r += reward::r_completion(tf, tmax);
                    success = true;
                } else {
                    self.wpi[i] = (wpi + 1) as u32;
                    [self.tgx[i], self.tgy[i], self.tgz[i]] = lvl.targets[wpi + 1];
                    dirty = true;
                }
            }
            let crashed = f & F_CRASH != 0;
            if crashed {
                r -= task.crash_penalty;
                success = false;
            }
            let terminated = crashed || success;
            let truncated = !terminated && f & F_TIMEOUT != 0;
            if truncated && task.kind == TaskKind::Hover {
                success = self.hold[i] >= task.hold_steps;
            }
            self.ret[i] += r;
            rew[i] = r;
            term[i] = terminated;
            trunc[i] = truncated;
            if terminated || truncated {
                let mut final_obs = [0.0; OBS_DIM];
                self.write_obs(i, &mut final_obs);
                self.finished.push(EpisodeSummary {
                    env: self.base + i,
                    episode_return: self.ret[i],
                    length: t,
                    success,
                    level: self.level[i] as usize,
                    crashed,
                    final_obs,
                });
                self.reset_lane(i, ctx);
                dirty = true;
            }
            if dirty {
                self.write_obs(i, &mut obs[i * OBS_DIM..(i + 1) * OBS_DIM]);
            }
        }
    }

    /// Observations of every lane (eq. 32), 8 lanes at a time; `events` rewrites the lanes
    /// whose target changed or that were reset.
    #[inline(always)]
    fn observe_lanes(&self, obs: &mut [f32]) {
        #[inline(always)]
        fn lanes<R: Real>(c: &Chunk, i: usize, obs: &mut [f32]) {
            let ld = |s: &[f32]| R::load(s, i);
            let p = [ld(&c.px), ld(&c.py), ld(&c.pz)];
            let tg = [ld(&c.tgx), ld(&c.tgy), ld(&c.tgz)];
            let d = [tg[0] - p[0], tg[1] - p[1], tg[2] - p[2]];
            let inv = R::splat(1.0) / (reward::dot(d, d).sqrt() + R::splat(reward::EPS));
            let vals = [
                p[0],
                p[1],
                p[2],
                ld(&c.vx),
                ld(&c.vy),
                ld(&c.vz),
                ld(&c.phi),
                ld(&c.theta),
                ld(&c.psi),
                ld(&c.wp),
                ld(&c.wq),
                ld(&c.wr),
                d[0] * inv,
                d[1] * inv,
                d[2] * inv,
                R::load_u32(&c.wpi, i),
            ];
            for (k, v) in vals.into_iter().enumerate() {
                v.store_strided(obs, i, OBS_DIM, k);
            }
        }
        let n = self.len;
        let mut i = 0;
        while i + W <= n {
            lanes::<F8>(self, i, obs);
            i += W;
        }
        while i < n {
            lanes::<f32>(self, i, obs);
            i += 1;
        }
    }

    #[inline(always)]
    fn step_impl<const BEM: bool>(
        &mut self,
        ctx: &Ctx<'_>,
        actions: &[f32],
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        self.finished.clear();
        let mut scr = Scratch::new();
        self.physics::<BEM>(ctx, actions, &mut scr);
        self.rewards(ctx, &mut scr);
        self.observe_lanes(obs);
        self.events(ctx, &scr, obs, rew, term, trunc);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2<const BEM: bool>(
        &mut self,
        ctx: &Ctx<'_>,
        actions: &[f32],
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        self.step_impl::<BEM>(ctx, actions, obs, rew, term, trunc)
    }

    /// One step of every lane. Uses AVX2 code when the CPU has it: the same IEEE operations
    /// in the same order, so the results are the same bits either way.
    fn step<const BEM: bool>(
        &mut self,
        ctx: &Ctx<'_>,
        actions: &[f32],
        obs: &mut [f32],
        rew: &mut [f32],
        term: &mut [bool],
        trunc: &mut [bool],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 support was just detected at run time.
            unsafe { self.step_avx2::<BEM>(ctx, actions, obs, rew, term, trunc) };
            return;
        }
        self.step_impl::<BEM>(ctx, actions, obs, rew, term, trunc)
    }
}

/// The chunk fields the physics pass reads and writes.
struct PhysSlices<'a> {
    px: &'a mut [f32],
    py: &'a mut [f32],
    pz: &'a mut [f32],
    vx: &'a mut [f32],
    vy: &'a mut [f32],
    vz: &'a mut [f32],
    phi: &'a mut [f32],
    theta: &'a mut [f32],
    psi: &'a mut [f32],
    wp: &'a mut [f32],
    wq: &'a mut [f32],
    wr: &'a mut [f32],
    m0: &'a mut [f32],
    m1: &'a mut [f32],
    m2: &'a mut [f32],
    m3: &'a mut [f32],
    /// cos(phi) cos(theta) after the step (for the tilt crash test).
    tilt: &'a mut [f32],
    mass_inv: &'a [f32],
    acc_max: &'a [f32],
    ix: &'a [f32],
    iy: &'a [f32],
    iz: &'a [f32],
    jx: &'a [f32],
    jy: &'a [f32],
    jz: &'a [f32],
    alpha: &'a [f32],
    tscale: &'a [f32],
    ox: &'a mut [f32],
    oy: &'a mut [f32],
    oz: &'a mut [f32],
}

impl PhysSlices<'_> {
    /// Steps the lane(s) starting at `i` (one lane for `f32`, eight for `F8`).
    #[inline(always)]
    fn lane<R: Real, const BEM: bool>(
        &mut self,
        i: usize,
        c: &Consts,
        act: &[f32],
        dt: f32,
        np: Option<&Params>,
    ) {
        let ld = |s: &[f32]| R::load(s, i);
        let a = clip([
            R::load_strided(act, i, ACT_DIM, 0),
            R::load_strided(act, i, ACT_DIM, 1),
            R::load_strided(act, i, ACT_DIM, 2),
            R::load_strided(act, i, ACT_DIM, 3),
        ]);
        // per-env parameters, or the nominal ones (the same values) when nothing is randomised
        let prm = |s: &[f32], nominal: fn(&Params) -> f32| match np {
            Some(p) => R::splat(nominal(p)),
            None => R::load(s, i),
        };
        let mut e = [ld(self.phi), ld(self.theta), ld(self.psi)];
        let t = Trig::of(e);
        let mut vel = [ld(self.vx), ld(self.vy), ld(self.vz)];
        let mut w = [ld(self.wp), ld(self.wq), ld(self.wr)];
        let tscale = prm(self.tscale, |p| p.thrust_scale);
        let (acc, tau) = if BEM {
            let mut m = [ld(self.m0), ld(self.m1), ld(self.m2), ld(self.m3)];
            motor_step(a, &mut m, c, prm(self.alpha, |p| p.motor_alpha));
            m[0].store(self.m0, i);
            m[1].store(self.m1, i);
            m[2].store(self.m2, i);
            m[3].store(self.m3, i);
            rotor_forces(
                vel,
                w[0],
                w[1],
                &t,
                &m,
                c,
                tscale,
                prm(self.mass_inv, |p| p.mass_inv),
            )
        } else {
            ideal_forces(a, c, prm(self.acc_max, |p| p.ideal_acc_max), tscale)
        };
        let mut pos = [ld(self.px), ld(self.py), ld(self.pz)];
        pos[0].store(self.ox, i);
        pos[1].store(self.oy, i);
        pos[2].store(self.oz, i);
        let inertia = [
            prm(self.ix, |p| p.inertia[0]),
            prm(self.iy, |p| p.inertia[1]),
            prm(self.iz, |p| p.inertia[2]),
        ];
        let inertia_inv = [
            prm(self.jx, |p| p.inertia_inv[0]),
            prm(self.jy, |p| p.inertia_inv[1]),
            prm(self.jz, |p| p.inertia_inv[2]),
        ];
        integrate(
            &mut pos,
            &mut vel,
            &mut e,
            &mut w,
            acc,
            tau,
            inertia,
            inertia_inv,
            &t,
            c.g,
            dt,
        );
        pos[0].store(self.px, i);
        pos[1].store(self.py, i);
        pos[2].store(self.pz, i);
        vel[0].store(self.vx, i);
        vel[1].store(self.vy, i);
        vel[2].store(self.vz, i);
        e[0].store(self.phi, i);
        e[1].store(self.theta, i);
        e[2].store(self.psi, i);
        w[0].store(self.wp, i);
        w[1].store(self.wq, i);
        w[2].store(self.wr, i);
        let (_, cf) = crate::fastmath::sin_cos(e[0]);
        let (_, ct) = crate::fastmath::sin_cos(e[1]);
        (ct * cf).store(self.tilt, i);
    }
}

/// Did the segment p0 -> p1 cross the gate plane along its normal inside the opening?
#[inline(always)]
fn gate_passed(g: &GateRt, p0: [f32; 3], p1: [f32; 3]) -> bool {
    let s0 = dot(g.n, sub(p0, g.c));
    let s1 = dot(g.n, sub(p1, g.c));
    if !(s0 < 0.0 && s1 >= 0.0) {
        return false;
    }
    let lam = s0 / (s0 - s1);
    let x = [
        p0[0] + lam * (p1[0] - p0[0]),
        p0[1] + lam * (p1[1] - p0[1]),
        p0[2] + lam * (p1[2] - p0[2]),
    ];
    let rel = sub(x, g.c);
    dot(rel, g.ey).abs() <= g.half_w && dot(rel, g.ez).abs() <= g.half_h
}

/// One chunk with its slices of the actions and of every output buffer.
type ChunkWork<'a> = (
    (
        (((&'a mut Chunk, &'a [f32]), &'a mut [f32]), &'a mut [f32]),
        &'a mut [bool],
    ),
    &'a mut [bool],
);

/// Checks `cfg` against `task` as [`BatchEnv::new`] does; whether any physical parameter is
/// randomised.
fn check_setup(task: &Task, cfg: &EnvConfig) -> Result<bool, SimError> {
    cfg.validate("environment config")?;
    let s = &task.spec;
    let k = cfg.randomization.init_scale;
    // the scaled spawn ball must start inside the task's bounds
    for a in 0..3 {
        let (c, r) = (s.spawn.center_m[a], s.spawn.pos_radius_m * k);
        if !(c - r > s.bounds_min_m[a] && c + r < s.bounds_max_m[a]) {
            return Err(SimError::invalid(
                "environment config",
                "randomization.init_scale",
                format!(
                    "{k} scales task `{}`'s spawn radius to {r} m, which reaches outside its bounds",
                    s.name
                ),
            ));
        }
    }
    let d = &cfg.randomization;
    let dr_on = d.mass_frac > 0.0 || d.inertia_frac > 0.0 || d.motor_tau_frac > 0.0 || d.thrust_frac > 0.0;
    Ok(dr_on)
}

/// N environments of one vehicle on one task.
pub struct BatchEnv {
    num_envs: usize,
    chunks: Vec<Chunk>,
    consts: Consts,
    task: TaskRt,
    nominal: Nominal,
    cfg: EnvConfig,
    dr_on: bool,
    level: usize,
    seed: u64,
    base_rng: ChaCha8Rng,
}

impl BatchEnv {
    pub fn new(
        vehicle: &Vehicle,
        task: &Task,
        cfg: &EnvConfig,
        num_envs: usize,
        seed: u64,
    ) -> Result<BatchEnv, SimError> {
        if num_envs == 0 {
            return Err(SimError::Config("num_envs must be >= 1".into()));
        }
        if num_envs > MAX_ENVS {
            return Err(SimError::Config(format!(
                "num_envs {num_envs} is above the maximum of {MAX_ENVS} (it would need about {:.1} GB)",
                BatchEnv::memory_estimate(num_envs) as f64 / 1e9
            )));
        }
        let dr_on = check_setup(task, cfg)?;
        let mut env = BatchEnv {
            num_envs,
            chunks: Vec::new(),
            consts: Consts::new(vehicle),
            task: TaskRt::new(task, cfg),
            nominal: Nominal::new(vehicle, cfg.dt),
            cfg: cfg.clone(),
            dr_on,
            level: 0,
            seed,
            base_rng: ChaCha8Rng::seed_from_u64(seed),
        };
        env.chunks = (0..num_envs.div_ceil(CHUNK))
            .map(|k| {
                let base = k * CHUNK;
                (base, CHUNK.min(num_envs - base))
            })
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|(base, len)| Chunk::new(base, len, &env.ctx()))
            .collect();
        Ok(env)
    }

    /// Bytes that [`BatchEnv::new`] and one [`BatchEnv::step`] allocate for `num_envs`
    /// environments (state, observations, actions, rewards and flags), without overflow.
    pub fn memory_estimate(num_envs: usize) -> u128 {
        // 34 f32 and 5 u32 fields of state, the observation, action, reward and flags of a step
        let per_env = 39 * 4 + (OBS_DIM + ACT_DIM + 1) * 4 + 2;
        num_envs as u128 * per_env as u128
    }

    fn ctx(&self) -> Ctx<'_> {
        Ctx {
            c: &self.consts,
            task: &self.task,
            nominal: &self.nominal,
            dr: &self.cfg.randomization,
            dr_on: self.dr_on,
            nominal_params: self.nominal.params(1.0, 1.0, 1.0, 1.0),
            base_rng: &self.base_rng,
            level: self.level,
            dt: self.cfg.dt as f32,
        }
    }

    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Episode length T_max in steps.
    pub fn episode_steps(&self) -> u32 {
        self.task.t_max
    }

    /// Current observations, num_envs * OBS_DIM.
    pub fn observe(&self, obs: &mut [f32]) {
        assert_eq!(
            obs.len(),
            self.num_envs * OBS_DIM,
            "observe: buffer must hold num_envs * OBS_DIM"
        );
        for (ch, o) in self.chunks.iter().zip(obs.chunks_mut(CHUNK * OBS_DIM)) {
            for i in 0..ch.len {
                ch.write_obs(i, &mut o[i * OBS_DIM..(i + 1) * OBS_DIM]);
            }
        }
    }

    /// Advances every environment by one step; finished episodes restart automatically.
    /// `actions` holds num_envs * ACT_DIM values `[T, tx, ty, tz]`, clipped to the action box.
    pub fn step(&mut self, actions: &[f32], out: &mut StepOutput) {
        let n = self.num_envs;
        assert_eq!(
            actions.len(),
            n * ACT_DIM,
            "step: actions must hold num_envs * ACT_DIM values"
        );
        out.obs.resize(n * OBS_DIM, 0.0);
        out.reward.resize(n, 0.0);
        out.terminated.resize(n, false);
        out.truncated.resize(n, false);
        out.finished.clear();
        let bem = self.cfg.model == Model::Bem;
        let ctx = Ctx {
            c: &self.consts,
            task: &self.task,
            nominal: &self.nominal,
            dr: &self.cfg.randomization,
            dr_on: self.dr_on,
            nominal_params: self.nominal.params(1.0, 1.0, 1.0, 1.0),
            base_rng: &self.base_rng,
            level: self.level,
            dt: self.cfg.dt as f32,
        };
        let run = |(((((ch, a), o), r), te), tr): ChunkWork<'_>| {
            if bem {
                ch.step::<true>(&ctx, a, o, r, te, tr)
            } else {
                ch.step::<false>(&ctx, a, o, r, te, tr)
            }
        };
        if self.chunks.len() == 1 {
            let ch = &mut self.chunks[0];
            run((
                (
                    (((ch, actions), &mut out.obs[..]), &mut out.reward[..]),
                    &mut out.terminated[..],
                ),
                &mut out.truncated[..],
            ));
        } else {
            self.chunks
                .par_iter_mut()
                .zip(actions.par_chunks(CHUNK * ACT_DIM))
                .zip(out.obs.par_chunks_mut(CHUNK * OBS_DIM))
                .zip(out.reward.par_chunks_mut(CHUNK))
                .zip(out.terminated.par_chunks_mut(CHUNK))
                .zip(out.truncated.par_chunks_mut(CHUNK))
                .for_each(run);
        }
        for ch in &mut self.chunks {
            out.finished.append(&mut ch.finished);
        }
    }

    /// Number of curriculum levels (1 for tasks without a curriculum).
    pub fn num_levels(&self) -> usize {
        self.task.levels.len()
    }

    /// Level that new episodes start at.
    pub fn level(&self) -> usize {
        self.level
    }

    /// Sets the level for episodes started after the call (clamped to the last level).
    pub fn set_level(&mut self, level: usize) {
        self.level = level.min(self.task.levels.len() - 1);
    }

    /// Success-rate threshold for advancing past `level` (the paper's Table II).
    pub fn level_success_threshold(&self, level: usize) -> f32 {
        self.task.levels[level.min(self.task.levels.len() - 1)].success
    }

    /// Restarts every environment (at the current level) from its own random stream.
    pub fn reset_all(&mut self) {
        let ctx = Ctx {
            c: &self.consts,
            task: &self.task,
            nominal: &self.nominal,
            dr: &self.cfg.randomization,
            dr_on: self.dr_on,
            nominal_params: self.nominal.params(1.0, 1.0, 1.0, 1.0),
            base_rng: &self.base_rng,
            level: self.level,
            dt: self.cfg.dt as f32,
        };
        self.chunks.par_iter_mut().for_each(|ch| {
            for i in 0..ch.len {
                ch.reset_lane(i, &ctx);
            }
        });
    }

    /// Rigid-body state and rotor speeds of one environment.
    pub fn env_state(&self, env: usize) -> RigidState {
        self.chunks[env / CHUNK].load(env % CHUNK)
    }

    /// Overwrites the rigid-body state of one environment (episode bookkeeping unchanged).
    pub fn set_env_state(&mut self, env: usize, s: &RigidState) {
        self.chunks[env / CHUNK].store(env % CHUNK, s);
    }

    /// Current target (waypoint or gate centre) of one environment, m.
    pub fn env_target(&self, env: usize) -> [f32; 3] {
        let (ch, i) = (&self.chunks[env / CHUNK], env % CHUNK);
        [ch.tgx[i], ch.tgy[i], ch.tgz[i]]
    }

    /// Episode bookkeeping of one environment: step within the episode, target index, level,
    /// steps inside the hover hold region, episodes started so far, return so far.
    pub fn env_episode(&self, env: usize) -> EnvEpisode {
        let (ch, i) = (&self.chunks[env / CHUNK], env % CHUNK);
        EnvEpisode {
            t: ch.t[i],
            target_index: ch.wpi[i],
            level: ch.level[i],
            hold: ch.hold[i],
            episodes: ch.episodes[i],
            episode_return: ch.ret[i],
        }
    }

    /// Waypoints (or gate centres) of a level, m.
    pub fn level_targets(&self, level: usize) -> Vec<[f32; 3]> {
        self.task.levels[level.min(self.task.levels.len() - 1)]
            .targets
            .clone()
    }
}
