//! The learner's mathematics against independent references: GAE against the
//! explicit sum of discounted TD errors, the clipped loss against hand-computed
//! values, the analytic gradient against central finite differences (f64), Adam
//! against its closed form.

#![allow(clippy::needless_range_loop, clippy::type_complexity)]

use flyby_rl::ppo::{self, Adam, HALF_LN_2PI, LossCoefs, Samples};
use flyby_rl::{ActorCritic, Arch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A_t = sum_l (gamma lambda)^l delta_{t+l}, summed forwards until the episode or rollout ends.
#[allow(clippy::too_many_arguments)]
fn gae_reference(
    t_len: usize,
    n: usize,
    r: &[f32],
    v: &[f32],
    last: &[f32],
    term: &[bool],
    trunc: &[bool],
    tv: &[f32],
    g: f64,
    l: f64,
) -> Vec<f64> {
    let mut adv = vec![0.0; t_len * n];
    for e in 0..n {
        for t in 0..t_len {
            let mut sum = 0.0;
            let mut w = 1.0;
            for s in t..t_len {
                let k = s * n + e;
                let next_v = if term[k] {
                    0.0
                } else if trunc[k] {
                    tv[k] as f64
                } else if s + 1 < t_len {
                    v[(s + 1) * n + e] as f64
                } else {
                    last[e] as f64
                };
                sum += w * (r[k] as f64 + g * next_v - v[k] as f64);
                if term[k] || trunc[k] {
                    break;
                }
                w *= g * l;
            }
            adv[t * n + e] = sum;
        }
    }
    adv
}

#[test]
fn gae_matches_explicit_sum() {
    let (t_len, n) = (37, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let r: Vec<f32> = (0..t_len * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let v: Vec<f32> = (0..t_len * n).map(|_| rng.random_range(-3.0..3.0)).collect();
    let tv: Vec<f32> = (0..t_len * n).map(|_| rng.random_range(-3.0..3.0)).collect();
    let last: Vec<f32> = (0..n).map(|_| rng.random_range(-3.0..3.0)).collect();
    let term: Vec<bool> = (0..t_len * n).map(|_| rng.random_bool(0.05)).collect();
    let trunc: Vec<bool> = (0..t_len * n)
        .enumerate()
        .map(|(k, _)| !term[k] && rng.random_bool(0.05))
        .collect();
    let (mut adv, mut ret) = (vec![0.0; t_len * n], vec![0.0; t_len * n]);
    ppo::gae(
        t_len, n, &r, &v, &last, &term, &trunc, &tv, 0.99, 0.95, &mut adv, &mut ret,
    );
    let want = gae_reference(t_len, n, &r, &v, &last, &term, &trunc, &tv, 0.99, 0.95);
    for k in 0..t_len * n {
        assert!(
            (adv[k] as f64 - want[k]).abs() < 1e-4,
            "k={k}: {} vs {}",
            adv[k],
            want[k]
        );
        assert!((ret[k] - (adv[k] + v[k])).abs() < 1e-6);
    }
    // lambda = 1, no dones, one env: advantage = discounted return + gamma^T V_T - V_t
    let (t_len, g) = (6, 0.9f64);
    let r = [1.0f32, 2.0, 0.5, -1.0, 0.0, 3.0];
    let v = [0.3f32, -0.2, 0.1, 0.7, 0.4, -0.5];
    let f = [false; 6];
    let (mut adv, mut ret) = (vec![0.0; 6], vec![0.0; 6]);
    ppo::gae(
        t_len,
        1,
        &r,
        &v,
        &[2.0],
        &f,
        &f,
        &[0.0; 6],
        g as f32,
        1.0,
        &mut adv,
        &mut ret,
    );
    for t in 0..t_len {
        let mut mc = 0.0;
        for (i, ri) in r.iter().enumerate().skip(t) {
            mc += g.powi((i - t) as i32) * *ri as f64;
        }
        mc += g.powi((t_len - t) as i32) * 2.0;
        assert!((ret[t] as f64 - mc).abs() < 1e-5, "t={t}: {} vs {mc}", ret[t]);
    }
}

/// A network whose outputs are its head bias (all weights zero).
fn constant_net(mu: &[f64], v: f64, log_std: &[f64]) -> ActorCritic<f64> {
    let arch = Arch {
        obs_dim: 2,
        act_dim: mu.len(),
        hidden: 3,
        layers: 2,
    };
    let mut net = ActorCritic {
        arch,
        params: vec![0.0; arch.num_params()],
    };
    let hb = arch.head_b_off();
    net.params[hb..hb + mu.len()].copy_from_slice(mu);
    net.params[hb + mu.len()] = v;
    let ls = arch.log_std_off();
    net.params[ls..ls + log_std.len()].copy_from_slice(log_std);
    net
}

#[test]
fn clipped_loss_matches_hand_computation() {
    let mu = [0.2, -0.1];
    let ls = [-0.5f64, 0.3];
    let net = constant_net(&mu, 1.5, &ls);
    let act = [0.7, 0.4, -0.3, 0.0, 0.2, -0.1, 1.0, 1.0];
    let logp = |a: &[f64]| -> f64 {
        (0..2)
            .map(|j| -0.5 * ((a[j] - mu[j]) / ls[j].exp()).powi(2) - ls[j] - HALF_LN_2PI)
            .sum()
    };
    // desired ratios 1.5 (A>0: clipped), 0.5 (A<0: clipped), 1.1 (A>0: not), 0.7 (A>0: not clipped, min picks r)
    let ratios = [1.5, 0.5, 1.1, 0.7];
    let adv = [1.0, -2.0, 0.5, 2.0];
    let ret = [2.0, 1.0, 0.0, 1.5];
    let logp_old: Vec<f64> = (0..4)
        .map(|i| logp(&act[2 * i..2 * i + 2]) - f64::ln(ratios[i]))
        .collect();
    let obs = vec![0.0; 8];
    let s = Samples {
        obs: &obs,
        act: &act,
        logp_old: &logp_old,
        adv: &adv,
        ret: &ret,
    };
    let c = LossCoefs {
        clip: 0.2,
        vf_coef: 0.5,
        ent_coef: 0.01,
    };
    let mut chunks = ppo::alloc_chunks(&net, 4);
    let mut grad = vec![0.0; net.arch.num_params()];
    let st = ppo::minibatch_loss_grad(&net, &s, &[0, 1, 2, 3], c, &mut chunks, &mut grad);
    // normalised advantages
    let m = adv.iter().sum::<f64>() / 4.0;
    let sd = (adv.iter().map(|a| (a - m).powi(2)).sum::<f64>() / 4.0).sqrt();
    let an: Vec<f64> = adv.iter().map(|a| (a - m) / (sd + 1e-8)).collect();
    // mean 0.375: normalised advantages have signs [+, -, +, +]
    assert!(an[0] > 0.0 && an[1] < 0.0 && an[2] > 0.0 && an[3] > 0.0);
    let pg: Vec<f64> = (0..4)
        .map(|i| {
            let r = ratios[i];
            let rc = r.clamp(0.8, 1.2);
            (-an[i] * r).max(-an[i] * rc)
        })
        .collect();
    // by hand: sample 0 (A>0, r=1.5) -> -A*1.2; sample 1 (A<0, r=0.5) -> -A*0.8;
    // sample 2 (A>0, r=1.1) -> -A*1.1; sample 3 (A>0, r=0.7) -> -A*0.7
    let hand = [-an[0] * 1.2, -an[1] * 0.8, -an[2] * 1.1, -an[3] * 0.7];
    for i in 0..4 {
        assert!((pg[i] - hand[i]).abs() < 1e-12);
    }
    let pg_mean = hand.iter().sum::<f64>() / 4.0;
    let v_loss = ret.iter().map(|r| (1.5 - r).powi(2)).sum::<f64>() / 4.0;
    let entropy: f64 = ls.iter().map(|l| l + 0.5 + HALF_LN_2PI).sum();
    assert!(
        (st.pg_loss - pg_mean).abs() < 1e-10,
        "{} vs {pg_mean}",
        st.pg_loss
    );
    assert!((st.v_loss - v_loss).abs() < 1e-12);
    assert!((st.entropy - entropy).abs() < 1e-12);
    assert!((st.total - (pg_mean + 0.5 * v_loss - 0.01 * entropy)).abs() < 1e-10);
    assert!((st.clip_frac - 0.75).abs() < 1e-12, "{}", st.clip_frac); // |r-1| > 0.2 for 1.5, 0.5, 0.7
    // Value-head bias gradient: 0.5 * 2 * mean(V - R)
    let vb = net.arch.head_b_off() + 2;
    let want = 0.5 * 2.0 * ret.iter().map(|r| 1.5 - r).sum::<f64>() / 4.0;
    assert!((grad[vb] - want).abs() < 1e-12);
    // Mean-bias gradient: only unclipped samples 2 and 3 contribute: -A r (a - mu)/sigma^2 / B
    for j in 0..2 {
        let sig2 = (2.0 * ls[j]).exp();
        let want: f64 = [2usize, 3]
            .iter()
            .map(|&i| -an[i] * ratios[i] * (act[2 * i + j] - mu[j]) / sig2)
            .sum::<f64>()
            / 4.0;
        let got = grad[net.arch.head_b_off() + j];
        assert!((got - want).abs() < 1e-10, "dmu{j}: {got} vs {want}");
    }
}

fn random_problem(
    rows: usize,
    seed: u64,
) -> (ActorCritic<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let arch = Arch {
        obs_dim: 5,
        act_dim: 3,
        hidden: 8,
        layers: 3,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut net = ActorCritic::<f64>::init(arch, &mut rng, -0.3);
    // make the heads non-trivial (the 0.01 init gain would hide errors)
    for p in net.params[arch.head_w_off()..arch.head_b_off()].iter_mut() {
        *p *= 50.0;
    }
    for p in net.params.iter_mut() {
        *p += rng.random_range(-0.05..0.05);
    }
    let obs: Vec<f64> = (0..rows * 5).map(|_| rng.random_range(-2.0..2.0)).collect();
    let act: Vec<f64> = (0..rows * 3).map(|_| rng.random_range(-1.5..1.5)).collect();
    let adv: Vec<f64> = (0..rows).map(|_| rng.random_range(-2.0..2.0)).collect();
    let ret: Vec<f64> = (0..rows).map(|_| rng.random_range(-2.0..2.0)).collect();
    // log pi_old = log pi + noise, with ratios both inside and well outside [0.8, 1.2]
    let mut ws = flyby_rl::Workspace::new(&arch, rows);
    net.forward(Some(&obs), rows, &mut ws);
    let ls = net.log_std().to_vec();
    let logp_old: Vec<f64> = (0..rows)
        .map(|i| {
            let lp: f64 = (0..3)
                .map(|j| {
                    -0.5 * ((act[i * 3 + j] - ws.out[i * 4 + j]) / ls[j].exp()).powi(2) - ls[j] - HALF_LN_2PI
                })
                .sum();
            let shift = if i % 3 == 0 {
                rng.random_range(0.3..0.6)
            } else {
                rng.random_range(-0.1..0.1)
            };
            lp + if i % 2 == 0 { shift } else { -shift }
        })
        .collect();
    (net, obs, act, logp_old, adv, ret)
}

#[test]
fn gradient_matches_finite_differences_f64() {
    // 700 rows: four chunks of 175, exercising the chunked reduction.
    let rows = 700;
    let (net, obs, act, logp_old, adv, ret) = random_problem(rows, 7);
    let idx: Vec<usize> = (0..rows).rev().collect();
    let s = Samples {
        obs: &obs,
        act: &act,
        logp_old: &logp_old,
        adv: &adv,
        ret: &ret,
    };
    let c = LossCoefs {
        clip: 0.2,
        vf_coef: 0.5,
        ent_coef: 0.01,
    };
    let mut chunks = ppo::alloc_chunks(&net, rows);
    assert_eq!(chunks.len(), 4);
    let mut grad = vec![0.0; net.arch.num_params()];
    let st = ppo::minibatch_loss_grad(&net, &s, &idx, c, &mut chunks, &mut grad);
    assert!(
        st.clip_frac > 0.1 && st.clip_frac < 0.9,
        "problem should mix clipped and unclipped: {}",
        st.clip_frac
    );
    let mut g2 = grad.clone();
    let mut probe = net.clone();
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    for p in 0..net.arch.num_params() {
        let orig = probe.params[p];
        probe.params[p] = orig + h;
        let lp = ppo::minibatch_loss_grad(&probe, &s, &idx, c, &mut chunks, &mut g2).total;
        probe.params[p] = orig - h;
        let lm = ppo::minibatch_loss_grad(&probe, &s, &idx, c, &mut chunks, &mut g2).total;
        probe.params[p] = orig;
        let fd = (lp - lm) / (2.0 * h);
        let err = (fd - grad[p]).abs() / (1e-6 + fd.abs().max(grad[p].abs()));
        worst = worst.max(err.min((fd - grad[p]).abs() * 1e4));
        assert!(
            (fd - grad[p]).abs() < 1e-6 + 1e-5 * fd.abs(),
            "param {p}: analytic {} vs finite difference {fd}",
            grad[p]
        );
    }
    assert!(worst < 1e-2);
}

#[test]
fn f32_gradient_agrees_with_f64() {
    let rows = 300;
    let (net, obs, act, logp_old, adv, ret) = random_problem(rows, 11);
    let idx: Vec<usize> = (0..rows).collect();
    let c = LossCoefs {
        clip: 0.2,
        vf_coef: 0.5,
        ent_coef: 0.01,
    };
    let s64 = Samples {
        obs: &obs,
        act: &act,
        logp_old: &logp_old,
        adv: &adv,
        ret: &ret,
    };
    let mut ch64 = ppo::alloc_chunks(&net, rows);
    let mut g64 = vec![0.0; net.arch.num_params()];
    ppo::minibatch_loss_grad(&net, &s64, &idx, c, &mut ch64, &mut g64);
    let net32: ActorCritic<f32> = net.cast();
    let cvt = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let (o, a, l, ad, r) = (cvt(&obs), cvt(&act), cvt(&logp_old), cvt(&adv), cvt(&ret));
    let s32 = Samples {
        obs: &o,
        act: &a,
        logp_old: &l,
        adv: &ad,
        ret: &r,
    };
    let mut ch32 = ppo::alloc_chunks(&net32, rows);
    let mut g32 = vec![0.0f32; net.arch.num_params()];
    ppo::minibatch_loss_grad(&net32, &s32, &idx, c, &mut ch32, &mut g32);
    let scale = g64.iter().map(|g| g.abs()).fold(0.0, f64::max);
    for (p, (x, y)) in g32.iter().zip(&g64).enumerate() {
        assert!(
            (*x as f64 - y).abs() < 2e-4 * scale,
            "param {p}: f32 {x} vs f64 {y}"
        );
    }
}

#[test]
fn adam_matches_closed_form() {
    let lr = 1e-2;
    let eps = 1e-5;
    let mut adam = Adam::new(3, eps);
    let mut p = vec![1.0f32, -2.0, 0.5];
    let grads = [[0.5f32, -1.0, 0.0], [0.1, 2.0, -0.3], [-0.4, 0.0, 0.2]];
    let mut pr = [1.0f64, -2.0, 0.5];
    let (mut m, mut v) = ([0.0f64; 3], [0.0f64; 3]);
    for (t, g) in grads.iter().enumerate() {
        adam.step(&mut p, g, lr);
        let t = (t + 1) as i32;
        for i in 0..3 {
            m[i] = 0.9 * m[i] + 0.1 * g[i] as f64;
            v[i] = 0.999 * v[i] + 0.001 * (g[i] as f64).powi(2);
            let mh = m[i] / (1.0 - 0.9f64.powi(t));
            let vh = v[i] / (1.0 - 0.999f64.powi(t));
            pr[i] -= lr * mh / (vh.sqrt() + eps);
        }
        for i in 0..3 {
            assert!(
                (p[i] as f64 - pr[i]).abs() < 1e-6,
                "t={t} i={i}: {} vs {}",
                p[i],
                pr[i]
            );
        }
    }
    // First step of Adam moves every coordinate by lr * g / (|g| + eps), i.e. ~lr * sign(g).
    let mut adam = Adam::new(2, eps);
    let mut q = vec![0.0f32, 0.0];
    adam.step(&mut q, &[3.0, -0.02], 0.1);
    assert!((q[0] as f64 + 0.1 * 3.0 / (3.0 + eps)).abs() < 1e-7, "{q:?}");
    assert!((q[1] as f64 - 0.1 * 0.02 / (0.02 + eps)).abs() < 1e-7);
}

#[test]
fn grad_norm_clipping() {
    let mut g = vec![3.0f32, 4.0];
    let n = ppo::clip_grad_norm(&mut g, 0.5);
    assert!((n - 5.0).abs() < 1e-12);
    assert!(((g[0] as f64).hypot(g[1] as f64) - 0.5).abs() < 1e-6);
    assert!((g[0] / g[1] - 0.75).abs() < 1e-6);
    let mut small = vec![0.1f32, 0.2];
    ppo::clip_grad_norm(&mut small, 0.5);
    assert_eq!(small, vec![0.1, 0.2]);
}
