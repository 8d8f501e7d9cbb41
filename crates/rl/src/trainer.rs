//! The PPO training loop (paper Algorithm 2): rollout with the current policy,
//! GAE, `epochs x minibatches` clipped-surrogate updates with Adam, curriculum.
//!
//! Determinism: every random draw (initial weights, action noise, minibatch
//! shuffles) comes from one ChaCha8 stream seeded by the run's seed; parallel work
//! is split into chunks whose size depends only on the configuration, and chunk
//! results are combined in chunk order. The result is bit-identical whatever the
//! number of rayon threads.

use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::Serialize;

use crate::config::TrainConfig;
use crate::curriculum::Curriculum;
use crate::env::{Episode, VecEnv, VecStep};
use crate::error::{Result, RlError};
use crate::net::{ActorCritic, Arch};
use crate::norm::{ObsNorm, RewardNorm};
use crate::ppo::{self, Adam, Chunk, HALF_LN_2PI, LossCoefs, LossStats, Samples};

/// What one update reports (one JSON line of the metrics file).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct UpdateMetrics {
    pub update: usize,
    pub steps: u64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    pub lr: f64,
    /// Episodes finished during this rollout.
    pub episodes: usize,
    pub mean_return: Option<f64>,
    pub mean_length: Option<f64>,
    /// Fraction of this rollout's finished episodes that succeeded.
    pub episode_success: Option<f64>,
    /// Success rate over the curriculum window at the current level.
    pub success_rate: f64,
    /// Level the episodes of this rollout were played at.
    pub level: usize,
    /// Level after the curriculum check (differs from `level` when it advanced).
    pub next_level: usize,
    pub loss: f64,
    pub pg_loss: f64,
    pub v_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
    pub grad_norm: f64,
    /// Seconds spent collecting this rollout (policy forward + env step).
    pub rollout_s: f64,
    /// Seconds spent in GAE and the PPO epochs.
    pub update_s: f64,
}

/// Rows per rollout forward chunk: half the envs (two chunks for the two
/// cores), at least 32, at most 1024. Depends only on `n`.
fn rollout_chunk_rows(n: usize) -> usize {
    n.div_ceil(2).clamp(32, 1024).min(n.max(1))
}

struct Rollout {
    obs: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    val: Vec<f32>,
    rew: Vec<f32>,
    term: Vec<bool>,
    trunc: Vec<bool>,
    trunc_val: Vec<f32>,
    last_val: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
}

/// The network a run with `seed` starts from, and the random stream that continues from it
/// (action noise and minibatch shuffles): orthogonal init from ChaCha8(`seed`), the mean head's
/// bias at `center` (the env's action centre, `act_dim` values). Both backends start here, so a
/// seed gives the same initial policy on the CPU and the GPU.
pub fn initial_net(
    cfg: &TrainConfig,
    obs_dim: usize,
    center: &[f32],
    seed: u64,
) -> Result<(ActorCritic<f32>, ChaCha8Rng)> {
    let ad = center.len();
    if center.iter().any(|c| !c.is_finite()) {
        return Err(RlError::Env(format!("action_center {center:?} is not finite")));
    }
    let arch = Arch {
        obs_dim,
        act_dim: ad,
        hidden: cfg.hidden,
        layers: cfg.layers,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut net = ActorCritic::<f32>::init(arch, &mut rng, cfg.log_std_init);
    let hb = arch.head_b_off();
    net.params[hb..hb + ad].copy_from_slice(center);
    Ok((net, rng))
}

/// How a run begins. `Start::default()` is from scratch: the seed's initial network, the
/// config's `total_steps` and `start_level`. Both backends read it through [`Start::begin`].
#[derive(Clone, Copy, Debug, Default)]
pub struct Start<'a> {
    /// A trained policy to continue from (a warm start): its parameters (actor, action noise
    /// and value head) and its observation statistics carry over, and the curriculum starts
    /// at the level it reached. The optimiser and the reward normaliser start fresh; the
    /// random stream is the seed's, as from scratch.
    pub policy: Option<&'a crate::Policy>,
    /// The run's own sample budget in place of `total_steps`; the learning rate anneals over
    /// it. At most `total_steps`.
    pub steps: Option<u64>,
}

/// Where a run begins, resolved: its network, random stream, observation statistics,
/// curriculum level and number of updates.
pub struct Begin {
    pub net: ActorCritic<f32>,
    pub rng: ChaCha8Rng,
    pub obs_norm: Option<ObsNorm>,
    pub level: usize,
    pub updates: usize,
}

impl Start<'_> {
    /// Resolves the start for a run of `cfg` with `seed` on an env of `obs_dim` observations,
    /// action centre `center` and `levels` curriculum levels. A starting policy must have the
    /// config's network shape and, exactly when the config normalises observations, an
    /// observation normaliser of `obs_dim` values.
    pub fn begin(
        &self,
        cfg: &TrainConfig,
        obs_dim: usize,
        center: &[f32],
        levels: usize,
        seed: u64,
    ) -> Result<Begin> {
        let (mut net, rng) = initial_net(cfg, obs_dim, center, seed)?;
        let bad = |field: &'static str, value: String, rule: &'static str| RlError::Config {
            source_name: "starting policy".into(),
            field,
            value,
            rule,
        };
        let updates = match self.steps {
            Some(s) if s == 0 || s > cfg.total_steps => {
                return Err(bad("steps", s.to_string(), "must be in 1..=total_steps"));
            }
            Some(s) => cfg.updates_for(s),
            None => cfg.num_updates(),
        };
        let mut level = cfg.start_level;
        let mut obs_norm = cfg.normalize_obs.then(|| ObsNorm::new(obs_dim));
        if let Some(p) = self.policy {
            if p.net.arch != net.arch || p.net.params.len() != net.params.len() {
                return Err(bad(
                    "arch",
                    format!("{:?}", p.net.arch),
                    "must be the training config's network (obs_dim, act_dim, hidden, layers)",
                ));
            }
            if p.net.params.iter().any(|v| !v.is_finite()) {
                return Err(bad("params", "non-finite".into(), "must all be finite"));
            }
            match (&p.obs_norm, cfg.normalize_obs) {
                (Some(n), true) if n.dim() == obs_dim => obs_norm = Some(n.clone()),
                (None, false) => {}
                (n, _) => {
                    return Err(bad(
                        "obs_norm",
                        n.as_ref()
                            .map_or("none".into(), |n| format!("{} values", n.dim())),
                        "must be present, with the env's observation size, exactly when the \
                         config sets normalize_obs",
                    ));
                }
            }
            net.params.copy_from_slice(&p.net.params);
            level = level.max(p.info.level);
        }
        Ok(Begin {
            net,
            rng,
            obs_norm,
            level: level.min(levels.saturating_sub(1)),
            updates,
        })
    }
}

/// A PPO learner bound to one batch of environments.
pub struct Trainer<E: VecEnv> {
    cfg: TrainConfig,
    seed: u64,
    env: E,
    net: ActorCritic<f32>,
    adam: Adam,
    backup: (Vec<f32>, Adam),
    grad: Vec<f32>,
    chunks: Vec<Chunk<f32>>,
    obs_norm: Option<ObsNorm>,
    rew_norm: Option<RewardNorm>,
    done_buf: Vec<bool>,
    curriculum: Curriculum,
    rng: ChaCha8Rng,
    /// Updates of this run's budget.
    updates: usize,
    buf: Rollout,
    step_out: VecStep,
    raw_obs: Vec<f32>,
    perm: Vec<usize>,
    finished: Vec<Episode>,
    update: usize,
    steps: u64,
    started: Instant,
}

impl<E: VecEnv> Trainer<E> {
    /// Validate `cfg` against `env` and initialise the network from `seed`.
    pub fn new(env: E, cfg: TrainConfig, seed: u64) -> Result<Trainer<E>> {
        Trainer::starting(env, cfg, seed, Start::default())
    }

    /// As [`Trainer::new`], beginning at `start` (a warm start and its own budget).
    pub fn starting(mut env: E, cfg: TrainConfig, seed: u64, start: Start<'_>) -> Result<Trainer<E>> {
        cfg.validate("training config")?;
        let n = env.num_envs();
        if n != cfg.num_envs {
            return Err(RlError::Env(format!(
                "has {n} envs but the config asks for num_envs = {}",
                cfg.num_envs
            )));
        }
        let (od, ad) = (env.obs_dim(), env.act_dim());
        if od == 0 || ad == 0 || ad > 16 {
            return Err(RlError::Env(format!(
                "obs_dim {od} / act_dim {ad} unsupported (act_dim must be 1..=16)"
            )));
        }
        cfg.check_memory("training config", od, ad)?;
        if cfg.start_level >= env.num_levels() {
            return Err(RlError::Config {
                source_name: "training config".into(),
                field: "start_level",
                value: cfg.start_level.to_string(),
                rule: "must be below the task's number of curriculum levels",
            });
        }
        let center = env.action_center();
        if center.len() != ad {
            return Err(RlError::Env(format!(
                "action_center has {} values, act_dim is {ad}",
                center.len()
            )));
        }
        let begin = start.begin(&cfg, od, &center, env.num_levels(), seed)?;
        env.set_level(begin.level);
        let (net, rng) = (begin.net, begin.rng);
        let arch = net.arch;
        let np = arch.num_params();
        let t = cfg.rollout_steps;
        let bs = n * t;
        let mb = cfg.minibatch_size();
        let rc = rollout_chunk_rows(n);
        let last_mb = bs - (cfg.minibatches - 1) * mb;
        let nchunks = ppo::num_chunks(last_mb)
            .max(ppo::num_chunks(mb))
            .max(n.div_ceil(rc));
        let cap = ppo::chunk_rows(last_mb).max(ppo::chunk_rows(mb)).max(rc);
        let chunks = (0..nchunks).map(|_| Chunk::new(&net, cap)).collect();
        let mut step_out = VecStep::default();
        step_out.resize(n, od);
        let mut raw_obs = vec![0.0; n * od];
        env.observe(&mut raw_obs);
        let adam = Adam::new(np, cfg.adam_eps);
        Ok(Trainer {
            backup: (net.params.clone(), adam.clone()),
            adam,
            grad: vec![0.0; np],
            chunks,
            obs_norm: begin.obs_norm,
            rew_norm: cfg.normalize_reward.then(|| RewardNorm::new(n, cfg.gamma)),
            done_buf: vec![false; n],
            curriculum: Curriculum::new(cfg.curriculum, cfg.curriculum_window, begin.level),
            rng,
            updates: begin.updates,
            buf: Rollout {
                obs: vec![0.0; bs * od],
                act: vec![0.0; bs * ad],
                logp: vec![0.0; bs],
                val: vec![0.0; bs],
                rew: vec![0.0; bs],
                term: vec![false; bs],
                trunc: vec![false; bs],
                trunc_val: vec![0.0; bs],
                last_val: vec![0.0; n],
                adv: vec![0.0; bs],
                ret: vec![0.0; bs],
            },
            step_out,
            raw_obs,
            perm: (0..bs).collect(),
            finished: Vec::new(),
            update: 0,
            steps: 0,
            started: Instant::now(),
            net,
            cfg,
            seed,
            env,
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    pub fn net(&self) -> &ActorCritic<f32> {
        &self.net
    }
    pub fn obs_norm(&self) -> Option<&ObsNorm> {
        self.obs_norm.as_ref()
    }
    pub fn env(&self) -> &E {
        &self.env
    }
    pub fn env_mut(&mut self) -> &mut E {
        &mut self.env
    }
    pub fn level(&self) -> usize {
        self.curriculum.level()
    }
    pub fn updates_done(&self) -> usize {
        self.update
    }
    pub fn steps_done(&self) -> u64 {
        self.steps
    }
    /// Updates of this run's budget (the config's, or its [`Start::steps`]).
    pub fn num_updates(&self) -> usize {
        self.updates
    }
    pub fn is_done(&self) -> bool {
        self.update >= self.num_updates()
    }

    /// Normalise (and, in training, first update the statistics with) `raw` into `out`.
    fn normalize_into(norm: &mut Option<ObsNorm>, raw: &[f32], rows: usize, out: &mut [f32], learn: bool) {
        match norm {
            Some(n) => {
                if learn {
                    n.update(raw, rows);
                }
                n.normalize(raw, out);
            }
            None => out.copy_from_slice(raw),
        }
    }

    /// Forward the rows of `obs` (normalised) and write the head outputs to `out`
    /// (`rows x (act+1)`), in fixed chunks processed in parallel.
    fn forward_rows(
        net: &ActorCritic<f32>,
        chunks: &mut [Chunk<f32>],
        obs: &[f32],
        rows: usize,
        out: &mut [f32],
    ) {
        let (od, ho) = (net.arch.obs_dim, net.arch.head_out());
        let rc = rollout_chunk_rows(rows.max(1));
        let nch = rows.div_ceil(rc);
        // Process in waves of at most chunks.len() chunks.
        let mut done = 0;
        while done < nch {
            let wave = (nch - done).min(chunks.len());
            chunks[..wave].par_iter_mut().enumerate().for_each(|(k, ch)| {
                let lo = (done + k) * rc;
                let hi = (lo + rc).min(rows);
                net.forward(Some(&obs[lo * od..hi * od]), hi - lo, &mut ch.ws);
            });
            for (k, ch) in chunks[..wave].iter().enumerate() {
                let lo = (done + k) * rc;
                let hi = (lo + rc).min(rows);
                out[lo * ho..hi * ho].copy_from_slice(&ch.ws.out[..(hi - lo) * ho]);
            }
            done += wave;
        }
    }

    /// Collect one rollout of `rollout_steps` x `num_envs` samples.
    fn rollout(&mut self) -> Result<()> {
        let n = self.env.num_envs();
        let (od, ad) = (self.net.arch.obs_dim, self.net.arch.act_dim);
        let ho = ad + 1;
        let t_len = self.cfg.rollout_steps;
        let mut head = vec![0.0f32; n * ho];
        let mut actions = vec![0.0f32; n * ad];
        let mut tmp_obs = vec![0.0f32; n * od];
        let log_std: Vec<f32> = self.net.log_std().to_vec();
        let sigma: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        let logp_const = log_std.iter().sum::<f32>() + (ad as f64 * HALF_LN_2PI) as f32;
        self.finished.clear();
        for t in 0..t_len {
            let base = t * n;
            let obs_t = &mut self.buf.obs[base * od..(base + n) * od];
            Self::normalize_into(&mut self.obs_norm, &self.raw_obs, n, obs_t, true);
            Self::forward_rows(&self.net, &mut self.chunks, obs_t, n, &mut head);
            for e in 0..n {
                let k = base + e;
                let mut q = 0.0f32;
                for j in 0..ad {
                    let z: f32 = StandardNormal.sample(&mut self.rng);
                    actions[e * ad + j] = head[e * ho + j] + sigma[j] * z;
                    q += z * z;
                }
                self.buf.logp[k] = -0.5 * q - logp_const;
                self.buf.val[k] = head[e * ho + ad];
            }
            self.buf.act[base * ad..(base + n) * ad].copy_from_slice(&actions);
            self.step_out.resize(n, od);
            self.env.step(&actions, &mut self.step_out);
            self.steps += n as u64;
            let so = &self.step_out;
            for e in 0..n {
                let r = so.reward[e];
                if !r.is_finite() {
                    return Err(RlError::NonFinite {
                        update: self.update,
                        what: format!("reward of env {e} at rollout step {t} ({r})"),
                    });
                }
                self.buf.rew[base + e] = r;
                self.buf.term[base + e] = so.terminated[e];
                self.buf.trunc[base + e] = so.truncated[e] && !so.terminated[e];
            }
            if let Some(rn) = &mut self.rew_norm {
                for e in 0..n {
                    self.done_buf[e] = so.terminated[e] || so.truncated[e];
                }
                rn.apply(&mut self.buf.rew[base..base + n], &self.done_buf);
            }
            if let Some(bad) = so.obs.iter().position(|v| !v.is_finite()) {
                return Err(RlError::NonFinite {
                    update: self.update,
                    what: format!("observation {} of env {} at rollout step {t}", bad % od, bad / od),
                });
            }
            // Values of the final observations of time-limit truncated episodes.
            let trunc_envs: Vec<usize> = (0..n).filter(|&e| self.buf.trunc[base + e]).collect();
            if !trunc_envs.is_empty() {
                let m = trunc_envs.len();
                for (r, &e) in trunc_envs.iter().enumerate() {
                    tmp_obs[r * od..(r + 1) * od].copy_from_slice(&so.final_obs[e * od..(e + 1) * od]);
                }
                let raw: Vec<f32> = tmp_obs[..m * od].to_vec();
                Self::normalize_into(&mut self.obs_norm, &raw, m, &mut tmp_obs[..m * od], false);
                Self::forward_rows(
                    &self.net,
                    &mut self.chunks,
                    &tmp_obs[..m * od],
                    m,
                    &mut head[..m * ho],
                );
                for (r, &e) in trunc_envs.iter().enumerate() {
                    self.buf.trunc_val[base + e] = head[r * ho + ad];
                }
            }
            self.finished.extend_from_slice(&self.step_out.finished);
            self.curriculum.record(&self.step_out.finished);
            std::mem::swap(&mut self.raw_obs, &mut self.step_out.obs);
        }
        Self::normalize_into(&mut self.obs_norm, &self.raw_obs, n, &mut tmp_obs, false);
        Self::forward_rows(&self.net, &mut self.chunks, &tmp_obs, n, &mut head);
        for e in 0..n {
            self.buf.last_val[e] = head[e * ho + ad];
        }
        Ok(())
    }

    fn restore_backup(&mut self) {
        self.net.params.copy_from_slice(&self.backup.0);
        self.adam.clone_from(&self.backup.1);
    }

    /// One rollout and one PPO update. After an error the parameters are those of
    /// the last good update.
    pub fn iterate(&mut self) -> Result<UpdateMetrics> {
        let level = self.curriculum.level();
        let lr = self.cfg.learning_rate_over(self.update, self.updates);
        let t0 = Instant::now();
        self.rollout()?;
        let rollout_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let n = self.env.num_envs();
        let t_len = self.cfg.rollout_steps;
        ppo::gae(
            t_len,
            n,
            &self.buf.rew,
            &self.buf.val,
            &self.buf.last_val,
            &self.buf.term,
            &self.buf.trunc,
            &self.buf.trunc_val,
            self.cfg.gamma as f32,
            self.cfg.gae_lambda as f32,
            &mut self.buf.adv,
            &mut self.buf.ret,
        );
        self.backup.0.copy_from_slice(&self.net.params);
        self.backup.1.clone_from(&self.adam);
        let coefs = LossCoefs {
            clip: self.cfg.clip,
            vf_coef: self.cfg.vf_coef,
            ent_coef: self.cfg.ent_coef,
        };
        let bs = self.buf.adv.len();
        let mbs = self.cfg.minibatches;
        let mut acc = LossStats::default();
        let mut grad_norm = 0.0;
        let mut count = 0.0;
        for epoch in 0..self.cfg.epochs {
            self.perm.shuffle(&mut self.rng);
            for m in 0..mbs {
                // The last minibatch takes the remainder when the batch does not divide evenly.
                let lo = m * (bs / mbs);
                let hi = if m + 1 == mbs { bs } else { lo + bs / mbs };
                let samples = Samples {
                    obs: &self.buf.obs,
                    act: &self.buf.act,
                    logp_old: &self.buf.logp,
                    adv: &self.buf.adv,
                    ret: &self.buf.ret,
                };
                let st = ppo::minibatch_loss_grad(
                    &self.net,
                    &samples,
                    &self.perm[lo..hi],
                    coefs,
                    &mut self.chunks,
                    &mut self.grad,
                );
                let gn = ppo::clip_grad_norm(&mut self.grad, self.cfg.max_grad_norm);
                if !st.total.is_finite() || !gn.is_finite() {
                    self.restore_backup();
                    let what = if st.total.is_finite() {
                        "gradient norm"
                    } else {
                        "loss"
                    };
                    return Err(RlError::NonFinite {
                        update: self.update,
                        what: format!("{what} (epoch {epoch}, minibatch {m})"),
                    });
                }
                self.adam.step(&mut self.net.params, &self.grad, lr);
                acc.total += st.total;
                acc.pg_loss += st.pg_loss;
                acc.v_loss += st.v_loss;
                acc.entropy += st.entropy;
                acc.approx_kl += st.approx_kl;
                acc.clip_frac += st.clip_frac;
                grad_norm += gn;
                count += 1.0;
            }
        }
        if self.net.params.iter().any(|p| !p.is_finite()) {
            self.restore_backup();
            return Err(RlError::NonFinite {
                update: self.update,
                what: "parameters after the update".into(),
            });
        }
        let update_s = t1.elapsed().as_secs_f64();
        self.update += 1;
        let success_rate = self.curriculum.success_rate();
        let next_level = self.curriculum.maybe_advance(&mut self.env).unwrap_or(level);
        let eps = &self.finished;
        let ne = eps.len();
        let mean = |f: &dyn Fn(&Episode) -> f64| (ne > 0).then(|| eps.iter().map(f).sum::<f64>() / ne as f64);
        let wall_s = self.started.elapsed().as_secs_f64();
        Ok(UpdateMetrics {
            update: self.update,
            steps: self.steps,
            wall_s,
            steps_per_s: self.steps as f64 / wall_s.max(1e-9),
            lr,
            episodes: ne,
            mean_return: mean(&|e| e.episode_return as f64),
            mean_length: mean(&|e| e.length as f64),
            episode_success: mean(&|e| e.success as u8 as f64),
            success_rate,
            level,
            next_level,
            loss: acc.total / count,
            pg_loss: acc.pg_loss / count,
            v_loss: acc.v_loss / count,
            entropy: acc.entropy / count,
            approx_kl: acc.approx_kl / count,
            clip_frac: acc.clip_frac / count,
            grad_norm: grad_norm / count,
            rollout_s,
            update_s,
        })
    }

    /// Run every remaining update, calling `on_update` after each.
    pub fn run(&mut self, mut on_update: impl FnMut(&UpdateMetrics)) -> Result<Vec<UpdateMetrics>> {
        let mut all = Vec::new();
        while !self.is_done() {
            let m = self.iterate()?;
            on_update(&m);
            all.push(m);
        }
        Ok(all)
    }
}

/// One agent of a batch: its own environment, configuration and seed.
pub struct AgentJob<E: VecEnv> {
    pub env: E,
    pub cfg: TrainConfig,
    pub seed: u64,
}

/// A finished agent: the trainer (network, normalisation, env) and its metrics.
pub struct AgentResult<E: VecEnv> {
    pub trainer: Trainer<E>,
    pub metrics: Vec<UpdateMetrics>,
}

/// Train a batch of agents (e.g. one generation of a co-design study), spread
/// over the rayon pool. Each agent's result is bit-identical to training it
/// alone with [`Trainer::run`].
pub fn train_many<E: VecEnv>(jobs: Vec<AgentJob<E>>) -> Vec<Result<AgentResult<E>>> {
    jobs.into_par_iter()
        .map(|job| {
            let mut trainer = Trainer::new(job.env, job.cfg, job.seed)?;
            let metrics = trainer.run(|_| {})?;
            Ok(AgentResult { trainer, metrics })
        })
        .collect()
}
