// Reward scaling (flyby_rl::norm::RewardNorm::apply in f32), one workgroup per agent:
// G_e <- gamma G_e + r_e, merge the batch mean / variance of G over the agent's N envs into
// the running ones, write r / sqrt(var + 1e-8) at step rec.slot, reset G where the episode
// ended (flags bit0 or bit1). A copy where the agent does not normalise rewards.
// State per agent: [mean, var, count lo, count hi] (count as in ppo_obs_update).

@group(0) @binding(1) var<storage, read> cfg: array<f32>;
@group(0) @binding(2) var<storage, read> reward: array<f32>;     // [K*N]
@group(0) @binding(3) var<storage, read> flags: array<u32>;      // [K*N]
@group(0) @binding(4) var<storage, read_write> acc: array<f32>;  // [K*N] discounted returns
@group(0) @binding(5) var<storage, read_write> st: array<f32>;   // [K][4]
@group(0) @binding(6) var<storage, read_write> out: array<f32>;  // [T][K*N]

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let a = wid.x;
    let lid = lid3.x;
    if (a >= rec.k) {
        return;
    }
    let n = rec.n;
    let kn = rec.k * n;
    let o = rec.slot * kn + a * n;
    if (cfg[a * CFG + C_NORM_REW] == 0.0) {
        for (var e = lid; e < n; e = e + 256u) {
            out[o + e] = reward[a * n + e];
        }
        return;
    }
    let gamma = cfg[a * CFG + C_GAMMA];
    let nf = f32(n);
    let mean = st[a * 4u];
    let var_ = st[a * 4u + 1u];
    let clo = bitcast<u32>(st[a * 4u + 2u]);
    let chi = bitcast<u32>(st[a * 4u + 3u]);
    let count = count_f32(clo, chi);
    storageBarrier();
    var s = 0.0;
    for (var e = lid; e < n; e = e + 256u) {
        let gv = gamma * acc[a * n + e] + reward[a * n + e];
        acc[a * n + e] = gv;
        s = s + gv;
    }
    let m = wg_sum(s, lid) / nf;
    var s2 = 0.0;
    for (var e = lid; e < n; e = e + 256u) {
        let d = acc[a * n + e] - m;
        s2 = s2 + d * d;
    }
    let v = wg_sum(s2, lid) / nf;
    let tot = count + nf;
    let delta = m - mean;
    let new_var = (var_ * count + v * nf + delta * delta * count * nf / tot) / tot;
    if (lid == 0u) {
        st[a * 4u] = mean + delta * nf / tot;
        st[a * 4u + 1u] = new_var;
        let lo = clo + n;
        st[a * 4u + 2u] = bitcast<f32>(lo);
        st[a * 4u + 3u] = bitcast<f32>(chi + select(0u, 1u, lo < clo));
    }
    let scale = 1.0 / sqrt(new_var + 1e-8);
    for (var e = lid; e < n; e = e + 256u) {
        out[o + e] = reward[a * n + e] * scale;
        if ((flags[a * n + e] & 3u) != 0u) {
            acc[a * n + e] = 0.0;
        }
    }
}
