// Action sampling: a = mean + exp(log_std) z, z ~ N(0, 1) from Philox4x32-10 keyed by the
// agent's noise seed, counter (draw, env, 0, 0) with a per-env draw counter advanced here;
// Box-Muller turns each 4 x u32 block into 4 normals. Writes the env's actions and the
// rollout's act / logp / val at step rec.slot.

@group(0) @binding(1) var<storage, read> head: array<f32>;      // [K*N][ad+1]
@group(0) @binding(2) var<storage, read> params: array<f32>;    // [K][P]
@group(0) @binding(3) var<storage, read> cfg: array<f32>;       // [K][CFG]
@group(0) @binding(4) var<storage, read_write> ctr: array<u32>; // [K*N] draw counters
@group(0) @binding(5) var<storage, read_write> actions: array<f32>; // [K*N][ad]
@group(0) @binding(6) var<storage, read_write> act_r: array<f32>;   // [T][K*N][ad]
@group(0) @binding(7) var<storage, read_write> logp_r: array<f32>;  // [T][K*N]
@group(0) @binding(8) var<storage, read_write> val_r: array<f32>;   // [T][K*N]

fn mulhilo(a: u32, b: u32) -> vec2<u32> {
    let al = a & 0xffffu;
    let ah = a >> 16u;
    let bl = b & 0xffffu;
    let bh = b >> 16u;
    let ll = al * bl;
    let lh = al * bh;
    let hl = ah * bl;
    let hh = ah * bh;
    let mid = (ll >> 16u) + (lh & 0xffffu) + (hl & 0xffffu);
    let hi = hh + (lh >> 16u) + (hl >> 16u) + (mid >> 16u);
    return vec2<u32>(hi, a * b);
}

fn philox(c0: vec4<u32>, k0: vec2<u32>) -> vec4<u32> {
    var c = c0;
    var k = k0;
    for (var i = 0u; i < 10u; i = i + 1u) {
        let p0 = mulhilo(0xD2511F53u, c.x);
        let p1 = mulhilo(0xCD9E8D57u, c.z);
        c = vec4<u32>(p1.x ^ c.y ^ k.x, p1.y, p0.x ^ c.w ^ k.y, p0.y);
        k = k + vec2<u32>(0x9E3779B9u, 0xBB67AE85u);
    }
    return c;
}

fn box_muller(x: u32, y: u32) -> vec2<f32> {
    let u1 = (f32(x >> 8u) + 1.0) * (1.0 / 16777216.0);
    let u2 = f32(y >> 8u) * (1.0 / 16777216.0);
    let r = sqrt(-2.0 * log(u1));
    let th = 6.283185307179586 * u2;
    return vec2<f32>(r * cos(th), r * sin(th));
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let g = flat_id(gid, nw);
    let kn = rec.k * rec.n;
    if (g >= kn) {
        return;
    }
    let a = g / rec.n;
    let e = g % rec.n;
    let ad = rec.ad;
    let ho = ad + 1u;
    let key = vec2<u32>(bitcast<u32>(cfg[a * CFG + C_SEED_LO]), bitcast<u32>(cfg[a * CFG + C_SEED_HI]));
    let pb = a * rec.p + rec.lso;
    var ls_sum = 0.0;
    for (var j = 0u; j < ad; j = j + 1u) {
        ls_sum = ls_sum + params[pb + j];
    }
    let logp_const = ls_sum + f32(ad) * HALF_LN_2PI;
    var c = ctr[g];
    var q = 0.0;
    let slot = rec.slot * kn;
    for (var j0 = 0u; j0 < ad; j0 = j0 + 4u) {
        let r = philox(vec4<u32>(c, e, 0u, 0u), key);
        c = c + 1u;
        let z01 = box_muller(r.x, r.y);
        let z23 = box_muller(r.z, r.w);
        let zs = array<f32, 4>(z01.x, z01.y, z23.x, z23.y);
        for (var jj = 0u; jj < 4u; jj = jj + 1u) {
            let j = j0 + jj;
            if (j < ad) {
                let z = zs[jj];
                let act = head[g * ho + j] + exp(params[pb + j]) * z;
                actions[g * ad + j] = act;
                act_r[(slot + g) * ad + j] = act;
                q = q + z * z;
            }
        }
    }
    ctr[g] = c;
    logp_r[slot + g] = -(0.5 * q) - logp_const;
    val_r[slot + g] = head[g * ho + ad];
}
