// Per-agent global-norm gradient clipping (flyby_rl::ppo::clip_grad_norm): one workgroup per
// agent; strided per-thread sums of squares, then a tree reduction in workgroup memory.

struct Cfg {
    p: u32,
    max_norm: f32,
    _a: u32,
    _b: u32,
}

@group(0) @binding(0) var<uniform> cfg: Cfg;
@group(0) @binding(1) var<storage, read_write> G: array<f32>;
@group(0) @binding(2) var<storage, read_write> Norm: array<f32>;

var<workgroup> red: array<f32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let a = wg.x;
    let base = a * cfg.p;
    var s = 0.0;
    for (var i = li; i < cfg.p; i += 256u) {
        let g = G[base + i];
        s += g * g;
    }
    red[li] = s;
    workgroupBarrier();
    for (var w = 128u; w > 0u; w = w >> 1u) {
        if (li < w) {
            red[li] = red[li] + red[li + w];
        }
        workgroupBarrier();
    }
    let norm = sqrt(red[0]);
    if (li == 0u) {
        Norm[a] = norm;
    }
    if (norm > cfg.max_norm) {
        let sc = cfg.max_norm / (norm + 1e-6);
        for (var i = li; i < cfg.p; i += 256u) {
            G[base + i] = G[base + i] * sc;
        }
    }
}
