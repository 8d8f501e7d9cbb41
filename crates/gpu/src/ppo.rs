//! The PPO kernels other than the network's matrix products, for a cohort of K agents
//! with N environments each: action sampling, GAE, observation and reward normalisation,
//! minibatch gather and the clipped-surrogate loss with its head-output gradient.
//!
//! Layouts (f32 unless said; `g = a * N + e` is the global env index):
//! - rollout buffers are time-major, `[T][K*N]` times the per-sample width: sample
//!   `(t, a, e)` is row `t * K * N + a * N + e`. Within an agent the logical sample number is
//!   `s = t * N + e` (the CPU trainer's order); a permutation holds logical numbers.
//! - head outputs `[K*N][act+1]` in the rollout and `[K][MB][act+1]` in an update.
//! - parameters / gradients `[K][P]` in [`Arch`]'s layout.
//!
//! Every per-dispatch value (rollout step, minibatch) comes from one table of 256-byte
//! records bound as a dynamic uniform ([`PpoSetup`]), so a whole rollout or a whole
//! `epochs x minibatches` update can be one submission without host writes in between.

use bytemuck::{Pod, Zeroable};
use flyby_rl::Arch;
use flyby_rl::ObsNorm;
use flyby_rl::TrainConfig;
use flyby_rl::ppo::LossStats;

use crate::context::{Binding, Gpu, Kernel};
use crate::error::{GpuError, Result};

const COMMON: &str = include_str!("shaders/ppo_common.wgsl");
const REDUCE: &str = include_str!("shaders/ppo_reduce.wgsl");

/// Bytes between two records of the dispatch table (the largest uniform offset alignment).
const REC_STRIDE: u64 = 256;
/// f32 words of per-agent constants.
const CFG_WORDS: usize = 16;
/// f32 words per agent and update of the loss statistics buffer.
pub(crate) const STATS_WORDS: usize = 8;
/// f32 words per gathered minibatch row of the scalar buffer (logp_old, adv, ret, valid).
pub(crate) const MB_SCALARS: usize = 4;

/// The cohort's shape and the update schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PpoShape {
    /// Agents K.
    pub agents: usize,
    /// Environments per agent N.
    pub envs: usize,
    /// Rollout steps T.
    pub steps: usize,
    pub arch: Arch,
    pub epochs: usize,
    pub minibatches: usize,
}

impl PpoShape {
    /// Samples per agent and rollout (T N).
    pub fn batch(&self) -> usize {
        self.steps * self.envs
    }
    /// K N.
    pub fn rows(&self) -> usize {
        self.agents * self.envs
    }
    /// Start and row count of minibatch `m` in a permutation (the CPU trainer's split: the
    /// last minibatch takes the remainder).
    pub fn minibatch(&self, m: usize) -> (usize, usize) {
        let bs = self.batch();
        let size = bs / self.minibatches;
        let lo = m * size;
        let hi = if m + 1 == self.minibatches { bs } else { lo + size };
        (lo, hi - lo)
    }
    /// Rows per agent of the minibatch buffers MB: the largest minibatch (the last one).
    pub fn mb_rows(&self) -> usize {
        self.minibatch(self.minibatches - 1).1
    }
    /// Updates per iteration (epochs x minibatches): rows of the loss statistics.
    pub fn updates(&self) -> usize {
        self.epochs * self.minibatches
    }

    fn check(&self) -> Result<()> {
        let bad = |what: String| Err(GpuError::invalid("PPO shape", what));
        let a = &self.arch;
        if self.agents == 0 || self.envs == 0 || self.steps == 0 || self.epochs == 0 || self.minibatches == 0
        {
            return bad(format!("every size must be positive: {self:?}"));
        }
        if a.act_dim == 0 || a.act_dim > 16 || a.obs_dim == 0 {
            return bad(format!("act_dim must be 1..=16 and obs_dim positive: {a:?}"));
        }
        if self.minibatches > self.batch() {
            return bad(format!(
                "{} minibatches for {} samples",
                self.minibatches,
                self.batch()
            ));
        }
        if self.agents > 65535 {
            return bad(format!("{} agents (at most 65535)", self.agents));
        }
        let big = (self.rows() as u128) * (self.steps as u128) * (a.obs_dim.max(a.act_dim + 1) as u128);
        if big > u32::MAX as u128 || (a.num_params() as u128) * (self.agents as u128) > u32::MAX as u128 {
            return bad("buffers past 2^32 elements".into());
        }
        Ok(())
    }
}

/// One agent's PPO constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentPpo {
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip: f64,
    pub vf_coef: f64,
    pub ent_coef: f64,
    /// Normalised observations are clipped to `[-obs_clip, obs_clip]` (ObsNorm's 10).
    pub obs_clip: f64,
    pub normalize_obs: bool,
    pub normalize_reward: bool,
    /// Key of the action-noise generator (Philox4x32-10).
    pub noise_seed: u64,
}

impl AgentPpo {
    pub fn from_config(cfg: &TrainConfig, noise_seed: u64) -> AgentPpo {
        AgentPpo {
            gamma: cfg.gamma,
            gae_lambda: cfg.gae_lambda,
            clip: cfg.clip,
            vf_coef: cfg.vf_coef,
            ent_coef: cfg.ent_coef,
            obs_clip: 10.0,
            normalize_obs: cfg.normalize_obs,
            normalize_reward: cfg.normalize_reward,
            noise_seed,
        }
    }

    fn words(&self) -> [f32; CFG_WORDS] {
        let mut w = [0.0f32; CFG_WORDS];
        w[0] = self.gamma as f32;
        w[1] = self.gae_lambda as f32;
        w[2] = self.clip as f32;
        w[3] = self.vf_coef as f32;
        w[4] = self.ent_coef as f32;
        w[5] = self.obs_clip as f32;
        w[6] = if self.normalize_obs { 1.0 } else { 0.0 };
        w[7] = if self.normalize_reward { 1.0 } else { 0.0 };
        w[8] = f32::from_bits(self.noise_seed as u32);
        w[9] = f32::from_bits((self.noise_seed >> 32) as u32);
        w[10] = (1.0 - self.clip) as f32;
        w[11] = (1.0 + self.clip) as f32;
        w[12] = 1.0;
        w
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, Pod, Zeroable)]
struct Rec {
    k: u32,
    n: u32,
    t_len: u32,
    od: u32,
    ad: u32,
    p: u32,
    lso: u32,
    mb: u32,
    slot: u32,
    lo: u32,
    count: u32,
    epoch: u32,
    seq: u32,
    bsz: u32,
    pad: [u32; 2],
}

const REC_SIZE: u64 = std::mem::size_of::<Rec>() as u64;

/// The dispatch table and the per-agent constants every PPO kernel reads.
///
/// Records `0..=T` are rollout slots (`slot = t`); records `T + 1 + epoch * minibatches + m`
/// are the updates.
pub struct PpoSetup {
    pub shape: PpoShape,
    table: wgpu::Buffer,
    cfg: wgpu::Buffer,
}

impl PpoSetup {
    pub fn new(gpu: &Gpu, shape: PpoShape, agents: &[AgentPpo]) -> Result<PpoSetup> {
        shape.check()?;
        if agents.len() != shape.agents {
            return Err(GpuError::invalid(
                "PPO agents",
                format!("{} agents' constants for {} agents", agents.len(), shape.agents),
            ));
        }
        let a = &shape.arch;
        let base = Rec {
            k: shape.agents as u32,
            n: shape.envs as u32,
            t_len: shape.steps as u32,
            od: a.obs_dim as u32,
            ad: a.act_dim as u32,
            p: a.num_params() as u32,
            lso: a.log_std_off() as u32,
            mb: shape.mb_rows() as u32,
            bsz: shape.batch() as u32,
            ..Rec::default()
        };
        let nrec = shape.steps + 1 + shape.updates();
        let mut bytes = vec![0u8; nrec * REC_STRIDE as usize];
        let mut put = |i: usize, r: Rec| {
            let o = i * REC_STRIDE as usize;
            bytes[o..o + REC_SIZE as usize].copy_from_slice(bytemuck::bytes_of(&r));
        };
        for t in 0..=shape.steps {
            put(
                t,
                Rec {
                    slot: t as u32,
                    ..base
                },
            );
        }
        for e in 0..shape.epochs {
            for m in 0..shape.minibatches {
                let (lo, count) = shape.minibatch(m);
                let seq = e * shape.minibatches + m;
                put(
                    shape.steps + 1 + seq,
                    Rec {
                        lo: lo as u32,
                        count: count as u32,
                        epoch: e as u32,
                        seq: seq as u32,
                        ..base
                    },
                );
            }
        }
        let table = gpu.buffer(
            "ppo dispatch table",
            bytes.len() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            "use fewer rollout steps, epochs or minibatches",
        )?;
        gpu.write(&table, 0, &bytes);
        let words: Vec<f32> = agents.iter().flat_map(|g| g.words()).collect();
        let cfg = gpu.storage_init("ppo agent constants", &words, "")?;
        Ok(PpoSetup { shape, table, cfg })
    }

    /// Rewrites the agents' constants (lands before the next submission).
    pub fn write_agents(&self, gpu: &Gpu, agents: &[AgentPpo]) -> Result<()> {
        if agents.len() != self.shape.agents {
            return Err(GpuError::invalid("PPO agents", "one set of constants per agent"));
        }
        let words: Vec<f32> = agents.iter().flat_map(|g| g.words()).collect();
        gpu.write(&self.cfg, 0, &words);
        Ok(())
    }

    fn step_offset(&self, t: usize) -> u32 {
        assert!(
            t <= self.shape.steps,
            "rollout slot {t} past {}",
            self.shape.steps
        );
        (t as u64 * REC_STRIDE) as u32
    }

    fn update_offset(&self, epoch: usize, m: usize) -> u32 {
        let s = &self.shape;
        assert!(
            epoch < s.epochs && m < s.minibatches,
            "update ({epoch}, {m}) out of range"
        );
        ((s.steps + 1 + epoch * s.minibatches + m) as u64 * REC_STRIDE) as u32
    }

    fn kernel(
        &self,
        gpu: &Gpu,
        label: &str,
        body: &str,
        reduce: bool,
        storage: &[Binding],
    ) -> Result<Kernel> {
        let src = if reduce {
            format!("{COMMON}\n{REDUCE}\n{body}")
        } else {
            format!("{COMMON}\n{body}")
        };
        let mut b = vec![Binding::UniformDynamic { size: REC_SIZE }];
        b.extend_from_slice(storage);
        gpu.kernel(label, &src, "main", &b)
    }

    fn bind(&self, gpu: &Gpu, k: &Kernel, bufs: &[&wgpu::Buffer]) -> Result<wgpu::BindGroup> {
        let mut all = vec![&self.table];
        all.extend_from_slice(bufs);
        gpu.bind(k, &all)
    }
}

fn dispatch(enc: &mut wgpu::CommandEncoder, k: &Kernel, bg: &wgpu::BindGroup, offset: u32, groups: [u32; 3]) {
    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
        label: Some(&k.label),
        timestamp_writes: None,
    });
    pass.set_pipeline(&k.pipeline);
    pass.set_bind_group(0, bg, &[offset]);
    pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
}

use Binding::{Read as R, ReadWrite as W};

/// Rollout buffers the sampler writes.
pub struct SamplerBuffers<'a> {
    /// Head outputs of the current observations, `[K*N][act+1]`.
    pub head: &'a wgpu::Buffer,
    /// Parameters `[K][P]` (reads the log_std entries).
    pub params: &'a wgpu::Buffer,
    /// The env's action input, `[K*N][act]`.
    pub actions: &'a wgpu::Buffer,
    /// Rollout `act [T][K*N][act]`, `logp [T][K*N]`, `val [T][K*N]`.
    pub act: &'a wgpu::Buffer,
    pub logp: &'a wgpu::Buffer,
    pub val: &'a wgpu::Buffer,
}

/// Gaussian action sampling with a counter-based generator: the noise of env e of agent a
/// at its d-th draw is Philox4x32-10 with key = the agent's `noise_seed` and counter
/// `(d, e, 0, 0)`, through Box-Muller ([`noise`] reproduces it on the host), so a seed
/// gives the same run whatever K and whatever other agents do. The draw counters live on
/// the GPU (`[K*N]` u32, one draw per 4 action components) and advance in the kernel.
pub struct Sampler {
    kernel: Kernel,
    bg: wgpu::BindGroup,
    counters: wgpu::Buffer,
    groups: [u32; 3],
    rows: usize,
}

impl Sampler {
    pub fn new(gpu: &Gpu, setup: &PpoSetup, b: SamplerBuffers<'_>) -> Result<Sampler> {
        let rows = setup.shape.rows();
        let kernel = setup.kernel(
            gpu,
            "ppo sample",
            include_str!("shaders/ppo_sample.wgsl"),
            false,
            &[R, R, R, W, W, W, W, W],
        )?;
        let counters = gpu.storage("ppo noise counters", (rows * 4) as u64, "")?;
        let bg = setup.bind(
            gpu,
            &kernel,
            &[
                b.head, b.params, &setup.cfg, &counters, b.actions, b.act, b.logp, b.val,
            ],
        )?;
        let groups = gpu.groups_1d("ppo sample", rows as u64)?;
        Ok(Sampler {
            kernel,
            bg,
            counters,
            groups,
            rows,
        })
    }

    /// Samples the actions of rollout step `t` (writes `actions`, and `act`, `logp`, `val`
    /// at slot t) and advances every env's draw counter.
    pub fn encode(&self, enc: &mut wgpu::CommandEncoder, setup: &PpoSetup, t: usize) {
        dispatch(enc, &self.kernel, &self.bg, setup.step_offset(t), self.groups);
    }

    /// The draw counters `[K*N]` u32 (zero at the start; save them to resume a run).
    pub fn counters(&self) -> &wgpu::Buffer {
        &self.counters
    }

    pub fn read_counters(&self, gpu: &Gpu) -> Result<Vec<u32>> {
        gpu.read(&self.counters, 0, self.rows)
    }
}

/// Philox4x32-10 (Random123) of `ctr` under `key`.
pub fn philox4x32(ctr: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let mut c = ctr;
    let mut k = key;
    for _ in 0..10 {
        let p0 = 0xD251_1F53u64 * c[0] as u64;
        let p1 = 0xCD9E_8D57u64 * c[2] as u64;
        c = [
            (p1 >> 32) as u32 ^ c[1] ^ k[0],
            p1 as u32,
            (p0 >> 32) as u32 ^ c[3] ^ k[1],
            p0 as u32,
        ];
        k = [k[0].wrapping_add(0x9E37_79B9), k[1].wrapping_add(0xBB67_AE85)];
    }
    c
}

/// The four standard normals of draw `draw` of env `env` under `seed` (the sampler's
/// noise; the GPU's `log` / `cos` / `sin` may differ in the last bits).
pub fn noise(seed: u64, env: u32, draw: u32) -> [f32; 4] {
    let r = philox4x32([draw, env, 0, 0], [seed as u32, (seed >> 32) as u32]);
    let bm = |x: u32, y: u32| {
        let u1 = ((x >> 8) as f32 + 1.0) * (1.0 / 16_777_216.0);
        let u2 = (y >> 8) as f32 * (1.0 / 16_777_216.0);
        let r = (-2.0 * u1.ln()).sqrt();
        let th = std::f32::consts::TAU * u2;
        (r * th.cos(), r * th.sin())
    };
    let (a, b) = bm(r[0], r[1]);
    let (c, d) = bm(r[2], r[3]);
    [a, b, c, d]
}

/// Copies the value column of head outputs `[K*N][act+1]` into slot t of a `[..][K*N]`
/// buffer: `trunc_val` after the forward of the final observations, `last_val` (slot 0).
pub struct ValueCopy {
    kernel: Kernel,
    groups: [u32; 3],
}

impl ValueCopy {
    pub fn new(gpu: &Gpu, setup: &PpoSetup) -> Result<ValueCopy> {
        let kernel = setup.kernel(
            gpu,
            "ppo value",
            include_str!("shaders/ppo_value.wgsl"),
            false,
            &[R, W],
        )?;
        let groups = gpu.groups_1d("ppo value", setup.shape.rows() as u64)?;
        Ok(ValueCopy { kernel, groups })
    }

    /// A bind group reading `head` `[K*N][act+1]` and writing `out` `[..][K*N]`.
    pub fn bind(
        &self,
        gpu: &Gpu,
        setup: &PpoSetup,
        head: &wgpu::Buffer,
        out: &wgpu::Buffer,
    ) -> Result<wgpu::BindGroup> {
        setup.bind(gpu, &self.kernel, &[head, out])
    }

    /// `out[slot * K*N + g] = head[g][act]`.
    pub fn encode(
        &self,
        enc: &mut wgpu::CommandEncoder,
        setup: &PpoSetup,
        bg: &wgpu::BindGroup,
        slot: usize,
    ) {
        dispatch(enc, &self.kernel, bg, setup.step_offset(slot), self.groups);
    }
}

/// The rollout buffers GAE reads and writes (all `[T][K*N]` but `last_val [K*N]`).
pub struct GaeBuffers<'a> {
    pub rew: &'a wgpu::Buffer,
    pub val: &'a wgpu::Buffer,
    /// u32: bit0 terminated, bit1 truncated (bit0 wins, so the env's flags can be copied
    /// as they are); other bits are ignored.
    pub flags: &'a wgpu::Buffer,
    pub trunc_val: &'a wgpu::Buffer,
    pub last_val: &'a wgpu::Buffer,
    pub adv: &'a wgpu::Buffer,
    pub ret: &'a wgpu::Buffer,
}

/// Generalised advantage estimation per (agent, env), as `flyby_rl::ppo::gae`.
pub struct Gae {
    kernel: Kernel,
    bg: wgpu::BindGroup,
    groups: [u32; 3],
}

impl Gae {
    pub fn new(gpu: &Gpu, setup: &PpoSetup, b: GaeBuffers<'_>) -> Result<Gae> {
        let kernel = setup.kernel(
            gpu,
            "ppo gae",
            include_str!("shaders/ppo_gae.wgsl"),
            false,
            &[R, R, R, R, R, R, W, W],
        )?;
        let bg = setup.bind(
            gpu,
            &kernel,
            &[
                &setup.cfg,
                b.rew,
                b.val,
                b.flags,
                b.trunc_val,
                b.last_val,
                b.adv,
                b.ret,
            ],
        )?;
        let groups = gpu.groups_1d("ppo gae", setup.shape.rows() as u64)?;
        Ok(Gae { kernel, bg, groups })
    }

    pub fn encode(&self, enc: &mut wgpu::CommandEncoder, setup: &PpoSetup) {
        dispatch(enc, &self.kernel, &self.bg, setup.step_offset(0), self.groups);
    }
}

/// Running observation normalisation per agent (flyby_rl's ObsNorm, statistics in f32):
/// stats `[K][3 od + 2]` = mean, var, a compensation term of the mean (the mean is
/// `mean + comp`, a double-f32 sum, so increments far below the mean's ulp late in training
/// are not lost), and the sample count as two u32 words (exact; the count is that integer
/// plus ObsNorm's prior 1e-4).
pub struct ObsNormGpu {
    update: Kernel,
    norm: Kernel,
    stats: wgpu::Buffer,
    norm_groups: [u32; 3],
    k: usize,
    od: usize,
    clips: Vec<f64>,
}

/// The bind groups of one (raw input, normalised output) pair.
pub struct ObsNormTarget {
    update: wgpu::BindGroup,
    norm: wgpu::BindGroup,
}

impl ObsNormGpu {
    pub fn new(gpu: &Gpu, setup: &PpoSetup, agents: &[AgentPpo]) -> Result<ObsNormGpu> {
        let s = setup.shape;
        let od = s.arch.obs_dim;
        let update = setup.kernel(
            gpu,
            "ppo obs stats",
            include_str!("shaders/ppo_obs_update.wgsl"),
            true,
            &[R, R, W],
        )?;
        let norm = setup.kernel(
            gpu,
            "ppo obs norm",
            include_str!("shaders/ppo_obs_norm.wgsl"),
            false,
            &[R, R, R, W],
        )?;
        let fresh = ObsNorm::new(od);
        let init: Vec<f32> = (0..s.agents).flat_map(|_| stats_words(&fresh)).collect();
        let stats = gpu.storage_init("ppo obs stats", &init, "")?;
        let norm_groups = gpu.groups_1d("ppo obs norm", (s.rows() * od) as u64)?;
        Ok(ObsNormGpu {
            update,
            norm,
            stats,
            norm_groups,
            k: s.agents,
            od,
            clips: agents.iter().map(|a| a.obs_clip).collect(),
        })
    }

    /// Bind groups reading raw observations `raw [K*N][od]` and writing the normalised
    /// ones into `out` (`[..][K*N][od]`, slot chosen per dispatch).
    pub fn bind(
        &self,
        gpu: &Gpu,
        setup: &PpoSetup,
        raw: &wgpu::Buffer,
        out: &wgpu::Buffer,
    ) -> Result<ObsNormTarget> {
        Ok(ObsNormTarget {
            update: setup.bind(gpu, &self.update, &[&setup.cfg, raw, &self.stats])?,
            norm: setup.bind(gpu, &self.norm, &[&setup.cfg, raw, &self.stats, out])?,
        })
    }

    /// Merges the batch of `raw` into each agent's statistics (agents that normalise).
    pub fn encode_update(&self, enc: &mut wgpu::CommandEncoder, setup: &PpoSetup, t: &ObsNormTarget) {
        dispatch(
            enc,
            &self.update,
            &t.update,
            setup.step_offset(0),
            [self.k as u32, 1, 1],
        );
    }

    /// `out[slot][g] = normalise(raw[g])` with the current statistics (a copy for agents
    /// that do not normalise).
    pub fn encode_normalize(
        &self,
        enc: &mut wgpu::CommandEncoder,
        setup: &PpoSetup,
        t: &ObsNormTarget,
        slot: usize,
    ) {
        dispatch(
            enc,
            &self.norm,
            &t.norm,
            setup.step_offset(slot),
            self.norm_groups,
        );
    }

    /// What the CPU trainer does with a step's observations: update, then normalise.
    pub fn encode_update_normalize(
        &self,
        enc: &mut wgpu::CommandEncoder,
        setup: &PpoSetup,
        t: &ObsNormTarget,
        slot: usize,
    ) {
        self.encode_update(enc, setup, t);
        self.encode_normalize(enc, setup, t, slot);
    }

    /// The statistics buffer `[K][3 od + 2]`.
    pub fn stats(&self) -> &wgpu::Buffer {
        &self.stats
    }

    /// Every agent's statistics as a flyby_rl ObsNorm (for the policy file).
    pub fn read(&self, gpu: &Gpu) -> Result<Vec<ObsNorm>> {
        let w = 3 * self.od + 2;
        let v: Vec<f32> = gpu.read(&self.stats, 0, self.k * w)?;
        Ok(v.chunks_exact(w)
            .zip(&self.clips)
            .map(|(s, &clip)| {
                let od = self.od;
                let mean = (0..od).map(|j| s[j] as f64 + s[2 * od + j] as f64).collect();
                let var = s[od..2 * od].iter().map(|&x| x as f64).collect();
                let count = (s[3 * od + 1].to_bits() as u64) << 32 | s[3 * od].to_bits() as u64;
                ObsNorm::from_stats(mean, var, count as f64 + 1e-4, clip)
            })
            .collect())
    }

    /// Sets agent `a`'s statistics (resuming a run); the count is rounded to an integer
    /// plus the prior 1e-4.
    pub fn write(&self, gpu: &Gpu, a: usize, norm: &ObsNorm) -> Result<()> {
        if a >= self.k || norm.dim() != self.od {
            return Err(GpuError::invalid(
                "observation statistics",
                "wrong agent or width",
            ));
        }
        let w = stats_words(norm);
        gpu.write(&self.stats, (a * w.len() * 4) as u64, &w);
        Ok(())
    }
}

fn stats_words(n: &ObsNorm) -> Vec<f32> {
    let mut w: Vec<f32> = n.mean.iter().chain(&n.var).map(|&x| x as f32).collect();
    w.extend(n.mean.iter().map(|&m| (m - (m as f32) as f64) as f32));
    let c = (n.count - 1e-4).round().max(0.0) as u64;
    w.push(f32::from_bits(c as u32));
    w.push(f32::from_bits((c >> 32) as u32));
    w
}

/// Running reward scaling per agent (flyby_rl's RewardNorm in f32): per-env discounted
/// return accumulators `[K*N]`, state `[K][4]` = mean, var, count (two u32 words).
pub struct RewardNormGpu {
    kernel: Kernel,
    bg: wgpu::BindGroup,
    acc: wgpu::Buffer,
    state: wgpu::Buffer,
    k: usize,
}

/// One agent's reward-normalisation state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardNormState {
    pub mean: f64,
    pub var: f64,
    pub count: f64,
}

impl RewardNormState {
    /// `1 / sqrt(var + 1e-8)`, as RewardNorm::scale.
    pub fn scale(&self) -> f64 {
        1.0 / (self.var + 1e-8).sqrt()
    }
}

impl RewardNormGpu {
    /// Reads the env's `reward [K*N]` and `flags [K*N]` (u32; bit0 or bit1 ends the episode)
    /// and writes the scaled rewards into slot t of `rew_out [T][K*N]` (a copy for agents
    /// that do not normalise rewards).
    pub fn new(
        gpu: &Gpu,
        setup: &PpoSetup,
        reward: &wgpu::Buffer,
        flags: &wgpu::Buffer,
        rew_out: &wgpu::Buffer,
    ) -> Result<RewardNormGpu> {
        let s = setup.shape;
        let kernel = setup.kernel(
            gpu,
            "ppo reward norm",
            include_str!("shaders/ppo_rew_norm.wgsl"),
            true,
            &[R, R, R, W, W, W],
        )?;
        let acc = gpu.storage("ppo reward returns", (s.rows() * 4) as u64, "")?;
        let init: Vec<f32> = (0..s.agents).flat_map(|_| [0.0, 1.0, 0.0, 0.0]).collect();
        let state = gpu.storage_init("ppo reward stats", &init, "")?;
        let bg = setup.bind(gpu, &kernel, &[&setup.cfg, reward, flags, &acc, &state, rew_out])?;
        Ok(RewardNormGpu {
            kernel,
            bg,
            acc,
            state,
            k: s.agents,
        })
    }

    pub fn encode(&self, enc: &mut wgpu::CommandEncoder, setup: &PpoSetup, t: usize) {
        dispatch(
            enc,
            &self.kernel,
            &self.bg,
            setup.step_offset(t),
            [self.k as u32, 1, 1],
        );
    }

    /// The per-env discounted returns `[K*N]`.
    pub fn returns(&self) -> &wgpu::Buffer {
        &self.acc
    }

    pub fn read(&self, gpu: &Gpu) -> Result<Vec<RewardNormState>> {
        let v: Vec<f32> = gpu.read(&self.state, 0, self.k * 4)?;
        Ok(v.chunks_exact(4)
            .map(|s| RewardNormState {
                mean: s[0] as f64,
                var: s[1] as f64,
                count: ((s[3].to_bits() as u64) << 32 | s[2].to_bits() as u64) as f64 + 1e-4,
            })
            .collect())
    }
}

/// Buffers of an update: the rollout's (read), the network's minibatch input and output,
/// its head-output gradient, and the parameters / gradient.
pub struct UpdateBuffers<'a> {
    /// Rollout `obs_r [T][K*N][od]` (normalised), `act [T][K*N][act]`, `logp`, `adv`,
    /// `ret [T][K*N]`.
    pub obs: &'a wgpu::Buffer,
    pub act: &'a wgpu::Buffer,
    pub logp: &'a wgpu::Buffer,
    pub adv: &'a wgpu::Buffer,
    pub ret: &'a wgpu::Buffer,
    /// Gathered observations `[K][MB][od]` (the network's input; padded rows are zeros).
    pub mb_obs: &'a wgpu::Buffer,
    /// The network's head outputs of `mb_obs`, `[K][MB][act+1]`.
    pub head: &'a wgpu::Buffer,
    /// The loss's gradient w.r.t. `head`, `[K][MB][act+1]` (zero on padded rows).
    pub d_out: &'a wgpu::Buffer,
    pub params: &'a wgpu::Buffer,
    /// `[K][P]`: the loss writes the log_std entries only.
    pub grad: &'a wgpu::Buffer,
}

/// Minibatch gather and the PPO loss (head-output gradient, log_std gradient, statistics).
///
/// Per update (epoch e, minibatch m): [`PpoUpdate::encode_gather`], the network's forward
/// of `mb_obs`, [`PpoUpdate::encode_loss`], the network's backward of `d_out`, clipping and
/// Adam. The permutations of every epoch are written once per iteration
/// ([`PpoUpdate::write_perms`]), the loss statistics of every update come back at the end
/// ([`PpoUpdate::read_stats`]).
pub struct PpoUpdate {
    gather: Kernel,
    loss: Kernel,
    gather_bg: wgpu::BindGroup,
    loss_bg: wgpu::BindGroup,
    perm: wgpu::Buffer,
    mb_act: wgpu::Buffer,
    mb_sc: wgpu::Buffer,
    stats: wgpu::Buffer,
    gather_groups: [u32; 3],
    shape: PpoShape,
}

impl PpoUpdate {
    pub fn new(gpu: &Gpu, setup: &PpoSetup, b: UpdateBuffers<'_>) -> Result<PpoUpdate> {
        let s = setup.shape;
        let (k, mb) = (s.agents, s.mb_rows());
        let gather = setup.kernel(
            gpu,
            "ppo gather",
            include_str!("shaders/ppo_gather.wgsl"),
            false,
            &[R, R, R, R, R, R, W, W, W],
        )?;
        let loss = setup.kernel(
            gpu,
            "ppo loss",
            include_str!("shaders/ppo_loss.wgsl"),
            true,
            &[R, R, R, R, R, W, W, W],
        )?;
        let hint = "use fewer envs, rollout steps, agents or epochs";
        let perm = gpu.storage("ppo permutations", (s.epochs * k * s.batch() * 4) as u64, hint)?;
        let mb_act = gpu.storage(
            "ppo minibatch actions",
            (k * mb * s.arch.act_dim * 4) as u64,
            hint,
        )?;
        let mb_sc = gpu.storage("ppo minibatch scalars", (k * mb * MB_SCALARS * 4) as u64, hint)?;
        let stats = gpu.storage("ppo loss stats", (s.updates() * k * STATS_WORDS * 4) as u64, hint)?;
        let gather_bg = setup.bind(
            gpu,
            &gather,
            &[
                &perm, b.obs, b.act, b.logp, b.adv, b.ret, b.mb_obs, &mb_act, &mb_sc,
            ],
        )?;
        let loss_bg = setup.bind(
            gpu,
            &loss,
            &[
                &setup.cfg, b.head, b.params, &mb_act, &mb_sc, b.d_out, b.grad, &stats,
            ],
        )?;
        let gather_groups = gpu.groups_1d("ppo gather", (k * mb) as u64)?;
        Ok(PpoUpdate {
            gather,
            loss,
            gather_bg,
            loss_bg,
            perm,
            mb_act,
            mb_sc,
            stats,
            gather_groups,
            shape: s,
        })
    }

    /// Writes every epoch's permutation, `[epochs][K][T*N]` logical sample numbers.
    pub fn write_perms(&self, gpu: &Gpu, perms: &[u32]) -> Result<()> {
        let s = &self.shape;
        if perms.len() != s.epochs * s.agents * s.batch() {
            return Err(GpuError::invalid(
                "PPO permutations",
                format!("{} values, need epochs x K x T N", perms.len()),
            ));
        }
        gpu.write(&self.perm, 0, perms);
        Ok(())
    }

    /// Writes agent `a`'s permutation of `epoch` (`T*N` logical sample numbers).
    pub fn write_perm(&self, gpu: &Gpu, epoch: usize, a: usize, perm: &[u32]) -> Result<()> {
        let s = &self.shape;
        if perm.len() != s.batch() || epoch >= s.epochs || a >= s.agents {
            return Err(GpuError::invalid(
                "PPO permutation",
                "wrong length, epoch or agent",
            ));
        }
        gpu.write(&self.perm, ((epoch * s.agents + a) * s.batch() * 4) as u64, perm);
        Ok(())
    }

    /// Gathers minibatch m of epoch e into `mb_obs` and the kernel's own act / scalars.
    pub fn encode_gather(&self, enc: &mut wgpu::CommandEncoder, setup: &PpoSetup, epoch: usize, m: usize) {
        dispatch(
            enc,
            &self.gather,
            &self.gather_bg,
            setup.update_offset(epoch, m),
            self.gather_groups,
        );
    }

    /// The loss of minibatch m of epoch e from `head`: writes `d_out`, the log_std entries of
    /// `grad` and statistics row `epoch * minibatches + m`.
    pub fn encode_loss(&self, enc: &mut wgpu::CommandEncoder, setup: &PpoSetup, epoch: usize, m: usize) {
        dispatch(
            enc,
            &self.loss,
            &self.loss_bg,
            setup.update_offset(epoch, m),
            [self.shape.agents as u32, 1, 1],
        );
    }

    /// The statistics buffer `[epochs * minibatches][K][8]` (total, pg_loss, v_loss,
    /// entropy, approx_kl, clip_frac, 0, 0).
    pub fn stats(&self) -> &wgpu::Buffer {
        &self.stats
    }

    /// Gathered actions `[K][MB][act]` and scalars `[K][MB][4]` (logp_old, adv, ret, valid).
    pub fn minibatch_buffers(&self) -> (&wgpu::Buffer, &wgpu::Buffer) {
        (&self.mb_act, &self.mb_sc)
    }

    /// Loss statistics `[update][agent]`.
    pub fn read_stats(&self, gpu: &Gpu) -> Result<Vec<Vec<LossStats>>> {
        let s = &self.shape;
        let v: Vec<f32> = gpu.read(&self.stats, 0, s.updates() * s.agents * STATS_WORDS)?;
        Ok(v.chunks_exact(s.agents * STATS_WORDS)
            .map(|u| {
                u.chunks_exact(STATS_WORDS)
                    .map(|w| LossStats {
                        total: w[0] as f64,
                        pg_loss: w[1] as f64,
                        v_loss: w[2] as f64,
                        entropy: w[3] as f64,
                        approx_kl: w[4] as f64,
                        clip_frac: w[5] as f64,
                    })
                    .collect()
            })
            .collect())
    }
}
