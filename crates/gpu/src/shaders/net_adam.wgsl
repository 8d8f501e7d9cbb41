// Adam (flyby_rl::ppo::Adam::step) for K agents: `tick` advances each agent's step counter,
// then `step` updates every parameter. The bias corrections come from a host table indexed by
// the step (the CPU computes them in f64): tab[2t] = 1 / (1 - beta1^t), tab[2t+1] = 1 / sqrt(1 - beta2^t).

struct Cfg {
    p: u32,
    agents: u32,
    tab_len: u32,
    _pad: u32,
    b1: f32,
    b2: f32,
    c1: f32,
    c2: f32,
    eps: f32,
    _p1: f32,
    _p2: f32,
    _p3: f32,
}

@group(0) @binding(0) var<uniform> cfg: Cfg;
@group(0) @binding(1) var<storage, read_write> Par: array<f32>;
@group(0) @binding(2) var<storage, read> G: array<f32>;
@group(0) @binding(3) var<storage, read_write> M: array<f32>;
@group(0) @binding(4) var<storage, read_write> V: array<f32>;
@group(0) @binding(5) var<storage, read_write> T: array<u32>;
@group(0) @binding(6) var<storage, read> Lr: array<f32>;
@group(0) @binding(7) var<storage, read> Tab: array<f32>;

@compute @workgroup_size(256)
fn tick(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x < cfg.agents) {
        T[gid.x] = T[gid.x] + 1u;
    }
}

@compute @workgroup_size(256)
fn step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * 256u;
    if (i >= cfg.agents * cfg.p) {
        return;
    }
    let a = i / cfg.p;
    let t = min(T[a], cfg.tab_len - 1u);
    let st = Lr[a] * Tab[2u * t];
    let isb = Tab[2u * t + 1u];
    let g = G[i];
    let m = cfg.b1 * M[i] + cfg.c1 * g;
    let v = cfg.b2 * V[i] + cfg.c2 * g * g;
    M[i] = m;
    V[i] = v;
    Par[i] = Par[i] - st * m / (sqrt(v) * isb + cfg.eps);
}
