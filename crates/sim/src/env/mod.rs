//! The batched environment: N vehicles stepped together.
//!
//! State is structure-of-arrays, split into fixed chunks of [`CHUNK`] environments; rayon runs
//! chunks in parallel. Inside a chunk the physics and reward passes run eight lanes at a time
//! (`lanes::F8`, AVX2 when the CPU has it) and the remainder one lane at a time through the same
//! generic source; waypoint/gate events, resets and observation writes go lane by lane. Every
//! environment owns its random stream (ChaCha8: seed, stream = env index, word position =
//! episode number x 2^32) and touches nothing shared, so results are bit-identical for any
//! thread count and for an environment alone or inside a larger batch.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::dynamics::{Consts, Electric, Model, Nominal, Params, RigidState};
use crate::error::SimError;
use crate::task::{Task, TaskKind};
use crate::vehicle::Vehicle;
use crate::{ACT_DIM, OBS_DIM};

mod config;
mod image;
mod observe;
mod reset;
mod state;
mod step;
mod task_rt;

use config::check_setup;
pub use config::{DomainRandomization, EnvConfig};
pub use image::{GpuGate, GpuImage, GpuLevel, GpuParams, GpuTable, GpuTask, GpuVehicle, rng_key};
use state::{Chunk, F32_FIELDS, F64_FIELDS, U32_FIELDS};
use task_rt::TaskRt;

/// Environments per chunk (the unit of parallel work).
pub(crate) const CHUNK: usize = 128;

/// Largest number of environments of one [`BatchEnv`] (2^20, about 0.3 GB of state and step
/// buffers); see [`BatchEnv::memory_estimate`].
pub const MAX_ENVS: usize = 1 << 20;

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
    /// What the flight cost and how well it followed the mission.
    pub flight: FlightStats,
}

/// Flight metrics of one finished episode, accumulated step by step in the simulator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FlightStats {
    /// The task flown (hover has no laps).
    pub task: TaskKind,
    /// Steps flown times dt, s.
    pub duration_s: f64,
    /// Electrical energy drawn from the pack, J: each step, every motor's current and
    /// voltage from its speed and shaft torque (`i = Q kv + i0`, `V = w / kv + i R`), the
    /// ESCs' input, and the pack current with its internal-resistance sag, times dt.
    /// `None` without an electrical drive (a fixed-speed vehicle, or the ideal model).
    pub energy_j: Option<f64>,
    /// Root-mean-square distance to the reference path over the episode's steps, m: the
    /// hold point (hover), or the current leg of spawn -> target 1 -> target 2 ... (reach,
    /// waypoints, gates).
    pub position_rmse_m: f64,
    /// Largest tilt of the body z axis from vertical, deg.
    pub max_tilt_deg: f64,
    /// Targets passed (hover: 1 when the hold succeeded) out of the level's total.
    pub targets_passed: u32,
    pub targets_total: u32,
    /// Time to complete the track, s, or the time limit when the episode failed (`None` on
    /// hover, which has no lap).
    pub lap_time_s: Option<f64>,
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
    dt64: f64,
    /// The electrical drive, when energy is metered (the BEM model of an electrical vehicle).
    energy: Option<Electric>,
}

/// One chunk with its slices of the actions and of every output buffer.
type ChunkWork<'a> = (
    (
        (((&'a mut Chunk, &'a [f32]), &'a mut [f32]), &'a mut [f32]),
        &'a mut [bool],
    ),
    &'a mut [bool],
);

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
        // the f32 and u32 fields of state, the observation, action, reward and flags of a step
        let per_env = (F32_FIELDS + U32_FIELDS) * 4 + F64_FIELDS * 8 + (OBS_DIM + ACT_DIM + 1) * 4 + 2;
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
            dt64: self.cfg.dt,
            energy: self.consts.elec.filter(|_| self.cfg.model == Model::Bem),
        }
    }

    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Usable energy of the vehicle's pack, J, when energy is metered (an electrical vehicle
    /// on the BEM model); `None` otherwise.
    pub fn usable_energy_j(&self) -> Option<f64> {
        self.consts
            .elec
            .filter(|_| self.cfg.model == Model::Bem)
            .map(|e| e.usable_energy_j)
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
            dt64: self.cfg.dt,
            energy: self.consts.elec.filter(|_| self.cfg.model == Model::Bem),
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
            dt64: self.cfg.dt,
            energy: self.consts.elec.filter(|_| self.cfg.model == Model::Bem),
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
