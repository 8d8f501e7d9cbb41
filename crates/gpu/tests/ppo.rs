//! The PPO kernels against flyby_rl's CPU code on whatever adapter the machine has (CI:
//! Mesa lavapipe). No adapter at all fails these tests: they are never skipped.

use bytemuck::Pod;
use flyby_gpu::AdapterChoice;
use flyby_gpu::Gpu;
use flyby_gpu::testing::{
    AgentPpo, Gae, GaeBuffers, ObsNormGpu, PpoSetup, PpoShape, PpoUpdate, RewardNormGpu, Sampler,
    SamplerBuffers, UpdateBuffers, ValueCopy, noise, philox4x32,
};
use flyby_rl::ppo::{self, HALF_LN_2PI, LossCoefs, Samples};
use flyby_rl::{ActorCritic, Arch};
use flyby_rl::{ObsNorm, RewardNorm};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn gpu() -> Gpu {
    Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!("the GPU tests need a Vulkan adapter (CI installs mesa-vulkan-drivers): {e}")
    })
}

fn up<T: Pod>(g: &Gpu, data: &[T]) -> wgpu::Buffer {
    g.storage_init("test", data, "").unwrap()
}

fn zeros(g: &Gpu, bytes: usize) -> wgpu::Buffer {
    g.storage("test", bytes as u64, "").unwrap()
}

fn agent(seed: u64) -> AgentPpo {
    AgentPpo {
        gamma: 0.99,
        gae_lambda: 0.95,
        clip: 0.2,
        vf_coef: 0.5,
        ent_coef: 0.01,
        obs_clip: 10.0,
        normalize_obs: true,
        normalize_reward: true,
        noise_seed: seed,
    }
}

fn arch() -> Arch {
    Arch {
        obs_dim: 16,
        act_dim: 4,
        hidden: 8,
        layers: 2,
    }
}

fn shape(k: usize, n: usize, t: usize) -> PpoShape {
    PpoShape {
        agents: k,
        envs: n,
        steps: t,
        arch: arch(),
        epochs: 1,
        minibatches: 1,
    }
}

/// |got - want| / max(|want|, floor).
fn rel(got: f64, want: f64, floor: f64) -> f64 {
    (got - want).abs() / want.abs().max(floor)
}

#[test]
fn philox_matches_the_random123_known_answers() {
    assert_eq!(
        philox4x32([0; 4], [0; 2]),
        [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]
    );
    assert_eq!(
        philox4x32([u32::MAX; 4], [u32::MAX; 2]),
        [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]
    );
    assert_eq!(
        philox4x32(
            [0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344],
            [0xa4093822, 0x299f31d0]
        ),
        [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1]
    );
}

struct SampleRun {
    act: Vec<f32>,
    logp: Vec<f32>,
    val: Vec<f32>,
    actions: Vec<f32>,
    counters: Vec<u32>,
}

/// T sampling steps in one submission.
fn sample_run(
    g: &Gpu,
    k: usize,
    n: usize,
    t: usize,
    seeds: &[u64],
    head: &[f32],
    params: &[f32],
) -> SampleRun {
    let s = shape(k, n, t);
    let agents: Vec<AgentPpo> = seeds.iter().map(|&s| agent(s)).collect();
    let setup = PpoSetup::new(g, s, &agents).unwrap();
    let ad = s.arch.act_dim;
    let kn = k * n;
    let (hb, pb) = (up(g, head), up(g, params));
    let (actions, act, logp, val) = (
        zeros(g, kn * ad * 4),
        zeros(g, t * kn * ad * 4),
        zeros(g, t * kn * 4),
        zeros(g, t * kn * 4),
    );
    let sampler = Sampler::new(
        g,
        &setup,
        SamplerBuffers {
            head: &hb,
            params: &pb,
            actions: &actions,
            act: &act,
            logp: &logp,
            val: &val,
        },
    )
    .unwrap();
    let mut enc = g.encoder("sample");
    for step in 0..t {
        sampler.encode(&mut enc, &setup, step);
    }
    g.submit(enc).unwrap();
    SampleRun {
        act: g.read(&act, 0, t * kn * ad).unwrap(),
        logp: g.read(&logp, 0, t * kn).unwrap(),
        val: g.read(&val, 0, t * kn).unwrap(),
        actions: g.read(&actions, 0, kn * ad).unwrap(),
        counters: sampler.read_counters(g).unwrap(),
    }
}

#[test]
fn sampling_is_standard_normal_deterministic_and_independent_of_the_cohort() {
    let g = gpu();
    let (k, n, t) = (2usize, 512usize, 8usize);
    let a = arch();
    let (ad, ho, p, lso) = (a.act_dim, a.head_out(), a.num_params(), a.log_std_off());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let head: Vec<f32> = (0..k * n * ho).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut params = vec![0.0f32; k * p];
    let log_std = [[-0.5f32, 0.0, 0.3, -1.2], [0.1, -0.7, 0.0, 0.5]];
    for ag in 0..k {
        params[ag * p + lso..ag * p + lso + ad].copy_from_slice(&log_std[ag]);
    }
    let seeds = [0x1234_5678_9abc_def0u64, 42];
    let r = sample_run(&g, k, n, t, &seeds, &head, &params);
    assert!(
        r.counters.iter().all(|&c| c == t as u32),
        "every env drew once per step"
    );
    let kn = k * n;
    let (mut sum, mut sq, mut inside, mut cnt) = (0.0f64, 0.0f64, 0usize, 0usize);
    let (mut max_noise_err, mut max_logp_err) = (0.0f64, 0.0f64);
    for step in 0..t {
        for gi in 0..kn {
            let (ag, e) = (gi / n, gi % n);
            let row = step * kn + gi;
            let want_z = noise(seeds[ag], e as u32, step as u32);
            let mut q = 0.0f32;
            for j in 0..ad {
                let sigma = log_std[ag][j].exp();
                let z = (r.act[row * ad + j] - head[gi * ho + j]) / sigma;
                max_noise_err = max_noise_err.max((z - want_z[j]).abs() as f64);
                q += z * z;
                sum += z as f64;
                sq += (z as f64).powi(2);
                inside += (z.abs() < 1.0) as usize;
                cnt += 1;
            }
            // the CPU trainer's formula
            let logp_const = log_std[ag].iter().sum::<f32>() + (ad as f64 * HALF_LN_2PI) as f32;
            let want = -0.5 * q - logp_const;
            max_logp_err = max_logp_err.max(rel(r.logp[row] as f64, want as f64, 1.0));
            assert_eq!(r.val[row], head[gi * ho + ad]);
            if step == t - 1 {
                for j in 0..ad {
                    assert_eq!(r.actions[gi * ad + j], r.act[row * ad + j]);
                }
            }
        }
    }
    let nf = cnt as f64;
    let mean = sum / nf;
    let var = sq / nf - mean * mean;
    let frac = inside as f64 / nf;
    eprintln!(
        "{cnt} draws: mean {mean:.4}, var {var:.4}, P(|z|<1) {frac:.4}; noise vs host {max_noise_err:.2e}, \
         logp rel {max_logp_err:.2e}"
    );
    // 5 sigma bounds
    assert!(mean.abs() < 5.0 / nf.sqrt(), "mean {mean}");
    assert!((var - 1.0).abs() < 5.0 * (2.0 / nf).sqrt(), "var {var}");
    assert!(
        (frac - 0.682_689).abs() < 5.0 * (0.6827 * 0.3173 / nf).sqrt(),
        "P(|z|<1) {frac}"
    );
    assert!(
        max_noise_err < 1e-4,
        "GPU noise differs from the host's Philox + Box-Muller by {max_noise_err}"
    );
    assert!(max_logp_err < 1e-5, "logp rel error {max_logp_err}");

    // The same seed gives the same draws, whatever the cohort: agent 1 alone.
    let solo = sample_run(&g, 1, n, t, &seeds[1..], &head[n * ho..], &params[p..]);
    for step in 0..t {
        let big = &r.act[(step * kn + n) * ad..(step * kn + 2 * n) * ad];
        let one = &solo.act[step * n * ad..(step + 1) * n * ad];
        assert_eq!(big, one, "agent 1's actions depend on K (step {step})");
    }
    let again = sample_run(&g, k, n, t, &seeds, &head, &params);
    assert_eq!(again.act, r.act, "same seed, same draws");
}

#[test]
fn gae_matches_the_cpu_with_terminations_and_truncations() {
    let g = gpu();
    let (k, n, t) = (2usize, 64usize, 33usize);
    let kn = k * n;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let rew: Vec<f32> = (0..t * kn).map(|_| rng.random_range(-1.0..2.0)).collect();
    let val: Vec<f32> = (0..t * kn).map(|_| rng.random_range(-3.0..3.0)).collect();
    let trunc_val: Vec<f32> = (0..t * kn).map(|_| rng.random_range(-3.0..3.0)).collect();
    let last_val: Vec<f32> = (0..kn).map(|_| rng.random_range(-3.0..3.0)).collect();
    // bit0 terminated, bit1 truncated; both set counts as terminated; bit2/3 are ignored
    let flags: Vec<u32> = (0..t * kn)
        .map(|_| {
            let x: f64 = rng.random();
            let f = if x < 0.08 {
                1
            } else if x < 0.16 {
                2
            } else if x < 0.2 {
                3
            } else {
                0
            };
            f | if rng.random::<f64>() < 0.1 { 4 } else { 0 }
        })
        .collect();
    let agents = [
        agent(0),
        AgentPpo {
            gamma: 0.95,
            gae_lambda: 0.8,
            ..agent(1)
        },
    ];
    let setup = PpoSetup::new(&g, shape(k, n, t), &agents).unwrap();
    let (rb, vb, fb, tb, lb) = (
        up(&g, &rew),
        up(&g, &val),
        up(&g, &flags),
        up(&g, &trunc_val),
        up(&g, &last_val),
    );
    let (advb, retb) = (zeros(&g, t * kn * 4), zeros(&g, t * kn * 4));
    let gae = Gae::new(
        &g,
        &setup,
        GaeBuffers {
            rew: &rb,
            val: &vb,
            flags: &fb,
            trunc_val: &tb,
            last_val: &lb,
            adv: &advb,
            ret: &retb,
        },
    )
    .unwrap();
    let mut enc = g.encoder("gae");
    gae.encode(&mut enc, &setup);
    g.submit(enc).unwrap();
    let adv: Vec<f32> = g.read(&advb, 0, t * kn).unwrap();
    let ret: Vec<f32> = g.read(&retb, 0, t * kn).unwrap();
    let mut worst = 0.0f64;
    for (ag, cfg) in agents.iter().enumerate() {
        // the agent's samples in the CPU order s = t n + e
        let pick = |v: &[f32]| -> Vec<f32> { (0..t * n).map(|s| v[(s / n) * kn + ag * n + s % n]).collect() };
        let term: Vec<bool> = pick_u(&flags, t, n, kn, ag).iter().map(|f| f & 1 != 0).collect();
        let trunc: Vec<bool> = pick_u(&flags, t, n, kn, ag)
            .iter()
            .map(|f| f & 1 == 0 && f & 2 != 0)
            .collect();
        let (mut ca, mut cr) = (vec![0.0; t * n], vec![0.0; t * n]);
        ppo::gae(
            t,
            n,
            &pick(&rew),
            &pick(&val),
            &last_val[ag * n..(ag + 1) * n],
            &term,
            &trunc,
            &pick(&trunc_val),
            cfg.gamma as f32,
            cfg.gae_lambda as f32,
            &mut ca,
            &mut cr,
        );
        let (ga, gr) = (pick(&adv), pick(&ret));
        for s in 0..t * n {
            worst = worst.max(rel(ga[s] as f64, ca[s] as f64, 1.0));
            worst = worst.max(rel(gr[s] as f64, cr[s] as f64, 1.0));
        }
    }
    eprintln!("GAE: max relative error {worst:.2e}");
    assert!(worst < 1e-5, "GAE relative error {worst}");
}

fn pick_u(v: &[u32], t: usize, n: usize, kn: usize, ag: usize) -> Vec<u32> {
    (0..t * n).map(|s| v[(s / n) * kn + ag * n + s % n]).collect()
}

#[test]
fn value_copy_writes_the_value_column_into_a_slot() {
    let g = gpu();
    let (k, n, t) = (2usize, 100usize, 3usize);
    let ho = arch().head_out();
    let head: Vec<f32> = (0..k * n * ho).map(|i| i as f32 * 0.25).collect();
    let setup = PpoSetup::new(&g, shape(k, n, t), &[agent(0), agent(1)]).unwrap();
    let hb = up(&g, &head);
    let out = zeros(&g, t * k * n * 4);
    let vc = ValueCopy::new(&g, &setup).unwrap();
    let bg = vc.bind(&g, &setup, &hb, &out).unwrap();
    let mut enc = g.encoder("value");
    vc.encode(&mut enc, &setup, &bg, 2);
    g.submit(enc).unwrap();
    let v: Vec<f32> = g.read(&out, 0, t * k * n).unwrap();
    for gi in 0..k * n {
        assert_eq!(v[2 * k * n + gi], head[gi * ho + ho - 1]);
        assert_eq!(v[gi], 0.0);
    }
}

#[test]
fn observation_normalisation_tracks_the_cpu_over_hundreds_of_updates() {
    let g = gpu();
    let (k, n, steps) = (3usize, 300usize, 200usize);
    let od = arch().obs_dim;
    let kn = k * n;
    let agents = [
        agent(0),
        agent(1),
        AgentPpo {
            normalize_obs: false,
            ..agent(2)
        },
    ];
    let setup = PpoSetup::new(&g, shape(k, n, steps), &agents).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // per (agent, component) location and scale, drifting a little over time
    let loc: Vec<f32> = (0..k * od).map(|_| rng.random_range(-5.0..5.0)).collect();
    let scl: Vec<f32> = (0..k * od)
        .map(|_| 10f32.powf(rng.random_range(-1.0..1.0)))
        .collect();
    let all: Vec<f32> = (0..steps * kn * od)
        .map(|i| {
            let (u, gi, j) = (i / (kn * od), (i / od) % kn, i % od);
            let c = (gi / n) * od + j;
            loc[c] + scl[c] * (rng.random_range(-1.7..1.7f32) + 0.002 * u as f32)
        })
        .collect();
    let allb = up(&g, &all);
    let raw = zeros(&g, kn * od * 4);
    let out = zeros(&g, steps * kn * od * 4);
    let fin_out = zeros(&g, kn * od * 4);
    let on = ObsNormGpu::new(&g, &setup, &agents).unwrap();
    let target = on.bind(&g, &setup, &raw, &out).unwrap();
    let final_target = on.bind(&g, &setup, &allb, &fin_out).unwrap();
    let bytes = (kn * od * 4) as u64;
    let mut enc = g.encoder("obs");
    for u in 0..steps {
        enc.copy_buffer_to_buffer(&allb, u as u64 * bytes, &raw, 0, bytes);
        on.encode_update_normalize(&mut enc, &setup, &target, u);
    }
    // normalise-only (learn = false) of the first batch: must not touch the statistics
    on.encode_normalize(&mut enc, &setup, &final_target, 0);
    g.submit(enc).unwrap();
    let got: Vec<f32> = g.read(&out, 0, steps * kn * od).unwrap();
    let fin: Vec<f32> = g.read(&fin_out, 0, kn * od).unwrap();
    let stats = on.read(&g).unwrap();
    let mut cpu: Vec<ObsNorm> = (0..k).map(|_| ObsNorm::new(od)).collect();
    let (mut worst_out, mut worst_mean, mut worst_var) = (0.0f64, 0.0f64, 0.0f64);
    let (mut cpu_exact, mut gpu_exact) = (0.0f64, 0.0f64);
    let mut cpu_out = vec![0.0f32; n * od];
    for u in 0..steps {
        for (ag, c) in cpu.iter_mut().enumerate() {
            let batch = &all[(u * kn + ag * n) * od..(u * kn + (ag + 1) * n) * od];
            if agents[ag].normalize_obs {
                c.update(batch, n);
                c.normalize(batch, &mut cpu_out);
            } else {
                cpu_out.copy_from_slice(batch);
            }
            let o = &got[(u * kn + ag * n) * od..(u * kn + (ag + 1) * n) * od];
            for (i, (x, y)) in o.iter().zip(&cpu_out).enumerate() {
                // normalised values are O(1): absolute error relative to 1
                worst_out = worst_out.max(rel(*x as f64, *y as f64, 1.0));
                if agents[ag].normalize_obs {
                    // both against the exact f64 value of the CPU's statistics
                    let j = i % od;
                    let exact = ((batch[i] as f64 - c.mean[j]) / (c.var[j] + 1e-8).sqrt()).clamp(-10.0, 10.0);
                    cpu_exact = cpu_exact.max(rel(*y as f64, exact, 1.0));
                    gpu_exact = gpu_exact.max(rel(*x as f64, exact, 1.0));
                }
            }
        }
    }
    for (ag, c) in cpu.iter().enumerate() {
        let s = &stats[ag];
        assert!(
            rel(s.count, c.count, 1.0) < 1e-12,
            "agent {ag}: sample count {} vs {}",
            s.count,
            c.count
        );
        assert_eq!(s.clip, c.clip);
        for j in 0..od {
            // the mean relative to the spread (a mean near 0 has no relative precision)
            let em = (s.mean[j] - c.mean[j]).abs() / c.mean[j].abs().max(c.var[j].sqrt());
            worst_mean = worst_mean.max(em);
            worst_var = worst_var.max(rel(s.var[j], c.var[j], 1e-30));
        }
        let batch = &all[ag * n * od..(ag + 1) * n * od];
        if agents[ag].normalize_obs {
            c.normalize(batch, &mut cpu_out);
        } else {
            cpu_out.copy_from_slice(batch);
        }
        for (x, y) in fin[ag * n * od..(ag + 1) * n * od].iter().zip(&cpu_out) {
            worst_out = worst_out.max(rel(*x as f64, *y as f64, 1.0));
        }
    }
    // the agent that does not normalise keeps the initial statistics
    assert_eq!(stats[2], ObsNorm::new(od));
    eprintln!(
        "ObsNorm f32 vs f64 after {steps} updates of {n} rows: mean {worst_mean:.2e} (rel. to max(|mean|, std)), \
         var {worst_var:.2e} rel, normalised obs {worst_out:.2e} (vs exact: CPU {cpu_exact:.2e}, GPU {gpu_exact:.2e})"
    );
    assert!(
        worst_mean < 1e-5 && worst_var < 1e-5,
        "mean {worst_mean} var {worst_var}"
    );
    assert!(worst_out < 1e-5, "normalised obs error {worst_out}");
}

#[test]
fn reward_normalisation_tracks_the_cpu_over_hundreds_of_steps() {
    let g = gpu();
    let (k, n, steps) = (2usize, 300usize, 300usize);
    let kn = k * n;
    let agents = [
        agent(0),
        AgentPpo {
            normalize_reward: false,
            ..agent(1)
        },
    ];
    let setup = PpoSetup::new(&g, shape(k, n, steps), &agents).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let rew: Vec<f32> = (0..steps * kn)
        .map(|_| rng.random_range(-0.5..1.5f32).powi(3))
        .collect();
    let flags: Vec<u32> = (0..steps * kn)
        .map(|_| {
            let x: f64 = rng.random();
            if x < 0.02 {
                1
            } else if x < 0.04 {
                2
            } else {
                0
            }
        })
        .collect();
    let (rall, fall) = (up(&g, &rew), up(&g, &flags));
    let (rb, fb) = (zeros(&g, kn * 4), zeros(&g, kn * 4));
    let out = zeros(&g, steps * kn * 4);
    let rn = RewardNormGpu::new(&g, &setup, &rb, &fb, &out).unwrap();
    let bytes = (kn * 4) as u64;
    let mut enc = g.encoder("rew");
    for t in 0..steps {
        enc.copy_buffer_to_buffer(&rall, t as u64 * bytes, &rb, 0, bytes);
        enc.copy_buffer_to_buffer(&fall, t as u64 * bytes, &fb, 0, bytes);
        rn.encode(&mut enc, &setup, t);
    }
    g.submit(enc).unwrap();
    let got: Vec<f32> = g.read(&out, 0, steps * kn).unwrap();
    let st = rn.read(&g).unwrap();
    let mut cpu = RewardNorm::new(n, agents[0].gamma);
    let mut worst = 0.0f64;
    for t in 0..steps {
        let mut r = rew[t * kn..t * kn + n].to_vec();
        let done: Vec<bool> = flags[t * kn..t * kn + n].iter().map(|&f| f != 0).collect();
        cpu.apply(&mut r, &done);
        for e in 0..n {
            worst = worst.max(rel(got[t * kn + e] as f64, r[e] as f64, 1e-3));
            // agent 1 does not normalise
            assert_eq!(got[t * kn + n + e], rew[t * kn + n + e]);
        }
    }
    let scale_err = rel(st[0].scale(), cpu.scale(), 1e-30);
    eprintln!("RewardNorm f32 vs f64 over {steps} steps: rewards {worst:.2e} rel, scale {scale_err:.2e} rel");
    assert!(rel(st[0].count, 1e-4 + (steps * n) as f64, 1.0) < 1e-12);
    assert!(
        worst < 1e-5 && scale_err < 1e-5,
        "reward {worst}, scale {scale_err}"
    );
}

#[test]
fn minibatch_gather_and_loss_match_the_cpu_gradient_with_padded_minibatches() {
    let g = gpu();
    let (k, n, t) = (2usize, 41usize, 10usize);
    let a = arch();
    let (od, ad, ho, p, lso) = (
        a.obs_dim,
        a.act_dim,
        a.head_out(),
        a.num_params(),
        a.log_std_off(),
    );
    let sh = PpoShape {
        epochs: 2,
        minibatches: 4,
        ..shape(k, n, t)
    };
    let (bs, mb, kn) = (sh.batch(), sh.mb_rows(), sh.rows());
    assert_eq!((sh.minibatch(0), sh.minibatch(3)), ((0, 102), (306, 104)));
    let agents = [
        agent(0),
        AgentPpo {
            clip: 0.15,
            vf_coef: 0.7,
            ent_coef: 0.003,
            ..agent(1)
        },
    ];
    let setup = PpoSetup::new(&g, sh, &agents).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let nets: Vec<ActorCritic<f32>> = (0..k)
        .map(|ag| {
            let mut net = ActorCritic::<f32>::init(a, &mut rng, -0.5 + 0.3 * ag as f64);
            // a head that matters (the init's 0.01 gain gives near-zero means)
            for v in &mut net.params[a.head_w_off()..a.head_b_off()] {
                *v *= 30.0;
            }
            net.params[lso + 1] += 0.2;
            net
        })
        .collect();
    let params: Vec<f32> = nets.iter().flat_map(|n| n.params.clone()).collect();
    // logical (per agent, s = t n + e) rollout data
    let obs_l: Vec<Vec<f32>> = (0..k)
        .map(|_| (0..bs * od).map(|_| rng.random_range(-2.0..2.0)).collect())
        .collect();
    let act_l: Vec<Vec<f32>> = (0..k)
        .map(|_| (0..bs * ad).map(|_| rng.random_range(-1.5..1.5)).collect())
        .collect();
    let adv_l: Vec<Vec<f32>> = (0..k)
        .map(|_| (0..bs).map(|_| rng.random_range(-1.0..3.0)).collect())
        .collect();
    let ret_l: Vec<Vec<f32>> = (0..k)
        .map(|_| (0..bs).map(|_| rng.random_range(-2.0..2.0)).collect())
        .collect();
    // logp_old = the current policy's log-probability plus noise, so ratios spread past the clip
    let logp_l: Vec<Vec<f32>> = (0..k)
        .map(|ag| {
            let mut ws = flyby_rl::Workspace::new(&a, bs);
            nets[ag].forward(Some(&obs_l[ag]), bs, &mut ws);
            let ls = nets[ag].log_std();
            (0..bs)
                .map(|s| {
                    let mut q = 0.0;
                    for j in 0..ad {
                        let z = (act_l[ag][s * ad + j] - ws.out[s * ho + j]) / ls[j].exp();
                        q += z * z;
                    }
                    let lp = -0.5 * q - ls.iter().sum::<f32>() - (ad as f64 * HALF_LN_2PI) as f32;
                    lp + rng.random_range(-0.35..0.35f32)
                })
                .collect()
        })
        .collect();
    // physical time-major layout
    let phys = |l: &Vec<Vec<f32>>, w: usize| -> Vec<f32> {
        let mut v = vec![0.0f32; t * kn * w];
        for (ag, x) in l.iter().enumerate() {
            for s in 0..bs {
                let row = (s / n) * kn + ag * n + s % n;
                v[row * w..(row + 1) * w].copy_from_slice(&x[s * w..(s + 1) * w]);
            }
        }
        v
    };
    let (obsb, actb, logpb, advb, retb) = (
        up(&g, &phys(&obs_l, od)),
        up(&g, &phys(&act_l, ad)),
        up(&g, &phys(&logp_l, 1)),
        up(&g, &phys(&adv_l, 1)),
        up(&g, &phys(&ret_l, 1)),
    );
    let mb_obs = zeros(&g, k * mb * od * 4);
    let head = zeros(&g, k * mb * ho * 4);
    let d_out = zeros(&g, k * mb * ho * 4);
    let pb = up(&g, &params);
    let grad = up(&g, &vec![7.0f32; k * p]);
    let upd = PpoUpdate::new(
        &g,
        &setup,
        UpdateBuffers {
            obs: &obsb,
            act: &actb,
            logp: &logpb,
            adv: &advb,
            ret: &retb,
            mb_obs: &mb_obs,
            head: &head,
            d_out: &d_out,
            params: &pb,
            grad: &grad,
        },
    )
    .unwrap();
    let mut perms = vec![0u32; sh.epochs * k * bs];
    for chunk in perms.chunks_mut(bs) {
        let mut v: Vec<u32> = (0..bs as u32).collect();
        v.shuffle(&mut rng);
        chunk.copy_from_slice(&v);
    }
    upd.write_perms(&g, &perms).unwrap();
    let coefs: Vec<LossCoefs> = agents
        .iter()
        .map(|c| LossCoefs {
            clip: c.clip,
            vf_coef: c.vf_coef,
            ent_coef: c.ent_coef,
        })
        .collect();
    let mut cpu_stats = Vec::new();
    let (mut worst_stat, mut worst_ls, mut worst_grad, mut clipped) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for e in 0..sh.epochs {
        for m in 0..sh.minibatches {
            let (lo, count) = sh.minibatch(m);
            let mut enc = g.encoder("gather");
            upd.encode_gather(&mut enc, &setup, e, m);
            g.submit(enc).unwrap();
            let x: Vec<f32> = g.read(&mb_obs, 0, k * mb * od).unwrap();
            // the network's forward (here the CPU's) of the gathered rows, padded rows too
            let mut heads = vec![0.0f32; k * mb * ho];
            let mut wss = Vec::new();
            for ag in 0..k {
                let xa = &x[ag * mb * od..(ag + 1) * mb * od];
                let idx = &perms[(e * k + ag) * bs + lo..(e * k + ag) * bs + lo + count];
                for (i, &s) in idx.iter().enumerate() {
                    let s = s as usize;
                    assert_eq!(
                        &xa[i * od..(i + 1) * od],
                        &obs_l[ag][s * od..(s + 1) * od],
                        "gathered row {i}"
                    );
                }
                assert!(
                    xa[count * od..].iter().all(|&v| v == 0.0),
                    "padded rows are zeros"
                );
                let mut ws = flyby_rl::Workspace::new(&a, mb);
                nets[ag].forward(Some(xa), mb, &mut ws);
                heads[ag * mb * ho..(ag + 1) * mb * ho].copy_from_slice(&ws.out[..mb * ho]);
                wss.push(ws);
            }
            g.write(&head, 0, &heads);
            let mut enc = g.encoder("loss");
            upd.encode_loss(&mut enc, &setup, e, m);
            g.submit(enc).unwrap();
            let dout: Vec<f32> = g.read(&d_out, 0, k * mb * ho).unwrap();
            let gg: Vec<f32> = g.read(&grad, 0, k * p).unwrap();
            let mut row_stats = Vec::new();
            for ag in 0..k {
                let idx: Vec<usize> = perms[(e * k + ag) * bs + lo..(e * k + ag) * bs + lo + count]
                    .iter()
                    .map(|&s| s as usize)
                    .collect();
                let samples = Samples {
                    obs: &obs_l[ag],
                    act: &act_l[ag],
                    logp_old: &logp_l[ag],
                    adv: &adv_l[ag],
                    ret: &ret_l[ag],
                };
                let mut chunks = ppo::alloc_chunks(&nets[ag], count);
                let mut cg = vec![0.0f32; p];
                let st = ppo::minibatch_loss_grad(&nets[ag], &samples, &idx, coefs[ag], &mut chunks, &mut cg);
                clipped += st.clip_frac;
                row_stats.push(st);
                let ga = &gg[ag * p..(ag + 1) * p];
                for j in 0..ad {
                    worst_ls = worst_ls.max(rel(ga[lso + j] as f64, cg[lso + j] as f64, 1e-3));
                }
                assert!(
                    ga[..lso].iter().all(|&v| v == 7.0),
                    "the loss writes only the log_std gradient"
                );
                // d_out through the CPU backward must give the CPU's minibatch gradient
                let da = &dout[ag * mb * ho..(ag + 1) * mb * ho];
                assert!(
                    da[count * ho..].iter().all(|&v| v == 0.0),
                    "padded rows contribute nothing"
                );
                let ws = &mut wss[ag];
                ws.dout[..mb * ho].copy_from_slice(da);
                let mut bg = vec![0.0f32; p];
                let xa = &x[ag * mb * od..(ag + 1) * mb * od];
                nets[ag].backward(Some(xa), mb, ws, &mut bg);
                let gmax = cg[..lso].iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
                for i in 0..lso {
                    worst_grad = worst_grad.max((bg[i] - cg[i]).abs() as f64 / gmax);
                }
            }
            cpu_stats.push(row_stats);
        }
    }
    let gpu_stats = upd.read_stats(&g).unwrap();
    assert_eq!(gpu_stats.len(), sh.updates());
    for (u, (gs, cs)) in gpu_stats.iter().zip(&cpu_stats).enumerate() {
        for (ag, (x, y)) in gs.iter().zip(cs).enumerate() {
            let pairs = [
                ("total", x.total, y.total),
                ("pg_loss", x.pg_loss, y.pg_loss),
                ("v_loss", x.v_loss, y.v_loss),
                ("entropy", x.entropy, y.entropy),
                ("approx_kl", x.approx_kl, y.approx_kl),
                ("clip_frac", x.clip_frac, y.clip_frac),
            ];
            for (name, a, b) in pairs {
                let r = rel(a, b, 1e-3);
                assert!(r < 1e-4, "update {u} agent {ag} {name}: GPU {a} CPU {b}");
                worst_stat = worst_stat.max(r);
            }
        }
    }
    eprintln!(
        "loss: stats {worst_stat:.2e} rel, log_std grad {worst_ls:.2e} rel, trunk/head grad via d_out \
         {worst_grad:.2e} of max |grad|; mean clip_frac {:.3}",
        clipped / (sh.updates() * k) as f64
    );
    assert!(clipped > 0.0, "the test data must exercise the clip");
    assert!(worst_ls < 1e-4, "log_std gradient {worst_ls}");
    assert!(worst_grad < 1e-4, "gradient through d_out {worst_grad}");
}
