// out[slot][g][j] = clip((raw - mean) / sqrt(var + 1e-8)) with the agent's running stats
// (flyby_rl::norm::ObsNorm::normalize); a copy where the agent does not normalise.

@group(0) @binding(1) var<storage, read> cfg: array<f32>;
@group(0) @binding(2) var<storage, read> raw: array<f32>;    // [K*N][od]
@group(0) @binding(3) var<storage, read> stats: array<f32>;  // [K][3 od + 2]
@group(0) @binding(4) var<storage, read_write> out: array<f32>; // [..][K*N][od]

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = flat_id(gid, nw);
    let od = rec.od;
    let kn = rec.k * rec.n;
    if (i >= kn * od) {
        return;
    }
    let g = i / od;
    let j = i % od;
    let a = g / rec.n;
    let x = raw[i];
    var y = x;
    if (cfg[a * CFG + C_NORM_OBS] != 0.0) {
        let sb = a * (3u * od + 2u);
        let s = 1.0 / sqrt(stats[sb + od + j] + 1e-8);
        let c = max(cfg[a * CFG + C_OBS_CLIP], 0.0);
        y = min(max(((x - stats[sb + j]) - stats[sb + 2u * od + j]) * s, -c), c);
    }
    out[rec.slot * kn * od + i] = y;
}
