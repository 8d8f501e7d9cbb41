//! PPO mathematics: GAE, the clipped surrogate with value loss and entropy bonus
//! and its analytic gradient, global-norm clipping and Adam.
//!
//! Loss (minimised), over a minibatch of B samples:
//! `L = mean_i max(-A_i r_i, -A_i clip(r_i, 1-eps, 1+eps)) + c_vf mean_i (V_i - R_i)^2 - c_ent H`,
//! with `r_i = exp(log pi(a_i|s_i) - log pi_old(a_i|s_i))`, `A_i` the advantage normalised
//! over the minibatch, `R_i` the GAE return and `H = sum_j (log sigma_j + (1 + ln 2 pi)/2)` the
//! entropy of the diagonal Gaussian (state-independent, so its batch mean is itself).
//! This is the paper's Algorithm 1 (`L_CLIP - c1 L_VF + c2 S`, maximised) with the sign flipped.

use rayon::prelude::*;

use crate::net::{ActorCritic, Workspace};
use crate::real::Real;

/// ln(2 pi) / 2.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// Loss coefficients.
#[derive(Clone, Copy, Debug)]
pub struct LossCoefs {
    pub clip: f64,
    pub vf_coef: f64,
    pub ent_coef: f64,
}

/// Rollout samples, indexable by sample number (row-major per sample).
#[derive(Clone, Copy)]
pub struct Samples<'a, F: Real> {
    pub obs: &'a [F],
    pub act: &'a [F],
    pub logp_old: &'a [F],
    pub adv: &'a [F],
    pub ret: &'a [F],
}

/// Minibatch loss terms (means over the minibatch).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossStats {
    pub total: f64,
    pub pg_loss: f64,
    pub v_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
}

/// One chunk's workspace: activations plus its own gradient buffer.
#[derive(Clone, Debug)]
pub struct Chunk<F: Real> {
    pub ws: Workspace<F>,
    pub grad: Vec<F>,
    sums: [f64; 5],
}

impl<F: Real> Chunk<F> {
    pub fn new(net: &ActorCritic<F>, rows: usize) -> Chunk<F> {
        Chunk {
            ws: Workspace::new(&net.arch, rows),
            grad: vec![F::ZERO; net.arch.num_params()],
            sums: [0.0; 5],
        }
    }
}

/// Gradient chunks per minibatch. Fixed (never derived from the thread count), so
/// the reduction order, and therefore every bit of the result, depends only on the
/// minibatch size; four balances two- and four-core machines.
pub const CHUNKS_PER_MINIBATCH: usize = 4;
/// Smallest chunk (below this the multiply-adds are too few to be worth a task).
pub const MIN_CHUNK_ROWS: usize = 64;

/// Rows per chunk for a minibatch of `rows`.
pub fn chunk_rows(rows: usize) -> usize {
    rows.div_ceil(CHUNKS_PER_MINIBATCH)
        .max(MIN_CHUNK_ROWS)
        .min(rows.max(1))
}

/// Number of chunks a minibatch of `rows` is split into.
pub fn num_chunks(rows: usize) -> usize {
    rows.div_ceil(chunk_rows(rows)).max(1)
}

/// Workspaces for minibatches of up to `rows` rows.
pub fn alloc_chunks<F: Real>(net: &ActorCritic<F>, rows: usize) -> Vec<Chunk<F>> {
    (0..num_chunks(rows))
        .map(|_| Chunk::new(net, chunk_rows(rows)))
        .collect()
}

/// Mean and standard deviation (population, f64, sequential) of the advantages of `idx`.
pub fn adv_moments<F: Real>(adv: &[F], idx: &[usize]) -> (f64, f64) {
    let n = idx.len().max(1) as f64;
    let mean = idx.iter().map(|&i| adv[i].to_f64()).sum::<f64>() / n;
    let var = idx.iter().map(|&i| (adv[i].to_f64() - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[allow(clippy::too_many_arguments)]
fn chunk_loss_grad<F: Real>(
    net: &ActorCritic<F>,
    s: &Samples<'_, F>,
    idx: &[usize],
    total_rows: usize,
    adv_mean: f64,
    adv_std: f64,
    c: LossCoefs,
    ch: &mut Chunk<F>,
) {
    let a = &net.arch;
    let (od, ad, ho) = (a.obs_dim, a.act_dim, a.head_out());
    let rows = idx.len();
    for (r, &i) in idx.iter().enumerate() {
        ch.ws.x[r * od..(r + 1) * od].copy_from_slice(&s.obs[i * od..(i + 1) * od]);
    }
    net.forward(None, rows, &mut ch.ws);
    let log_std = net.log_std();
    let inv_b = F::from_f64(1.0 / total_rows as f64);
    let clip_lo = F::from_f64(1.0 - c.clip);
    let clip_hi = F::from_f64(1.0 + c.clip);
    let am = F::from_f64(adv_mean);
    let as_ = F::from_f64(adv_std + 1e-8);
    let vf = F::from_f64(c.vf_coef);
    let two = F::from_f64(2.0);
    let mut inv_sigma = [F::ZERO; 16];
    let mut ls_sum = F::ZERO;
    for j in 0..ad {
        inv_sigma[j] = (-log_std[j]).exp();
        ls_sum += log_std[j];
    }
    let const_term = F::from_f64(ad as f64 * HALF_LN_2PI);
    let lso = a.log_std_off();
    let mut g_ls = [F::ZERO; 16];
    let (mut pg_sum, mut v_sum, mut kl_sum, mut clip_n) = (0.0, 0.0, 0.0, 0.0);
    let mut z = [F::ZERO; 16];
    for (r, &i) in idx.iter().enumerate() {
        let out = &ch.ws.out[r * ho..(r + 1) * ho];
        let act = &s.act[i * ad..(i + 1) * ad];
        let mut q = F::ZERO;
        for j in 0..ad {
            z[j] = (act[j] - out[j]) * inv_sigma[j];
            q += z[j] * z[j];
        }
        let logp = -(F::from_f64(0.5) * q) - ls_sum - const_term;
        let log_ratio = logp - s.logp_old[i];
        let ratio = log_ratio.exp();
        let adv = (s.adv[i] - am) / as_;
        let rc = if ratio < clip_lo {
            clip_lo
        } else if ratio > clip_hi {
            clip_hi
        } else {
            ratio
        };
        let s1 = -adv * ratio;
        let s2 = -adv * rc;
        let (pg, d_ratio) = if s1 >= s2 { (s1, -adv) } else { (s2, F::ZERO) };
        let g_logp = d_ratio * ratio * inv_b;
        let dout = &mut ch.ws.dout[r * ho..(r + 1) * ho];
        for j in 0..ad {
            dout[j] = g_logp * z[j] * inv_sigma[j];
            g_ls[j] += g_logp * (z[j] * z[j] - F::ONE);
        }
        let dv = out[ad] - s.ret[i];
        dout[ad] = vf * two * dv * inv_b;
        pg_sum += pg.to_f64();
        v_sum += (dv * dv).to_f64();
        kl_sum += (ratio - F::ONE - log_ratio).to_f64();
        if (ratio - F::ONE).to_f64().abs() > c.clip {
            clip_n += 1.0;
        }
    }
    net.backward(None, rows, &mut ch.ws, &mut ch.grad);
    ch.grad[lso..lso + ad].copy_from_slice(&g_ls[..ad]);
    ch.sums = [pg_sum, v_sum, kl_sum, clip_n, 0.0];
}

/// Loss and its exact gradient over the minibatch `idx`, written into `grad`.
/// The minibatch is split into [`num_chunks`] chunks of [`chunk_rows`] rows
/// (processed in parallel), whose gradients are then summed in chunk order.
/// `chunks` must hold at least [`num_chunks`]`(idx.len())` chunks.
pub fn minibatch_loss_grad<F: Real>(
    net: &ActorCritic<F>,
    s: &Samples<'_, F>,
    idx: &[usize],
    c: LossCoefs,
    chunks: &mut [Chunk<F>],
    grad: &mut [F],
) -> LossStats {
    assert!(net.arch.act_dim <= 16, "act_dim above 16 is not supported");
    let n = idx.len();
    let nch = num_chunks(n);
    let cr = chunk_rows(n);
    assert!(chunks.len() >= nch, "need {nch} chunks");
    let (am, asd) = adv_moments(s.adv, idx);
    chunks[..nch].par_iter_mut().enumerate().for_each(|(k, ch)| {
        let lo = k * cr;
        let hi = (lo + cr).min(n);
        chunk_loss_grad(net, s, &idx[lo..hi], n, am, asd, c, ch);
    });
    grad.copy_from_slice(&chunks[0].grad);
    for ch in &chunks[1..nch] {
        for (g, v) in grad.iter_mut().zip(&ch.grad) {
            *g += *v;
        }
    }
    let mut sums = [0.0; 4];
    for ch in &chunks[..nch] {
        for (t, v) in sums.iter_mut().zip(&ch.sums) {
            *t += v;
        }
    }
    let a = &net.arch;
    let lso = a.log_std_off();
    let ent_coef = F::from_f64(c.ent_coef);
    let mut entropy = 0.0;
    for j in 0..a.act_dim {
        grad[lso + j] -= ent_coef;
        entropy += net.params[lso + j].to_f64() + 0.5 + HALF_LN_2PI;
    }
    let nf = n.max(1) as f64;
    let pg_loss = sums[0] / nf;
    let v_loss = sums[1] / nf;
    LossStats {
        total: pg_loss + c.vf_coef * v_loss - c.ent_coef * entropy,
        pg_loss,
        v_loss,
        entropy,
        approx_kl: sums[2] / nf,
        clip_frac: sums[3] / nf,
    }
}

/// Generalised advantage estimation over a rollout of `t_len` steps x `n` envs
/// (index `t * n + e`). `values[t*n+e] = V(s_t)`; `last_values[e] = V(s_T)`;
/// where the episode ended at step t, `terminated` means no bootstrap and
/// `truncated` bootstraps from `trunc_values[t*n+e]` (the value of the final
/// observation); either way the advantage recursion restarts.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    t_len: usize,
    n: usize,
    rewards: &[f32],
    values: &[f32],
    last_values: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    trunc_values: &[f32],
    gamma: f32,
    lambda: f32,
    adv: &mut [f32],
    ret: &mut [f32],
) {
    for e in 0..n {
        let mut next_adv = 0.0f32;
        let mut next_v = last_values[e];
        for t in (0..t_len).rev() {
            let k = t * n + e;
            let (boot, cont) = if terminated[k] {
                (0.0, 0.0)
            } else if truncated[k] {
                (trunc_values[k], 0.0)
            } else {
                (next_v, 1.0)
            };
            let delta = rewards[k] + gamma * boot - values[k];
            let a = delta + gamma * lambda * cont * next_adv;
            adv[k] = a;
            ret[k] = a + values[k];
            next_adv = a;
            next_v = values[k];
        }
    }
}

/// Scale `grad` so its global L2 norm is at most `max_norm`; returns the norm before clipping.
pub fn clip_grad_norm(grad: &mut [f32], max_norm: f64) -> f64 {
    let norm = grad.iter().map(|&g| (g as f64) * (g as f64)).sum::<f64>().sqrt();
    if norm > max_norm {
        let s = (max_norm / (norm + 1e-6)) as f32;
        grad.iter_mut().for_each(|g| *g *= s);
    }
    norm
}

/// Adam (Kingma & Ba) with bias correction; `eps` added outside the square root (PyTorch/optax).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Adam {
    pub fn new(n: usize, eps: f64) -> Adam {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps,
        }
    }

    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f64) {
        self.t += 1;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        // 1 - beta computed in f64: (1 - 0.999f32) is off by 1e-5 relative.
        let (c1, c2) = ((1.0 - self.beta1) as f32, (1.0 - self.beta2) as f32);
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        let step = (lr / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        let eps = self.eps as f32;
        for (((p, g), m), v) in params.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = b1 * *m + c1 * g;
            *v = b2 * *v + c2 * g * g;
            *p -= step * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
        }
    }
}
