//! flyby-gpu: FlyBy's GPU backend on wgpu (Vulkan, Metal, DirectX 12), WGSL compute shaders.
//!
//! - [`Gpu`]: adapter choice (a hardware GPU, or a software one only when asked for by
//!   name), the limits the backend needs, buffers, pipelines, read-back, and device-lost /
//!   validation errors turned into [`GpuError`]s.

mod context;
mod error;

pub use context::{AdapterChoice, Binding, Gpu, GpuInfo, Kernel, WORKGROUP, hardware_present, list_adapters};
pub use error::{GpuError, Result};
