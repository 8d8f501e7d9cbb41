// Row-batched matmul of the policy network, one agent per workgroup z:
//   MODE 0 (forward):  C[r][c] = act(sum_k A[r][k] W[k][c] + b[c]),  W = params[w_off..] as kd x n
//   MODE 1 (backward): C[r][c] = (sum_k A[r][k] W[c][k]) * (1 - H[r][c]^2),  W as n x kd
// (A = dZ of a layer, W its in x out weight, H the activation feeding it).
// The host prepends BM, BN, BK, TM, TN, MODE and fills the //@ lines (unrolled registers).

const TX: u32 = BN / TN;
const TY: u32 = BM / TM;
// padded strides: the tile loads write along k (no bank conflicts with +1)
const BMP: u32 = BM + 1u;
const BNP: u32 = BN + 1u;
const AST: u32 = BMP;
const BST: u32 = BNP;

struct Cfg {
    rows: u32,
    kd: u32,
    n: u32,
    w_off: u32,
    b_off: u32,
    p_stride: u32,
    act: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> cfg: Cfg;
@group(0) @binding(1) var<storage, read> P: array<f32>;
@group(0) @binding(2) var<storage, read> A: array<f32>;
@group(0) @binding(3) var<storage, read> H: array<f32>;
@group(0) @binding(4) var<storage, read_write> C: array<f32>;

var<workgroup> As: array<f32, BMP * BK>;
var<workgroup> Bs: array<f32, BK * BNP>;

// tanh as the CPU learner computes it (Eigen's rational minimax on [-7.9, 7.9]).
fn tanh_r(x0: f32) -> f32 {
    let x = clamp(x0, -7.905311, 7.905311);
    let x2 = x * x;
    var p = -2.7607685e-16;
    p = p * x2 + 2.000188e-13;
    p = p * x2 + -8.604672e-11;
    p = p * x2 + 5.122297e-8;
    p = p * x2 + 1.4857224e-5;
    p = p * x2 + 6.3726193e-4;
    p = p * x2 + 4.8935246e-3;
    p = p * x;
    var q = 1.1982584e-6;
    q = q * x2 + 1.185347e-4;
    q = q * x2 + 2.2684346e-3;
    q = q * x2 + 4.8935252e-3;
    return p / q;
}

fn store(pbase: u32, cbase: u32, r: u32, c: u32, v: f32) {
    if (r < cfg.rows && c < cfg.n) {
        let i = cbase + r * cfg.n + c;
        if (MODE == 0u) {
            var y = v + P[pbase + cfg.b_off + c];
            if (cfg.act != 0u) {
                y = tanh_r(y);
            }
            C[i] = y;
        } else {
            let h = H[i];
            C[i] = v * (1.0 - h * h);
        }
    }
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let agent = wg.z;
    let rows = cfg.rows;
    let kd = cfg.kd;
    let n = cfg.n;
    let row0 = wg.x * BM;
    let col0 = wg.y * BN;
    let abase = agent * rows * kd;
    let pbase = agent * cfg.p_stride;
    let wbase = pbase + cfg.w_off;
    let cbase = agent * rows * n;
    let tx = li % TX;
    let ty = li / TX;
//@DECL
    for (var k0 = 0u; k0 < kd; k0 += BK) {
        for (var i = li; i < BM * BK; i += 256u) {
            let m = i / BK;
            let k = i % BK;
            let r = row0 + m;
            let kk = k0 + k;
            var v = 0.0;
            if (r < rows && kk < kd) {
                v = A[abase + r * kd + kk];
            }
            As[k * BMP + m] = v;
        }
        for (var i = li; i < BK * BN; i += 256u) {
            var k: u32;
            var c: u32;
            if (MODE == 0u) {
                k = i / BN;
                c = i % BN;
            } else {
                c = i / BK;
                k = i % BK;
            }
            let kk = k0 + k;
            let cc = col0 + c;
            var v = 0.0;
            if (kk < kd && cc < n) {
                if (MODE == 0u) {
                    v = P[wbase + kk * n + cc];
                } else {
                    v = P[wbase + cc * kd + kk];
                }
            }
            Bs[k * BNP + c] = v;
        }
        workgroupBarrier();
        for (var k = 0u; k < BK; k++) {
//@INNER
        }
        workgroupBarrier();
    }
    let r0 = row0 + ty;
    let c0 = col0 + tx;
//@EPI
}
