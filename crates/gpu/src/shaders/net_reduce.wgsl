// Sum of the split-K partial gradients: grad[a][e] = sum_s partial[a][s][e] for e < pn
// (every trunk and head parameter; the log_std entries past pn are left untouched).

struct Cfg {
    pn: u32,
    p_stride: u32,
    splits: u32,
    agents: u32,
}

@group(0) @binding(0) var<uniform> cfg: Cfg;
@group(0) @binding(1) var<storage, read> Part: array<f32>;
@group(0) @binding(2) var<storage, read_write> G: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * 256u;
    if (i >= cfg.agents * cfg.pn) {
        return;
    }
    let a = i / cfg.pn;
    let e = i % cfg.pn;
    var base = a * cfg.splits * cfg.pn + e;
    var s = 0.0;
    for (var k = 0u; k < cfg.splits; k++) {
        s += Part[base];
        base += cfg.pn;
    }
    G[a * cfg.p_stride + e] = s;
}
