//! The GPU backend's errors: each names the adapter, limit, buffer or shader involved.

use thiserror::Error;

/// Errors of the GPU backend.
#[derive(Debug, Error)]
pub enum GpuError {
    /// No adapter matches the request (none at all, only a software one when hardware was
    /// asked for, or none whose name contains the given text).
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// The adapter lacks a limit the backend needs.
    #[error(
        "GPU adapter `{adapter}` lacks a needed limit: {limit} is {have}, the GPU backend needs at least {need}"
    )]
    Limit {
        adapter: String,
        limit: &'static str,
        have: u64,
        need: u64,
    },
    /// A buffer larger than the device allows.
    #[error(
        "GPU buffer `{buffer}` would be {size} bytes but the device `{adapter}` allows at most {limit} bytes ({limit_name}); {hint}"
    )]
    BufferTooLarge {
        adapter: String,
        buffer: String,
        size: u64,
        limit: u64,
        limit_name: &'static str,
        hint: String,
    },
    /// A dispatch with more workgroups than the device allows in one dimension.
    #[error("GPU dispatch `{kernel}` needs {groups} workgroups, the device allows {limit} per dimension")]
    DispatchTooLarge { kernel: String, groups: u64, limit: u64 },
    /// A shader failed to compile or a pipeline to build (a bug, or an adapter that lacks a
    /// feature the shader uses).
    #[error("GPU shader `{shader}`: {message}")]
    Shader { shader: String, message: String },
    /// The device was lost (driver reset, GPU removed, out of memory) or reported an error.
    #[error("GPU device `{adapter}` lost or failed: {message}")]
    DeviceLost { adapter: String, message: String },
    /// Reading a buffer back failed.
    #[error("GPU read-back of `{buffer}` failed: {message}")]
    ReadBack { buffer: String, message: String },
    /// Bad input to a GPU operation (sizes, counts, unsupported settings).
    #[error("{what}: {rule}")]
    Invalid { what: String, rule: String },
    /// The simulator refused its input.
    #[error(transparent)]
    Sim(#[from] flyby_sim::SimError),
    /// The learner refused its input.
    #[error(transparent)]
    Rl(#[from] flyby_rl::RlError),
}

impl GpuError {
    /// Whether this is the device's fault (lost, a driver or read-back failure, a shader the
    /// driver refused) rather than the job's (sizes past a limit, bad settings): after a
    /// device fault the device is unusable and the work belongs on another one.
    pub fn is_device_fault(&self) -> bool {
        matches!(
            self,
            GpuError::DeviceLost { .. } | GpuError::ReadBack { .. } | GpuError::Shader { .. }
        )
    }

    pub fn invalid(what: impl Into<String>, rule: impl Into<String>) -> GpuError {
        GpuError::Invalid {
            what: what.into(),
            rule: rule.into(),
        }
    }
}

pub type Result<T, E = GpuError> = std::result::Result<T, E>;
