//! The batched environment on the GPU: K agents, each with its own vehicle and N envs, on
//! one task, stepped by one WGSL invocation per env (`shaders/env.wgsl`).
//!
//! Agent `a` with seed `s_a` behaves like `flyby_sim::BatchEnv::new(vehicles[a], task, cfg,
//! N, s_a)`: the same physics, reward, events and automatic resets, in the same operation
//! order, and the same random draws (ChaCha8 in the shader, stream = env index within the
//! agent, word position = episode << 32). Results agree with the CPU to rounding: the GPU
//! may fuse multiply-adds, its division and square root need not be correctly rounded, and
//! the reset's `sin`/`cos`/`asin`/`atan2` are polynomials where the CPU calls libm.
//!
//! Layout (global env index g = a N + e): the state is structure-of-arrays, `[field][K N]`;
//! `obs` / `final_obs` are `[K N][16]`, `reward` `[K N]`, `flags` u32 `[K N]` (bit0
//! terminated, bit1 truncated, bit2 success, bit3 crashed). Finished episodes are appended
//! to a per-agent list on the device (capacity fixed at [`GpuEnv::new`]) with the step
//! clock, so that [`GpuEnv::read_episodes`] gives them in the CPU's order.

use std::sync::Mutex;
use std::time::Instant;

use flyby_sim::{ACT_DIM, EnvConfig, Model, OBS_DIM, RigidState, Task, TaskKind, Vehicle};
use flyby_sim::{EnvEpisode, GpuImage, GpuTask, GpuVehicle, rng_key};
use flyby_sim::{RATE_LIMIT, THETA_LIMIT};

use crate::context::{Binding, Gpu, Kernel};
use crate::error::{GpuError, Result};

const SHADER: &str = include_str!("shaders/env.wgsl");

/// Most environments of one [`GpuEnv`] (all agents together).
pub const MAX_GPU_ENVS: usize = 1 << 24;

/// f32 state fields (positions, velocities, angles, rates, 4 motors, target, return).
const NF: usize = 20;
/// u32 state fields (t, target index, level, hold, episodes).
const NI: usize = 5;
/// Randomised parameters per env (only with domain randomisation).
const ND: usize = 10;
/// Words of one episode record.
const EP_WORDS: usize = 8;
/// Rejection tries of the spawn balls (the CPU loops until a hit; 64 misses in a row have
/// probability 0.48^64 ~ 1e-21).
const BALL_TRIES: u32 = 64;

// task header of `cd` (word offsets)
const T_TMAX: usize = 0;
const T_V_OPT: usize = 1;
const T_B_FINAL: usize = 2;
const T_H_TARGET: usize = 3;
const T_CRASH: usize = 4;
const T_BMIN: usize = 5;
const T_BMAX: usize = 8;
const T_COS_TILT: usize = 11;
const T_MAX_RATE2: usize = 12;
const T_REACH_D: usize = 13;
const T_HOLD_R: usize = 14;
const T_HOLD_V: usize = 15;
const T_HOLD_STEPS: usize = 16;
const T_SPAWN_C: usize = 17;
const T_SPAWN_POS: usize = 20;
const T_SPAWN_VEL: usize = 21;
const T_SPAWN_TILT: usize = 22;
const T_SPAWN_YAW: usize = 23;
const T_SPAWN_RATE: usize = 24;
const T_NLEVELS: usize = 25;
const T_LEVELS_OFF: usize = 26;
const T_DR: usize = 27;
const T_DT: usize = 31;
/// K words: the level new episodes of agent a start at.
const T_CUR_LEVEL: usize = 32;

// agent header
const A_ALLOC: usize = 0;
const A_XY: usize = 16;
const A_SPIN: usize = 24;
const A_TMT: usize = 28;
const A_TXY: usize = 29;
const A_TZ: usize = 30;
const A_FMAX: usize = 31;
const A_INVFMAX: usize = 32;
const A_HOVER: usize = 33;
const A_G: usize = 34;
const A_NOM: usize = 35;
const A_MASS_KG: usize = 45;
const A_INERTIA_KG: usize = 46;
const A_MOTOR_TAU: usize = 49;
const A_TAB: usize = 50;
const A_TAB_OFF: usize = 65;
const A_INV_OFF: usize = 66;
const A_KEY: usize = 67;
const AGENT_STRIDE: usize = 80;

// level record
const L_THRESHOLD: usize = 0;
const L_WBASE: usize = 1;
const L_ALPHA: usize = 2;
const L_SPECIAL: usize = 3;
const L_SUCCESS: usize = 4;
const L_NTARGETS: usize = 5;
const L_TARGETS_OFF: usize = 6;
const L_GATES_OFF: usize = 7;
const LEVEL_STRIDE: usize = 8;

// gate record
const G_C: usize = 0;
const G_N: usize = 3;
const G_EY: usize = 6;
const G_EZ: usize = 9;
const G_HW: usize = 12;
const G_HH: usize = 13;
const GATE_STRIDE: usize = 14;

/// One finished episode as the device recorded it.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuEpisode {
    /// Step clock of the step that ended it (0 = the first [`GpuEnv::encode_step`]).
    pub clock: u32,
    /// Env index within the agent.
    pub env: usize,
    pub episode_return: f32,
    pub length: u32,
    pub success: bool,
    pub crashed: bool,
    pub level: usize,
}

/// One env's state as read back by [`GpuEnv::read_state`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpuEnvState {
    pub state: RigidState,
    /// Current target, m.
    pub target: [f32; 3],
    pub episode: EnvEpisode,
}

/// K agents x N envs of one task on the GPU.
pub struct GpuEnv {
    device: wgpu::Device,
    agents: usize,
    envs: usize,
    capacity: usize,
    levels: Vec<f32>,
    episode_steps: u32,
    cdata: wgpu::Buffer,
    st: wgpu::Buffer,
    ist: wgpu::Buffer,
    drp: wgpu::Buffer,
    obs: wgpu::Buffer,
    fobs: wgpu::Buffer,
    rew: wgpu::Buffer,
    flg: wgpu::Buffer,
    ep: wgpu::Buffer,
    k_init: Kernel,
    k_step: Kernel,
    k_tick: Kernel,
    bg_init: wgpu::BindGroup,
    bg_tick: wgpu::BindGroup,
    step_groups: Mutex<Vec<(wgpu::Buffer, wgpu::BindGroup)>>,
    groups: [u32; 3],
    cur_level: Mutex<Vec<usize>>,
}

struct Words(Vec<u32>);

impl Words {
    fn f(&mut self, at: usize, x: f32) {
        self.0[at] = x.to_bits();
    }
    fn fs(&mut self, at: usize, xs: &[f32]) {
        for (k, &x) in xs.iter().enumerate() {
            self.f(at + k, x);
        }
    }
    fn u(&mut self, at: usize, x: u32) {
        self.0[at] = x;
    }
    fn push_f(&mut self, xs: &[f32]) -> usize {
        let at = self.0.len();
        self.0.extend(xs.iter().map(|x| x.to_bits()));
        at
    }
}

fn off32(x: usize, what: &str) -> Result<u32> {
    u32::try_from(x).map_err(|_| GpuError::invalid(what, "the constants do not fit 2^32 words"))
}

fn kind_code(k: TaskKind) -> u32 {
    match k {
        TaskKind::Hover => 0,
        TaskKind::Reach => 1,
        TaskKind::Waypoints => 2,
        TaskKind::Gates => 3,
    }
}

/// The constants buffer: task header, current levels, agent headers, levels, targets and
/// gates, then per agent the rotor table (thrust, torque interleaved) and inverse curve.
fn pack(
    task: &GpuTask,
    img: &GpuImage,
    vehicles: &[GpuVehicle],
    keys: &[[u32; 8]],
) -> Result<(Vec<u32>, usize)> {
    let k = vehicles.len();
    let agent_base = (T_CUR_LEVEL + k).next_multiple_of(4);
    let mut w = Words(vec![0; agent_base + k * AGENT_STRIDE]);
    w.u(T_TMAX, task.t_max);
    w.f(T_V_OPT, task.v_opt);
    w.f(T_B_FINAL, task.b_final);
    w.f(T_H_TARGET, task.h_target);
    w.f(T_CRASH, task.crash_penalty);
    w.fs(T_BMIN, &task.bmin);
    w.fs(T_BMAX, &task.bmax);
    w.f(T_COS_TILT, task.cos_tilt_max);
    w.f(T_MAX_RATE2, task.max_rate2);
    w.f(T_REACH_D, task.reach_d);
    w.f(T_HOLD_R, task.hold_r);
    w.f(T_HOLD_V, task.hold_v);
    w.u(T_HOLD_STEPS, task.hold_steps);
    w.fs(T_SPAWN_C, &task.spawn_c);
    w.f(T_SPAWN_POS, task.spawn_pos);
    w.f(T_SPAWN_VEL, task.spawn_vel);
    w.f(T_SPAWN_TILT, task.spawn_tilt);
    w.f(T_SPAWN_YAW, task.spawn_yaw);
    w.f(T_SPAWN_RATE, task.spawn_rate);
    w.u(T_NLEVELS, task.levels.len() as u32);
    let d = &img.randomization;
    w.fs(
        T_DR,
        &[
            d.mass_frac as f32,
            d.inertia_frac as f32,
            d.motor_tau_frac as f32,
            d.thrust_frac as f32,
        ],
    );
    w.f(T_DT, img.dt);
    // levels
    let levels_off = w.0.len();
    w.u(T_LEVELS_OFF, off32(levels_off, "task levels")?);
    w.0.resize(levels_off + task.levels.len() * LEVEL_STRIDE, 0);
    for (l, lv) in task.levels.iter().enumerate() {
        let b = levels_off + l * LEVEL_STRIDE;
        w.f(b + L_THRESHOLD, lv.threshold);
        w.f(b + L_WBASE, lv.w_base);
        w.f(b + L_ALPHA, lv.alpha);
        w.f(b + L_SPECIAL, if lv.special { 1.0 } else { 0.0 });
        w.f(b + L_SUCCESS, lv.success);
        w.u(b + L_NTARGETS, lv.targets.len() as u32);
        let t: Vec<f32> = lv.targets.iter().flatten().copied().collect();
        let at = w.push_f(&t);
        w.u(b + L_TARGETS_OFF, off32(at, "task targets")?);
        let at = w.0.len();
        for g in &lv.gates {
            let mut rec = [0f32; GATE_STRIDE];
            rec[G_C..G_C + 3].copy_from_slice(&g.c);
            rec[G_N..G_N + 3].copy_from_slice(&g.n);
            rec[G_EY..G_EY + 3].copy_from_slice(&g.ey);
            rec[G_EZ..G_EZ + 3].copy_from_slice(&g.ez);
            rec[G_HW] = g.half_w;
            rec[G_HH] = g.half_h;
            w.push_f(&rec);
        }
        w.u(b + L_GATES_OFF, off32(at, "task gates")?);
    }
    for (a, (v, key)) in vehicles.iter().zip(keys).enumerate() {
        let h = agent_base + a * AGENT_STRIDE;
        let alloc: Vec<f32> = v.alloc.iter().flatten().copied().collect();
        w.fs(h + A_ALLOC, &alloc);
        let xy: Vec<f32> = v.xy.iter().flatten().copied().collect();
        w.fs(h + A_XY, &xy);
        w.fs(h + A_SPIN, &v.spin);
        w.f(h + A_TMT, v.t_max_total);
        w.f(h + A_TXY, v.tau_xy_max);
        w.f(h + A_TZ, v.tau_z_max);
        w.f(h + A_FMAX, v.f_max);
        w.f(h + A_INVFMAX, v.inv_f_max);
        w.f(h + A_HOVER, v.hover_omega);
        w.f(h + A_G, v.g);
        let p = &v.nominal;
        w.fs(
            h + A_NOM,
            &[
                p.mass_inv,
                p.ideal_acc_max,
                p.inertia[0],
                p.inertia[1],
                p.inertia[2],
                p.inertia_inv[0],
                p.inertia_inv[1],
                p.inertia_inv[2],
                p.motor_alpha,
                p.thrust_scale,
            ],
        );
        w.f(h + A_MASS_KG, v.mass_kg as f32);
        w.fs(h + A_INERTIA_KG, &v.inertia_kg_m2.map(|x| x as f32));
        w.f(h + A_MOTOR_TAU, v.motor_tau_s as f32);
        let t = &v.table;
        w.fs(
            h + A_TAB,
            &[
                t.v0,
                t.v1,
                t.v2,
                t.v3,
                t.inv_coarse,
                t.inv_fine,
                t.base1,
                t.base2,
                t.x_max,
            ],
        );
        w.u(h + A_TAB + 9, t.i_max as u32);
        w.f(h + A_TAB + 10, t.y_max);
        w.u(h + A_TAB + 11, t.j_max as u32);
        w.u(h + A_TAB + 12, t.n_omega as u32);
        w.f(h + A_TAB + 13, t.inv_domega);
        w.f(h + A_TAB + 14, t.omega_max);
        if t.thrust.len() != t.n_v * t.n_omega
            || t.torque.len() != t.thrust.len()
            || t.n_omega < 2
            || t.n_v < 2
        {
            return Err(GpuError::invalid(
                "vehicle rotor table",
                "inconsistent node counts",
            ));
        }
        let inter: Vec<f32> = t
            .thrust
            .iter()
            .zip(&t.torque)
            .flat_map(|(&a, &b)| [a, b])
            .collect();
        let at = w.push_f(&inter);
        w.u(h + A_TAB_OFF, off32(at, "rotor tables")?);
        if v.inverse_omega.len() != v.inverse_segments + 1 {
            return Err(GpuError::invalid(
                "vehicle inverse thrust curve",
                "needs segments + 1 values",
            ));
        }
        let at = w.push_f(&v.inverse_omega);
        w.u(h + A_INV_OFF, off32(at, "inverse curves")?);
        for (j, &kw) in key.iter().enumerate() {
            w.u(h + A_KEY + j, kw);
        }
    }
    Ok((w.0, agent_base))
}

/// WGSL constants: sizes and switches, the layout of `cd`, and the CPU kernel's floating
/// constants written as their exact values (an f64 literal of an f32 value converts back
/// without rounding).
fn header(
    img: &GpuImage,
    task: &GpuTask,
    agents: usize,
    envs: usize,
    capacity: usize,
    agent_base: usize,
    inv_segments: usize,
) -> String {
    use std::f32::consts as c;
    use std::fmt::Write;
    let mut s = String::new();
    let total = agents * envs;
    let ep_rec = (1 + agents).next_multiple_of(EP_WORDS);
    let u: &[(&str, usize)] = &[
        ("TOTAL", total),
        ("N", envs),
        ("K", agents),
        ("CAP", capacity),
        ("KIND", kind_code(task.kind) as usize),
        ("BALL_TRIES", BALL_TRIES as usize),
        ("INV_SEGMENTS", inv_segments),
        ("AGENT_BASE", agent_base),
        ("AGENT_STRIDE", AGENT_STRIDE),
        ("EP_REC", ep_rec),
        ("EP_WORDS", EP_WORDS),
        ("T_TMAX", T_TMAX),
        ("T_V_OPT", T_V_OPT),
        ("T_B_FINAL", T_B_FINAL),
        ("T_H_TARGET", T_H_TARGET),
        ("T_CRASH", T_CRASH),
        ("T_BMIN", T_BMIN),
        ("T_BMAX", T_BMAX),
        ("T_COS_TILT", T_COS_TILT),
        ("T_MAX_RATE2", T_MAX_RATE2),
        ("T_REACH_D", T_REACH_D),
        ("T_HOLD_R", T_HOLD_R),
        ("T_HOLD_V", T_HOLD_V),
        ("T_HOLD_STEPS", T_HOLD_STEPS),
        ("T_SPAWN_C", T_SPAWN_C),
        ("T_SPAWN_POS", T_SPAWN_POS),
        ("T_SPAWN_VEL", T_SPAWN_VEL),
        ("T_SPAWN_TILT", T_SPAWN_TILT),
        ("T_SPAWN_YAW", T_SPAWN_YAW),
        ("T_SPAWN_RATE", T_SPAWN_RATE),
        ("T_NLEVELS", T_NLEVELS),
        ("T_LEVELS_OFF", T_LEVELS_OFF),
        ("T_DR", T_DR),
        ("T_DT", T_DT),
        ("T_CUR_LEVEL", T_CUR_LEVEL),
        ("A_ALLOC", A_ALLOC),
        ("A_XY", A_XY),
        ("A_SPIN", A_SPIN),
        ("A_TMT", A_TMT),
        ("A_TXY", A_TXY),
        ("A_TZ", A_TZ),
        ("A_FMAX", A_FMAX),
        ("A_INVFMAX", A_INVFMAX),
        ("A_HOVER", A_HOVER),
        ("A_G", A_G),
        ("A_NOM", A_NOM),
        ("A_MASS_KG", A_MASS_KG),
        ("A_INERTIA_KG", A_INERTIA_KG),
        ("A_MOTOR_TAU", A_MOTOR_TAU),
        ("A_TAB", A_TAB),
        ("A_TAB_OFF", A_TAB_OFF),
        ("A_INV_OFF", A_INV_OFF),
        ("A_KEY", A_KEY),
        ("L_THRESHOLD", L_THRESHOLD),
        ("L_WBASE", L_WBASE),
        ("L_ALPHA", L_ALPHA),
        ("L_SPECIAL", L_SPECIAL),
        ("L_SUCCESS", L_SUCCESS),
        ("L_NTARGETS", L_NTARGETS),
        ("L_TARGETS_OFF", L_TARGETS_OFF),
        ("L_GATES_OFF", L_GATES_OFF),
        ("LEVEL_STRIDE", LEVEL_STRIDE),
        ("G_C", G_C),
        ("G_N", G_N),
        ("G_EY", G_EY),
        ("G_EZ", G_EZ),
        ("G_HW", G_HW),
        ("G_HH", G_HH),
        ("GATE_STRIDE", GATE_STRIDE),
    ];
    for (name, v) in u {
        let _ = writeln!(s, "const {name}: u32 = {v}u;");
    }
    let _ = writeln!(s, "const DR_ON: bool = {};", img.dr_on);
    let _ = writeln!(s, "const BEM: bool = {};", img.model == Model::Bem);
    // fastmath.rs (Cephes sin/cos and exp), dynamics, reward, and Cephes asinf / atanf
    let f: &[(&str, f32)] = &[
        ("C_FRAC_2_PI", c::FRAC_2_PI),
        ("C_PIO2_1", 1.570_312_5),
        ("C_PIO2_2", 4.837_513e-4),
        ("C_PIO2_3", 7.549_79e-8),
        ("C_S1", -1.666_665_5e-1),
        ("C_S2", 8.332_161e-3),
        ("C_S3", -1.951_529_6e-4),
        ("C_C1", 4.166_664_6e-2),
        ("C_C2", -1.388_731_6e-3),
        ("C_C3", 2.443_315_7e-5),
        ("C_LOG2_E", c::LOG2_E),
        ("C_EXP_C1", 0.693_359_4),
        ("C_EXP_C2", -2.121_944_4e-4),
        ("C_E0", 1.987_569_1e-4),
        ("C_E1", 1.398_2e-3),
        ("C_E2", 8.333_452e-3),
        ("C_E3", 4.166_579_6e-2),
        ("C_E4", 1.666_666_5e-1),
        ("C_INV_TAU", 1.0 / c::TAU),
        ("C_TAU", c::TAU),
        ("C_PI", c::PI),
        ("C_PIO2", c::FRAC_PI_2),
        ("C_PIO4", c::FRAC_PI_4),
        ("C_AS0", 4.216_32e-2),
        ("C_AS1", 2.418_131_2e-2),
        ("C_AS2", 4.547_002_6e-2),
        ("C_AS3", 7.495_300_3e-2),
        ("C_AS4", 1.666_675_2e-1),
        ("C_TAN3PIO8", 2.414_213_6),
        ("C_TANPIO8", 0.414_213_57),
        ("C_AT0", 8.053_744_5e-2),
        ("C_AT1", -1.387_768_5e-1),
        ("C_AT2", 1.997_771_1e-1),
        ("C_AT3", -3.333_295e-1),
        ("C_INV_2_24", 1.0 / (1u32 << 24) as f32),
        ("C_EPS", flyby_sim::reward::EPS),
        ("C_RATE_LIMIT", RATE_LIMIT),
        ("C_THETA_LIMIT", THETA_LIMIT),
        ("C_CT_MIN", 0.009_999_833),
        ("C_R_TIME", flyby_sim::reward::r_time()),
        ("C_F32_MAX", f32::MAX),
    ];
    for (name, v) in f {
        let _ = writeln!(s, "const {name}: f32 = {:?};", f64::from(*v));
    }
    s
}

fn hint() -> &'static str {
    "use fewer environments per agent or fewer agents"
}

impl GpuEnv {
    /// K = `vehicles.len()` agents with `envs_per_agent` envs each on `task`; agent a's
    /// random streams come from `seeds[a]`; up to `episode_capacity_per_agent` finished
    /// episodes are kept per agent between [`GpuEnv::encode_clear_episodes`] calls.
    /// Every env is reset (on the device) and [`GpuEnv::obs`] holds the first observations.
    pub fn new(
        gpu: &Gpu,
        vehicles: &[&Vehicle],
        task: &Task,
        cfg: &EnvConfig,
        envs_per_agent: usize,
        seeds: &[u64],
        episode_capacity_per_agent: usize,
    ) -> Result<GpuEnv> {
        let agents = vehicles.len();
        if agents == 0 {
            return Err(GpuError::invalid(
                "env.vehicles",
                "at least one agent (vehicle) is needed",
            ));
        }
        if seeds.len() != agents {
            return Err(GpuError::invalid(
                "env.seeds",
                format!("one seed per agent: {agents} vehicles but {} seeds", seeds.len()),
            ));
        }
        if envs_per_agent == 0 {
            return Err(GpuError::invalid("env.envs_per_agent", "must be >= 1"));
        }
        let total = agents
            .checked_mul(envs_per_agent)
            .filter(|&t| t <= MAX_GPU_ENVS)
            .ok_or_else(|| {
                GpuError::invalid(
                    "env.envs_per_agent",
                    format!(
                        "agents x envs per agent must be at most {MAX_GPU_ENVS} ({agents} x {envs_per_agent})"
                    ),
                )
            })?;
        let capacity = episode_capacity_per_agent.max(1);
        let images = vehicles
            .iter()
            .map(|v| GpuImage::new(v, task, cfg))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let img = &images[0];
        let gtask = &img.task;
        let vimg: Vec<GpuVehicle> = images.iter().map(|i| i.vehicle.clone()).collect();
        let inv_segments = vimg[0].inverse_segments;
        if vimg.iter().any(|v| v.inverse_segments != inv_segments) {
            return Err(GpuError::invalid(
                "env.vehicles",
                "all vehicles need the same inverse-curve grid",
            ));
        }
        let keys: Vec<[u32; 8]> = seeds.iter().map(|&s| rng_key(s)).collect();
        let (cwords, agent_base) = pack(gtask, img, &vimg, &keys)?;
        let cap_words = (1 + agents).next_multiple_of(EP_WORDS) + agents * capacity * EP_WORDS;
        let t = total as u64;
        let cdata = gpu.storage_init("env constants", &cwords, "use fewer agents")?;
        let st = gpu.storage("env state", t * NF as u64 * 4, hint())?;
        let ist = gpu.storage("env counters", t * NI as u64 * 4, hint())?;
        let drp = if img.dr_on {
            gpu.storage("env randomised parameters", t * ND as u64 * 4, hint())?
        } else {
            gpu.storage("env randomised parameters (unused)", 4, hint())?
        };
        let obs = gpu.storage("env obs", t * (OBS_DIM * 4) as u64, hint())?;
        let fobs = gpu.storage("env final obs", t * (OBS_DIM * 4) as u64, hint())?;
        let rew = gpu.storage("env reward", t * 4, hint())?;
        let flg = gpu.storage("env flags", t * 4, hint())?;
        let ep = gpu.storage(
            "env episode records",
            cap_words as u64 * 4,
            "lower the episode capacity per agent (or use fewer agents)",
        )?;
        let dummy_act = gpu.storage("env no actions", (ACT_DIM * 4) as u64, "")?;
        let src = format!(
            "{}\n{SHADER}",
            header(
                img,
                gtask,
                agents,
                envs_per_agent,
                capacity,
                agent_base,
                inv_segments
            )
        );
        let mut binds = vec![Binding::Read];
        binds.extend([Binding::ReadWrite; 3]);
        binds.push(Binding::Read);
        binds.extend([Binding::ReadWrite; 5]);
        let k_init = gpu.kernel("env init", &src, "env_init", &binds)?;
        let k_step = gpu.kernel("env step", &src, "env_step", &binds)?;
        let k_tick = gpu.kernel("env tick", &src, "env_tick", &binds)?;
        let all = [&cdata, &st, &ist, &drp, &dummy_act, &obs, &fobs, &rew, &flg, &ep];
        let bg_init = gpu.bind(&k_init, &all)?;
        let bg_tick = gpu.bind(&k_tick, &all)?;
        let groups = gpu.groups_1d("env step", t)?;
        let env = GpuEnv {
            device: gpu.device().clone(),
            agents,
            envs: envs_per_agent,
            capacity,
            levels: gtask.levels.iter().map(|l| l.success).collect(),
            episode_steps: gtask.t_max,
            cdata,
            st,
            ist,
            drp,
            obs,
            fobs,
            rew,
            flg,
            ep,
            k_init,
            k_step,
            k_tick,
            bg_init,
            bg_tick,
            step_groups: Mutex::new(Vec::new()),
            groups,
            cur_level: Mutex::new(vec![0; agents]),
        };
        let mut enc = gpu.encoder("env init");
        env.encode_reset_all(&mut enc);
        gpu.submit(enc)?;
        Ok(env)
    }

    /// Records a restart of every env (at each agent's current level) from its own random
    /// stream, like `BatchEnv::reset_all`; [`GpuEnv::obs`] then holds the new observations.
    pub fn encode_reset_all(&self, enc: &mut wgpu::CommandEncoder) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("env reset"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.k_init.pipeline);
        pass.set_bind_group(0, &self.bg_init, &[]);
        pass.dispatch_workgroups(self.groups[0], self.groups[1], self.groups[2]);
    }

    fn step_group(&self, actions: &wgpu::Buffer) -> Result<wgpu::BindGroup> {
        let mut cache = self.step_groups.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, bg)) = cache.iter().find(|(b, _)| b == actions) {
            return Ok(bg.clone());
        }
        let need = (self.num_envs() * ACT_DIM * 4) as u64;
        if actions.size() < need {
            return Err(GpuError::invalid(
                "env actions buffer",
                format!("must hold [K*N][4] f32 = {need} bytes, has {}", actions.size()),
            ));
        }
        let bufs = [
            &self.cdata,
            &self.st,
            &self.ist,
            &self.drp,
            actions,
            &self.obs,
            &self.fobs,
            &self.rew,
            &self.flg,
            &self.ep,
        ];
        let entries: Vec<wgpu::BindGroupEntry> = bufs
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("env step"),
            layout: &self.k_step.pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        if cache.len() >= 8 {
            cache.remove(0);
        }
        cache.push((actions.clone(), bg.clone()));
        Ok(bg)
    }

    /// Records one step of all K*N envs with `actions` ([K*N][4] f32, clipped like the CPU,
    /// NaN -> the lower bound). Outputs: [`GpuEnv::obs`] (after automatic resets),
    /// [`GpuEnv::reward`], [`GpuEnv::flags`], [`GpuEnv::final_obs`] and the episode records.
    /// Many steps may be recorded into one encoder.
    pub fn encode_step(&self, enc: &mut wgpu::CommandEncoder, actions: &wgpu::Buffer) -> Result<()> {
        let bg = self.step_group(actions)?;
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("env step"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.k_step.pipeline);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(self.groups[0], self.groups[1], self.groups[2]);
        pass.set_pipeline(&self.k_tick.pipeline);
        pass.set_bind_group(0, &self.bg_tick, &[]);
        pass.dispatch_workgroups(1, 1, 1);
        Ok(())
    }

    /// Records emptying every agent's episode list (the step clock keeps running).
    pub fn encode_clear_episodes(&self, enc: &mut wgpu::CommandEncoder) {
        enc.clear_buffer(&self.ep, 4, Some(self.agents as u64 * 4));
    }

    /// Episodes finished per agent since the last clear (may exceed the capacity: only the
    /// first `capacity` are kept).
    pub fn read_episode_counts(&self, gpu: &Gpu) -> Result<Vec<u32>> {
        gpu.read::<u32>(&self.ep, 4, self.agents)
    }

    /// The kept episodes of every agent, sorted by (step clock, env): the order of the CPU's
    /// `StepOutput::finished` over the same steps.
    pub fn read_episodes(&self, gpu: &Gpu) -> Result<Vec<Vec<GpuEpisode>>> {
        let counts = self.read_episode_counts(gpu)?;
        let base = (1 + self.agents).next_multiple_of(EP_WORDS);
        let mut out = Vec::with_capacity(self.agents);
        // Every agent's records in one read-back.
        let parts: Vec<(&wgpu::Buffer, u64, usize)> = counts
            .iter()
            .enumerate()
            .map(|(a, &c)| {
                let m = (c as usize).min(self.capacity);
                (
                    &self.ep,
                    ((base + a * self.capacity * EP_WORDS) * 4) as u64,
                    m * EP_WORDS,
                )
            })
            .collect();
        let all: Vec<Vec<u32>> = gpu.read_many(&parts)?;
        for words in all {
            let mut eps: Vec<GpuEpisode> = words
                .chunks_exact(EP_WORDS)
                .map(|r| GpuEpisode {
                    clock: r[0],
                    env: r[1] as usize,
                    episode_return: f32::from_bits(r[2]),
                    length: r[3],
                    success: r[4] & 1 != 0,
                    crashed: r[4] & 2 != 0,
                    level: r[5] as usize,
                })
                .collect();
            eps.sort_by_key(|e| (e.clock, e.env));
            out.push(eps);
        }
        Ok(out)
    }

    /// Steps recorded so far ([`GpuEnv::encode_step`] calls that ran).
    pub fn read_clock(&self, gpu: &Gpu) -> Result<u32> {
        Ok(gpu.read::<u32>(&self.ep, 0, 1)?[0])
    }

    /// Sets the level of agent `agent`'s episodes started after the call (clamped to the
    /// last level), like `BatchEnv::set_level`. The value reaches the device before the
    /// next submission runs.
    pub fn set_level(&self, gpu: &Gpu, agent: usize, level: usize) -> Result<()> {
        if agent >= self.agents {
            return Err(GpuError::invalid(
                "env.set_level",
                format!("agent {agent} out of range (K = {})", self.agents),
            ));
        }
        let l = level.min(self.levels.len() - 1);
        gpu.write(&self.cdata, ((T_CUR_LEVEL + agent) * 4) as u64, &[l as u32]);
        self.cur_level.lock().unwrap_or_else(|p| p.into_inner())[agent] = l;
        Ok(())
    }

    /// Level new episodes of `agent` start at.
    pub fn level(&self, agent: usize) -> usize {
        self.cur_level.lock().unwrap_or_else(|p| p.into_inner())[agent]
    }

    pub fn num_levels(&self) -> usize {
        self.levels.len()
    }

    /// Success-rate threshold for advancing past `level`.
    pub fn level_success_threshold(&self, level: usize) -> f32 {
        self.levels[level.min(self.levels.len() - 1)]
    }

    pub fn num_agents(&self) -> usize {
        self.agents
    }

    pub fn envs_per_agent(&self) -> usize {
        self.envs
    }

    /// K * N.
    pub fn num_envs(&self) -> usize {
        self.agents * self.envs
    }

    /// Episode length T_max, steps.
    pub fn episode_steps(&self) -> u32 {
        self.episode_steps
    }

    pub fn episode_capacity(&self) -> usize {
        self.capacity
    }

    /// [K*N][16] f32: observations after the last step's automatic resets.
    pub fn obs(&self) -> &wgpu::Buffer {
        &self.obs
    }

    /// [K*N] f32.
    pub fn reward(&self) -> &wgpu::Buffer {
        &self.rew
    }

    /// [K*N] u32: bit0 terminated, bit1 truncated, bit2 success, bit3 crashed.
    pub fn flags(&self) -> &wgpu::Buffer {
        &self.flg
    }

    /// [K*N][16] f32: the last observation before the reset, where an episode ended in the
    /// last step (other rows hold older values).
    pub fn final_obs(&self) -> &wgpu::Buffer {
        &self.fobs
    }

    /// Every env's state (global index a N + e), for tests and diagnostics.
    pub fn read_state(&self, gpu: &Gpu) -> Result<Vec<GpuEnvState>> {
        let n = self.num_envs();
        let f: Vec<f32> = gpu.read(&self.st, 0, n * NF)?;
        let u: Vec<u32> = gpu.read(&self.ist, 0, n * NI)?;
        let s = |k: usize, i: usize| f[k * n + i];
        let c = |k: usize, i: usize| u[k * n + i];
        Ok((0..n)
            .map(|i| GpuEnvState {
                state: RigidState {
                    pos: [s(0, i), s(1, i), s(2, i)],
                    vel: [s(3, i), s(4, i), s(5, i)],
                    euler: [s(6, i), s(7, i), s(8, i)],
                    rates: [s(9, i), s(10, i), s(11, i)],
                    motors: [s(12, i), s(13, i), s(14, i), s(15, i)],
                },
                target: [s(16, i), s(17, i), s(18, i)],
                episode: EnvEpisode {
                    t: c(0, i),
                    target_index: c(1, i),
                    level: c(2, i),
                    hold: c(3, i),
                    episodes: c(4, i),
                    episode_return: s(19, i),
                },
            })
            .collect())
    }
}

/// Env steps per second of one agent with `envs` envs of `vehicle` on `task`: `submits`
/// submissions of `steps_per_submit` recorded steps each (after one warm-up submission),
/// actions a constant hover-ish throttle.
pub fn bench_steps(
    gpu: &Gpu,
    vehicle: &Vehicle,
    task: &Task,
    cfg: &EnvConfig,
    envs: usize,
    steps_per_submit: usize,
    submits: usize,
) -> Result<f64> {
    let env = GpuEnv::new(gpu, &[vehicle], task, cfg, envs, &[1], 1024)?;
    let hover = flyby_sim::Dynamics::new(vehicle, cfg.model, cfg.dt).hover_throttle();
    let act: Vec<f32> = (0..envs).flat_map(|_| [hover, 0.0, 0.0, 0.0]).collect();
    let act = gpu.storage_init("bench actions", &act, "use fewer environments")?;
    let run = |n: usize| -> Result<()> {
        for _ in 0..n {
            let mut enc = gpu.encoder("env bench");
            for _ in 0..steps_per_submit.max(1) {
                env.encode_step(&mut enc, &act)?;
            }
            env.encode_clear_episodes(&mut enc);
            gpu.submit(enc)?;
        }
        gpu.wait()
    };
    run(1)?;
    let t0 = Instant::now();
    run(submits.max(1))?;
    let secs = t0.elapsed().as_secs_f64();
    Ok((envs * steps_per_submit.max(1) * submits.max(1)) as f64 / secs)
}
