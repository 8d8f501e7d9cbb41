//! The environment interface the learner trains against, and a small analytic
//! environment (a 3-D point mass that must come to rest at the origin) whose
//! learning progress is easy to check.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Episode {
    pub env: usize,
    pub episode_return: f32,
    pub length: u32,
    pub success: bool,
    pub level: usize,
    /// The simulator's flight metrics of the episode (`None` from environments without them).
    pub flight: Option<flyby_sim::FlightStats>,
}

/// Output buffers of one batched step (reused between steps).
#[derive(Clone, Debug, Default)]
pub struct VecStep {
    /// `num_envs * obs_dim`, observations after auto-reset of finished envs.
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    /// Episode ended in a terminal state (crash or success): no bootstrap.
    pub terminated: Vec<bool>,
    /// Episode cut by the time limit: bootstrap from `final_obs`.
    pub truncated: Vec<bool>,
    /// `num_envs * obs_dim`; for envs with `truncated`, the last observation of the
    /// finished episode (before reset). Other rows are unspecified.
    pub final_obs: Vec<f32>,
    /// Episodes that ended during this step.
    pub finished: Vec<Episode>,
}

impl VecStep {
    /// Resize every buffer for `n` envs with `obs_dim` observations; clears `finished`.
    pub fn resize(&mut self, n: usize, obs_dim: usize) {
        self.obs.resize(n * obs_dim, 0.0);
        self.final_obs.resize(n * obs_dim, 0.0);
        self.reward.resize(n, 0.0);
        self.terminated.resize(n, false);
        self.truncated.resize(n, false);
        self.finished.clear();
    }
}

/// A batch of independent environments stepped together, each auto-resetting.
/// Stepping must be deterministic given the construction seed.
pub trait VecEnv: Send {
    fn num_envs(&self) -> usize;
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Current observations, `num_envs * obs_dim`.
    fn observe(&self, obs: &mut [f32]);
    /// Apply `actions` (`num_envs * act_dim`) and fill `out` (sized by the caller
    /// with [`VecStep::resize`]).
    fn step(&mut self, actions: &[f32], out: &mut VecStep);
    /// Centre of the action box; the policy's mean head starts there (its bias is
    /// initialised to it). Default: zero.
    fn action_center(&self) -> Vec<f32> {
        vec![0.0; self.act_dim()]
    }
    /// Curriculum levels (1 when the task has none).
    fn num_levels(&self) -> usize {
        1
    }
    fn level(&self) -> usize {
        0
    }
    /// Applies to episodes started after the call.
    fn set_level(&mut self, _level: usize) {}
    /// Success rate over the window above which the curriculum advances past `level`.
    fn level_success_threshold(&self, _level: usize) -> f32 {
        1.0
    }
    /// Usable energy of the vehicle's pack, J (`None` without one): turns the flown mean
    /// power into a flight endurance.
    fn usable_energy_j(&self) -> Option<f64> {
        None
    }
}

impl<E: VecEnv + ?Sized> VecEnv for Box<E> {
    fn num_envs(&self) -> usize {
        (**self).num_envs()
    }
    fn obs_dim(&self) -> usize {
        (**self).obs_dim()
    }
    fn act_dim(&self) -> usize {
        (**self).act_dim()
    }
    fn observe(&self, obs: &mut [f32]) {
        (**self).observe(obs)
    }
    fn step(&mut self, actions: &[f32], out: &mut VecStep) {
        (**self).step(actions, out)
    }
    fn action_center(&self) -> Vec<f32> {
        (**self).action_center()
    }
    fn num_levels(&self) -> usize {
        (**self).num_levels()
    }
    fn level(&self) -> usize {
        (**self).level()
    }
    fn set_level(&mut self, level: usize) {
        (**self).set_level(level)
    }
    fn level_success_threshold(&self, level: usize) -> f32 {
        (**self).level_success_threshold(level)
    }
    fn usable_energy_j(&self) -> Option<f64> {
        (**self).usable_energy_j()
    }
}

/// 3-D kinematic point `x' = v_max * clip(u, -1, 1)` (v_max = 1 m/s), dt = 0.05 s,
/// 100-step episodes, starting uniformly in `[-s, s]^3` with s = 0.5, 1.0, 1.5 m
/// for levels 0, 1, 2. Reward `-0.1 (|x| + 0.01 |u|^2)` per step (plus -1 and
/// termination when `|x| > 4`). Success: within 0.1 m of the origin at the time
/// limit. Observation `[x, v]` (6, v the velocity of the last step), action `u` (3).
/// The optimum (`u = -k x`, saturated) is known, so learning progress is checkable.
#[derive(Clone, Debug)]
pub struct PointMass {
    n: usize,
    pos: Vec<[f32; 3]>,
    vel: Vec<[f32; 3]>,
    t: Vec<u32>,
    ret: Vec<f32>,
    rngs: Vec<ChaCha8Rng>,
    level: usize,
    /// Inject a NaN reward at this global step (for tests of divergence handling).
    pub nan_at_step: Option<u64>,
    steps: u64,
}

impl PointMass {
    pub const DT: f32 = 0.05;
    pub const V_MAX: f32 = 1.0;
    pub const HORIZON: u32 = 100;
    pub const LEVELS: usize = 3;

    pub fn new(num_envs: usize, seed: u64) -> PointMass {
        let mut pm = PointMass {
            n: num_envs,
            pos: vec![[0.0; 3]; num_envs],
            vel: vec![[0.0; 3]; num_envs],
            t: vec![0; num_envs],
            ret: vec![0.0; num_envs],
            rngs: (0..num_envs)
                .map(|e| ChaCha8Rng::seed_from_u64(seed ^ (e as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)))
                .collect(),
            level: 0,
            nan_at_step: None,
            steps: 0,
        };
        for e in 0..num_envs {
            pm.reset(e);
        }
        pm
    }

    fn start_radius(&self) -> f32 {
        0.5 * (self.level + 1) as f32
    }

    fn reset(&mut self, e: usize) {
        let s = self.start_radius();
        let rng = &mut self.rngs[e];
        self.pos[e] = [
            rng.random_range(-s..s),
            rng.random_range(-s..s),
            rng.random_range(-s..s),
        ];
        self.vel[e] = [0.0; 3];
        self.t[e] = 0;
        self.ret[e] = 0.0;
    }

    fn write_obs(&self, e: usize, obs: &mut [f32]) {
        obs[..3].copy_from_slice(&self.pos[e]);
        obs[3..6].copy_from_slice(&self.vel[e]);
    }
}

fn norm3(v: &[f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl VecEnv for PointMass {
    fn num_envs(&self) -> usize {
        self.n
    }
    fn obs_dim(&self) -> usize {
        6
    }
    fn act_dim(&self) -> usize {
        3
    }
    fn observe(&self, obs: &mut [f32]) {
        for e in 0..self.n {
            self.write_obs(e, &mut obs[e * 6..e * 6 + 6]);
        }
    }
    fn step(&mut self, actions: &[f32], out: &mut VecStep) {
        out.finished.clear();
        for e in 0..self.n {
            let mut u2 = 0.0;
            for k in 0..3 {
                let u = actions[e * 3 + k].clamp(-1.0, 1.0);
                u2 += u * u;
                self.vel[e][k] = Self::V_MAX * u;
                self.pos[e][k] += self.vel[e][k] * Self::DT;
            }
            self.t[e] += 1;
            let d = norm3(&self.pos[e]);
            let crashed = d > 4.0;
            let mut r = -0.1 * (d + 0.01 * u2);
            if crashed {
                r -= 1.0;
            }
            if self.nan_at_step == Some(self.steps) {
                r = f32::NAN;
            }
            self.ret[e] += r;
            out.reward[e] = r;
            out.terminated[e] = crashed;
            out.truncated[e] = !crashed && self.t[e] >= Self::HORIZON;
            if crashed || out.truncated[e] {
                if out.truncated[e] {
                    self.write_obs(e, &mut out.final_obs[e * 6..e * 6 + 6]);
                }
                out.finished.push(Episode {
                    env: e,
                    episode_return: self.ret[e],
                    length: self.t[e],
                    success: !crashed && d < 0.1,
                    level: self.level,
                    flight: None,
                });
                self.reset(e);
            }
        }
        self.steps += 1;
        self.observe(&mut out.obs);
    }
    fn num_levels(&self) -> usize {
        Self::LEVELS
    }
    fn level(&self) -> usize {
        self.level
    }
    fn set_level(&mut self, level: usize) {
        self.level = level.min(Self::LEVELS - 1);
    }
    fn level_success_threshold(&self, _level: usize) -> f32 {
        0.5
    }
}
