//! flyby-gpu: FlyBy's GPU backend on wgpu (Vulkan, Metal, DirectX 12), WGSL compute shaders.
//!
//! - [`Gpu`]: adapter choice (a hardware GPU, or a software one only when asked for by
//!   name), the limits the backend needs, buffers, pipelines, read-back, and device-lost /
//!   validation errors turned into [`GpuError`]s.
//! - [`BackendChoice`] (`cpu | gpu | auto`) -> [`Backend`]: the one home of the rule.
//! - The batched simulator, the actor-critic's forward / backward, gradient clipping and
//!   Adam, and PPO's sampling, GAE, minibatch gather, loss and normalisers as kernels.
//! - [`GpuTrainer`]: trains a cohort of agents in the same dispatches.
//! - A benchmark of both backends' throughput (`flyby bench gpu`).
//!
//! The CPU path (`flyby-sim`, `flyby-rl`) is the reference, and every kernel is tested
//! against it (CI runs the tests on Mesa's software Vulkan). The crate does not decide what
//! to train: `flyby-codesign` calls it. Agreement figures and throughput are in BENCHMARKS.md
//! ("GPU backend").
//!
//! # Adapters and backends
//! `AdapterChoice`: `Hardware` (discrete before integrated; software rasterizers --
//! lavapipe/llvmpipe, SwiftShader, WARP, device type CPU -- never), `Named(text)` (substring
//! of name or driver; `lavapipe` matches llvmpipe) or `Any` (the tests' choice;
//! `FLYBY_GPU_ADAPTER` overrides). `Backend::open(choice, adapter)`: `cpu`; `gpu` (an error
//! listing the adapters present when none matches); `auto` (a named adapter, else a hardware
//! GPU if present, else the CPU; a present GPU that cannot be opened is logged and the CPU
//! used). The adapter and driver are logged at info.
//!
//! # Limits
//! The device is opened with the adapter's own limits, so buffers may be as large as it
//! allows; a device below the backend's minimums (10 storage buffers per stage, 256
//! invocations per workgroup, 16 KiB workgroup memory, 65535 workgroups per dimension,
//! 128 MiB storage bindings) is refused naming the limit, what it has and what is needed.
//! Every buffer is checked against `max_storage_buffer_binding_size` / `max_buffer_size`
//! before allocation (`GpuError::BufferTooLarge` names the buffer, its size, the limit and
//! what to reduce); the trainer allocates its largest buffer (the rollout's observations)
//! first. Buffers are not split: each is one binding of the kernels that index it, so a
//! cohort that does not fit is refused with what to lower (agents, envs or rollout steps).
//! Dispatches past 65535 workgroups fold into a 2-D grid.
//!
//! # Faults
//! A lost device or an uncaptured validation error is recorded by wgpu's callbacks and turns
//! the next submit, wait or read into `GpuError::DeviceLost`; waits time out after 10 min.
//! `FLYBY_GPU_FAULT_AFTER_SUBMITS=N` injects a loss after N submissions (tests of the failure
//! path). A worker that meets a device fault hands its jobs back for retry elsewhere and
//! stops claiming.
//!
//! # Cohorts
//! Paper Algorithm 3's parallel agents: K agents, each with its own vehicle (constants and
//! rotor table in the env's constant buffer), seed, weights, Adam state, normalisers,
//! curriculum level and action-noise stream, share one task and training configuration and
//! run in the same dispatches. Agent a of a cohort gives bit-identical results to agent a
//! trained alone (tested with four different vehicles): every reduction is per agent and the
//! kernels' partitioning depends on the per-agent sizes only.
//!
//! **Layouts**: env state structure-of-arrays over `g = a N + e`; rollout buffers time-major
//! `[T][K N]` (one contiguous copy per step); network parameters per agent in exactly
//! `flyby_rl::Arch`'s flat layout, so a policy file is the CPU's format and a GPU run starts
//! from the CPU's initial network for its seed (`flyby_rl::initial_net`); minibatch buffers
//! `[K][MB]` with MB the largest minibatch (the last takes the remainder, as on the CPU; the
//! others are padded with rows that contribute exactly zero).
//!
//! **One iteration = two submissions**: the rollout (per step: observation normalisation
//! update and normalise, policy forward, sampling, env step, reward normalisation, flags, the
//! value of the final observations for truncations; then the last values and GAE) and the
//! update (backup of parameters and optimiser state; per epoch and minibatch: gather,
//! forward, loss with its head and log-std gradient, backward, global-norm clipping, Adam).
//! Per-dispatch values (step slot, minibatch) come from a dynamic-offset uniform table
//! written once, never from queue writes between dispatches. What comes back:
//! finished-episode records (sorted by step and env into the CPU's order, for the curriculum
//! and metrics), loss statistics and gradient norms, all through one read-back path. A
//! non-finite loss, gradient norm or return restores that agent's last good parameters and
//! fails that agent alone.
//!
//! **Randomness**: minibatch shuffles from each agent's ChaCha8 stream on the host (as the
//! CPU trainer), action noise from Philox4x32-10 keyed by the agent's seed with a per-env
//! draw counter on the device (Box-Muller), env resets from the same ChaCha8 stream
//! positions as the CPU simulator (the block function in WGSL), so the GPU env resets
//! exactly as the CPU env. A GPU run is not the CPU run of its seed (different noise), but a
//! seed always gives the same GPU run.
//!
//! **Numerics**: f32 everywhere (WGSL has no f64): the observation statistics keep a
//! compensated mean; Adam's bias corrections come from a host table computed in f64. The
//! tests bound the agreement with the CPU at 1e-6 (one env step) and 1e-4 (100 steps, network
//! outputs and gradients, a full PPO update's parameters and Adam moments).

// The kernels' test accessors (read back a buffer, write a state) are used by the integration
// tests only, through the `testing` feature; without it they are unreachable by design.
mod backend;
pub mod bench;
#[cfg_attr(not(feature = "testing"), allow(unreachable_pub, dead_code))]
mod context;
#[cfg_attr(not(feature = "testing"), allow(unreachable_pub, dead_code))]
mod env;
mod error;
#[cfg_attr(not(feature = "testing"), allow(unreachable_pub, dead_code))]
mod net;
#[cfg_attr(not(feature = "testing"), allow(unreachable_pub, dead_code))]
mod ppo;
mod trainer;

pub use backend::{Backend, BackendChoice};
pub use context::{AdapterChoice, Gpu, GpuInfo, list_adapters};
pub use env::MAX_GPU_ENVS;
pub use error::{GpuError, Result};
pub use trainer::{AgentSpec, AgentUpdate, GpuTrainer, MAX_AGENTS};

/// The kernels and buffers behind [`GpuTrainer`], for this crate's integration tests, which
/// check each one against the CPU implementation (flyby-rl, flyby-sim). Not part of the API:
/// enabled by the `testing` feature, which only the crate's own dev-dependency turns on.
#[cfg(feature = "testing")]
pub mod testing {
    pub use crate::context::{Binding, Kernel, WORKGROUP};
    pub use crate::env::{GpuEnv, GpuEnvState, GpuEpisode, bench_steps};
    pub use crate::net::{
        AdamBinding, ClipBinding, GpuAdam, GpuNet, NetBinding, bench_forward_backward, read_params,
        upload_params,
    };
    pub use crate::ppo::{
        AgentPpo, Gae, GaeBuffers, ObsNormGpu, ObsNormTarget, PpoSetup, PpoShape, PpoUpdate, RewardNormGpu,
        RewardNormState, Sampler, SamplerBuffers, UpdateBuffers, ValueCopy, noise, philox4x32,
    };
}
