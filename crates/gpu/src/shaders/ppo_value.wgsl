// The value column of head outputs [K*N][ad+1] into out[rec.slot * K*N + g]
// (trunc_val at step t, last_val at slot 0).

@group(0) @binding(1) var<storage, read> head: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let g = flat_id(gid, nw);
    let kn = rec.k * rec.n;
    if (g >= kn) {
        return;
    }
    out[rec.slot * kn + g] = head[g * (rec.ad + 1u) + rec.ad];
}
