//! The paper's actor-critic (eqs. 9-13): a shared tanh trunk, a linear mean head,
//! a linear value head and a state-independent learnable log standard deviation.
//!
//! All parameters live in one flat vector (so Adam, gradient clipping and the
//! policy file treat them uniformly). Layer `l` stores its weight as an
//! `in x out` row-major matrix, so a batch of row-major activations `H (B x in)`
//! maps to `H W + b`. The two heads are fused into one `hidden x (act + 1)`
//! matrix: columns `0..act` are the mean, column `act` the value.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::real::Real;

/// Network shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arch {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub hidden: usize,
    pub layers: usize,
}

impl Arch {
    /// The paper's network: 4 x 160 tanh.
    pub fn paper(obs_dim: usize, act_dim: usize) -> Arch {
        Arch {
            obs_dim,
            act_dim,
            hidden: 160,
            layers: 4,
        }
    }
    /// Input width of trunk layer `l`.
    pub fn layer_in(&self, l: usize) -> usize {
        if l == 0 { self.obs_dim } else { self.hidden }
    }
    /// Width of the fused head output (mean and value).
    pub fn head_out(&self) -> usize {
        self.act_dim + 1
    }
    /// Offset of trunk layer `l`'s weight in the flat parameter vector.
    pub fn w_off(&self, l: usize) -> usize {
        let mut off = 0;
        for i in 0..l {
            off += (self.layer_in(i) + 1) * self.hidden;
        }
        off
    }
    /// Offset of trunk layer `l`'s bias.
    pub fn b_off(&self, l: usize) -> usize {
        self.w_off(l) + self.layer_in(l) * self.hidden
    }
    pub fn head_w_off(&self) -> usize {
        self.w_off(self.layers)
    }
    pub fn head_b_off(&self) -> usize {
        self.head_w_off() + self.hidden * self.head_out()
    }
    pub fn log_std_off(&self) -> usize {
        self.head_b_off() + self.head_out()
    }
    pub fn num_params(&self) -> usize {
        self.log_std_off() + self.act_dim
    }
    /// Multiply-adds of one forward pass for one sample.
    pub fn forward_macs(&self) -> usize {
        (0..self.layers)
            .map(|l| self.layer_in(l) * self.hidden)
            .sum::<usize>()
            + self.hidden * self.head_out()
    }
    /// Named tensors `(name, offset, shape)` in the flat vector, in order.
    pub fn tensors(&self) -> Vec<(String, usize, Vec<usize>)> {
        let mut v = Vec::new();
        for l in 0..self.layers {
            v.push((
                format!("trunk.{l}.weight"),
                self.w_off(l),
                vec![self.layer_in(l), self.hidden],
            ));
            v.push((format!("trunk.{l}.bias"), self.b_off(l), vec![self.hidden]));
        }
        v.push((
            "head.weight".into(),
            self.head_w_off(),
            vec![self.hidden, self.head_out()],
        ));
        v.push(("head.bias".into(), self.head_b_off(), vec![self.head_out()]));
        v.push(("log_std".into(), self.log_std_off(), vec![self.act_dim]));
        v
    }
}

/// Fill `w` (`rows x cols`, row-major) with an orthogonal matrix times `gain`:
/// orthonormal columns when `rows >= cols`, orthonormal rows otherwise. Gaussian
/// entries, modified Gram-Schmidt twice (the Haar distribution, as QR with the
/// sign correction gives).
pub(crate) fn orthogonal<R: Rng + ?Sized>(rng: &mut R, rows: usize, cols: usize, gain: f64) -> Vec<f64> {
    let (p, q) = (rows.max(cols), rows.min(cols));
    // q vectors of length p
    let mut vecs: Vec<Vec<f64>> = (0..q)
        .map(|_| (0..p).map(|_| rng.sample::<f64, _>(StandardNormal)).collect())
        .collect();
    for i in 0..q {
        for _pass in 0..2 {
            for j in 0..i {
                let d: f64 = vecs[i].iter().zip(&vecs[j]).map(|(a, b)| a * b).sum();
                let (lo, hi) = vecs.split_at_mut(i);
                for (a, b) in hi[0].iter_mut().zip(&lo[j]) {
                    *a -= d * b;
                }
            }
        }
        let n: f64 = vecs[i].iter().map(|a| a * a).sum::<f64>().sqrt();
        for a in vecs[i].iter_mut() {
            *a /= n;
        }
    }
    let mut w = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            w[r * cols + c] = gain * if rows >= cols { vecs[c][r] } else { vecs[r][c] };
        }
    }
    w
}

/// Actor-critic parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorCritic<F: Real> {
    pub arch: Arch,
    pub params: Vec<F>,
}

/// Preallocated activations and gradients for up to `cap` rows.
#[derive(Clone, Debug)]
pub struct Workspace<F: Real> {
    pub cap: usize,
    /// Gathered input rows, `cap x obs_dim`.
    pub x: Vec<F>,
    /// Trunk activations, `layers` blocks of `cap x hidden`.
    pub h: Vec<F>,
    /// Head outputs, `cap x (act + 1)`.
    pub out: Vec<F>,
    /// Gradient of the loss with respect to the head outputs.
    pub dout: Vec<F>,
    da: Vec<F>,
    db: Vec<F>,
}

impl<F: Real> Workspace<F> {
    pub fn new(arch: &Arch, cap: usize) -> Workspace<F> {
        Workspace {
            cap,
            x: vec![F::ZERO; cap * arch.obs_dim],
            h: vec![F::ZERO; arch.layers * cap * arch.hidden],
            out: vec![F::ZERO; cap * arch.head_out()],
            dout: vec![F::ZERO; cap * arch.head_out()],
            da: vec![F::ZERO; cap * arch.hidden],
            db: vec![F::ZERO; cap * arch.hidden],
        }
    }
}

fn colsum<F: Real>(d: &[F], rows: usize, n: usize, g: &mut [F]) {
    g.iter_mut().for_each(|v| *v = F::ZERO);
    for r in 0..rows {
        for (gj, dj) in g.iter_mut().zip(&d[r * n..(r + 1) * n]) {
            *gj += *dj;
        }
    }
}

impl<F: Real> ActorCritic<F> {
    /// Orthogonal initialisation with gains sqrt(2) (trunk), 0.01 (policy head),
    /// 1.0 (value head); zero biases; `log_std = log_std_init`.
    pub fn init<R: Rng + ?Sized>(arch: Arch, rng: &mut R, log_std_init: f64) -> ActorCritic<F> {
        let mut params = vec![F::ZERO; arch.num_params()];
        for l in 0..arch.layers {
            let w = orthogonal(rng, arch.layer_in(l), arch.hidden, std::f64::consts::SQRT_2);
            let off = arch.w_off(l);
            for (p, v) in params[off..off + w.len()].iter_mut().zip(&w) {
                *p = F::from_f64(*v);
            }
        }
        let ho = arch.head_out();
        let pol = orthogonal(rng, arch.hidden, arch.act_dim, 0.01);
        let val = orthogonal(rng, arch.hidden, 1, 1.0);
        let off = arch.head_w_off();
        for r in 0..arch.hidden {
            for c in 0..arch.act_dim {
                params[off + r * ho + c] = F::from_f64(pol[r * arch.act_dim + c]);
            }
            params[off + r * ho + arch.act_dim] = F::from_f64(val[r]);
        }
        let ls = arch.log_std_off();
        for p in &mut params[ls..ls + arch.act_dim] {
            *p = F::from_f64(log_std_init);
        }
        ActorCritic { arch, params }
    }

    pub fn log_std(&self) -> &[F] {
        let o = self.arch.log_std_off();
        &self.params[o..o + self.arch.act_dim]
    }

    /// Forward `rows` rows of `ws.x` (or of `x` when given) into `ws.h` and `ws.out`.
    pub fn forward(&self, x: Option<&[F]>, rows: usize, ws: &mut Workspace<F>) {
        assert!(
            rows <= ws.cap,
            "forward: {rows} rows exceed workspace capacity {}",
            ws.cap
        );
        let a = &self.arch;
        let hd = a.hidden;
        let cap = ws.cap;
        let Workspace { x: wx, h, out, .. } = ws;
        let x: &[F] = x.unwrap_or(wx);
        for l in 0..a.layers {
            let (prev, cur) = h.split_at_mut(l * cap * hd);
            let input: &[F] = if l == 0 { x } else { &prev[(l - 1) * cap * hd..] };
            let cur = &mut cur[..rows * hd];
            let bias = &self.params[a.b_off(l)..a.b_off(l) + hd];
            for r in 0..rows {
                cur[r * hd..(r + 1) * hd].copy_from_slice(bias);
            }
            let ind = a.layer_in(l);
            let w = &self.params[a.w_off(l)..a.w_off(l) + ind * hd];
            F::gemm(rows, ind, hd, F::ONE, input, ind, 1, w, hd, 1, F::ONE, cur, hd, 1);
            F::tanh_inplace(cur);
        }
        let ho = a.head_out();
        let last = &h[(a.layers - 1) * cap * hd..];
        let out = &mut out[..rows * ho];
        let hb = &self.params[a.head_b_off()..a.head_b_off() + ho];
        for r in 0..rows {
            out[r * ho..(r + 1) * ho].copy_from_slice(hb);
        }
        let hw = &self.params[a.head_w_off()..a.head_w_off() + hd * ho];
        F::gemm(rows, hd, ho, F::ONE, last, hd, 1, hw, ho, 1, F::ONE, out, ho, 1);
    }

    /// Back-propagate `ws.dout` (set by the loss) through the network of the last
    /// [`forward`](Self::forward) call. Writes the gradient of every weight and bias
    /// into `grad` (overwriting); the `log_std` slots are left untouched.
    pub fn backward(&self, x: Option<&[F]>, rows: usize, ws: &mut Workspace<F>, grad: &mut [F]) {
        let a = &self.arch;
        let hd = a.hidden;
        let ho = a.head_out();
        let cap = ws.cap;
        let Workspace {
            x: wx,
            h,
            dout,
            da,
            db,
            ..
        } = ws;
        let x: &[F] = x.unwrap_or(wx);
        let last = &h[(a.layers - 1) * cap * hd..];
        // head
        let (gw_off, gb_off) = (a.head_w_off(), a.head_b_off());
        F::gemm(
            hd,
            rows,
            ho,
            F::ONE,
            last,
            1,
            hd,
            dout,
            ho,
            1,
            F::ZERO,
            &mut grad[gw_off..gb_off],
            ho,
            1,
        );
        colsum(dout, rows, ho, &mut grad[gb_off..gb_off + ho]);
        let hw = &self.params[gw_off..gb_off];
        F::gemm(rows, ho, hd, F::ONE, dout, ho, 1, hw, 1, ho, F::ZERO, da, hd, 1);
        let mut da: &mut Vec<F> = da;
        let mut db: &mut Vec<F> = db;
        for l in (0..a.layers).rev() {
            let hl = &h[l * cap * hd..l * cap * hd + rows * hd];
            for (d, y) in da[..rows * hd].iter_mut().zip(hl) {
                *d *= F::ONE - *y * *y;
            }
            let ind = a.layer_in(l);
            let input: &[F] = if l == 0 { x } else { &h[(l - 1) * cap * hd..] };
            let (wo, bo) = (a.w_off(l), a.b_off(l));
            F::gemm(
                ind,
                rows,
                hd,
                F::ONE,
                input,
                1,
                ind,
                da,
                hd,
                1,
                F::ZERO,
                &mut grad[wo..bo],
                hd,
                1,
            );
            colsum(da, rows, hd, &mut grad[bo..bo + hd]);
            if l > 0 {
                let w = &self.params[wo..bo];
                F::gemm(rows, hd, ind, F::ONE, da, hd, 1, w, 1, hd, F::ZERO, db, ind, 1);
                std::mem::swap(&mut da, &mut db);
            }
        }
    }

    /// Convert to another precision (e.g. f32 -> f64 for checks).
    pub fn cast<G: Real>(&self) -> ActorCritic<G> {
        ActorCritic {
            arch: self.arch,
            params: self.params.iter().map(|p| G::from_f64(p.to_f64())).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn layout_counts_paper_network() {
        let a = Arch::paper(16, 4);
        // 16*160+160 + 3*(160*160+160) + 160*5+5 + 4
        assert_eq!(
            a.num_params(),
            16 * 160 + 160 + 3 * (160 * 160 + 160) + 160 * 5 + 5 + 4
        );
        assert_eq!(a.forward_macs(), 16 * 160 + 3 * 160 * 160 + 160 * 5);
        let t = a.tensors();
        let total: usize = t.iter().map(|(_, _, s)| s.iter().product::<usize>()).sum();
        assert_eq!(total, a.num_params());
        for w in t.windows(2) {
            assert_eq!(w[0].1 + w[0].2.iter().product::<usize>(), w[1].1);
        }
    }

    #[test]
    fn orthogonal_init_is_orthogonal_with_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (rows, cols, gain) in [
            (16, 160, 2f64.sqrt()),
            (160, 160, 2f64.sqrt()),
            (160, 4, 0.01),
            (160, 1, 1.0),
        ] {
            let w = orthogonal(&mut rng, rows, cols, gain);
            // Gram matrix of the smaller dimension must be gain^2 I.
            let (p, q) = (rows.max(cols), rows.min(cols));
            let get = |i: usize, k: usize| {
                if rows >= cols {
                    w[k * cols + i]
                } else {
                    w[i * cols + k]
                }
            };
            for i in 0..q {
                for j in 0..q {
                    let d: f64 = (0..p).map(|k| get(i, k) * get(j, k)).sum();
                    let want = if i == j { gain * gain } else { 0.0 };
                    assert!(
                        (d - want).abs() < 1e-10 * gain * gain.max(1.0) + 1e-12,
                        "{rows}x{cols} G[{i},{j}]={d}"
                    );
                }
            }
        }
    }

    /// Forward against a naive per-sample loop in f64.
    #[test]
    fn forward_matches_naive() {
        let arch = Arch {
            obs_dim: 5,
            act_dim: 3,
            hidden: 7,
            layers: 3,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let net = ActorCritic::<f64>::init(arch, &mut rng, -0.5);
        let rows = 6;
        let x: Vec<f64> = (0..rows * 5)
            .map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.3)
            .collect();
        let mut ws = Workspace::new(&arch, 8);
        net.forward(Some(&x), rows, &mut ws);
        for r in 0..rows {
            let mut h: Vec<f64> = x[r * 5..r * 5 + 5].to_vec();
            for l in 0..arch.layers {
                let ind = arch.layer_in(l);
                let mut nh = vec![0.0; 7];
                for (o, v) in nh.iter_mut().enumerate() {
                    let mut s = net.params[arch.b_off(l) + o];
                    for (i, hi) in h.iter().enumerate().take(ind) {
                        s += hi * net.params[arch.w_off(l) + i * 7 + o];
                    }
                    *v = s.tanh();
                }
                h = nh;
            }
            for o in 0..4 {
                let mut s = net.params[arch.head_b_off() + o];
                for (i, hi) in h.iter().enumerate() {
                    s += hi * net.params[arch.head_w_off() + i * 4 + o];
                }
                assert!((s - ws.out[r * 4 + o]).abs() < 1e-12);
            }
        }
    }
}
