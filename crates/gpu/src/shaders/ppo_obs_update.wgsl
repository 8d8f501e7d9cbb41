// Observation statistics (flyby_rl::norm::ObsNorm::update in f32): one workgroup per agent
// merges the batch mean / population variance of its N raw observations into the running
// mean / variance (Chan et al.). Stats per agent: [mean od][var od][mean compensation od]
// [count lo][count hi]
// (the count's words are u32 bit patterns; the count is that integer plus 1e-4).

@group(0) @binding(1) var<storage, read> cfg: array<f32>;
@group(0) @binding(2) var<storage, read> raw: array<f32>;          // [K*N][od]
@group(0) @binding(3) var<storage, read_write> stats: array<f32>;  // [K][3 od + 2]

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let a = wid.x;
    let lid = lid3.x;
    if (a >= rec.k || cfg[a * CFG + C_NORM_OBS] == 0.0) {
        return;
    }
    let n = rec.n;
    let od = rec.od;
    let nf = f32(n);
    let sb = a * (3u * od + 2u);
    let clo = bitcast<u32>(stats[sb + 3u * od]);
    let chi = bitcast<u32>(stats[sb + 3u * od + 1u]);
    let count = count_f32(clo, chi);
    let tot = count + nf;
    let one = cfg[a * CFG + C_ONE];
    for (var j = 0u; j < od; j = j + 1u) {
        // batch mean relative to the running mean (no cancellation when |mean| >> std)
        let hi = stats[sb + j];
        var s = 0.0;
        for (var e = lid; e < n; e = e + 256u) {
            s = s + (raw[(a * n + e) * od + j] - hi);
        }
        let m = wg_sum(s, lid) / nf;
        var s2 = 0.0;
        for (var e = lid; e < n; e = e + 256u) {
            let d = (raw[(a * n + e) * od + j] - hi) - m;
            s2 = s2 + d * d;
        }
        let v = wg_sum(s2, lid) / nf;
        if (lid == 0u) {
            let lo = stats[sb + 2u * od + j];
            let var_ = stats[sb + od + j];
            let delta = m - lo;
            let inc = delta * nf / tot;
            // hi + lo += inc, compensated (TwoSum), so late small increments are not lost
            // (`one` is 1.0 read from memory: it keeps the compiler from simplifying the
            // error terms to zero, as Mesa's optimiser does with plain a + b - a)
            let s = (hi + inc) * one;
            let bb = (s - hi) * one;
            let err = (hi - (s - bb)) + (inc - bb);
            let l2 = lo + err;
            let h2 = (s + l2) * one;
            stats[sb + j] = h2;
            stats[sb + 2u * od + j] = l2 - (h2 - s);
            let m2 = var_ * count + v * nf + delta * delta * count * nf / tot;
            stats[sb + od + j] = m2 / tot;
        }
    }
    if (lid == 0u) {
        let lo = clo + n;
        let carry = select(0u, 1u, lo < clo);
        stats[sb + 3u * od] = bitcast<f32>(lo);
        stats[sb + 3u * od + 1u] = bitcast<f32>(chi + carry);
    }
}
