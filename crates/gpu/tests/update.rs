//! One whole PPO update on the GPU (per epoch and minibatch: gather, network forward, loss,
//! network backward, gradient clipping, Adam; all in one submission, as `GpuTrainer` records
//! it) against the CPU trainer's update loop (`flyby_rl::ppo::minibatch_loss_grad`,
//! `clip_grad_norm`, `Adam::step`), from the same parameters, optimiser state, rollout
//! samples and minibatch permutations, for a cohort of two different agents.
//! Runs on whatever adapter the machine has (CI: Mesa lavapipe); no adapter fails the tests.

use flyby_gpu::AdapterChoice;
use flyby_gpu::Gpu;
use flyby_gpu::testing::{
    AgentPpo, GpuAdam, GpuNet, PpoSetup, PpoShape, PpoUpdate, UpdateBuffers, read_params, upload_params,
};
use flyby_rl::ppo::{self, Adam, HALF_LN_2PI, LossCoefs, LossStats, Samples};
use flyby_rl::{ActorCritic, Arch, TrainConfig};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn gpu() -> Gpu {
    Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!("the GPU tests need a Vulkan adapter (CI installs mesa-vulkan-drivers): {e}")
    })
}

/// A standard normal (Box-Muller on the test's own stream).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The shape of one update.
#[derive(Clone, Copy, Debug)]
struct Case {
    envs: usize,
    steps: usize,
    epochs: usize,
    minibatches: usize,
    hidden: usize,
    layers: usize,
    /// Start from a used optimiser (step count, moments) instead of a fresh one.
    warm_adam: bool,
    max_grad_norm: f64,
}

impl Case {
    fn config(&self) -> TrainConfig {
        TrainConfig {
            num_envs: self.envs,
            rollout_steps: self.steps,
            epochs: self.epochs,
            minibatches: self.minibatches,
            hidden: self.hidden,
            layers: self.layers,
            max_grad_norm: self.max_grad_norm,
            ..TrainConfig::default()
        }
    }
}

/// One agent's state before the update and its rollout, logical order (sample s = t N + e).
struct Agent {
    net: ActorCritic<f32>,
    adam: Adam,
    lr: f32,
    ppo: AgentPpo,
    obs: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    /// Every epoch's permutation (the trainer's shuffle of its persistent index vector).
    perms: Vec<Vec<usize>>,
}

/// What an update gives: per agent parameters and optimiser, per update and agent the loss
/// statistics and the gradient norm before clipping.
struct Outcome {
    params: Vec<Vec<f32>>,
    adam: Vec<Adam>,
    stats: Vec<Vec<LossStats>>,
    norms: Vec<Vec<f64>>,
}

/// A realistic state: the seed's initial network with perturbed weights (and a policy head
/// that matters), normalised observations ~ N(0, 1), actions sampled from the network's own
/// Gaussian, logp_old of those actions under it plus noise (ratios spread past the clip),
/// advantages and returns around the values.
fn make_agent(case: &Case, cfg: &TrainConfig, a: usize, seed: u64) -> Agent {
    let od = flyby_sim::OBS_DIM;
    let (mut net, mut shuffle_rng) = flyby_rl::initial_net(cfg, od, &flyby_rl::ACTION_CENTER, seed).unwrap();
    let arch = net.arch;
    let (ad, ho) = (arch.act_dim, arch.head_out());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_DA7A);
    for (name, off, shape) in arch.tensors() {
        let len: usize = shape.iter().product();
        let t = &mut net.params[off..off + len];
        match name.as_str() {
            "head.weight" => {
                for (i, v) in t.iter_mut().enumerate() {
                    if i % ho < ad {
                        *v = *v * 40.0 + (0.02 * normal(&mut rng)) as f32;
                    } else {
                        *v *= (1.0 + 0.2 * normal(&mut rng)) as f32;
                    }
                }
            }
            "log_std" => {
                for v in t.iter_mut() {
                    *v = (-0.6 + 0.3 * a as f64 + 0.15 * normal(&mut rng)) as f32;
                }
            }
            n if n.ends_with(".bias") => {
                for v in t.iter_mut() {
                    *v += (0.05 * normal(&mut rng)) as f32;
                }
            }
            _ => {
                for v in t.iter_mut() {
                    *v *= (1.0 + 0.2 * normal(&mut rng)) as f32;
                }
            }
        }
    }
    let bs = case.envs * case.steps;
    let obs: Vec<f32> = (0..bs * od).map(|_| normal(&mut rng) as f32).collect();
    let mut ws = flyby_rl::Workspace::new(&arch, bs);
    net.forward(Some(&obs), bs, &mut ws);
    let ls: Vec<f64> = net.log_std().iter().map(|&v| f64::from(v)).collect();
    let mut act = vec![0.0f32; bs * ad];
    let mut logp = vec![0.0f32; bs];
    let mut adv = vec![0.0f32; bs];
    let mut ret = vec![0.0f32; bs];
    for s in 0..bs {
        let mut q = 0.0;
        for j in 0..ad {
            let z = normal(&mut rng);
            act[s * ad + j] = (f64::from(ws.out[s * ho + j]) + ls[j].exp() * z) as f32;
            q += z * z;
        }
        let lp = -0.5 * q - ls.iter().sum::<f64>() - ad as f64 * HALF_LN_2PI;
        logp[s] = (lp + 0.15 * normal(&mut rng)) as f32;
        let v = f64::from(ws.out[s * ho + ad]);
        let a_raw = 0.3 + 1.5 * normal(&mut rng);
        adv[s] = a_raw as f32;
        ret[s] = (v + 0.8 * a_raw + 0.3 * normal(&mut rng)) as f32;
    }
    let np = arch.num_params();
    let mut adam = Adam::new(np, cfg.adam_eps);
    if case.warm_adam {
        adam.t = 20 + 7 * a as u64;
        for i in 0..np {
            let g = 1e-2 * normal(&mut rng);
            adam.m[i] = (0.3 * g) as f32;
            adam.v[i] = (g * g * (0.5 + normal(&mut rng).powi(2))) as f32;
        }
    }
    let mut perm: Vec<usize> = (0..bs).collect();
    let perms = (0..case.epochs)
        .map(|_| {
            perm.shuffle(&mut shuffle_rng);
            perm.clone()
        })
        .collect();
    // Agent 1 also has its own loss constants (PpoSetup keeps them per agent).
    let base = AgentPpo::from_config(cfg, seed);
    let ppo = if a == 0 {
        base
    } else {
        AgentPpo {
            clip: 0.25,
            vf_coef: 0.7,
            ent_coef: 0.003,
            ..base
        }
    };
    Agent {
        net,
        adam,
        lr: [8e-4f32, 5.5e-4][a % 2],
        ppo,
        obs,
        act,
        logp,
        adv,
        ret,
        perms,
    }
}

fn make_agents(case: &Case, seeds: &[u64]) -> (TrainConfig, Vec<Agent>) {
    let cfg = case.config();
    cfg.validate("test config").unwrap();
    let agents = seeds
        .iter()
        .enumerate()
        .map(|(a, &s)| make_agent(case, &cfg, a, s))
        .collect();
    (cfg, agents)
}

/// The CPU trainer's update loop (`Trainer::iterate` after GAE) for one agent.
fn run_cpu(case: &Case, cfg: &TrainConfig, ag: &Agent) -> (Vec<f32>, Adam, Vec<LossStats>, Vec<f64>) {
    let mut net = ag.net.clone();
    let mut adam = ag.adam.clone();
    let coefs = LossCoefs {
        clip: ag.ppo.clip,
        vf_coef: ag.ppo.vf_coef,
        ent_coef: ag.ppo.ent_coef,
    };
    let bs = case.envs * case.steps;
    let mbs = case.minibatches;
    let mut grad = vec![0.0f32; net.arch.num_params()];
    let (mut stats, mut norms) = (Vec::new(), Vec::new());
    for perm in &ag.perms {
        for m in 0..mbs {
            let lo = m * (bs / mbs);
            let hi = if m + 1 == mbs { bs } else { lo + bs / mbs };
            let samples = Samples {
                obs: &ag.obs,
                act: &ag.act,
                logp_old: &ag.logp,
                adv: &ag.adv,
                ret: &ag.ret,
            };
            let mut chunks = ppo::alloc_chunks(&net, hi - lo);
            let st = ppo::minibatch_loss_grad(&net, &samples, &perm[lo..hi], coefs, &mut chunks, &mut grad);
            let gn = ppo::clip_grad_norm(&mut grad, cfg.max_grad_norm);
            adam.step(&mut net.params, &grad, f64::from(ag.lr));
            stats.push(st);
            norms.push(gn);
        }
    }
    (net.params, adam, stats, norms)
}

/// The same update on the GPU, built and recorded as `GpuTrainer` does.
fn run_gpu(g: &Gpu, case: &Case, cfg: &TrainConfig, agents: &[Agent]) -> Outcome {
    let arch: Arch = agents[0].net.arch;
    let (k, n, t_len) = (agents.len(), case.envs, case.steps);
    let (od, ad) = (arch.obs_dim, arch.act_dim);
    let shape = PpoShape {
        agents: k,
        envs: n,
        steps: t_len,
        arch,
        epochs: case.epochs,
        minibatches: case.minibatches,
    };
    let (bs, kn) = (shape.batch(), shape.rows());
    let ppo_c: Vec<AgentPpo> = agents.iter().map(|a| a.ppo).collect();
    let setup = PpoSetup::new(g, shape, &ppo_c).unwrap();
    let refs: Vec<&[f32]> = agents.iter().map(|a| a.net.params.as_slice()).collect();
    let params = upload_params(g, &arch, &refs).unwrap();
    let np = arch.num_params();
    let adam = GpuAdam::new(g, k, np, cfg.adam_eps).unwrap();
    for (a, ag) in agents.iter().enumerate() {
        adam.write_state(g, a, &ag.adam).unwrap();
    }
    let lrs: Vec<f32> = agents.iter().map(|a| a.lr).collect();
    adam.set_lr(g, &lrs).unwrap();
    let net = GpuNet::new(g, arch, k, shape.mb_rows()).unwrap();
    let grad = net.param_buffer(g, "grad").unwrap();
    // Rollout buffers, time-major [T][K*N]: logical sample s of agent a is row
    // (s / N) K N + a N + s % N.
    let phys = |w: usize, of: &dyn Fn(&Agent) -> &[f32]| -> wgpu::Buffer {
        let mut v = vec![0.0f32; t_len * kn * w];
        for (a, ag) in agents.iter().enumerate() {
            let x = of(ag);
            for s in 0..bs {
                let row = (s / n) * kn + a * n + s % n;
                v[row * w..(row + 1) * w].copy_from_slice(&x[s * w..(s + 1) * w]);
            }
        }
        g.storage_init("rollout", &v, "").unwrap()
    };
    let obs_r = phys(od, &|a| &a.obs);
    let act = phys(ad, &|a| &a.act);
    let logp = phys(1, &|a| &a.logp);
    let adv = phys(1, &|a| &a.adv);
    let ret = phys(1, &|a| &a.ret);
    let mb_obs = net.row_buffer(g, "minibatch obs", od).unwrap();
    let d_out = net.row_buffer(g, "head gradient", ad + 1).unwrap();
    let norm_out = g.storage("grad norm", (k * 4) as u64, "").unwrap();
    let norms = g
        .storage("grad norms", (shape.updates() * k * 4) as u64, "")
        .unwrap();
    let bind = net.bind(g, &params, &mb_obs, Some(&d_out), Some(&grad)).unwrap();
    let clip = net
        .bind_clip(g, &grad, &norm_out, cfg.max_grad_norm as f32)
        .unwrap();
    let adam_bind = adam.bind(g, &params, &grad).unwrap();
    let update = PpoUpdate::new(
        g,
        &setup,
        UpdateBuffers {
            obs: &obs_r,
            act: &act,
            logp: &logp,
            adv: &adv,
            ret: &ret,
            mb_obs: &mb_obs,
            head: net.out(),
            d_out: &d_out,
            params: &params,
            grad: &grad,
        },
    )
    .unwrap();
    let mut perms = vec![0u32; case.epochs * k * bs];
    for e in 0..case.epochs {
        for (a, ag) in agents.iter().enumerate() {
            let o = (e * k + a) * bs;
            for (d, &s) in perms[o..o + bs].iter_mut().zip(&ag.perms[e]) {
                *d = s as u32;
            }
        }
    }
    update.write_perms(g, &perms).unwrap();
    let k4 = (k * 4) as u64;
    let mut enc = g.encoder("ppo update");
    for e in 0..case.epochs {
        for m in 0..case.minibatches {
            update.encode_gather(&mut enc, &setup, e, m);
            net.encode_forward(&mut enc, &bind);
            update.encode_loss(&mut enc, &setup, e, m);
            net.encode_backward(&mut enc, &bind).unwrap();
            net.encode_clip_grad(&mut enc, &clip);
            let seq = (e * case.minibatches + m) as u64;
            enc.copy_buffer_to_buffer(&norm_out, 0, &norms, seq * k4, k4);
            adam.encode_step(&mut enc, &adam_bind);
        }
    }
    g.submit(enc).unwrap();
    let stats = update.read_stats(g).unwrap();
    let nv: Vec<f32> = g.read(&norms, 0, shape.updates() * k).unwrap();
    g.wait().unwrap();
    Outcome {
        params: (0..k)
            .map(|a| read_params(g, &arch, &params, a).unwrap())
            .collect(),
        adam: (0..k).map(|a| adam.read_state(g, a).unwrap()).collect(),
        stats,
        norms: nv
            .chunks_exact(k)
            .map(|r| r.iter().map(|&x| f64::from(x)).collect())
            .collect(),
    }
}

/// Per tensor of `arch`: max_i |got_i - want_i| / max(|want_i|, rms(want)).
fn tensor_errors(arch: &Arch, got: &[f32], want: &[f32]) -> Vec<(String, f64)> {
    arch.tensors()
        .into_iter()
        .map(|(name, off, shape)| {
            let len: usize = shape.iter().product();
            let (g, w) = (&got[off..off + len], &want[off..off + len]);
            let rms = (w.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / len as f64).sqrt();
            let e = g
                .iter()
                .zip(w)
                .map(|(&x, &y)| (f64::from(x) - f64::from(y)).abs() / f64::from(y).abs().max(rms).max(1e-30))
                .fold(0.0, f64::max);
            (name, e)
        })
        .collect()
}

/// Per tensor: max_i |(got_i - p0_i) - (want_i - p0_i)| / max_i |want_i - p0_i| (the error of
/// the update step relative to its size).
fn step_errors(arch: &Arch, p0: &[f32], got: &[f32], want: &[f32]) -> Vec<(String, f64)> {
    arch.tensors()
        .into_iter()
        .map(|(name, off, shape)| {
            let len: usize = shape.iter().product();
            let r = off..off + len;
            let (mut num, mut den) = (0.0f64, 0.0f64);
            for ((&x, &y), &z) in got[r.clone()].iter().zip(&want[r.clone()]).zip(&p0[r]) {
                let (dx, dy) = (f64::from(x) - f64::from(z), f64::from(y) - f64::from(z));
                num = num.max((dx - dy).abs());
                den = den.max(dy.abs());
            }
            (name, num / den.max(1e-30))
        })
        .collect()
}

/// |got - want| / max(|want|, floor).
fn rel(got: f64, want: f64, floor: f64) -> f64 {
    (got - want).abs() / want.abs().max(floor)
}

fn stat_fields(s: &LossStats) -> [(&'static str, f64); 6] {
    [
        ("total", s.total),
        ("pg_loss", s.pg_loss),
        ("v_loss", s.v_loss),
        ("entropy", s.entropy),
        ("approx_kl", s.approx_kl),
        ("clip_frac", s.clip_frac),
    ]
}

#[derive(Default, Debug)]
struct Worst {
    params: f64,
    step: f64,
    m: f64,
    v: f64,
    stats: f64,
    norms: f64,
    /// Gradients clipped, of all (updates x agents).
    grads_clipped: usize,
    grads: usize,
}

/// Runs `case` on both backends for agents of `seeds` and checks every agent against its own
/// CPU run; returns the largest errors.
fn compare(g: &Gpu, label: &str, case: Case, seeds: &[u64]) -> Worst {
    const TOL: f64 = 1e-4;
    let (cfg, agents) = make_agents(&case, seeds);
    let arch = agents[0].net.arch;
    let t0 = std::time::Instant::now();
    let out = run_gpu(g, &case, &cfg, &agents);
    let gpu_s = t0.elapsed().as_secs_f64();
    let mut w = Worst::default();
    let mut clipped = 0.0;
    for (a, ag) in agents.iter().enumerate() {
        let (params, adam, stats, norms) = run_cpu(&case, &cfg, ag);
        assert_eq!(out.adam[a].t, adam.t, "{label} agent {a}: Adam step count");
        let checks = [
            ("params", tensor_errors(&arch, &out.params[a], &params)),
            ("adam.m", tensor_errors(&arch, &out.adam[a].m, &adam.m)),
            ("adam.v", tensor_errors(&arch, &out.adam[a].v, &adam.v)),
        ];
        for (what, errs) in &checks {
            for (name, e) in errs {
                assert!(
                    *e < TOL,
                    "{label} agent {a}: {what} of {name} differ by {e:.3e} relative"
                );
                let slot = match *what {
                    "params" => &mut w.params,
                    "adam.m" => &mut w.m,
                    _ => &mut w.v,
                };
                *slot = slot.max(*e);
            }
        }
        // The change the update makes, against its own size (a stricter view of the params).
        for (name, e) in step_errors(&arch, &ag.net.params, &out.params[a], &params) {
            assert!(
                e < 1e-3,
                "{label} agent {a}: the update step of {name} differs by {e:.3e} of its size"
            );
            w.step = w.step.max(e);
        }
        assert_eq!(stats.len(), out.stats.len(), "{label}: number of updates");
        for (u, st) in stats.iter().enumerate() {
            let gs = &out.stats[u][a];
            for ((name, x), (_, y)) in stat_fields(gs).into_iter().zip(stat_fields(st)) {
                // pg_loss is a mean of terms of either sign around 0 (normalised advantages):
                // measured against the terms' scale, not its own.
                let floor = if name == "pg_loss" { 1e-2 } else { 1e-3 };
                let r = rel(x, y, floor);
                assert!(
                    r < TOL,
                    "{label} update {u} agent {a}: {name} GPU {x} CPU {y} ({r:.3e})"
                );
                w.stats = w.stats.max(r);
            }
            let r = rel(out.norms[u][a], norms[u], 1e-6);
            assert!(
                r < TOL,
                "{label} update {u} agent {a}: grad norm GPU {} CPU {} ({r:.3e})",
                out.norms[u][a],
                norms[u]
            );
            w.norms = w.norms.max(r);
            clipped += st.clip_frac;
            w.grads_clipped += usize::from(norms[u] > cfg.max_grad_norm);
            w.grads += 1;
        }
        // The agents differ, so a mix-up would show.
        assert_ne!(out.params[a], out.params[1 - a], "{label}: agents must differ");
    }
    let n_upd = (out.stats.len() * agents.len()) as f64;
    eprintln!(
        "{label}: {} x {} net, {} agents x {} samples, {} epochs x {} minibatches (rows {:?}), \
         GPU {gpu_s:.2}s; mean clip_frac {:.3}, {}/{} gradients clipped; max rel err: \
         params {:.2e}, update step {:.2e}, adam m {:.2e}, v {:.2e}, stats {:.2e}, grad norms {:.2e}",
        case.layers,
        case.hidden,
        agents.len(),
        case.envs * case.steps,
        case.epochs,
        case.minibatches,
        (0..case.minibatches)
            .map(|m| {
                let bs = case.envs * case.steps;
                if m + 1 == case.minibatches {
                    bs - m * (bs / case.minibatches)
                } else {
                    bs / case.minibatches
                }
            })
            .collect::<std::collections::BTreeSet<_>>(),
        clipped / n_upd,
        w.grads_clipped,
        w.grads,
        w.params,
        w.step,
        w.m,
        w.v,
        w.stats,
        w.norms
    );
    assert!(clipped > 0.0, "{label}: the data must exercise the ratio clip");
    w
}

#[test]
fn one_ppo_update_matches_the_cpu_trainer() {
    let g = gpu();
    let t0 = std::time::Instant::now();
    // The paper's network and defaults (4 epochs x 4 minibatches of 256), a fresh optimiser
    // (the first update of a run).
    compare(
        &g,
        "paper 4x4",
        Case {
            envs: 64,
            steps: 16,
            epochs: 4,
            minibatches: 4,
            hidden: 160,
            layers: 4,
            warm_adam: false,
            max_grad_norm: 0.5,
        },
        &[11, 12],
    );
    // A batch that does not divide: 851 samples in 7 minibatches of 121 (the last one 125,
    // so the others are padded), a used optimiser, a gradient bound that clips some
    // gradients and not others.
    let w = compare(
        &g,
        "uneven 3x7",
        Case {
            envs: 37,
            steps: 23,
            epochs: 3,
            minibatches: 7,
            hidden: 64,
            layers: 2,
            warm_adam: true,
            max_grad_norm: 1.7,
        },
        &[21, 22],
    );
    assert!(
        w.grads_clipped > 0 && w.grads_clipped < w.grads,
        "some gradients clipped, some not: {} of {}",
        w.grads_clipped,
        w.grads
    );
    eprintln!("total {:.2}s", t0.elapsed().as_secs_f64());
}

#[test]
fn the_gpu_update_is_deterministic() {
    let g = gpu();
    let case = Case {
        envs: 29,
        steps: 11,
        epochs: 2,
        minibatches: 3,
        hidden: 64,
        layers: 2,
        warm_adam: true,
        max_grad_norm: 0.5,
    };
    let (cfg, agents) = make_agents(&case, &[5, 6]);
    let x = run_gpu(&g, &case, &cfg, &agents);
    let y = run_gpu(&g, &case, &cfg, &agents);
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<u32>>();
    for (a, ag) in agents.iter().enumerate() {
        assert_eq!(bits(&x.params[a]), bits(&y.params[a]), "agent {a}: parameters");
        assert_eq!(bits(&x.adam[a].m), bits(&y.adam[a].m), "agent {a}: Adam m");
        assert_eq!(bits(&x.adam[a].v), bits(&y.adam[a].v), "agent {a}: Adam v");
        assert_ne!(
            x.params[a], ag.net.params,
            "agent {a}: the update changes the parameters"
        );
    }
    let sb = |o: &Outcome| -> Vec<u64> {
        o.stats
            .iter()
            .flatten()
            .flat_map(|s| stat_fields(s).map(|(_, v)| v.to_bits()))
            .chain(o.norms.iter().flatten().map(|v| v.to_bits()))
            .collect()
    };
    assert_eq!(sb(&x), sb(&y), "loss statistics and gradient norms");
}
