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

pub mod bench;
mod bench_sweep;
pub mod dynamics;
pub mod env;
pub mod error;
mod fastmath;
mod lanes;
pub mod reward;
pub mod task;
pub mod vehicle;

/// The rotor crate, re-exported (blades, BEM solve, lookup tables).
pub use flyby_rotor as rotor;
pub(crate) use flyby_rotor as rotor_api;

pub use bench_sweep::{bench_sweep, sweep_runs};
pub use dynamics::{Dynamics, Model, RigidState, rotation_matrix};
pub use env::{BatchEnv, DomainRandomization, EnvConfig, EnvEpisode, EpisodeSummary, GpuImage, StepOutput};
pub use error::SimError;
pub use task::{Task, TaskKind, TaskSpec};
pub use vehicle::{
    Derived, Feasibility, FeasibilityLimits, Layout, MassProperties, TableCache, Vehicle, VehicleSpec,
    battery_catalogue, feasibility, motor_catalogue,
};

/// Observation size: position, velocity, Euler angles, body rates, unit vector to the current
/// target (eq. 33), target index.
pub const OBS_DIM: usize = 16;
/// Action size: `[T in [0, 1], tau_x, tau_y, tau_z in [-1, 1]]`; values outside are clipped.
pub const ACT_DIM: usize = 4;
