//! flyby-sim: vehicle morphology and mass model, per-rotor quadrotor dynamics, and the batched
//! simulator with tasks, tracks, reward (the paper's eqs. 14-24) and curriculum levels.
//!
//! ```no_run
//! use flyby_sim::{BatchEnv, EnvConfig, StepOutput, Task, Vehicle, ACT_DIM};
//! let vehicle = Vehicle::default_450();
//! let task = Task::from_name("figure8").unwrap();
//! let mut env = BatchEnv::new(&vehicle, &task, &EnvConfig::default(), 1024, 7).unwrap();
//! let actions = vec![0.4f32; 1024 * ACT_DIM];
//! let mut out = StepOutput::default();
//! env.step(&actions, &mut out);
//! ```
//!
//! The crate knows nothing of learning (observations, rewards and flags out, actions in) and
//! does no I/O except in `from_file`. Throughput figures and the derived figures of the
//! vehicle presets are in BENCHMARKS.md ("Simulator").
//!
//! # Frames and state
//! World z up, gravity -9.81 m/s^2; body FLU (x forward, y left, z up, thrust along +z);
//! Euler ZYX, `R = Rz(psi) Ry(theta) Rx(phi)` (eq. 3). State (eq. 1): position, world
//! velocity, (phi, theta, psi), body rates (p, q, r), plus four rotor speeds.
//!
//! # Vehicles
//! Vehicle files (`configs/vehicles/*.toml`, unknown fields rejected, every field named in
//! errors with its line): `layout` (`x` | `plus`), `arm_length_m`, `[rotor]` (`blade =
//! "apc-10x4.7"` for the measured prop, or `"parametric"` with `radius_m`, `chord_scale`,
//! `pitch_delta_deg`, `blades`), `[motor]` (`min_speed_rad_s`, `time_constant_s`, and exactly
//! one of: a fixed `max_speed_rad_s`, `catalogue = "NAME"`, or the electrical figures inline),
//! `[battery]` (`catalogue = "NAME"` or its figures; needed by an electrical motor), `[mass]`.
//! Rules: masses >= 0, lengths > 0, neighbouring rotors must not overlap (gap >= 2 R), top
//! speed within the table (tip Mach 0.7), idle thrust below hover, thrust-to-weight >= 1,
//! full-throttle current within the motor's limit. Presets by name (`Vehicle::preset`,
//! `Vehicle::load(name_or_path)`): `quad450` (= `default`, embedded as
//! `Vehicle::default_450()`), a 450-class X quad with APC 10x4.7 SF rotors on a catalogue
//! 2212 920 KV motor and 3S 3000 mAh pack; `crazyflie`, a micro quad on the parametric blade
//! with a fixed-speed motor (there are no coreless-motor data to trust).
//!
//! **Motor and battery** (DESIGN-NOTES 6). DC motor: `i = (V - omega / Kv) / R`,
//! `Q_m = (i - i0) / Kv` (Kv in rad/s/V); pack voltage `cells x 3.7 V - I_pack R_int`, solved
//! consistently with the current drawn; ideal ESC. The loaded top speed is the bracketed root
//! of `Q_m(omega) = Q_rotor(V = 0, omega)` at full throttle, so a larger rotor on the same
//! motor turns slower (no free radius^4 thrust). Hover: per-motor current `Q_h Kv + i0`,
//! battery power = motor input power plus the pack's `I^2 R`; endurance = capacity x nominal
//! voltage x 0.8 usable / hover power. The catalogues (`configs/catalogue/motors.toml`,
//! `batteries.toml`, embedded, each entry with a `source`) are picked by name or index.
//!
//! **Feasibility as numbers.** `feasibility(spec, limits)` returns each constraint's margin
//! `g = required / available - 1` (`g <= 0` feasible): `rotor_clearance`, `tip_mach`,
//! `thrust_to_weight` (floor from the caller), `motor_current`, with the physics behind them
//! (mass, span, loaded top speed, T/W, hover power, endurance), from direct BEM solves and no
//! table. `Vehicle::from_spec` uses the same function for its errors, so the co-design's
//! constraint values and the vehicle's rules cannot disagree. Past the solve's range (tip
//! Mach 0.95) the static curve continues as omega^2 from the last valid point, only so that
//! an overspeeding design gets a finite, monotone tip-Mach margin instead of an error.
//!
//! **Mass model.** Central cuboid (hub + avionics + battery + payload); four arms as thin
//! rods whose mass grows with arm length; motor and rotor as point masses at the arm tips,
//! scaled by `(R / reference_radius_m)^2` (the rotor also by `chord_scale * blades / 2`).
//! Rotors in the z = 0 plane; symmetric layouts give a diagonal inertia tensor. Rotor spin
//! inertia and gyroscopic torque are not modelled.
//!
//! # Dynamics
//! **Per-rotor model (default, DESIGN-NOTES 3).** Action `[T, tx, ty, tz]` clipped to
//! `[0,1] x [-1,1]^3` (NaN -> lower bound). Demands `u = [T * 4 T_max, tx * tau_xy,
//! ty * tau_xy, tz * tau_z]` with `T_max` the static thrust at the motor's top speed,
//! `tau_xy = sum |y_i| T_max / 2` and `tau_z = 2 kappa T_max` (a unit torque command is
//! exactly reachable at half collective). Rotor thrusts `f = A u` with `A = B^-1` (`B`: rows
//! 1, `y_i`, `-x_i`, `s_i kappa`; for the + layout `B` is eq. 5 exactly; the paper's eq. 27
//! is not the inverse of its eq. 5, so the inverse is used), clipped to `[0, T_max]`. Speed
//! command from the inverted static curve (1024 segments uniform in `sqrt(T / T_max)`, built
//! by bisection on the table's V = 0 row), first-order lag
//! `w += (1 - exp(-dt / tau_m)) (w_cmd - w)` (eq. 6 integrated exactly over the step, so
//! speeds stay within [idle, max]). Axial inflow per rotor `v_ax = (R^T v)_z + p y_i - q x_i`;
//! thrust and drag torque from the table; total force along body z, moments
//! `(sum y_i T_i, -sum x_i T_i, sum s_i Q_i)`; `kappa = Q/T` at hover. No body drag, ground
//! effect or rotor-rotor interaction.
//!
//! **Ideal model (`Model::Ideal`, the paper's).** `T = a0 * 2 m g`,
//! `tau = a * (tau_xy, tau_xy, tau_z)` (the same morphology torque limits), no motor lag.
//!
//! **Integration.** Semi-implicit Euler, dt = 0.02 s: velocity from `g + R [0,0,T]/m`,
//! position from the new velocity; body rates from `I^-1 (tau - w x I w)` in sequence (p
//! from the old q, r; q from the new p; r from the new p, q). Forward Euler on all three at
//! once multiplies the precession amplitude of a spinning body by `sqrt(1 + (lambda dt)^2)`
//! each step, so energy grows without bound and a major-axis spin turns unstable; the
//! sequential update is area-preserving on that rotation (tests check energy and |L| of
//! torque-free rotation). Angles from the new rates through `W(Phi)` of the current angles
//! (eq. 4), with the guard `cos theta >= sin 0.01` and `|theta| <= pi/2 - 0.01` (the env's
//! 80 deg tilt crash ends episodes well before); angles wrapped into [-pi, pi]; body rates
//! saturate at +-100 rad/s so a tumbling rollout stays finite. The rotor table is copied into
//! the simulator's own arrays (the same nodes and arithmetic as `RotorTable::lookup`, bit
//! equality unit-tested) so that it inlines and vectorises.
//!
//! # Tasks, observation, reward
//! Tasks (`configs/tracks/*.toml`, embedded; `Task::from_name`: `hover`, `reach-2`,
//! `reach-5`, `reach-10`, `figure8`, `gates9`, or a path ending in `.toml`):
//! - figure-8: `x = 5 + 2 sin s`, `y = 2 sin 2s`, `z = 3` (level 4: `3 + 0.4 sin s`),
//!   crossing at the spawn point (5, 0, 3); eight levels with Table I's waypoint counts
//!   (1, 3, 4, 4, 5, 5, 8, 12) and Table II's thresholds, rewards, progress scales and
//!   success thresholds (levels 2-4 share the "2+" row); 700-step episodes;
//! - `gates9`: nine gates (centre, yaw, pitch, 1.2 m x 1.2 m opening) on a 3-D loop; passing
//!   = the segment between consecutive positions crosses the gate plane along its normal
//!   inside the opening; eight levels use the first 1, 2, 3, 4, 5, 6, 8, 9 gates with the
//!   opening scaled 2.0 -> 1.0; 1000 steps; missing a gate does not crash;
//! - hover: spawn within 1 m, 1 m/s, 20 deg tilt (any yaw) of (0, 0, 3); 500 steps;
//! - reach: a target D m from the spawn point at a per-episode random heading.
//!
//! Spawn distributions are in each file.
//!
//! **Observation** (16): position, velocity, Euler angles, body rates, unit vector to the
//! current target (eq. 33, eps 1e-8), target index (raw integer, as eq. 32; the learner
//! normalises).
//!
//! **Reward** (eq. 14, per step):
//! `-0.05 + alpha (d_prev - d_curr) + 0.5 cos(v, d) + 0.3 exp(-0.5 (|v| - v_opt)^2)`,
//! plus at the level with `special = true` (difficulty
//! 1.3) `0.2 exp(-2 |z - 3|) + 0.3 (v . d)/|v|`; on reaching a target `w_r t_f` with
//! `w_r = w_base` (intermediate) or `5 w_base + b_final` (final; `b_final` = 20, which the
//! paper does not give) and `t_f = clip(1 - t/T_max, 0.5, 1)`; on reaching the last one also
//! `0.2 (T_max - t)` (t in steps). Distances are to the target current at the start of the
//! step. Hover uses `v_opt = 0` and pays `w_base / 100` for every step inside the hold region
//! instead of eq. 19. **Addition:** a crash subtracts `crash_penalty` (10 in every bundled
//! task): the paper has none, and without it ending an episode early is free whenever the
//! per-step reward is negative.
//!
//! **Success and crash.** Success: waypoint, reach and gate tasks: every target reached
//! before T_max without crashing (terminates, no bootstrap); hover: within 0.1 m of the
//! point with speed < 0.2 m/s for each of the last 100 steps (judged at the time limit).
//! Crash (terminates): outside the task's bounds box (its floor z = 0 is the ground), tilt
//! above 80 deg, |body rate| above 35 rad/s, or any non-finite state. Time limit:
//! `truncated` (bootstrap); `EpisodeSummary::final_obs` holds the last observation before
//! the automatic reset.
//!
//! **Flight metrics** (`EpisodeSummary::flight`, [`FlightStats`]), accumulated every step:
//! the electrical energy drawn from the pack (each motor's current `Q kv + i0` and voltage
//! `w / kv + i R` from the rotor's speed and the shaft torque the table gave the step, the
//! ESCs' input, the pack current with its internal-resistance sag, in f64), the squared
//! distance to the reference path (the hold point, or the current leg of spawn -> target 1
//! -> target 2 ...), the lowest cos(tilt), and targets passed. A steady hover meters the
//! vehicle's direct-BEM `hover_electrical_power_w` (tested); the model has no rotor inertia
//! and axial inflow only, so spinning up is free and forward flight gains no translational
//! lift.
//!
//! # The batched environment
//! Structure-of-arrays chunks of 128 environments (one `Vec<f32>` per field), rayon over
//! chunks. Inside a chunk the physics, reward and observation passes run 8 lanes at a time
//! through a plain `[f32; 8]` lane type whose lane-wise loops LLVM turns into AVX2 inside a
//! `#[target_feature(enable = "avx2")]` copy chosen at run time, and the remainder through
//! the same generic source on `f32`; waypoint switching, bonuses, summaries and resets run
//! lane by lane. Per-step intermediates live in a stack scratch; attitude sin/cos are
//! recomputed, not stored; with randomisation off the physical parameters are constants
//! rather than per-env arrays. `sin`/`cos`/`exp` are branch-free Cephes polynomials.
//!
//! **Determinism.** Episode e of environment k draws its spawn (and randomised parameters)
//! from ChaCha8 seeded by the env seed, stream k, word position e * 2^32, so no generator
//! state is stored per env: results are bit-identical for any thread count, for an
//! environment alone or inside a batch (tested), and on CPUs with and without AVX2 (same
//! IEEE operations, no FMA contraction). `set_level` applies to episodes started afterwards;
//! domain randomisation (mass, inertia, motor time constant, thrust scale as U(1 +- f);
//! spawn ranges scaled) is off by default.
//!
//! **Invariants.** A step never allocates in steady state (reused `StepOutput`, per-chunk
//! summary buffers keep their capacity); no NaN reaches an observation (clipped actions,
//! guarded kinematics, non-finite state = crash and reset). Rotor tables come from a
//! `TableCache` the caller owns (`Vehicle::from_spec_with`; bounded, thread-safe, fed with
//! `insert_bytes` from the store or the server and read back with `bytes`);
//! `Vehicle::from_spec` uses the process default `TableCache::global()`, which callers can
//! feed the same way.

pub mod bench;
mod bench_sweep;
mod dynamics;
mod env;
mod error;
mod fastmath;
mod lanes;
pub mod reward;
mod task;
mod vehicle;

/// The rotor crate, re-exported (blades, BEM solve, lookup tables).
pub use flyby_rotor as rotor;
pub(crate) use flyby_rotor as rotor_api;

pub use bench_sweep::{bench_sweep, sweep_runs};
pub use dynamics::{
    Dynamics, MAX_ANGLE_RAD, Model, RATE_LIMIT, RigidState, THETA_LIMIT, parse_actions, rotation_matrix,
};
pub use env::{
    BatchEnv, DomainRandomization, EnvConfig, EnvEpisode, EpisodeSummary, FlightStats, GpuGate, GpuImage,
    GpuLevel, GpuParams, GpuTable, GpuTask, GpuVehicle, MAX_ENVS, StepOutput, rng_key,
};
pub use error::SimError;
pub use task::{BUILTIN_TASKS, MAX_EPISODE_STEPS, Task, TaskKind, TaskSpec};
pub use vehicle::{
    BATTERIES_TOML, BatteryModel, BladeKind, CRAZYFLIE_TOML, Catalogue, DEFAULT_450_TOML, Derived,
    Feasibility, FeasibilityLimits, FullThrottle, HoverElectrical, Layout, MOTORS_TOML, Margins,
    MassProperties, MotorModel, PRESETS, RotorSpec, TableCache, TableKey, USABLE_FRACTION, Vehicle,
    VehicleSpec, battery_catalogue, feasibility, full_throttle, motor_catalogue,
};

/// Internals that the crate's integration tests check against independent results (the
/// control-allocation matrix and its inverse). Not part of the API.
#[cfg(feature = "testing")]
pub mod testing {
    pub use crate::vehicle::layout::{effectiveness, invert4};
}

/// Observation size: position, velocity, Euler angles, body rates, unit vector to the current
/// target (eq. 33), target index.
pub const OBS_DIM: usize = 16;
/// Action size: `[T in [0, 1], tau_x, tau_y, tau_z in [-1, 1]]`; values outside are clipped.
pub const ACT_DIM: usize = 4;
