//! [`VecEnv`] for the FlyBy simulator (`flyby_sim::BatchEnv`).

use flyby_sim::{BatchEnv, EnvConfig, SimError, StepOutput, Task, Vehicle};

use crate::env::{Episode, VecEnv, VecStep};

/// A `flyby_sim::BatchEnv` seen through the learner's [`VecEnv`] interface.
/// The simulator's action centre, `[T, tx, ty, tz]` = half thrust, zero torque: the initial
/// mean of the policy head (both backends).
pub const ACTION_CENTER: [f32; flyby_sim::ACT_DIM] = [0.5, 0.0, 0.0, 0.0];

pub struct SimVecEnv {
    env: BatchEnv,
    out: StepOutput,
}

impl SimVecEnv {
    pub fn new(
        vehicle: &Vehicle,
        task: &Task,
        cfg: &EnvConfig,
        num_envs: usize,
        seed: u64,
    ) -> Result<SimVecEnv, SimError> {
        Ok(SimVecEnv::from_env(BatchEnv::new(
            vehicle, task, cfg, num_envs, seed,
        )?))
    }

    pub fn from_env(env: BatchEnv) -> SimVecEnv {
        SimVecEnv {
            env,
            out: StepOutput::default(),
        }
    }

    pub fn inner(&self) -> &BatchEnv {
        &self.env
    }

    pub fn inner_mut(&mut self) -> &mut BatchEnv {
        &mut self.env
    }
}

impl VecEnv for SimVecEnv {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    fn usable_energy_j(&self) -> Option<f64> {
        self.env.usable_energy_j()
    }
    fn obs_dim(&self) -> usize {
        flyby_sim::OBS_DIM
    }
    fn act_dim(&self) -> usize {
        flyby_sim::ACT_DIM
    }
    fn observe(&self, obs: &mut [f32]) {
        self.env.observe(obs)
    }
    fn step(&mut self, actions: &[f32], out: &mut VecStep) {
        const OD: usize = flyby_sim::OBS_DIM;
        // Swap buffers instead of copying; both sides resize to num_envs.
        std::mem::swap(&mut self.out.obs, &mut out.obs);
        std::mem::swap(&mut self.out.reward, &mut out.reward);
        std::mem::swap(&mut self.out.terminated, &mut out.terminated);
        std::mem::swap(&mut self.out.truncated, &mut out.truncated);
        self.env.step(actions, &mut self.out);
        std::mem::swap(&mut self.out.obs, &mut out.obs);
        std::mem::swap(&mut self.out.reward, &mut out.reward);
        std::mem::swap(&mut self.out.terminated, &mut out.terminated);
        std::mem::swap(&mut self.out.truncated, &mut out.truncated);
        out.finished.clear();
        out.final_obs.resize(self.env.num_envs() * OD, 0.0);
        for s in &self.out.finished {
            out.final_obs[s.env * OD..(s.env + 1) * OD].copy_from_slice(&s.final_obs);
            out.finished.push(Episode {
                env: s.env,
                episode_return: s.episode_return,
                length: s.length,
                success: s.success,
                level: s.level,
                flight: Some(s.flight),
            });
        }
    }
    /// `[T, tx, ty, tz]` with T in [0, 1] and torques in [-1, 1]: the centre is
    /// half thrust, zero torque.
    fn action_center(&self) -> Vec<f32> {
        ACTION_CENTER.to_vec()
    }
    fn num_levels(&self) -> usize {
        self.env.num_levels()
    }
    fn level(&self) -> usize {
        self.env.level()
    }
    fn set_level(&mut self, level: usize) {
        self.env.set_level(level)
    }
    fn level_success_threshold(&self, level: usize) -> f32 {
        self.env.level_success_threshold(level)
    }
}
