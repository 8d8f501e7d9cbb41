// PPO loss on one gathered minibatch, one workgroup per agent (flyby_rl::ppo::
// minibatch_loss_grad / chunk_loss_grad): advantage mean / population std over the
// minibatch's rec.count rows, d_out [K][MB][ad+1] (zero on padded rows), the log_std
// gradient into grad[a][lso..], and the loss stats into stats[rec.seq][a][8]:
// total, pg_loss, v_loss, entropy, approx_kl, clip_frac, 0, 0.

@group(0) @binding(1) var<storage, read> cfg: array<f32>;
@group(0) @binding(2) var<storage, read> head: array<f32>;    // [K][MB][ad+1]
@group(0) @binding(3) var<storage, read> params: array<f32>;  // [K][P]
@group(0) @binding(4) var<storage, read> mb_act: array<f32>;  // [K][MB][ad]
@group(0) @binding(5) var<storage, read> mb_sc: array<f32>;   // [K][MB][4]
@group(0) @binding(6) var<storage, read_write> d_out: array<f32>; // [K][MB][ad+1]
@group(0) @binding(7) var<storage, read_write> grad: array<f32>;  // [K][P]
@group(0) @binding(8) var<storage, read_write> stats: array<f32>; // [U][K][8]

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid3: vec3<u32>) {
    let a = wid.x;
    let lid = lid3.x;
    if (a >= rec.k) {
        return;
    }
    let mb = rec.mb;
    let count = min(rec.count, mb);
    let nf = f32(max(count, 1u));
    let ad = rec.ad;
    let ho = ad + 1u;
    let cb = a * CFG;
    let vf = cfg[cb + C_VF];
    let ent = cfg[cb + C_ENT];
    let clip = cfg[cb + C_CLIP];
    let clip_lo = cfg[cb + C_CLIP_LO];
    let clip_hi = cfg[cb + C_CLIP_HI];
    let rb = a * mb;

    // advantage moments (two passes)
    var s = 0.0;
    for (var i = lid; i < count; i = i + 256u) {
        s = s + mb_sc[(rb + i) * 4u + 1u];
    }
    let am = wg_sum(s, lid) / nf;
    var s2 = 0.0;
    for (var i = lid; i < count; i = i + 256u) {
        let d = mb_sc[(rb + i) * 4u + 1u] - am;
        s2 = s2 + d * d;
    }
    let asd = sqrt(wg_sum(s2, lid) / nf) + 1e-8;

    let pb = a * rec.p + rec.lso;
    var inv_sigma: array<f32, 16>;
    var ls_sum = 0.0;
    var entropy = 0.0;
    for (var j = 0u; j < ad; j = j + 1u) {
        let l = params[pb + j];
        inv_sigma[j] = exp(-l);
        ls_sum = ls_sum + l;
        entropy = entropy + (l + 0.5 + HALF_LN_2PI);
    }
    let const_term = f32(ad) * HALF_LN_2PI;
    let inv_b = 1.0 / f32(max(count, 1u));
    var g_ls: array<f32, 16>;
    var z: array<f32, 16>;
    var pg_sum = 0.0;
    var v_sum = 0.0;
    var kl_sum = 0.0;
    var clip_n = 0.0;
    for (var i = lid; i < mb; i = i + 256u) {
        let r = rb + i;
        if (i >= count) {
            for (var j = 0u; j < ho; j = j + 1u) {
                d_out[r * ho + j] = 0.0;
            }
            continue;
        }
        var q = 0.0;
        for (var j = 0u; j < ad; j = j + 1u) {
            let zj = (mb_act[r * ad + j] - head[r * ho + j]) * inv_sigma[j];
            z[j] = zj;
            q = q + zj * zj;
        }
        let logp = -(0.5 * q) - ls_sum - const_term;
        let log_ratio = logp - mb_sc[r * 4u];
        let ratio = exp(log_ratio);
        let adv = (mb_sc[r * 4u + 1u] - am) / asd;
        let rc = min(max(ratio, clip_lo), clip_hi);
        let s1 = -adv * ratio;
        let sc = -adv * rc;
        var pg = sc;
        var d_ratio = 0.0;
        if (s1 >= sc) {
            pg = s1;
            d_ratio = -adv;
        }
        let g_logp = d_ratio * ratio * inv_b;
        for (var j = 0u; j < ad; j = j + 1u) {
            d_out[r * ho + j] = g_logp * z[j] * inv_sigma[j];
            g_ls[j] = g_ls[j] + g_logp * (z[j] * z[j] - 1.0);
        }
        let dv = head[r * ho + ad] - mb_sc[r * 4u + 2u];
        d_out[r * ho + ad] = vf * 2.0 * dv * inv_b;
        pg_sum = pg_sum + pg;
        v_sum = v_sum + dv * dv;
        kl_sum = kl_sum + (ratio - 1.0 - log_ratio);
        if (abs(ratio - 1.0) > clip) {
            clip_n = clip_n + 1.0;
        }
    }
    for (var j = 0u; j < ad; j = j + 1u) {
        let gj = wg_sum(g_ls[j], lid);
        if (lid == 0u) {
            grad[a * rec.p + rec.lso + j] = gj - ent;
        }
    }
    let pg_loss = wg_sum(pg_sum, lid) / nf;
    let v_loss = wg_sum(v_sum, lid) / nf;
    let kl = wg_sum(kl_sum, lid) / nf;
    let cf = wg_sum(clip_n, lid) / nf;
    if (lid == 0u) {
        let o = (rec.seq * rec.k + a) * 8u;
        stats[o] = pg_loss + vf * v_loss - ent * entropy;
        stats[o + 1u] = pg_loss;
        stats[o + 2u] = v_loss;
        stats[o + 3u] = entropy;
        stats[o + 4u] = kl;
        stats[o + 5u] = cf;
        stats[o + 6u] = 0.0;
        stats[o + 7u] = 0.0;
    }
}
