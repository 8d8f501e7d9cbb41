// GAE per (agent, env), backward over the rollout, exactly as flyby_rl::ppo::gae: a
// terminated step (flags bit0) does not bootstrap, a truncated one (bit1, bit0 clear)
// bootstraps from trunc_val; either way the recursion restarts. Layout [T][K*N].

@group(0) @binding(1) var<storage, read> cfg: array<f32>;
@group(0) @binding(2) var<storage, read> rew: array<f32>;
@group(0) @binding(3) var<storage, read> val: array<f32>;
@group(0) @binding(4) var<storage, read> flags: array<u32>;
@group(0) @binding(5) var<storage, read> trunc_val: array<f32>;
@group(0) @binding(6) var<storage, read> last_val: array<f32>;
@group(0) @binding(7) var<storage, read_write> adv: array<f32>;
@group(0) @binding(8) var<storage, read_write> ret: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let g = flat_id(gid, nw);
    let kn = rec.k * rec.n;
    if (g >= kn) {
        return;
    }
    let a = g / rec.n;
    let gamma = cfg[a * CFG + C_GAMMA];
    let gl = gamma * cfg[a * CFG + C_LAMBDA];
    var next_adv = 0.0;
    var next_v = last_val[g];
    for (var t = rec.t_len; t > 0u; t = t - 1u) {
        let k = (t - 1u) * kn + g;
        let f = flags[k];
        var boot = next_v;
        var cont = 1.0;
        if ((f & 1u) != 0u) {
            boot = 0.0;
            cont = 0.0;
        } else if ((f & 2u) != 0u) {
            boot = trunc_val[k];
            cont = 0.0;
        }
        let v = val[k];
        let delta = rew[k] + gamma * boot - v;
        let av = delta + gl * cont * next_adv;
        adv[k] = av;
        ret[k] = av + v;
        next_adv = av;
        next_v = v;
    }
}
