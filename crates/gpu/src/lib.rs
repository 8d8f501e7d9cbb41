//! flyby-gpu: FlyBy's GPU backend on wgpu (Vulkan, Metal, DirectX 12), WGSL compute shaders.
//!
//! - [`Gpu`]: adapter choice (a hardware GPU, or a software one only when asked for by
//!   name), the limits the backend needs, buffers, pipelines, read-back, and device-lost /
//!   validation errors turned into [`GpuError`]s.

mod backend;
pub mod bench;
mod context;
mod error;
mod trainer;

pub use backend::{Backend, BackendChoice};
pub use context::{AdapterChoice, Binding, Gpu, GpuInfo, Kernel, WORKGROUP, list_adapters};
pub use error::{GpuError, Result};
pub use trainer::{AgentSpec, AgentUpdate, GpuTrainer, MAX_AGENTS};
mod net;
pub use net::{
    AdamBinding, ClipBinding, GpuAdam, GpuNet, NetBinding, bench_forward_backward, read_params, upload_params,
};
mod ppo;
pub use ppo::{
    AgentPpo, Gae, GaeBuffers, ObsNormGpu, ObsNormTarget, PpoSetup, PpoShape, PpoUpdate, RewardNormGpu,
    RewardNormState, Sampler, SamplerBuffers, UpdateBuffers, ValueCopy, noise, philox4x32,
};
mod env;
pub use env::{GpuEnv, GpuEnvState, GpuEpisode, MAX_GPU_ENVS, bench_steps};
