//! PPO on the GPU for a cohort of agents (paper Algorithm 2 with Algorithm 3's "parallel
//! agents" level): K agents, each with its own vehicle, weights, Adam state, normalisers,
//! curriculum and seed, share one task and one training configuration and are trained in the
//! same dispatches. A rollout (normalise, policy forward, sampling, env step, truncation
//! bookkeeping) and the PPO update (gather, forward, loss, backward, clipping, Adam over
//! `epochs x minibatches`) each run as one submission; only metrics, finished-episode records
//! and loss statistics come back to the host.
//!
//! Every agent is independent of the others: agent a trained in a cohort of K gives the
//! same result as agent a trained alone (same seed, vehicle and config).

use std::sync::Arc;
use std::time::Instant;

use flyby_rl::Curriculum;
use flyby_rl::ObsNorm;
use flyby_rl::ppo::LossStats;
use flyby_rl::{ActorCritic, Arch, Episode, Policy, PolicyInfo, RlError, TrainConfig, UpdateMetrics};
use flyby_sim::{EnvConfig, Task, Vehicle};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::context::Gpu;
use crate::env::GpuEnv;
use crate::error::{GpuError, Result};
use crate::net::{AdamBinding, ClipBinding, GpuAdam, GpuNet, NetBinding, read_params, upload_params};
use crate::ppo::{
    AgentPpo, Gae, GaeBuffers, ObsNormGpu, ObsNormTarget, PpoSetup, PpoShape, PpoUpdate, RewardNormGpu,
    Sampler, SamplerBuffers, UpdateBuffers, ValueCopy,
};

/// One agent of a cohort.
#[derive(Clone, Copy)]
pub struct AgentSpec<'a> {
    pub vehicle: &'a Vehicle,
    pub seed: u64,
    /// Where the agent begins (from scratch by default, or a warm start with its own
    /// budget), resolved as the CPU trainer does ([`flyby_rl::Start::begin`]).
    pub start: flyby_rl::Start<'a>,
}

/// Most agents in one cohort.
pub const MAX_AGENTS: usize = 4096;

/// What one agent's update gave: its metrics, or the error that stopped it (a non-finite
/// reward, loss or parameter; its parameters are those of its last good update).
pub type AgentUpdate = std::result::Result<UpdateMetrics, RlError>;

struct Agent {
    seed: u64,
    rng: ChaCha8Rng,
    perm: Vec<u32>,
    curriculum: Curriculum,
    steps: u64,
    updates: usize,
    /// Updates of this agent's budget.
    budget: usize,
    /// The level its first episodes are set to.
    start_level: usize,
    active: bool,
    failed: bool,
}

/// The device side of a cohort: env, networks, optimiser, PPO kernels and the rollout.
struct Device {
    env: GpuEnv,
    setup: PpoSetup,
    params: wgpu::Buffer,
    backup: wgpu::Buffer,
    adam: GpuAdam,
    adam_backup: [wgpu::Buffer; 3],
    net_roll: GpuNet,
    net_mb: GpuNet,
    net_in: wgpu::Buffer,
    bind_roll: NetBinding,
    bind_fin: NetBinding,
    bind_last: NetBinding,
    bind_mb: NetBinding,
    clip: ClipBinding,
    adam_bind: AdamBinding,
    norm_out: wgpu::Buffer,
    norms: wgpu::Buffer,
    obs_norm: ObsNormGpu,
    tgt_step: ObsNormTarget,
    tgt_fin: ObsNormTarget,
    tgt_last: ObsNormTarget,
    sampler: Sampler,
    reward_norm: RewardNormGpu,
    value: ValueCopy,
    value_trunc: wgpu::BindGroup,
    value_last: wgpu::BindGroup,
    gae: Gae,
    update: PpoUpdate,
    obs_r: wgpu::Buffer,
    flags: wgpu::Buffer,
    actions: wgpu::Buffer,
    norm_backup: wgpu::Buffer,
}

/// A cohort PPO trainer on one GPU.
pub struct GpuTrainer {
    gpu: Arc<Gpu>,
    cfg: TrainConfig,
    arch: Arch,
    shape: PpoShape,
    thresholds: Vec<f32>,
    normalize_obs: bool,
    agents: Vec<Agent>,
    dev: Device,
    started: Instant,
}

fn rl_err(update: usize, what: String) -> RlError {
    RlError::NonFinite { update, what }
}

impl GpuTrainer {
    /// Validates `cfg` and the cohort, builds the environments and networks on the
    /// device and initialises every agent's network exactly as the CPU trainer does for its
    /// seed ([`flyby_rl::initial_net`]).
    pub fn new(
        gpu: Arc<Gpu>,
        agents: &[AgentSpec<'_>],
        task: &Task,
        env_cfg: &EnvConfig,
        cfg: TrainConfig,
    ) -> Result<GpuTrainer> {
        cfg.validate("training config")?;
        if agents.is_empty() || agents.len() > MAX_AGENTS {
            return Err(GpuError::invalid(
                "GPU cohort",
                format!("must have 1..={MAX_AGENTS} agents (got {})", agents.len()),
            ));
        }
        env_cfg.validate("environment config")?;
        let levels = task.num_levels();
        if cfg.start_level >= levels {
            return Err(RlError::Config {
                source_name: "training config".into(),
                field: "start_level",
                value: cfg.start_level.to_string(),
                rule: "must be below the task's number of curriculum levels",
            }
            .into());
        }
        let od = flyby_sim::OBS_DIM;
        let (k, n, t_len) = (agents.len(), cfg.num_envs, cfg.rollout_steps);
        let mut hosts = Vec::new();
        let mut nets = Vec::new();
        let mut start_norms = Vec::new();
        for a in agents {
            let b = a
                .start
                .begin(&cfg, od, &flyby_rl::ACTION_CENTER, levels, a.seed)?;
            nets.push(b.net);
            start_norms.push(b.obs_norm);
            hosts.push(Agent {
                seed: a.seed,
                rng: b.rng,
                perm: (0..cfg.batch_size() as u32).collect(),
                curriculum: Curriculum::new(cfg.curriculum, cfg.curriculum_window, b.level),
                steps: 0,
                updates: 0,
                budget: b.updates,
                start_level: b.level,
                active: true,
                failed: false,
            });
        }
        let arch = nets[0].arch;
        let shape = PpoShape {
            agents: k,
            envs: n,
            steps: t_len,
            arch,
            epochs: cfg.epochs,
            minibatches: cfg.minibatches,
        };
        let hint = "use fewer environments, agents or rollout steps";
        // The network's row tiles are 64 rows: one dispatch covers at most 65535 tiles.
        let max_rows = 64 * gpu.limits().max_compute_workgroups_per_dimension as usize;
        if shape.mb_rows() > max_rows || n > max_rows {
            return Err(GpuError::invalid(
                "training config",
                format!(
                    "a minibatch of {} rows (or {n} envs) is past the device's {max_rows} rows per \
                     network dispatch: raise `minibatches` or lower `num_envs`",
                    shape.mb_rows()
                ),
            ));
        }
        let g: &Gpu = &gpu;
        // The largest buffer first, so an oversized cohort is refused before any work.
        let (rows, f) = (k * n, 4u64);
        let obs_r = g.storage("rollout obs", (t_len * rows * od) as u64 * f, hint)?;
        // Finished episodes kept per agent and rollout: every one (at most one per env and
        // step), so metrics and the curriculum see them all; the records take half the
        // rollout observations' memory, which was checked first.
        let capacity = n * t_len;
        let vehicles: Vec<&Vehicle> = agents.iter().map(|a| a.vehicle).collect();
        let seeds: Vec<u64> = agents.iter().map(|a| a.seed).collect();
        let env = GpuEnv::new(g, &vehicles, task, env_cfg, n, &seeds, capacity)?;
        // As the CPU trainer: the level applies to episodes started from now on (the first
        // episodes were drawn at level 0 and the curriculum ignores them).
        for (a, h) in hosts.iter().enumerate() {
            env.set_level(g, a, h.start_level)?;
        }
        let ppo: Vec<AgentPpo> = agents
            .iter()
            .map(|a| AgentPpo::from_config(&cfg, a.seed ^ NOISE_KEY))
            .collect();
        let setup = PpoSetup::new(g, shape, &ppo)?;
        let param_refs: Vec<&[f32]> = nets.iter().map(|n| n.params.as_slice()).collect();
        let params = upload_params(g, &arch, &param_refs)?;
        let np = arch.num_params();
        let pbytes = (k * np * 4) as u64;
        let backup = g.storage("params backup", pbytes, hint)?;
        let adam = GpuAdam::new(g, k, np, cfg.adam_eps)?;
        let adam_backup = [
            g.storage("adam m backup", adam.m().size(), hint)?,
            g.storage("adam v backup", adam.v().size(), hint)?,
            g.storage("adam t backup", adam.t().size(), hint)?,
        ];
        let net_roll = GpuNet::new(g, arch, k, n)?;
        let net_mb = GpuNet::new(g, arch, k, shape.mb_rows())?;
        let grad = net_mb.param_buffer(g, "grad")?;
        let net_in = net_roll.row_buffer(g, "rollout net input", od)?;
        let fin_n = net_roll.row_buffer(g, "final obs (normalised)", od)?;
        let last_n = net_roll.row_buffer(g, "last obs (normalised)", od)?;
        let act = g.storage("rollout actions", (t_len * rows * arch.act_dim) as u64 * f, hint)?;
        let logp = g.storage("rollout logp", (t_len * rows) as u64 * f, hint)?;
        let val = g.storage("rollout values", (t_len * rows) as u64 * f, hint)?;
        let rew = g.storage("rollout rewards", (t_len * rows) as u64 * f, hint)?;
        let flags = g.storage("rollout flags", (t_len * rows) as u64 * f, hint)?;
        let trunc_val = g.storage("rollout truncation values", (t_len * rows) as u64 * f, hint)?;
        let last_val = g.storage("last values", rows as u64 * f, hint)?;
        let adv = g.storage("advantages", (t_len * rows) as u64 * f, hint)?;
        let ret = g.storage("returns", (t_len * rows) as u64 * f, hint)?;
        let actions = g.storage("actions", (rows * arch.act_dim) as u64 * f, hint)?;
        let mb_obs = net_mb.row_buffer(g, "minibatch obs", od)?;
        let d_out = net_mb.row_buffer(g, "head gradient", arch.act_dim + 1)?;
        let norm_out = g.storage("grad norm", (k * 4) as u64, hint)?;
        let norms = g.storage("grad norms", (shape.updates() * k * 4) as u64, hint)?;
        let bind_roll = net_roll.bind(g, &params, &net_in, None, None)?;
        let bind_fin = net_roll.bind(g, &params, &fin_n, None, None)?;
        let bind_last = net_roll.bind(g, &params, &last_n, None, None)?;
        let bind_mb = net_mb.bind(g, &params, &mb_obs, Some(&d_out), Some(&grad))?;
        let clip = net_mb.bind_clip(g, &grad, &norm_out, cfg.max_grad_norm as f32)?;
        let adam_bind = adam.bind(g, &params, &grad)?;
        let obs_norm = ObsNormGpu::new(g, &setup, &ppo)?;
        let norm_backup = g.storage("obs statistics backup", obs_norm.stats().size(), hint)?;
        let tgt_step = obs_norm.bind(g, &setup, env.obs(), &obs_r)?;
        let tgt_fin = obs_norm.bind(g, &setup, env.final_obs(), &fin_n)?;
        let tgt_last = obs_norm.bind(g, &setup, env.obs(), &last_n)?;
        // A warm start's observation statistics replace the fresh ones.
        for (a, n) in start_norms.iter().enumerate() {
            if let Some(n) = n
                && agents[a].start.policy.is_some()
            {
                obs_norm.write(g, a, n)?;
            }
        }
        let sampler = Sampler::new(
            g,
            &setup,
            SamplerBuffers {
                head: net_roll.out(),
                params: &params,
                actions: &actions,
                act: &act,
                logp: &logp,
                val: &val,
            },
        )?;
        let reward_norm = RewardNormGpu::new(g, &setup, env.reward(), env.flags(), &rew)?;
        let value = ValueCopy::new(g, &setup)?;
        let value_trunc = value.bind(g, &setup, net_roll.out(), &trunc_val)?;
        let value_last = value.bind(g, &setup, net_roll.out(), &last_val)?;
        let gae = Gae::new(
            g,
            &setup,
            GaeBuffers {
                rew: &rew,
                val: &val,
                flags: &flags,
                trunc_val: &trunc_val,
                last_val: &last_val,
                adv: &adv,
                ret: &ret,
            },
        )?;
        let update = PpoUpdate::new(
            g,
            &setup,
            UpdateBuffers {
                obs: &obs_r,
                act: &act,
                logp: &logp,
                adv: &adv,
                ret: &ret,
                mb_obs: &mb_obs,
                head: net_mb.out(),
                d_out: &d_out,
                params: &params,
                grad: &grad,
            },
        )?;
        g.wait()?;
        tracing::info!(
            agents = k,
            envs = n,
            adapter = %g.info(),
            "GPU trainer: {k} agent(s) x {n} envs x {t_len} steps, {} parameters each",
            np
        );
        Ok(GpuTrainer {
            thresholds: task
                .spec
                .level
                .iter()
                .map(|l| l.success_threshold as f32)
                .collect(),
            normalize_obs: cfg.normalize_obs,
            dev: Device {
                env,
                setup,
                params,
                backup,
                adam,
                adam_backup,
                net_roll,
                net_mb,
                net_in,
                bind_roll,
                bind_fin,
                bind_last,
                bind_mb,
                clip,
                adam_bind,
                norm_out,
                norms,
                obs_norm,
                tgt_step,
                tgt_fin,
                tgt_last,
                sampler,
                reward_norm,
                value,
                value_trunc,
                value_last,
                gae,
                update,
                obs_r,
                flags,
                actions,
                norm_backup,
            },
            gpu,
            arch,
            shape,
            agents: hosts,
            cfg,
            started: Instant::now(),
        })
    }

    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }
    pub fn arch(&self) -> Arch {
        self.arch
    }
    pub fn num_agents(&self) -> usize {
        self.agents.len()
    }
    pub fn num_levels(&self) -> usize {
        self.thresholds.len()
    }
    pub fn num_updates(&self) -> usize {
        self.cfg.num_updates()
    }
    /// Updates done by agent `a`.
    pub fn updates_done(&self, a: usize) -> usize {
        self.agents[a].updates
    }
    pub fn steps_done(&self, a: usize) -> u64 {
        self.agents[a].steps
    }
    pub fn level(&self, a: usize) -> usize {
        self.agents[a].curriculum.level()
    }
    pub fn seed(&self, a: usize) -> u64 {
        self.agents[a].seed
    }
    /// Whether agent `a` still trains (not stopped by the caller, not failed, budget left).
    pub fn is_active(&self, a: usize) -> bool {
        let g = &self.agents[a];
        g.active && !g.failed && g.updates < g.budget
    }
    /// Stops (or resumes) updating agent `a`; a stopped agent's parameters no longer change.
    pub fn set_active(&mut self, a: usize, active: bool) {
        self.agents[a].active = active;
    }
    /// Whether no agent trains any more.
    pub fn is_done(&self) -> bool {
        (0..self.agents.len()).all(|a| !self.is_active(a))
    }

    /// Agent `a`'s current network (read back from the device).
    pub fn net(&self, a: usize) -> Result<ActorCritic<f32>> {
        Ok(ActorCritic {
            arch: self.arch,
            params: read_params(&self.gpu, &self.arch, &self.dev.params, a)?,
        })
    }

    /// Agent `a`'s observation normaliser (None when the config does not normalise).
    pub fn obs_norm(&self, a: usize) -> Result<Option<ObsNorm>> {
        if !self.normalize_obs {
            return Ok(None);
        }
        Ok(self.dev.obs_norm.read(&self.gpu)?.into_iter().nth(a))
    }

    /// Agent `a`'s current policy (parameters and observation normaliser read back).
    pub fn policy(&self, a: usize, vehicle: &str, task: &str) -> Result<Policy> {
        Ok(Policy {
            net: self.net(a)?,
            obs_norm: self.obs_norm(a)?,
            info: PolicyInfo {
                vehicle: vehicle.to_string(),
                task: task.to_string(),
                env_config: String::new(),
                train_config: Some(self.cfg.clone()),
                seed: self.agents[a].seed,
                steps: self.agents[a].steps,
                level: self.level(a),
                code_version: flyby_rl::code_version(),
            },
        })
    }

    /// Records one rollout of T steps of every env, then GAE.
    fn encode_rollout(&self, enc: &mut wgpu::CommandEncoder) -> Result<()> {
        let d = &self.dev;
        let s = &d.setup;
        let (rows, od) = (self.shape.rows() as u64, self.arch.obs_dim as u64);
        let slot_obs = rows * od * 4;
        let stats = d.obs_norm.stats();
        enc.copy_buffer_to_buffer(stats, 0, &d.norm_backup, 0, stats.size());
        d.env.encode_clear_episodes(enc);
        for t in 0..self.shape.steps {
            d.obs_norm.encode_update_normalize(enc, s, &d.tgt_step, t);
            enc.copy_buffer_to_buffer(&d.obs_r, t as u64 * slot_obs, &d.net_in, 0, slot_obs);
            d.net_roll.encode_forward(enc, &d.bind_roll);
            d.sampler.encode(enc, s, t);
            d.env.encode_step(enc, &d.actions)?;
            d.reward_norm.encode(enc, s, t);
            enc.copy_buffer_to_buffer(d.env.flags(), 0, &d.flags, t as u64 * rows * 4, rows * 4);
            // Values of the final observations (used where the episode was truncated).
            d.obs_norm.encode_normalize(enc, s, &d.tgt_fin, 0);
            d.net_roll.encode_forward(enc, &d.bind_fin);
            d.value.encode(enc, s, &d.value_trunc, t);
        }
        d.obs_norm.encode_normalize(enc, s, &d.tgt_last, 0);
        d.net_roll.encode_forward(enc, &d.bind_last);
        d.value.encode(enc, s, &d.value_last, 0);
        d.gae.encode(enc, s);
        Ok(())
    }

    /// Records `epochs x minibatches` PPO updates of every agent (after a backup of the
    /// parameters and the optimiser state).
    fn encode_update(&self, enc: &mut wgpu::CommandEncoder) -> Result<()> {
        let d = &self.dev;
        let s = &d.setup;
        enc.copy_buffer_to_buffer(&d.params, 0, &d.backup, 0, d.params.size());
        for (src, dst) in [d.adam.m(), d.adam.v(), d.adam.t()]
            .into_iter()
            .zip(&d.adam_backup)
        {
            enc.copy_buffer_to_buffer(src, 0, dst, 0, src.size());
        }
        let k4 = (self.shape.agents * 4) as u64;
        for e in 0..self.shape.epochs {
            for m in 0..self.shape.minibatches {
                d.update.encode_gather(enc, s, e, m);
                d.net_mb.encode_forward(enc, &d.bind_mb);
                d.update.encode_loss(enc, s, e, m);
                d.net_mb.encode_backward(enc, &d.bind_mb)?;
                d.net_mb.encode_clip_grad(enc, &d.clip);
                let seq = (e * self.shape.minibatches + m) as u64;
                enc.copy_buffer_to_buffer(&d.norm_out, 0, &d.norms, seq * k4, k4);
                d.adam.encode_step(enc, &d.adam_bind);
            }
        }
        Ok(())
    }

    /// Puts agent `a`'s parameters and optimiser state back to the last backup.
    fn restore(&self, enc: &mut wgpu::CommandEncoder, a: usize) {
        let d = &self.dev;
        let np = self.arch.num_params() as u64;
        let (o, len) = (a as u64 * np * 4, np * 4);
        enc.copy_buffer_to_buffer(&d.backup, o, &d.params, o, len);
        enc.copy_buffer_to_buffer(&d.adam_backup[0], o, d.adam.m(), o, len);
        enc.copy_buffer_to_buffer(&d.adam_backup[1], o, d.adam.v(), o, len);
        let tw = d.adam.t().size() / self.shape.agents as u64;
        enc.copy_buffer_to_buffer(&d.adam_backup[2], a as u64 * tw, d.adam.t(), a as u64 * tw, tw);
    }

    /// Puts agent `a`'s observation statistics back to their state before the last rollout
    /// (a stopped agent's normaliser, like its parameters, no longer changes).
    fn restore_norm(&self, enc: &mut wgpu::CommandEncoder, a: usize) {
        let d = &self.dev;
        let per = d.obs_norm.stats().size() / self.shape.agents as u64;
        enc.copy_buffer_to_buffer(
            &d.norm_backup,
            a as u64 * per,
            d.obs_norm.stats(),
            a as u64 * per,
            per,
        );
    }

    /// One rollout and one PPO update of every active agent. Entry a is `None` for an agent
    /// that did not train this time (stopped, failed or out of budget); an agent's own
    /// divergence is its `Some(Err(..))` (its parameters are those of its last good update).
    /// An `Err` concerns the whole cohort (the device).
    pub fn iterate(&mut self) -> Result<Vec<Option<AgentUpdate>>> {
        let k = self.agents.len();
        let active: Vec<bool> = (0..k).map(|a| self.is_active(a)).collect();
        let lrs: Vec<f32> = (0..k)
            .map(|a| {
                if active[a] {
                    let ag = &self.agents[a];
                    self.cfg.learning_rate_over(ag.updates, ag.budget) as f32
                } else {
                    0.0
                }
            })
            .collect();
        let levels: Vec<usize> = (0..k).map(|a| self.level(a)).collect();
        let g = self.gpu.clone();
        // Rollout.
        let t0 = Instant::now();
        let mut enc = g.encoder("rollout");
        self.encode_rollout(&mut enc)?;
        g.submit(enc)?;
        let episodes = self.dev.env.read_episodes(&g)?;
        let rollout_s = t0.elapsed().as_secs_f64();
        // Update: every epoch's shuffle from each agent's own stream, as the CPU trainer.
        let t1 = Instant::now();
        let bs = self.shape.batch();
        let mut perms = vec![0u32; self.shape.epochs * k * bs];
        for e in 0..self.shape.epochs {
            for (a, ag) in self.agents.iter_mut().enumerate() {
                if active[a] {
                    ag.perm.shuffle(&mut ag.rng);
                }
                let o = (e * k + a) * bs;
                perms[o..o + bs].copy_from_slice(&ag.perm);
            }
        }
        self.dev.update.write_perms(&g, &perms)?;
        self.dev.adam.set_lr(&g, &lrs)?;
        let mut enc = g.encoder("ppo update");
        self.encode_update(&mut enc)?;
        g.submit(enc)?;
        let stats = self.dev.update.read_stats(&g)?;
        let norms: Vec<f32> = g.read(&self.dev.norms, 0, self.shape.updates() * k)?;
        // Agents that must not change: back to their backup.
        let mut failed: Vec<Option<RlError>> = (0..k).map(|_| None).collect();
        for a in 0..k {
            if !active[a] {
                continue;
            }
            let upd = self.agents[a].updates;
            for (u, row) in stats.iter().enumerate() {
                let (st, gn) = (&row[a], norms[u * k + a]);
                let (e, m) = (u / self.shape.minibatches, u % self.shape.minibatches);
                if !st.total.is_finite() || !gn.is_finite() {
                    let what = if st.total.is_finite() {
                        "gradient norm"
                    } else {
                        "loss"
                    };
                    failed[a] = Some(rl_err(upd, format!("{what} (epoch {e}, minibatch {m})")));
                    break;
                }
            }
            if failed[a].is_none()
                && let Some(ep) = episodes[a].iter().find(|e| !e.episode_return.is_finite())
            {
                failed[a] = Some(rl_err(
                    upd,
                    format!("episode return of env {} ({})", ep.env, ep.episode_return),
                ));
            }
        }
        let restore: Vec<usize> = (0..k).filter(|&a| !active[a] || failed[a].is_some()).collect();
        if !restore.is_empty() {
            let mut enc = g.encoder("restore");
            for &a in &restore {
                self.restore(&mut enc, a);
                if !active[a] {
                    self.restore_norm(&mut enc, a);
                }
            }
            g.submit(enc)?;
        }
        g.wait()?;
        let update_s = t1.elapsed().as_secs_f64();
        let wall_s = self.started.elapsed().as_secs_f64();
        let batch = bs as u64;
        let mut out = Vec::with_capacity(k);
        for a in 0..k {
            if !active[a] {
                out.push(None);
                continue;
            }
            if let Some(e) = failed[a].take() {
                self.agents[a].failed = true;
                out.push(Some(Err(e)));
                continue;
            }
            let eps: Vec<Episode> = episodes[a]
                .iter()
                .map(|e| Episode {
                    env: e.env,
                    episode_return: e.episode_return,
                    length: e.length,
                    success: e.success,
                    level: e.level,
                    // training episodes; flight metrics come from the CPU evaluation
                    flight: None,
                })
                .collect();
            let thresholds = &self.thresholds;
            let ag = &mut self.agents[a];
            ag.curriculum.record(&eps);
            ag.updates += 1;
            ag.steps += batch;
            let success_rate = ag.curriculum.success_rate();
            let next_level = match ag.curriculum.advance(thresholds.len(), |l| thresholds[l]) {
                Some(l) => {
                    self.dev.env.set_level(&g, a, l)?;
                    l
                }
                None => levels[a],
            };
            let cnt = self.shape.updates() as f64;
            let mean_of =
                |f: &dyn Fn(&LossStats) -> f64| stats.iter().map(|row| f(&row[a])).sum::<f64>() / cnt;
            let ne = eps.len();
            let mean =
                |f: &dyn Fn(&Episode) -> f64| (ne > 0).then(|| eps.iter().map(f).sum::<f64>() / ne as f64);
            out.push(Some(Ok(UpdateMetrics {
                update: ag.updates,
                steps: ag.steps,
                wall_s,
                steps_per_s: ag.steps as f64 / wall_s.max(1e-9),
                lr: f64::from(lrs[a]),
                episodes: ne,
                mean_return: mean(&|e| f64::from(e.episode_return)),
                mean_length: mean(&|e| f64::from(e.length)),
                episode_success: mean(&|e| f64::from(u8::from(e.success))),
                success_rate,
                level: levels[a],
                next_level,
                loss: mean_of(&|s| s.total),
                pg_loss: mean_of(&|s| s.pg_loss),
                v_loss: mean_of(&|s| s.v_loss),
                entropy: mean_of(&|s| s.entropy),
                approx_kl: mean_of(&|s| s.approx_kl),
                clip_frac: mean_of(&|s| s.clip_frac),
                grad_norm: (0..self.shape.updates())
                    .map(|u| f64::from(norms[u * k + a]))
                    .sum::<f64>()
                    / cnt,
                rollout_s,
                update_s,
            })));
        }
        Ok(out)
    }
}

/// Key of the action-noise stream, XORed with the agent's seed (independent of the seed's
/// ChaCha8 stream that initialises the network and shuffles minibatches).
const NOISE_KEY: u64 = 0xA17E_5EED_0000_0001;
