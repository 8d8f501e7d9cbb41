//! The actor-critic of `flyby_rl::net` on the GPU, for a cohort of K agents at once.
//!
//! Every agent has its own flat parameter vector (exactly [`Arch`]'s layout), so a params,
//! grad, Adam m or v buffer is `[K][P]`. Inputs are `[K][rows][obs_dim]`, the head output
//! [`GpuNet::out`] is `[K][rows][act + 1]` (mean actions, then the value).
//!
//! Dispatches: every matmul runs one agent per workgroup z (all K agents in one dispatch).
//! - forward, per layer: `Y = act(X W + b)` tiled over rows (x) and output columns (y);
//! - backward, per layer: `dX = (dZ W^T) * (1 - h^2)`, tiled the same way;
//! - parameter gradients `[X | 1]^T dZ` (weight and bias, contiguous in the layout) tiled over
//!   (in + 1) x out, split over rows into `splits` chunks (z = agent * splits + chunk) into a
//!   partial buffer `[K][splits][log_std_off]`, then one reduce pass writes grad (log_std
//!   entries untouched).
//!
//! Tiles are 256-thread workgroups with workgroup-memory tiles of BM x BK and BK x BN and a
//! TM x TN register block per thread (unrolled by the host when building the shader).

use std::time::Instant;

use flyby_rl::Arch;
use flyby_rl::ppo::Adam;
use wgpu::{BindGroup, Buffer, CommandEncoder, ComputePass};

use crate::context::{Binding, Gpu, Kernel};
use crate::error::{GpuError, Result};

const ROWMM: &str = include_str!("shaders/net_rowmm.wgsl");
const GRADMM: &str = include_str!("shaders/net_gradmm.wgsl");
const REDUCE: &str = include_str!("shaders/net_reduce.wgsl");
const CLIP: &str = include_str!("shaders/net_clip.wgsl");
const ADAM: &str = include_str!("shaders/net_adam.wgsl");

/// Length of the Adam bias-correction table (past it both corrections are 1 in f32).
const ADAM_TABLE: usize = 32768;
/// Workgroups the gradient matmuls aim for (split-K chooses the chunk count from it).
const TARGET_GROUPS: usize = 2048;
/// Fewest rows one split-K chunk covers.
const MIN_CHUNK: usize = 256;
const MAX_SPLITS: usize = 64;

const HINT: &str = "use fewer agents or fewer rows per agent (a smaller minibatch or fewer environments)";

/// A workgroup tile: BM x BN outputs, BK deep, TM x TN per thread (BM/TM * BN/TN = 256).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Tile {
    bm: u32,
    bn: u32,
    tm: u32,
    tn: u32,
    bk: u32,
}

const TILES: [Tile; 4] = [
    Tile {
        bm: 64,
        bn: 64,
        tm: 4,
        tn: 4,
        bk: 16,
    },
    Tile {
        bm: 128,
        bn: 32,
        tm: 4,
        tn: 4,
        bk: 16,
    },
    Tile {
        bm: 32,
        bn: 128,
        tm: 4,
        tn: 4,
        bk: 16,
    },
    Tile {
        bm: 256,
        bn: 8,
        tm: 4,
        tn: 2,
        bk: 8,
    },
];

/// The tile with the least padding for an `m x n` output (the first such on ties).
fn pick_tile(m: usize, n: usize) -> Tile {
    let pad =
        |t: &Tile| m.div_ceil(t.bm as usize) * t.bm as usize * (n.div_ceil(t.bn as usize) * t.bn as usize);
    let mut best = TILES[0];
    for t in &TILES[1..] {
        if pad(t) < pad(&best) {
            best = *t;
        }
    }
    best
}

/// `base` with the tile constants prepended and the register block unrolled.
fn tiled_source(base: &str, t: Tile, mode: u32, store_prefix: &str) -> String {
    let mut decl = String::new();
    let mut inner = String::new();
    let mut epi = String::new();
    for i in 0..t.tm {
        for j in 0..t.tn {
            decl += &format!("    var c{i}_{j}: f32 = 0.0;\n");
        }
    }
    for i in 0..t.tm {
        inner += &format!(
            "            let a{i} = As[k * AST + ty + {}u];\n",
            i * (t.bm / t.tm)
        );
    }
    for j in 0..t.tn {
        inner += &format!(
            "            let b{j} = Bs[k * BST + tx + {}u];\n",
            j * (t.bn / t.tn)
        );
    }
    for i in 0..t.tm {
        for j in 0..t.tn {
            inner += &format!("            c{i}_{j} = fma(a{i}, b{j}, c{i}_{j});\n");
        }
    }
    for i in 0..t.tm {
        for j in 0..t.tn {
            epi += &format!(
                "    {store_prefix}r0 + {}u, c0 + {}u, c{i}_{j});\n",
                i * (t.bm / t.tm),
                j * (t.bn / t.tn)
            );
        }
    }
    let header = format!(
        "const BM: u32 = {}u;\nconst BN: u32 = {}u;\nconst BK: u32 = {}u;\nconst TM: u32 = {}u;\nconst TN: u32 = {}u;\nconst MODE: u32 = {mode}u;\n",
        t.bm, t.bn, t.bk, t.tm, t.tn
    );
    header
        + &base
            .replace("//@DECL", &decl)
            .replace("//@INNER", &inner)
            .replace("//@EPI", &epi)
}

/// What a dispatch binds after its uniform.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Src {
    Params,
    Input,
    H(usize),
    Out,
    DOut,
    Da,
    Db,
    Partial,
    Grad,
    Dummy,
}

struct Step {
    kernel: usize,
    uniform: Buffer,
    srcs: Vec<Src>,
    groups: [u32; 3],
}

/// Bind groups of one (params, input[, d_out, grad]) combination for a [`GpuNet`].
pub struct NetBinding {
    fwd: Vec<BindGroup>,
    bwd: Option<Vec<BindGroup>>,
}

/// Bind group of [`GpuNet::encode_clip_grad`] for one (grad, norm_out, max_norm).
pub struct ClipBinding {
    bg: BindGroup,
    _uniform: Buffer,
}

/// The actor-critic of K agents with `rows` rows each, on the GPU.
pub struct GpuNet {
    arch: Arch,
    agents: usize,
    rows: usize,
    splits: usize,
    kernels: Vec<Kernel>,
    fwd: Vec<Step>,
    bwd: Vec<Step>,
    clip: Kernel,
    h: Vec<Buffer>,
    out: Buffer,
    da: Buffer,
    db: Buffer,
    partial: Buffer,
    dummy: Buffer,
}

fn u32_of(label: &str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| GpuError::invalid(label.to_string(), format!("{v} does not fit in 32 bits")))
}

fn bytes_f32(n: usize) -> u64 {
    (n as u64) * 4
}

impl GpuNet {
    /// Builds the kernels and buffers for `agents` agents of `arch`, `rows` rows each.
    pub fn new(gpu: &Gpu, arch: Arch, agents: usize, rows: usize) -> Result<GpuNet> {
        if arch.layers == 0 || arch.hidden == 0 || arch.obs_dim == 0 || arch.act_dim == 0 {
            return Err(GpuError::invalid(
                "GpuNet",
                format!("degenerate network {arch:?}"),
            ));
        }
        if agents == 0 || rows == 0 {
            return Err(GpuError::invalid(
                "GpuNet",
                "needs at least one agent and one row",
            ));
        }
        let (l_n, hd, ho) = (arch.layers, arch.hidden, arch.head_out());
        let p = arch.num_params();
        let pn = arch.log_std_off();
        // every index a kernel computes must fit in u32
        u32_of("GpuNet parameters", agents * p)?;
        u32_of("GpuNet activations", agents * rows * hd.max(arch.obs_dim))?;
        u32_of("GpuNet agents", agents)?;

        let mut kernels: Vec<Kernel> = Vec::new();
        let mut keys: Vec<(u8, u32, Tile)> = Vec::new();
        let mut kernel_for = |gpu: &Gpu, family: u8, mode: u32, t: Tile| -> Result<usize> {
            if let Some(i) = keys.iter().position(|k| *k == (family, mode, t)) {
                return Ok(i);
            }
            let label = format!(
                "net.{}{}.{}x{}",
                if family == 0 { "rowmm" } else { "gradmm" },
                if family == 0 {
                    if mode == 0 { ".fwd" } else { ".bwd" }
                } else {
                    ""
                },
                t.bm,
                t.bn
            );
            let k = if family == 0 {
                let src = tiled_source(ROWMM, t, mode, "store(pbase, cbase, ");
                gpu.kernel(
                    &label,
                    &src,
                    "main",
                    &[
                        Binding::Uniform,
                        Binding::Read,
                        Binding::Read,
                        Binding::Read,
                        Binding::ReadWrite,
                    ],
                )?
            } else {
                let src = tiled_source(GRADMM, t, 0, "store(obase, ");
                gpu.kernel(
                    &label,
                    &src,
                    "main",
                    &[Binding::Uniform, Binding::Read, Binding::Read, Binding::ReadWrite],
                )?
            };
            kernels.push(k);
            keys.push((family, mode, t));
            Ok(kernels.len() - 1)
        };

        let max_groups = gpu.limits().max_compute_workgroups_per_dimension as usize;
        let groups = |label: &str, x: usize, y: usize, z: usize| -> Result<[u32; 3]> {
            let g = [x as u64, y as u64, z as u64];
            if let Some(&bad) = g.iter().find(|&&v| v > max_groups as u64) {
                return Err(GpuError::DispatchTooLarge {
                    kernel: label.to_string(),
                    groups: bad,
                    limit: max_groups as u64,
                });
            }
            Ok([x as u32, y as u32, z as u32])
        };
        let rowmm_cfg = |kd: usize, n: usize, w_off: usize, b_off: usize, act: bool| -> [u32; 8] {
            [
                rows as u32,
                kd as u32,
                n as u32,
                w_off as u32,
                b_off as u32,
                p as u32,
                act as u32,
                0,
            ]
        };

        // forward
        let mut fwd = Vec::new();
        for l in 0..=l_n {
            let head = l == l_n;
            let (kd, n) = if head { (hd, ho) } else { (arch.layer_in(l), hd) };
            let (w_off, b_off) = if head {
                (arch.head_w_off(), arch.head_b_off())
            } else {
                (arch.w_off(l), arch.b_off(l))
            };
            let t = pick_tile(rows, n);
            let kernel = kernel_for(gpu, 0, 0, t)?;
            let a = if l == 0 { Src::Input } else { Src::H(l - 1) };
            let c = if head { Src::Out } else { Src::H(l) };
            fwd.push(Step {
                kernel,
                uniform: gpu.uniform_init("net.fwd.cfg", &rowmm_cfg(kd, n, w_off, b_off, !head)),
                srcs: vec![Src::Params, a, Src::Dummy, c],
                groups: groups(
                    "net.rowmm.fwd",
                    rows.div_ceil(t.bm as usize),
                    n.div_ceil(t.bn as usize),
                    agents,
                )?,
            });
        }

        // split-K: enough workgroups for the largest gradient matmul, chunks of >= MIN_CHUNK rows
        let tiles = (0..=l_n)
            .map(|l| {
                let (m, n) = if l == l_n {
                    (hd + 1, ho)
                } else {
                    (arch.layer_in(l) + 1, hd)
                };
                let t = pick_tile(m, n);
                m.div_ceil(t.bm as usize) * n.div_ceil(t.bn as usize)
            })
            .max()
            .unwrap_or(1);
        let splits = rows
            .div_ceil(MIN_CHUNK)
            .min(TARGET_GROUPS.div_ceil(agents * tiles))
            .clamp(1, MAX_SPLITS);
        let chunk = rows.div_ceil(splits).next_multiple_of(16);
        let splits = rows.div_ceil(chunk);
        u32_of("GpuNet partial gradients", agents * splits * pn)?;

        // backward
        let mut bwd = Vec::new();
        let grad_step = |kernel_for: &mut dyn FnMut(&Gpu, u8, u32, Tile) -> Result<usize>,
                         m_in: usize,
                         n: usize,
                         off: usize,
                         x: Src,
                         d: Src|
         -> Result<Step> {
            let t = pick_tile(m_in + 1, n);
            let kernel = kernel_for(gpu, 1, 0, t)?;
            let cfg = [
                rows as u32,
                m_in as u32,
                n as u32,
                off as u32,
                pn as u32,
                splits as u32,
                chunk as u32,
                0,
            ];
            Ok(Step {
                kernel,
                uniform: gpu.uniform_init("net.grad.cfg", &cfg),
                srcs: vec![x, d, Src::Partial],
                groups: groups(
                    "net.gradmm",
                    (m_in + 1).div_ceil(t.bm as usize),
                    n.div_ceil(t.bn as usize),
                    agents * splits,
                )?,
            })
        };
        let dx_step = |kernel_for: &mut dyn FnMut(&Gpu, u8, u32, Tile) -> Result<usize>,
                       kd: usize,
                       n: usize,
                       w_off: usize,
                       a: Src,
                       h: Src,
                       c: Src|
         -> Result<Step> {
            let t = pick_tile(rows, n);
            let kernel = kernel_for(gpu, 0, 1, t)?;
            Ok(Step {
                kernel,
                uniform: gpu.uniform_init("net.bwd.cfg", &rowmm_cfg(kd, n, w_off, 0, true)),
                srcs: vec![Src::Params, a, h, c],
                groups: groups(
                    "net.rowmm.bwd",
                    rows.div_ceil(t.bm as usize),
                    n.div_ceil(t.bn as usize),
                    agents,
                )?,
            })
        };
        let last = Src::H(l_n - 1);
        bwd.push(grad_step(
            &mut kernel_for,
            hd,
            ho,
            arch.head_w_off(),
            last,
            Src::DOut,
        )?);
        bwd.push(dx_step(
            &mut kernel_for,
            ho,
            hd,
            arch.head_w_off(),
            Src::DOut,
            last,
            Src::Da,
        )?);
        let (mut cur, mut other) = (Src::Da, Src::Db);
        for l in (0..l_n).rev() {
            let x = if l == 0 { Src::Input } else { Src::H(l - 1) };
            bwd.push(grad_step(
                &mut kernel_for,
                arch.layer_in(l),
                hd,
                arch.w_off(l),
                x,
                cur,
            )?);
            if l > 0 {
                bwd.push(dx_step(
                    &mut kernel_for,
                    hd,
                    hd,
                    arch.w_off(l),
                    cur,
                    Src::H(l - 1),
                    other,
                )?);
                std::mem::swap(&mut cur, &mut other);
            }
        }
        let reduce = gpu.kernel(
            "net.reduce",
            REDUCE,
            "main",
            &[Binding::Uniform, Binding::Read, Binding::ReadWrite],
        )?;
        kernels.push(reduce);
        bwd.push(Step {
            kernel: kernels.len() - 1,
            uniform: gpu.uniform_init(
                "net.reduce.cfg",
                &[pn as u32, p as u32, splits as u32, agents as u32],
            ),
            srcs: vec![Src::Partial, Src::Grad],
            groups: gpu.groups_1d("net.reduce", (agents * pn) as u64)?,
        });

        let clip = gpu.kernel(
            "net.clip",
            CLIP,
            "main",
            &[Binding::Uniform, Binding::ReadWrite, Binding::ReadWrite],
        )?;

        let act = bytes_f32(agents * rows * hd);
        let h = (0..l_n)
            .map(|l| gpu.storage(&format!("net.h{l}"), act, HINT))
            .collect::<Result<Vec<_>>>()?;
        Ok(GpuNet {
            arch,
            agents,
            rows,
            splits,
            kernels,
            fwd,
            bwd,
            clip,
            h,
            out: gpu.storage("net.out", bytes_f32(agents * rows * ho), HINT)?,
            da: gpu.storage("net.da", act, HINT)?,
            db: gpu.storage("net.db", act, HINT)?,
            partial: gpu.storage("net.partial", bytes_f32(agents * splits * pn), HINT)?,
            dummy: gpu.storage("net.dummy", 16, HINT)?,
        })
    }

    pub fn arch(&self) -> &Arch {
        &self.arch
    }
    pub fn agents(&self) -> usize {
        self.agents
    }
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Parameters per agent.
    pub fn num_params(&self) -> usize {
        self.arch.num_params()
    }
    /// Row chunks the parameter gradients are split into.
    pub fn splits(&self) -> usize {
        self.splits
    }
    /// Head output of the last forward, `[K][rows][act + 1]` (mean actions, then the value).
    pub fn out(&self) -> &Buffer {
        &self.out
    }
    /// Activations of trunk layer `l` of the last forward, `[K][rows][hidden]`.
    pub fn hidden(&self, l: usize) -> &Buffer {
        &self.h[l]
    }

    /// A zeroed `[K][P]` buffer (gradients, parameters).
    pub fn param_buffer(&self, gpu: &Gpu, label: &str) -> Result<Buffer> {
        gpu.storage(label, bytes_f32(self.agents * self.num_params()), HINT)
    }
    /// A zeroed `[K][rows][width]` buffer (inputs: width obs_dim; d_out: width act + 1).
    pub fn row_buffer(&self, gpu: &Gpu, label: &str, width: usize) -> Result<Buffer> {
        gpu.storage(label, bytes_f32(self.agents * self.rows * width), HINT)
    }

    /// Bind groups for forwards from `input` (`[K][rows][obs_dim]`) with `params` (`[K][P]`),
    /// and, with `d_out` (`[K][rows][act + 1]`) and `grad` (`[K][P]`), backwards.
    pub fn bind(
        &self,
        gpu: &Gpu,
        params: &Buffer,
        input: &Buffer,
        d_out: Option<&Buffer>,
        grad: Option<&Buffer>,
    ) -> Result<NetBinding> {
        let (k, r, p) = (self.agents as u64, self.rows as u64, self.num_params() as u64);
        let need = |what: &str, b: &Buffer, n: u64| -> Result<()> {
            if b.size() < n * 4 {
                return Err(GpuError::invalid(
                    format!("GpuNet::bind {what}"),
                    format!("buffer of {} bytes, needs {}", b.size(), n * 4),
                ));
            }
            Ok(())
        };
        need("params", params, k * p)?;
        need("input", input, k * r * self.arch.obs_dim as u64)?;
        let resolve = |s: &Src| -> Option<&Buffer> {
            Some(match *s {
                Src::Params => params,
                Src::Input => input,
                Src::H(l) => &self.h[l],
                Src::Out => &self.out,
                Src::DOut => d_out?,
                Src::Da => &self.da,
                Src::Db => &self.db,
                Src::Partial => &self.partial,
                Src::Grad => grad?,
                Src::Dummy => &self.dummy,
            })
        };
        let groups = |steps: &[Step]| -> Result<Vec<BindGroup>> {
            steps
                .iter()
                .map(|s| {
                    let mut bufs = vec![&s.uniform];
                    for src in &s.srcs {
                        bufs.push(resolve(src).expect("backward buffers present"));
                    }
                    gpu.bind(&self.kernels[s.kernel], &bufs)
                })
                .collect()
        };
        let bwd = match (d_out, grad) {
            (Some(d), Some(g)) => {
                need("d_out", d, k * r * self.arch.head_out() as u64)?;
                need("grad", g, k * p)?;
                if g == params || d == input {
                    return Err(GpuError::invalid(
                        "GpuNet::bind",
                        "grad must differ from params, d_out from input",
                    ));
                }
                Some(groups(&self.bwd)?)
            }
            (None, None) => None,
            _ => return Err(GpuError::invalid("GpuNet::bind", "d_out and grad go together")),
        };
        Ok(NetBinding {
            fwd: groups(&self.fwd)?,
            bwd,
        })
    }

    fn record(&self, pass: &mut ComputePass<'_>, steps: &[Step], bgs: &[BindGroup]) {
        for (s, bg) in steps.iter().zip(bgs) {
            pass.set_pipeline(&self.kernels[s.kernel].pipeline);
            pass.set_bind_group(0, bg, &[]);
            pass.dispatch_workgroups(s.groups[0], s.groups[1], s.groups[2]);
        }
    }

    /// Records a forward into an open compute pass (activations kept for a backward).
    pub fn record_forward(&self, pass: &mut ComputePass<'_>, b: &NetBinding) {
        self.record(pass, &self.fwd, &b.fwd);
    }

    /// Records a backward into an open compute pass: overwrites grad[a][..] for every trunk
    /// and head parameter with the sum over the rows of dL/dparam for dL/d(head out) = d_out,
    /// through the activations of the last forward; log_std entries are left untouched.
    pub fn record_backward(&self, pass: &mut ComputePass<'_>, b: &NetBinding) -> Result<()> {
        let bgs = b.bwd.as_ref().ok_or_else(|| {
            GpuError::invalid("GpuNet::encode_backward", "binding made without d_out and grad")
        })?;
        self.record(pass, &self.bwd, bgs);
        Ok(())
    }

    /// A forward of all agents (its own compute pass).
    pub fn encode_forward(&self, enc: &mut CommandEncoder, b: &NetBinding) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("net.forward"),
            timestamp_writes: None,
        });
        self.record_forward(&mut pass, b);
    }

    /// A backward of all agents (its own compute pass); see [`GpuNet::record_backward`].
    pub fn encode_backward(&self, enc: &mut CommandEncoder, b: &NetBinding) -> Result<()> {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("net.backward"),
            timestamp_writes: None,
        });
        self.record_backward(&mut pass, b)
    }

    /// Bind group of [`GpuNet::encode_clip_grad`] for `grad` (`[K][P]`) and `norm_out` (f32 `[K]`).
    pub fn bind_clip(
        &self,
        gpu: &Gpu,
        grad: &Buffer,
        norm_out: &Buffer,
        max_norm: f32,
    ) -> Result<ClipBinding> {
        let u = gpu.uniform_init(
            "net.clip.cfg",
            &[self.num_params() as u32, max_norm.to_bits(), 0, 0],
        );
        let bg = gpu.bind(&self.clip, &[&u, grad, norm_out])?;
        Ok(ClipBinding { bg, _uniform: u })
    }

    /// Per-agent global L2 norm of grad written to norm_out (before clipping), then grad scaled
    /// by max_norm / (norm + 1e-6) where norm > max_norm (`flyby_rl::ppo::clip_grad_norm`).
    pub fn encode_clip_grad(&self, enc: &mut CommandEncoder, b: &ClipBinding) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("net.clip"),
            timestamp_writes: None,
        });
        self.record_clip_grad(&mut pass, b);
    }

    /// [`GpuNet::encode_clip_grad`] into an open compute pass.
    pub fn record_clip_grad(&self, pass: &mut ComputePass<'_>, b: &ClipBinding) {
        pass.set_pipeline(&self.clip.pipeline);
        pass.set_bind_group(0, &b.bg, &[]);
        pass.dispatch_workgroups(self.agents as u32, 1, 1);
    }
}

/// One `[K][P]` buffer holding each agent's parameter vector (all of `arch`'s length).
pub fn upload_params(gpu: &Gpu, arch: &Arch, agents: &[&[f32]]) -> Result<Buffer> {
    let p = arch.num_params();
    let mut all = Vec::with_capacity(p * agents.len());
    for (a, v) in agents.iter().enumerate() {
        if v.len() != p {
            return Err(GpuError::invalid(
                "upload_params",
                format!("agent {a} has {} parameters, the network {p}", v.len()),
            ));
        }
        all.extend_from_slice(v);
    }
    gpu.storage_init("net.params", &all, HINT)
}

/// Agent `agent`'s parameter (or gradient, Adam moment) vector of a `[K][P]` buffer.
pub fn read_params(gpu: &Gpu, arch: &Arch, buf: &Buffer, agent: usize) -> Result<Vec<f32>> {
    let p = arch.num_params();
    gpu.read::<f32>(buf, bytes_f32(agent * p), p)
}

/// Adam for K agents on the GPU (`flyby_rl::ppo::Adam`: beta1 0.9, beta2 0.999, eps outside
/// the square root, bias corrections), with a per-agent step counter and learning rate.
pub struct GpuAdam {
    agents: usize,
    p: usize,
    eps: f64,
    m: Buffer,
    v: Buffer,
    t: Buffer,
    lr: Buffer,
    table: Buffer,
    uniform: Buffer,
    tick: Kernel,
    step: Kernel,
    groups: [u32; 3],
}

/// Bind groups of [`GpuAdam::encode_step`] for one (params, grad) pair.
pub struct AdamBinding {
    tick: BindGroup,
    step: BindGroup,
}

impl GpuAdam {
    /// Zero moments and steps, learning rates 0 (set them with [`GpuAdam::set_lr`]).
    pub fn new(gpu: &Gpu, agents: usize, num_params: usize, eps: f64) -> Result<GpuAdam> {
        if agents == 0 || num_params == 0 {
            return Err(GpuError::invalid(
                "GpuAdam",
                "needs at least one agent and one parameter",
            ));
        }
        u32_of("GpuAdam parameters", agents * num_params)?;
        let (beta1, beta2) = (0.9f64, 0.999f64);
        let mut tab = vec![0f32; 2 * ADAM_TABLE];
        for t in 1..ADAM_TABLE {
            let bc1 = 1.0 - beta1.powi(t as i32);
            let bc2 = 1.0 - beta2.powi(t as i32);
            tab[2 * t] = (1.0 / bc1) as f32;
            tab[2 * t + 1] = (1.0 / bc2.sqrt()) as f32;
        }
        let cfg: [u32; 12] = [
            num_params as u32,
            agents as u32,
            ADAM_TABLE as u32,
            0,
            (beta1 as f32).to_bits(),
            (beta2 as f32).to_bits(),
            ((1.0 - beta1) as f32).to_bits(),
            ((1.0 - beta2) as f32).to_bits(),
            (eps as f32).to_bits(),
            0,
            0,
            0,
        ];
        let bindings = [
            Binding::Uniform,
            Binding::ReadWrite,
            Binding::Read,
            Binding::ReadWrite,
            Binding::ReadWrite,
            Binding::ReadWrite,
            Binding::Read,
            Binding::Read,
        ];
        let size = bytes_f32(agents * num_params);
        Ok(GpuAdam {
            agents,
            p: num_params,
            eps,
            m: gpu.storage("adam.m", size, HINT)?,
            v: gpu.storage("adam.v", size, HINT)?,
            t: gpu.storage("adam.t", 4 * agents as u64, HINT)?,
            lr: gpu.storage("adam.lr", 4 * agents as u64, HINT)?,
            table: gpu.storage_init("adam.table", &tab, HINT)?,
            uniform: gpu.uniform_init("adam.cfg", &cfg),
            tick: gpu.kernel("adam.tick", ADAM, "tick", &bindings)?,
            step: gpu.kernel("adam.step", ADAM, "step", &bindings)?,
            groups: gpu.groups_1d("adam.step", (agents * num_params) as u64)?,
        })
    }

    /// First moments `[K][P]`.
    pub fn m(&self) -> &Buffer {
        &self.m
    }
    /// Second moments `[K][P]`.
    pub fn v(&self) -> &Buffer {
        &self.v
    }
    /// Step counters, u32 `[K]`.
    pub fn t(&self) -> &Buffer {
        &self.t
    }

    /// Per-agent learning rates (land before the next submission runs).
    pub fn set_lr(&self, gpu: &Gpu, lr: &[f32]) -> Result<()> {
        if lr.len() != self.agents {
            return Err(GpuError::invalid(
                "GpuAdam::set_lr",
                format!("{} rates for {} agents", lr.len(), self.agents),
            ));
        }
        gpu.write(&self.lr, 0, lr);
        Ok(())
    }

    /// Bind groups for steps of `params` with `grad` (both `[K][P]`).
    pub fn bind(&self, gpu: &Gpu, params: &Buffer, grad: &Buffer) -> Result<AdamBinding> {
        let bufs = [
            &self.uniform,
            params,
            grad,
            &self.m,
            &self.v,
            &self.t,
            &self.lr,
            &self.table,
        ];
        Ok(AdamBinding {
            tick: gpu.bind(&self.tick, &bufs)?,
            step: gpu.bind(&self.step, &bufs)?,
        })
    }

    /// One Adam step of every agent (its own compute pass).
    pub fn encode_step(&self, enc: &mut CommandEncoder, b: &AdamBinding) {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("adam.step"),
            timestamp_writes: None,
        });
        self.record_step(&mut pass, b);
    }

    /// [`GpuAdam::encode_step`] into an open compute pass.
    pub fn record_step(&self, pass: &mut ComputePass<'_>, b: &AdamBinding) {
        pass.set_pipeline(&self.tick.pipeline);
        pass.set_bind_group(0, &b.tick, &[]);
        pass.dispatch_workgroups((self.agents as u32).div_ceil(crate::context::WORKGROUP), 1, 1);
        pass.set_pipeline(&self.step.pipeline);
        pass.set_bind_group(0, &b.step, &[]);
        pass.dispatch_workgroups(self.groups[0], self.groups[1], self.groups[2]);
    }

    /// Agent `agent`'s state as a CPU optimiser (m, v, t; eps as built).
    pub fn read_state(&self, gpu: &Gpu, agent: usize) -> Result<Adam> {
        let off = bytes_f32(agent * self.p);
        let mut a = Adam::new(self.p, self.eps);
        a.m = gpu.read::<f32>(&self.m, off, self.p)?;
        a.v = gpu.read::<f32>(&self.v, off, self.p)?;
        a.t = u64::from(gpu.read::<u32>(&self.t, 4 * agent as u64, 1)?[0]);
        Ok(a)
    }

    /// Sets agent `agent`'s m, v and t (lands before the next submission runs).
    pub fn write_state(&self, gpu: &Gpu, agent: usize, s: &Adam) -> Result<()> {
        if s.m.len() != self.p || s.v.len() != self.p || agent >= self.agents {
            return Err(GpuError::invalid(
                "GpuAdam::write_state",
                format!(
                    "agent {agent} of {}, {} / {} moments for {} parameters",
                    self.agents,
                    s.m.len(),
                    s.v.len(),
                    self.p
                ),
            ));
        }
        let t = u32::try_from(s.t)
            .map_err(|_| GpuError::invalid("GpuAdam::write_state", "step count past u32"))?;
        let off = bytes_f32(agent * self.p);
        gpu.write(&self.m, off, &s.m);
        gpu.write(&self.v, off, &s.v);
        gpu.write(&self.t, 4 * agent as u64, &[t]);
        Ok(())
    }
}

/// Forward and forward+backward throughput of `agents` x `rows` rows (random weights and
/// inputs), `iters` passes in one submission after one warm-up: (forward rows/s,
/// forward+backward rows/s), rows counted over all agents.
pub fn bench_forward_backward(
    gpu: &Gpu,
    arch: Arch,
    agents: usize,
    rows: usize,
    iters: usize,
) -> Result<(f64, f64)> {
    use rand::{Rng, SeedableRng};
    let net = GpuNet::new(gpu, arch, agents, rows)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut vals = |n: usize, s: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-s..s)).collect() };
    let p = arch.num_params();
    let params = gpu.storage_init("bench.params", &vals(agents * p, 0.1), HINT)?;
    let input = gpu.storage_init("bench.input", &vals(agents * rows * arch.obs_dim, 1.0), HINT)?;
    let d_out = gpu.storage_init("bench.d_out", &vals(agents * rows * arch.head_out(), 1.0), HINT)?;
    let grad = net.param_buffer(gpu, "bench.grad")?;
    let b = net.bind(gpu, &params, &input, Some(&d_out), Some(&grad))?;
    let run = |iters: usize, backward: bool| -> Result<f64> {
        let mut enc = gpu.encoder("bench");
        for _ in 0..iters {
            net.encode_forward(&mut enc, &b);
            if backward {
                net.encode_backward(&mut enc, &b)?;
            }
        }
        let t0 = Instant::now();
        gpu.submit(enc)?;
        gpu.wait()?;
        Ok(t0.elapsed().as_secs_f64())
    };
    let iters = iters.max(1);
    run(1, true)?;
    let n = (agents * rows * iters) as f64;
    let f = n / run(iters, false)?;
    let fb = n / run(iters, true)?;
    Ok((f, fb))
}
