// Parameter gradients of one layer, split over rows (split-K):
//   partial[agent][s][off + i * n + j] = sum over rows r of chunk s of Xa[r][i] * D[r][j]
// with Xa = [X | 1] (m_in + 1 columns: the last row of the result is the bias gradient, which
// the flat layout stores right after the weight). Workgroup z = agent * splits + s.
// The host prepends BM, BN, BK, TM, TN and fills the //@ lines.

const TX: u32 = BN / TN;
const TY: u32 = BM / TM;
const AST: u32 = BM;
const BST: u32 = BN;

struct Cfg {
    rows: u32,
    m_in: u32,
    n: u32,
    off: u32,
    pn: u32,
    splits: u32,
    chunk: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> cfg: Cfg;
@group(0) @binding(1) var<storage, read> X: array<f32>;
@group(0) @binding(2) var<storage, read> D: array<f32>;
@group(0) @binding(3) var<storage, read_write> Part: array<f32>;

var<workgroup> As: array<f32, BM * BK>;
var<workgroup> Bs: array<f32, BK * BN>;

fn store(obase: u32, i: u32, j: u32, v: f32) {
    if (i <= cfg.m_in && j < cfg.n) {
        Part[obase + i * cfg.n + j] = v;
    }
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let agent = wg.z / cfg.splits;
    let s = wg.z % cfg.splits;
    let rows = cfg.rows;
    let m_in = cfg.m_in;
    let n = cfg.n;
    let row0 = wg.x * BM;
    let col0 = wg.y * BN;
    let xbase = agent * rows * m_in;
    let dbase = agent * rows * n;
    let r_lo = s * cfg.chunk;
    let r_hi = min(rows, r_lo + cfg.chunk);
    let tx = li % TX;
    let ty = li / TX;
//@DECL
    for (var k0 = r_lo; k0 < r_hi; k0 += BK) {
        for (var i = li; i < BM * BK; i += 256u) {
            let k = i / BM;
            let m = i % BM;
            let r = k0 + k;
            let ii = row0 + m;
            var v = 0.0;
            if (r < r_hi) {
                if (ii < m_in) {
                    v = X[xbase + r * m_in + ii];
                } else if (ii == m_in) {
                    v = 1.0;
                }
            }
            As[k * BM + m] = v;
        }
        for (var i = li; i < BK * BN; i += 256u) {
            let k = i / BN;
            let c = i % BN;
            let r = k0 + k;
            let cc = col0 + c;
            var v = 0.0;
            if (r < r_hi && cc < n) {
                v = D[dbase + r * n + cc];
            }
            Bs[k * BN + c] = v;
        }
        workgroupBarrier();
        for (var k = 0u; k < BK; k++) {
//@INNER
        }
        workgroupBarrier();
    }
    let obase = wg.z * cfg.pn + cfg.off;
    let r0 = row0 + ty;
    let c0 = col0 + tx;
//@EPI
}
