//! The device: adapter choice, limits, buffers, pipelines, dispatch, read-back and faults.
//!
//! Every kernel of the backend goes through [`Gpu`]: buffer sizes are checked against the
//! device's limits before anything is allocated, pipelines are built inside an error scope so
//! that a shader the driver refuses is a [`GpuError::Shader`], and a device that is lost or
//! reports an uncaptured error turns the next [`Gpu::check`] / [`Gpu::wait`] / [`Gpu::read`]
//! into [`GpuError::DeviceLost`] instead of a hang or a panic.

use std::fmt;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use bytemuck::Pod;
use wgpu::util::DeviceExt;

use crate::error::{GpuError, Result};

/// Workgroup size of the backend's one-dimensional kernels.
pub const WORKGROUP: u32 = 256;

/// How long one wait for the device may take before it counts as lost (a kernel of the
/// backend runs for milliseconds; a software adapter on a loaded machine for seconds).
const WAIT_TIMEOUT: Duration = Duration::from_secs(600);

/// Which adapter to open.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum AdapterChoice {
    /// A hardware GPU (discrete before integrated); an error when there is none. Software
    /// adapters (Mesa lavapipe / llvmpipe, SwiftShader, WARP) are never picked this way.
    Hardware,
    /// The first adapter whose name or driver contains this text (case-insensitive),
    /// software ones included: `lavapipe` / `llvmpipe` selects Mesa's software Vulkan.
    Named(String),
    /// A hardware GPU when there is one, else any software adapter (the tests' choice).
    Any,
}

impl AdapterChoice {
    /// `hardware`, `any`, or any other text as a name to match.
    pub fn parse(text: &str) -> AdapterChoice {
        match text.trim().to_ascii_lowercase().as_str() {
            "hardware" | "" => AdapterChoice::Hardware,
            "any" => AdapterChoice::Any,
            _ => AdapterChoice::Named(text.trim().to_string()),
        }
    }

    /// The adapter the tests use: `FLYBY_GPU_ADAPTER` when set, else [`AdapterChoice::Any`].
    pub fn for_tests() -> AdapterChoice {
        match std::env::var("FLYBY_GPU_ADAPTER") {
            Ok(v) if !v.trim().is_empty() => AdapterChoice::parse(&v),
            _ => AdapterChoice::Any,
        }
    }
}

/// What was opened, for logs and benchmark tables.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GpuInfo {
    pub name: String,
    /// `vulkan`, `metal`, `dx12`, ...
    pub backend: String,
    /// `discrete`, `integrated`, `virtual`, `cpu`, `other`.
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
    /// A software rasterizer (lavapipe, SwiftShader, WARP): correct, not GPU performance.
    pub software: bool,
}

impl fmt::Display for GpuInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ({}, {}{}; driver {} {})",
            self.name,
            self.backend,
            self.device_type,
            if self.software {
                ", software rasterizer"
            } else {
                ""
            },
            self.driver,
            self.driver_info
        )
    }
}

fn info_of(a: &wgpu::AdapterInfo) -> GpuInfo {
    let device_type = match a.device_type {
        wgpu::DeviceType::DiscreteGpu => "discrete",
        wgpu::DeviceType::IntegratedGpu => "integrated",
        wgpu::DeviceType::VirtualGpu => "virtual",
        wgpu::DeviceType::Cpu => "cpu",
        wgpu::DeviceType::Other => "other",
    };
    let text = format!("{} {} {}", a.name, a.driver, a.driver_info).to_ascii_lowercase();
    let software = a.device_type == wgpu::DeviceType::Cpu
        || ["llvmpipe", "lavapipe", "swiftshader", "warp", "softpipe"]
            .iter()
            .any(|s| text.contains(s));
    GpuInfo {
        name: a.name.clone(),
        backend: a.backend.to_str().to_string(),
        device_type: device_type.to_string(),
        driver: a.driver.clone(),
        driver_info: a.driver_info.clone(),
        software,
    }
}

/// One binding of a kernel's bind group 0, in binding order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binding {
    /// `var<uniform>`.
    Uniform,
    /// `var<uniform>` bound with a dynamic offset (a table of per-dispatch parameters: values
    /// that change between dispatches of one submission must not be written with
    /// `queue.write_buffer` in between, since all writes land before the submission runs).
    UniformDynamic { size: u64 },
    /// `var<storage, read>`.
    Read,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// A compute kernel: its pipeline and the bindings it was built with.
pub struct Kernel {
    pub label: String,
    pub pipeline: wgpu::ComputePipeline,
    pub bindings: Vec<Binding>,
}

type Fault = Arc<Mutex<Option<String>>>;

/// An open device and its queue.
pub struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: GpuInfo,
    limits: wgpu::Limits,
    fault: Fault,
    submits: std::sync::atomic::AtomicU64,
    /// `FLYBY_GPU_FAULT_AFTER_SUBMITS=N`: the device counts as lost after N submissions (to
    /// exercise the failure path of the trainer, the study runner and the worker).
    fault_after: Option<u64>,
}

/// The limits the backend's kernels need, with the names the errors give.
fn needed(l: &wgpu::Limits) -> [(&'static str, u64, u64); 7] {
    [
        (
            "max_storage_buffers_per_shader_stage",
            l.max_storage_buffers_per_shader_stage.into(),
            10,
        ),
        (
            "max_compute_invocations_per_workgroup",
            l.max_compute_invocations_per_workgroup.into(),
            256,
        ),
        (
            "max_compute_workgroup_size_x",
            l.max_compute_workgroup_size_x.into(),
            256,
        ),
        (
            "max_compute_workgroup_storage_size",
            l.max_compute_workgroup_storage_size.into(),
            16384,
        ),
        (
            "max_compute_workgroups_per_dimension",
            l.max_compute_workgroups_per_dimension.into(),
            65535,
        ),
        (
            "max_storage_buffer_binding_size",
            l.max_storage_buffer_binding_size,
            128 << 20,
        ),
        (
            "max_bindings_per_bind_group",
            l.max_bindings_per_bind_group.into(),
            16,
        ),
    ]
}

/// `Err(Limit)` naming the first limit of `limits` below what the backend needs.
fn check_limits(adapter: &str, limits: &wgpu::Limits) -> Result<()> {
    for (limit, have, need) in needed(limits) {
        if have < need {
            return Err(GpuError::Limit {
                adapter: adapter.to_string(),
                limit,
                have,
                need,
            });
        }
    }
    Ok(())
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.flags = wgpu::InstanceFlags::from_build_config().with_env();
    desc.backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
    #[cfg(all(
        unix,
        not(target_os = "android"),
        not(target_os = "macos"),
        not(target_os = "ios")
    ))]
    if (desc.backends == wgpu::Backends::VULKAN || desc.backends == wgpu::Backends::PRIMARY)
        && let Some(inst) = compute_only_vulkan(desc.flags)
    {
        return inst;
    }
    wgpu::Instance::new(desc)
}

/// The window-system surface extensions of a Linux Vulkan instance. A compute backend never
/// creates a surface, and enabling `VK_KHR_wayland_surface` makes Mesa's device-select layer
/// connect to a Wayland display while adapters are enumerated: without a session
/// (`XDG_RUNTIME_DIR` unset, a server, CI) libwayland prints `error: XDG_RUNTIME_DIR is invalid
/// or not set in the environment.` to stderr on every probe.
#[cfg(all(
    unix,
    not(target_os = "android"),
    not(target_os = "macos"),
    not(target_os = "ios")
))]
const WSI_EXTENSIONS: [&std::ffi::CStr; 3] = [
    c"VK_KHR_wayland_surface",
    c"VK_KHR_xcb_surface",
    c"VK_KHR_xlib_surface",
];

/// A Vulkan instance (the only backend of a Linux build) without the window-system surface
/// extensions ([`WSI_EXTENSIONS`]), so probing for adapters is quiet; `None` when Vulkan cannot
/// be loaded (then `wgpu::Instance::new` reports the same absence of adapters).
///
/// wgpu-hal asks callbacks not to remove extensions; these three are safe to leave out: wgpu-hal
/// 30 reads each of them only in the matching `create_surface_from_*`, after checking that the
/// instance enabled it, and FlyBy creates no surface.
#[cfg(all(
    unix,
    not(target_os = "android"),
    not(target_os = "macos"),
    not(target_os = "ios")
))]
fn compute_only_vulkan(flags: wgpu::InstanceFlags) -> Option<wgpu::Instance> {
    use wgpu::hal;
    let desc = hal::InstanceDescriptor {
        name: "flyby",
        flags,
        memory_budget_thresholds: Default::default(),
        backend_options: Default::default(),
        telemetry: None,
        display: None,
    };
    let drop_wsi: Box<hal::vulkan::CreateInstanceCallback<'_>> = Box::new(|args| {
        args.extensions.retain(|e| !WSI_EXTENSIONS.contains(e));
    });
    // SAFETY: the callback only removes surface extensions no code path of this process uses
    // (see above); the instance is handed to wgpu, which owns and destroys it.
    let raw = unsafe { hal::vulkan::Instance::init_with_callback(&desc, Some(drop_wsi)) };
    match raw {
        Ok(raw) => Some(unsafe { wgpu::Instance::from_hal::<hal::api::Vulkan>(raw) }),
        Err(e) => {
            tracing::debug!("Vulkan instance: {e}");
            None
        }
    }
}

fn adapters() -> Vec<wgpu::Adapter> {
    let inst = instance();
    let mut all = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()));
    // discrete, integrated, virtual, other, software
    let rank = |a: &wgpu::Adapter| {
        let i = info_of(&a.get_info());
        match (i.software, i.device_type.as_str()) {
            (true, _) => 4,
            (_, "discrete") => 0,
            (_, "integrated") => 1,
            (_, "virtual") => 2,
            _ => 3,
        }
    };
    all.sort_by_key(rank);
    all
}

/// The adapters present, in the order [`AdapterChoice`] considers them.
pub fn list_adapters() -> Vec<GpuInfo> {
    adapters().iter().map(|a| info_of(&a.get_info())).collect()
}

impl Gpu {
    /// Opens the adapter `choice` names with the limits the backend needs (the adapter's
    /// own limits, so buffers may be as large as the device allows).
    pub fn new(choice: &AdapterChoice) -> Result<Gpu> {
        let all = adapters();
        let listing = || {
            if all.is_empty() {
                "no Vulkan, Metal or DirectX 12 adapter at all (on Linux: is a Vulkan driver and \
                 loader installed, e.g. `apt-get install mesa-vulkan-drivers libvulkan1`?)"
                    .to_string()
            } else {
                let names: Vec<String> = all.iter().map(|a| info_of(&a.get_info()).to_string()).collect();
                format!("adapters present: {}", names.join("; "))
            }
        };
        let adapter = match choice {
            AdapterChoice::Hardware => {
                all.iter()
                    .find(|a| !info_of(&a.get_info()).software)
                    .ok_or_else(|| {
                        GpuError::NoAdapter(format!(
                            "no hardware GPU ({}); a software adapter is used only when asked for by name \
                     (`--gpu-adapter lavapipe` or FLYBY_GPU_ADAPTER=lavapipe)",
                            listing()
                        ))
                    })?
            }
            AdapterChoice::Any => all.first().ok_or_else(|| GpuError::NoAdapter(listing()))?,
            AdapterChoice::Named(name) => {
                let want = name.to_ascii_lowercase();
                // lavapipe's adapter calls itself llvmpipe
                let alias = if want == "lavapipe" {
                    "llvmpipe".to_string()
                } else {
                    want.clone()
                };
                all.iter()
                    .find(|a| {
                        let i = a.get_info();
                        let text = format!("{} {} {}", i.name, i.driver, i.driver_info).to_ascii_lowercase();
                        text.contains(&want) || text.contains(&alias)
                    })
                    .ok_or_else(|| GpuError::NoAdapter(format!("none named `{name}` ({})", listing())))?
            }
        };
        let info = info_of(&adapter.get_info());
        let limits = adapter.limits();
        check_limits(&info.name, &limits)?;
        let desc = wgpu::DeviceDescriptor {
            label: Some("flyby"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) =
            pollster::block_on(adapter.request_device(&desc)).map_err(|e| GpuError::DeviceLost {
                adapter: info.name.clone(),
                message: format!("could not open the device: {e}"),
            })?;
        let fault: Fault = Arc::new(Mutex::new(None));
        let f = fault.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if reason != wgpu::DeviceLostReason::Destroyed {
                let mut g = f.lock().unwrap_or_else(|p| p.into_inner());
                g.get_or_insert(format!("device lost ({reason:?}): {msg}"));
            }
        });
        let f = fault.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut g = f.lock().unwrap_or_else(|p| p.into_inner());
            g.get_or_insert(e.to_string());
        }));
        tracing::debug!(adapter = %info, "GPU backend: opened adapter");
        let fault_after = std::env::var("FLYBY_GPU_FAULT_AFTER_SUBMITS")
            .ok()
            .and_then(|v| v.parse().ok());
        if let Some(n) = fault_after {
            tracing::warn!(
                "FLYBY_GPU_FAULT_AFTER_SUBMITS={n}: the device will count as lost after {n} submissions"
            );
        }
        Ok(Gpu {
            device,
            queue,
            info,
            limits,
            fault,
            submits: std::sync::atomic::AtomicU64::new(0),
            fault_after,
        })
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
    pub fn info(&self) -> &GpuInfo {
        &self.info
    }
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// The largest storage buffer one binding may hold, bytes.
    pub fn max_binding(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }

    /// Records a fault (used for a lost device and by tests that simulate one).
    pub fn set_fault(&self, message: impl Into<String>) {
        let mut g = self.fault.lock().unwrap_or_else(|p| p.into_inner());
        g.get_or_insert(message.into());
    }

    /// `Err(DeviceLost)` once the device was lost or reported an uncaptured error.
    pub fn check(&self) -> Result<()> {
        let g = self.fault.lock().unwrap_or_else(|p| p.into_inner());
        match &*g {
            Some(m) => Err(GpuError::DeviceLost {
                adapter: self.info.name.clone(),
                message: m.clone(),
            }),
            None => Ok(()),
        }
    }

    fn check_size(&self, label: &str, size: u64, storage: bool, hint: &str) -> Result<()> {
        let (limit, limit_name) =
            if storage && self.limits.max_storage_buffer_binding_size < self.limits.max_buffer_size {
                (
                    self.limits.max_storage_buffer_binding_size,
                    "max_storage_buffer_binding_size",
                )
            } else {
                (self.limits.max_buffer_size, "max_buffer_size")
            };
        if size > limit {
            return Err(GpuError::BufferTooLarge {
                adapter: self.info.name.clone(),
                buffer: label.to_string(),
                size,
                limit,
                limit_name,
                hint: if hint.is_empty() {
                    "use fewer environments, agents or rollout steps".to_string()
                } else {
                    hint.to_string()
                },
            });
        }
        Ok(())
    }

    /// A zeroed buffer of `size` bytes (rounded up to 4, at least 4) with `usage`; refused
    /// with [`GpuError::BufferTooLarge`] past the device's limit. `hint` says what to reduce.
    pub fn buffer(
        &self,
        label: &str,
        size: u64,
        usage: wgpu::BufferUsages,
        hint: &str,
    ) -> Result<wgpu::Buffer> {
        let size = size.max(4).next_multiple_of(4);
        self.check_size(label, size, usage.contains(wgpu::BufferUsages::STORAGE), hint)?;
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage,
            mapped_at_creation: false,
        }))
    }

    /// A zeroed storage buffer (also a copy source and destination).
    pub fn storage(&self, label: &str, size: u64, hint: &str) -> Result<wgpu::Buffer> {
        self.buffer(
            label,
            size,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            hint,
        )
    }

    /// A storage buffer holding `data` (at least 4 bytes).
    pub fn storage_init<T: Pod>(&self, label: &str, data: &[T], hint: &str) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        if bytes.len() < 4 {
            let b = self.storage(label, 4, hint)?;
            self.queue.write_buffer(&b, 0, bytes);
            return Ok(b);
        }
        self.check_size(label, bytes.len() as u64, true, hint)?;
        Ok(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        }))
    }

    /// A uniform buffer holding `data` (padded to 16 bytes).
    pub fn uniform_init<T: Pod>(&self, label: &str, data: &[T]) -> wgpu::Buffer {
        let mut bytes = bytemuck::cast_slice::<T, u8>(data).to_vec();
        bytes.resize(bytes.len().max(16).next_multiple_of(16), 0);
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: &bytes,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
    }

    /// Writes `data` at byte `offset` of `buf` (lands before the next submission runs).
    pub fn write<T: Pod>(&self, buf: &wgpu::Buffer, offset: u64, data: &[T]) {
        self.queue.write_buffer(buf, offset, bytemuck::cast_slice(data));
    }

    /// Builds the kernel `entry` of the WGSL `source` with bind group 0 laid out as
    /// `bindings` (binding i = `bindings[i]`).
    pub fn kernel(&self, label: &str, source: &str, entry: &str, bindings: &[Binding]) -> Result<Kernel> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(label),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: match *b {
                    Binding::Uniform => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    Binding::UniformDynamic { size } => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: true,
                        min_binding_size: wgpu::BufferSize::new(size),
                    },
                    Binding::Read | Binding::ReadWrite => wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: *b == Binding::Read,
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                },
                count: None,
            })
            .collect();
        let bgl = self
            .device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &entries,
            });
        let layout = self
            .device
            .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(label),
                bind_group_layouts: &[Some(&bgl)],
                immediate_size: 0,
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: Some(&layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Shader {
                shader: format!("{label} ({entry})"),
                message: e.to_string(),
            });
        }
        Ok(Kernel {
            label: label.to_string(),
            pipeline,
            bindings: bindings.to_vec(),
        })
    }

    /// A bind group of `kernel` with `buffers` bound whole, in binding order (a dynamic
    /// uniform binds its first `size` bytes).
    pub fn bind(&self, kernel: &Kernel, buffers: &[&wgpu::Buffer]) -> Result<wgpu::BindGroup> {
        if buffers.len() != kernel.bindings.len() {
            return Err(GpuError::invalid(
                format!("bind group of kernel `{}`", kernel.label),
                format!("needs {} buffers, got {}", kernel.bindings.len(), buffers.len()),
            ));
        }
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .zip(&kernel.bindings)
            .enumerate()
            .map(|(i, (b, kind))| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: match kind {
                    Binding::UniformDynamic { size } => wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: b,
                        offset: 0,
                        size: wgpu::BufferSize::new(*size),
                    }),
                    _ => b.as_entire_binding(),
                },
            })
            .collect();
        let layout = kernel.pipeline.get_bind_group_layout(0);
        Ok(self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(&kernel.label),
            layout: &layout,
            entries: &entries,
        }))
    }

    /// Workgroups for `n` invocations of a [`WORKGROUP`]-wide kernel: `[x, y, 1]` with y > 1
    /// only past the per-dimension limit (the kernel then uses
    /// `id = gid.x + gid.y * num_workgroups.x * WORKGROUP`).
    pub fn groups_1d(&self, label: &str, n: u64) -> Result<[u32; 3]> {
        let groups = n.div_ceil(u64::from(WORKGROUP)).max(1);
        let max = u64::from(self.limits.max_compute_workgroups_per_dimension);
        if groups <= max {
            return Ok([groups as u32, 1, 1]);
        }
        let y = groups.div_ceil(max);
        if y > max {
            return Err(GpuError::DispatchTooLarge {
                kernel: label.to_string(),
                groups,
                limit: max,
            });
        }
        Ok([groups.div_ceil(y) as u32, y as u32, 1])
    }

    /// Checks a dispatch's workgroup counts against the device's limit.
    pub fn check_groups(&self, label: &str, groups: [u32; 3]) -> Result<()> {
        let max = self.limits.max_compute_workgroups_per_dimension;
        if let Some(&g) = groups.iter().find(|&&g| g > max) {
            return Err(GpuError::DispatchTooLarge {
                kernel: label.to_string(),
                groups: g.into(),
                limit: max.into(),
            });
        }
        Ok(())
    }

    /// A command encoder.
    pub fn encoder(&self, label: &str) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) })
    }

    /// Submits `enc` (after checking that the device is healthy).
    pub fn submit(&self, enc: wgpu::CommandEncoder) -> Result<wgpu::SubmissionIndex> {
        let n = self.submits.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        if self.fault_after.is_some_and(|after| n > after) {
            self.set_fault(format!(
                "injected by FLYBY_GPU_FAULT_AFTER_SUBMITS after {} submissions",
                n - 1
            ));
        }
        self.check()?;
        Ok(self.queue.submit([enc.finish()]))
    }

    /// Waits for every submission so far; a lost device or a timeout is an error.
    pub fn wait(&self) -> Result<()> {
        let r = self.device.poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(WAIT_TIMEOUT),
        });
        self.check()?;
        r.map(|_| ()).map_err(|e| GpuError::DeviceLost {
            adapter: self.info.name.clone(),
            message: format!("waiting for the device: {e}"),
        })
    }

    /// Copies `count` values of `T` from byte `offset` of `buf` back to the host (after all
    /// work submitted so far).
    pub fn read<T: Pod>(&self, buf: &wgpu::Buffer, offset: u64, count: usize) -> Result<Vec<T>> {
        Ok(self.read_many(&[(buf, offset, count)])?.pop().unwrap_or_default())
    }
}

impl Gpu {
    /// Several ranges (`buffer`, byte offset, count of `T`) read back with one copy
    /// submission and one wait.
    pub fn read_many<T: Pod>(&self, parts: &[(&wgpu::Buffer, u64, usize)]) -> Result<Vec<Vec<T>>> {
        let sz = std::mem::size_of::<T>() as u64;
        let sizes: Vec<u64> = parts
            .iter()
            .map(|p| (p.2 as u64 * sz).next_multiple_of(4))
            .collect();
        let total: u64 = sizes.iter().sum();
        if total == 0 {
            return Ok(parts.iter().map(|_| Vec::new()).collect());
        }
        let staging = self.buffer(
            "read-back",
            total,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            "read back less at a time",
        )?;
        let mut enc = self.encoder("read-back");
        let mut at = 0;
        for (p, &len) in parts.iter().zip(&sizes) {
            if len > 0 {
                enc.copy_buffer_to_buffer(p.0, p.1, &staging, at, len);
            }
            at += len;
        }
        self.submit(enc)?;
        let done: Arc<Mutex<Option<std::result::Result<(), wgpu::BufferAsyncError>>>> =
            Arc::new(Mutex::new(None));
        let d = done.clone();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            *d.lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
        });
        self.wait()?;
        let status = done.lock().unwrap_or_else(|p| p.into_inner()).take();
        let fail = |message: String| GpuError::ReadBack {
            buffer: "read-back".into(),
            message,
        };
        match status {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(fail(e.to_string())),
            None => return Err(fail("the device never answered the map request".into())),
        }
        let out = {
            let view = staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| fail(e.to_string()))?;
            let mut out = Vec::with_capacity(parts.len());
            let mut at = 0usize;
            for (p, &len) in parts.iter().zip(&sizes) {
                let bytes = p.2 * sz as usize;
                out.push(bytemuck::pod_collect_to_vec::<u8, T>(&view[at..at + bytes]));
                at += len as usize;
            }
            out
        };
        staging.unmap();
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_adapter_below_the_needed_limits_is_refused_naming_the_limit() {
        // WebGL2-class limits: no storage buffers in compute at all.
        let e = check_limits("toy", &wgpu::Limits::downlevel_webgl2_defaults()).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("toy") && msg.contains("max_storage_buffers_per_shader_stage"),
            "{msg}"
        );
        // WebGPU's baseline has 8 storage buffers per stage; the env step binds 10.
        let mut l = wgpu::Limits::default();
        assert!(
            check_limits("baseline", &l)
                .unwrap_err()
                .to_string()
                .contains("is 8")
        );
        l.max_storage_buffers_per_shader_stage = 16;
        check_limits("enough", &l).unwrap();
        l.max_compute_workgroup_storage_size = 8192;
        let msg = check_limits("small", &l).unwrap_err().to_string();
        assert!(
            msg.contains("max_compute_workgroup_storage_size is 8192") && msg.contains("16384"),
            "{msg}"
        );
    }

    #[test]
    fn choices_parse() {
        assert_eq!(AdapterChoice::parse("any"), AdapterChoice::Any);
        assert_eq!(AdapterChoice::parse("Hardware"), AdapterChoice::Hardware);
        assert_eq!(
            AdapterChoice::parse("lavapipe"),
            AdapterChoice::Named("lavapipe".into())
        );
    }
}
