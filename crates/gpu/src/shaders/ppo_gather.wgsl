// Minibatch gather: row i < rec.count of agent a is the rollout sample
// s = perm[epoch][a][lo + i] (logical s = t N + e, physical row t K N + a N + e);
// rows past the count (a shorter last minibatch) are zeros.

@group(0) @binding(1) var<storage, read> perm: array<u32>;   // [E][K][T*N]
@group(0) @binding(2) var<storage, read> obs: array<f32>;    // [T][K*N][od]
@group(0) @binding(3) var<storage, read> act: array<f32>;    // [T][K*N][ad]
@group(0) @binding(4) var<storage, read> logp: array<f32>;   // [T][K*N]
@group(0) @binding(5) var<storage, read> adv: array<f32>;
@group(0) @binding(6) var<storage, read> ret: array<f32>;
@group(0) @binding(7) var<storage, read_write> mb_obs: array<f32>; // [K][MB][od]
@group(0) @binding(8) var<storage, read_write> mb_act: array<f32>; // [K][MB][ad]
@group(0) @binding(9) var<storage, read_write> mb_sc: array<f32>;  // [K][MB][4]: logp_old, adv, ret, valid

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let id = flat_id(gid, nw);
    let mb = rec.mb;
    if (id >= rec.k * mb) {
        return;
    }
    let a = id / mb;
    let i = id % mb;
    let od = rec.od;
    let ad = rec.ad;
    if (i < rec.count) {
        let s = perm[(rec.epoch * rec.k + a) * rec.bsz + rec.lo + i];
        let row = (s / rec.n) * rec.k * rec.n + a * rec.n + s % rec.n;
        for (var j = 0u; j < od; j = j + 1u) {
            mb_obs[id * od + j] = obs[row * od + j];
        }
        for (var j = 0u; j < ad; j = j + 1u) {
            mb_act[id * ad + j] = act[row * ad + j];
        }
        mb_sc[id * 4u] = logp[row];
        mb_sc[id * 4u + 1u] = adv[row];
        mb_sc[id * 4u + 2u] = ret[row];
        mb_sc[id * 4u + 3u] = 1.0;
    } else {
        for (var j = 0u; j < od; j = j + 1u) {
            mb_obs[id * od + j] = 0.0;
        }
        for (var j = 0u; j < ad; j = j + 1u) {
            mb_act[id * ad + j] = 0.0;
        }
        mb_sc[id * 4u] = 0.0;
        mb_sc[id * 4u + 1u] = 0.0;
        mb_sc[id * 4u + 2u] = 0.0;
        mb_sc[id * 4u + 3u] = 0.0;
    }
}
