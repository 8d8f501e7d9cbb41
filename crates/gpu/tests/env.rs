//! The GPU environment against the CPU reference (`flyby_sim::BatchEnv`) on whatever adapter
//! the machine has (CI: Mesa lavapipe): states, observations, rewards, flags, resets and
//! episode records, per task and for a cohort of different vehicles. No adapter at all
//! fails these tests: the GPU backend is never "tested" by being skipped.

// index loops walk the CPU's and the GPU's arrays side by side
#![allow(clippy::needless_range_loop)]

use flyby_gpu::testing::GpuEnv;
use flyby_gpu::{AdapterChoice, Gpu, GpuError};
use flyby_sim::{
    ACT_DIM, BatchEnv, DomainRandomization, Dynamics, EnvConfig, Model, OBS_DIM, StepOutput, Task, Vehicle,
    VehicleSpec,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn gpu() -> Gpu {
    Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!("the GPU tests need a Vulkan adapter (CI installs mesa-vulkan-drivers): {e}")
    })
}

/// A 450 quad with longer arms and more payload (a third, different morphology).
fn variant() -> Vehicle {
    let mut s = VehicleSpec::preset("quad450").unwrap();
    s.arm_length_m = 0.26;
    s.mass.payload_kg = 0.3;
    Vehicle::from_spec(s, "variant").unwrap()
}

/// Largest errors seen, by what was compared.
#[derive(Default, Debug)]
struct Errs {
    /// |gpu - cpu| of positions, velocities, angles, rates (absolute).
    state: f64,
    /// |gpu - cpu| / max(1, |cpu|) of the rotor speeds (hundreds of rad/s: an f32 ulp is 3e-5).
    motors_rel: f64,
    obs: f64,
    reward_rel: f64,
    ret_rel: f64,
}

impl Errs {
    fn max(&mut self, o: &Errs) {
        self.state = self.state.max(o.state);
        self.motors_rel = self.motors_rel.max(o.motors_rel);
        self.obs = self.obs.max(o.obs);
        self.reward_rel = self.reward_rel.max(o.reward_rel);
        self.ret_rel = self.ret_rel.max(o.ret_rel);
    }
}

fn rel(a: f32, b: f32) -> f64 {
    f64::from((a - b).abs()) / f64::from(b.abs()).max(1.0)
}

struct Case {
    gpu: Gpu,
    cpu: Vec<BatchEnv>,
    env: GpuEnv,
    n: usize,
    act: wgpu::Buffer,
    out: Vec<StepOutput>,
    episodes: usize,
    crashes: usize,
}

impl Case {
    fn new(
        vehicles: &[Vehicle],
        task: &str,
        cfg: &EnvConfig,
        n: usize,
        seeds: &[u64],
        capacity: usize,
    ) -> Case {
        let gpu = gpu();
        let task = Task::from_name(task).unwrap();
        let cpu: Vec<BatchEnv> = vehicles
            .iter()
            .zip(seeds)
            .map(|(v, &s)| BatchEnv::new(v, &task, cfg, n, s).unwrap())
            .collect();
        let refs: Vec<&Vehicle> = vehicles.iter().collect();
        let env = GpuEnv::new(&gpu, &refs, &task, cfg, n, seeds, capacity).unwrap();
        let act = gpu
            .storage("test actions", (vehicles.len() * n * ACT_DIM * 4) as u64, "")
            .unwrap();
        let k = vehicles.len();
        Case {
            gpu,
            cpu,
            env,
            n,
            act,
            out: (0..k).map(|_| StepOutput::default()).collect(),
            episodes: 0,
            crashes: 0,
        }
    }

    /// States, targets and episode bookkeeping of every env.
    fn compare_state(&self, what: &str) -> Errs {
        let g = self.env.read_state(&self.gpu).unwrap();
        let mut e = Errs::default();
        for (a, cpu) in self.cpu.iter().enumerate() {
            for i in 0..self.n {
                let gs = &g[a * self.n + i];
                let cs = cpu.env_state(i);
                let ce = cpu.env_episode(i);
                let ge = gs.episode;
                assert_eq!(
                    (ge.t, ge.target_index, ge.level, ge.hold, ge.episodes),
                    (ce.t, ce.target_index, ce.level, ce.hold, ce.episodes),
                    "{what}: agent {a} env {i}: episode bookkeeping (t, target, level, hold, episodes)"
                );
                let (x, y) = (gs.state.state12(), cs.state12());
                for k in 0..12 {
                    e.state = e.state.max(f64::from((x[k] - y[k]).abs()));
                }
                for k in 0..4 {
                    e.motors_rel = e.motors_rel.max(rel(gs.state.motors[k], cs.motors[k]));
                }
                let ct = cpu.env_target(i);
                for k in 0..3 {
                    e.state = e.state.max(f64::from((gs.target[k] - ct[k]).abs()));
                }
                e.ret_rel = e.ret_rel.max(rel(ge.episode_return, ce.episode_return));
            }
        }
        e
    }

    fn compare_obs(&self, what: &str) -> Errs {
        let g: Vec<f32> = self
            .gpu
            .read(self.env.obs(), 0, self.cpu.len() * self.n * OBS_DIM)
            .unwrap();
        let mut e = Errs::default();
        for (a, cpu) in self.cpu.iter().enumerate() {
            let mut o = vec![0.0; self.n * OBS_DIM];
            cpu.observe(&mut o);
            let go = &g[a * self.n * OBS_DIM..(a + 1) * self.n * OBS_DIM];
            for i in 0..self.n * OBS_DIM {
                if i % OBS_DIM == OBS_DIM - 1 {
                    assert_eq!(go[i], o[i], "{what}: agent {a} env {}: target index", i / OBS_DIM);
                }
                e.obs = e.obs.max(f64::from((go[i] - o[i]).abs()));
            }
        }
        e
    }

    /// One step of both with the same actions; compares rewards, flags, final observations
    /// and (after the step) observations.
    fn step(&mut self, actions: &[Vec<f32>], t: usize) -> Errs {
        let flat: Vec<f32> = actions.iter().flatten().copied().collect();
        self.gpu.write(&self.act, 0, &flat);
        let mut enc = self.gpu.encoder("test step");
        self.env.encode_step(&mut enc, &self.act).unwrap();
        self.gpu.submit(enc).unwrap();
        for (a, cpu) in self.cpu.iter_mut().enumerate() {
            cpu.step(&actions[a], &mut self.out[a]);
        }
        let kn = self.cpu.len() * self.n;
        let rew: Vec<f32> = self.gpu.read(self.env.reward(), 0, kn).unwrap();
        let flags: Vec<u32> = self.gpu.read(self.env.flags(), 0, kn).unwrap();
        let fobs: Vec<f32> = self.gpu.read(self.env.final_obs(), 0, kn * OBS_DIM).unwrap();
        let mut e = Errs::default();
        for (a, out) in self.out.iter().enumerate() {
            let mut want = vec![0u32; self.n];
            for i in 0..self.n {
                want[i] = u32::from(out.terminated[i]) | (u32::from(out.truncated[i]) << 1);
            }
            for f in &out.finished {
                want[f.env] |= (u32::from(f.success) << 2) | (u32::from(f.crashed) << 3);
                let g = a * self.n + f.env;
                for k in 0..OBS_DIM {
                    e.obs = e
                        .obs
                        .max(f64::from((fobs[g * OBS_DIM + k] - f.final_obs[k]).abs()));
                }
                self.episodes += 1;
                self.crashes += usize::from(f.crashed);
            }
            for i in 0..self.n {
                let g = a * self.n + i;
                assert_eq!(
                    flags[g], want[i],
                    "step {t}: agent {a} env {i}: flags (bit0 terminated, bit1 truncated, bit2 success, bit3 crashed)"
                );
                e.reward_rel = e.reward_rel.max(rel(rew[g], out.reward[i]));
            }
        }
        e.max(&self.compare_obs(&format!("step {t}")));
        e
    }
}

/// Random actions around hover: per env a persistent torque bias (some envs tumble and
/// crash, some fly on), per step noise, and now and then a NaN (the clip's lower bound).
fn actions(
    vehicles: &[Vehicle],
    cfg: &EnvConfig,
    n: usize,
    rng: &mut ChaCha8Rng,
    bias: &[Vec<[f32; 3]>],
) -> Vec<Vec<f32>> {
    vehicles
        .iter()
        .enumerate()
        .map(|(a, v)| {
            let hover = Dynamics::new(v, cfg.model, cfg.dt).hover_throttle();
            let mut out = Vec::with_capacity(n * ACT_DIM);
            for i in 0..n {
                let b = bias[a][i];
                out.push(hover + rng.random_range(-0.05..0.06f32));
                for k in 0..3 {
                    out.push(b[k] + rng.random_range(-0.01..0.01f32));
                }
                if rng.random::<f32>() < 0.002 {
                    let k = out.len() - 1 - rng.random_range(0..4usize);
                    out[k] = f32::NAN;
                }
            }
            out
        })
        .collect()
}

fn biases(k: usize, n: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<[f32; 3]>> {
    (0..k)
        .map(|_| {
            (0..n)
                .map(|i| {
                    if i % 3 == 0 {
                        [0.0; 3]
                    } else {
                        [
                            rng.random_range(-0.05..0.05f32),
                            rng.random_range(-0.05..0.05f32),
                            rng.random_range(-0.05..0.05f32),
                        ]
                    }
                })
                .collect()
        })
        .collect()
}

/// Initial state, one step (1e-6), 100 steps (1e-4), resets along the way.
fn check(vehicles: &[Vehicle], task: &str, cfg: &EnvConfig, n: usize, seeds: &[u64]) {
    check_tol(vehicles, task, cfg, n, seeds, 1e-4)
}

/// [`check`] with `ret_tol` for the episode returns (sums of up to 100 rewards) after 100 steps.
fn check_tol(vehicles: &[Vehicle], task: &str, cfg: &EnvConfig, n: usize, seeds: &[u64], ret_tol: f64) {
    let t0 = std::time::Instant::now();
    let mut c = Case::new(vehicles, task, cfg, n, seeds, 64 * n);
    let init = c.compare_state("initial");
    let init_obs = c.compare_obs("initial");
    eprintln!(
        "{task}: adapter {}; initial state {:.2e}, obs {:.2e}",
        c.gpu.info(),
        init.state,
        init_obs.obs
    );
    assert!(
        init.state <= 1e-6 && init_obs.obs <= 1e-6,
        "{task}: initial states differ: {init:?} {init_obs:?}"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seeds[0] ^ 0x5eed);
    let bias = biases(vehicles.len(), n, &mut rng);
    let mut worst = Errs::default();
    for t in 0..100 {
        let act = actions(vehicles, cfg, n, &mut rng, &bias);
        let mut e = c.step(&act, t);
        e.max(&c.compare_state(&format!("step {t}")));
        if t == 0 {
            // rewards: 1e-5 relative to max(1, |r|). The progress term alpha (d_prev - d_curr)
            // takes the difference of two distances of several metres (an f32 ulp at 8 m is
            // 9.5e-7) times alpha = 3, and a reach target drawn with a polynomial cos on the
            // GPU (libm on the CPU) may sit one ulp away.
            eprintln!("{task}: after 1 step: {e:?}");
            assert!(
                e.state <= 1e-6 && e.obs <= 1e-6 && e.motors_rel <= 1e-6 && e.reward_rel <= 1e-5,
                "{task}: after one step: {e:?}"
            );
        }
        worst.max(&e);
    }
    let survivors = c
        .cpu
        .iter()
        .map(|e| (0..n).filter(|&i| e.env_episode(i).episodes == 1).count())
        .sum::<usize>();
    eprintln!(
        "{task}: after 100 steps: worst {worst:?}; {} episodes ended ({} crashes), {survivors} of {} envs still in their first; {:.1} s",
        c.episodes,
        c.crashes,
        c.cpu.len() * n,
        t0.elapsed().as_secs_f64()
    );
    assert!(
        worst.state <= 1e-4
            && worst.obs <= 1e-4
            && worst.motors_rel <= 1e-4
            && worst.reward_rel <= 1e-4
            && worst.ret_rel <= ret_tol,
        "{task}: over 100 steps: {worst:?}"
    );
    assert!(
        c.episodes > 0,
        "{task}: no episode ended: resets were not exercised"
    );
    assert!(
        survivors > 0,
        "{task}: every env crashed: long episodes were not exercised"
    );
    // the device's episode records are the CPU's finished episodes (sorted by step, env)
    let eps = c.env.read_episodes(&c.gpu).unwrap();
    let total: usize = eps.iter().map(Vec::len).sum();
    assert_eq!(total, c.episodes, "{task}: episode records");
}

#[test]
fn hover_quad450_matches_the_cpu() {
    check(
        &[Vehicle::default_450()],
        "hover",
        &EnvConfig::default(),
        192,
        &[7],
    );
}

#[test]
fn figure8_matches_the_cpu() {
    check(
        &[Vehicle::default_450()],
        "figure8",
        &EnvConfig::default(),
        160,
        &[11],
    );
}

#[test]
fn gates9_matches_the_cpu() {
    check(
        &[Vehicle::default_450()],
        "gates9",
        &EnvConfig::default(),
        160,
        &[3],
    );
}

#[test]
fn reach10_matches_the_cpu() {
    check(
        &[Vehicle::default_450()],
        "reach-10",
        &EnvConfig::default(),
        128,
        &[6],
    );
}

#[test]
fn reach5_with_domain_randomisation_matches_the_cpu() {
    let cfg = EnvConfig {
        randomization: DomainRandomization {
            mass_frac: 0.2,
            inertia_frac: 0.2,
            motor_tau_frac: 0.3,
            thrust_frac: 0.1,
            init_scale: 1.5,
        },
        ..EnvConfig::default()
    };
    // The draws are the CPU's; the per-episode parameters are computed from them in f32 on
    // the GPU (f64 then rounded on the CPU: 1 / (m s_m), 1 - exp(-dt / (tau s_tau)), ...), so
    // they differ by a few 1e-7 relative and trajectories drift apart faster than without
    // randomisation (states ~3e-5 after 100 steps, within 1e-4). Returns add up 100 such
    // rewards: 1e-3 relative to max(1, |R|).
    check_tol(&[Vehicle::default_450()], "reach-5", &cfg, 160, &[5], 1e-3);
}

#[test]
fn a_cohort_of_three_vehicles_matches_their_cpu_envs() {
    let vs = [
        Vehicle::default_450(),
        Vehicle::preset("crazyflie").unwrap(),
        variant(),
    ];
    check(&vs, "figure8", &EnvConfig::default(), 96, &[21, 22, 23]);
}

#[test]
fn the_ideal_model_matches_the_cpu() {
    let cfg = EnvConfig {
        model: Model::Ideal,
        ..EnvConfig::default()
    };
    check(&[Vehicle::default_450(), variant()], "hover", &cfg, 96, &[9, 10]);
}

/// Many steps recorded into one submission; the episode list against the CPU's `finished`;
/// levels set per agent reach the episodes started afterwards.
#[test]
fn steps_in_one_submission_episode_records_and_levels() {
    let vs = [Vehicle::default_450(), Vehicle::preset("crazyflie").unwrap()];
    let cfg = EnvConfig {
        episode_steps: Some(25),
        ..EnvConfig::default()
    };
    let task = Task::from_name("figure8").unwrap();
    let n = 100;
    let seeds = [31, 32];
    let mut c = Case::new(&vs, "figure8", &cfg, n, &seeds, 64 * n);
    assert_eq!(c.env.num_levels(), c.cpu[0].num_levels());
    assert_eq!(
        c.env.level_success_threshold(3),
        c.cpu[0].level_success_threshold(3)
    );
    c.env.set_level(&c.gpu, 1, 3).unwrap();
    c.cpu[1].set_level(3);
    assert_eq!(c.env.level(1), 3);
    // constant actions per env (a mix of hover and tumbling), 60 steps in one encoder
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let bias = biases(vs.len(), n, &mut rng);
    let act: Vec<Vec<f32>> = vs
        .iter()
        .enumerate()
        .map(|(a, v)| {
            let h = Dynamics::new(v, cfg.model, cfg.dt).hover_throttle();
            (0..n)
                .flat_map(|i| [h + 0.05, bias[a][i][0], bias[a][i][1], bias[a][i][2]])
                .collect()
        })
        .collect();
    let flat: Vec<f32> = act.iter().flatten().copied().collect();
    c.gpu.write(&c.act, 0, &flat);
    let mut enc = c.gpu.encoder("many steps");
    c.env.encode_clear_episodes(&mut enc);
    for _ in 0..60 {
        c.env.encode_step(&mut enc, &c.act).unwrap();
    }
    c.gpu.submit(enc).unwrap();
    let mut want: Vec<Vec<(u32, flyby_sim::EpisodeSummary)>> = vec![Vec::new(); vs.len()];
    for t in 0..60u32 {
        for (a, cpu) in c.cpu.iter_mut().enumerate() {
            cpu.step(&act[a], &mut c.out[a]);
            want[a].extend(c.out[a].finished.iter().map(|f| (t, f.clone())));
        }
    }
    assert_eq!(c.env.read_clock(&c.gpu).unwrap(), 60);
    let s = c.compare_state("after 60 steps");
    let o = c.compare_obs("after 60 steps");
    eprintln!("60 steps in one submission: {s:?} {o:?}");
    assert!(
        s.state <= 1e-4 && s.motors_rel <= 1e-4 && o.obs <= 1e-4,
        "{s:?} {o:?}"
    );
    let got = c.env.read_episodes(&c.gpu).unwrap();
    for a in 0..vs.len() {
        assert!(
            want[a].len() >= n,
            "agent {a}: every env hits the 25-step limit at least once"
        );
        assert_eq!(got[a].len(), want[a].len(), "agent {a}: episode count");
        for (g, (t, w)) in got[a].iter().zip(&want[a]) {
            assert_eq!(
                (g.clock, g.env, g.length, g.success, g.crashed, g.level),
                (*t, w.env, w.length, w.success, w.crashed, w.level),
                "agent {a}: episode record"
            );
            assert!(rel(g.episode_return, w.episode_return) <= 1e-4, "{g:?} vs {w:?}");
        }
        // episodes after the first ones run at the agent's level
        if a == 1 {
            assert!(
                got[a].iter().any(|e| e.level == 3),
                "agent 1: level 3 reached new episodes"
            );
        } else {
            assert!(got[a].iter().all(|e| e.level == 0), "agent 0: level 0");
        }
    }
    assert_eq!(
        c.env.read_episode_counts(&c.gpu).unwrap(),
        vec![want[0].len() as u32, want[1].len() as u32]
    );
    let mut enc = c.gpu.encoder("clear");
    c.env.encode_clear_episodes(&mut enc);
    c.gpu.submit(enc).unwrap();
    assert!(c.env.read_episodes(&c.gpu).unwrap().iter().all(Vec::is_empty));
    drop(task);
}

#[test]
fn bad_setups_are_clear_errors() {
    let g = gpu();
    let v = Vehicle::default_450();
    let task = Task::from_name("hover").unwrap();
    let cfg = EnvConfig::default();
    let e = GpuEnv::new(&g, &[&v], &task, &cfg, 8, &[1, 2], 8)
        .err()
        .expect("seeds per agent");
    assert!(e.to_string().contains("env.seeds"), "{e}");
    let e = GpuEnv::new(&g, &[], &task, &cfg, 8, &[], 8)
        .err()
        .expect("no agents");
    assert!(matches!(e, GpuError::Invalid { .. }), "{e}");
    let e = GpuEnv::new(&g, &[&v], &task, &cfg, 0, &[1], 8)
        .err()
        .expect("no envs");
    assert!(e.to_string().contains("envs_per_agent"), "{e}");
    let bad = EnvConfig {
        dt: 0.5,
        ..EnvConfig::default()
    };
    let e = GpuEnv::new(&g, &[&v], &task, &bad, 8, &[1], 8)
        .err()
        .expect("bad dt");
    assert!(e.to_string().contains("dt"), "{e}");
    let env = GpuEnv::new(&g, &[&v], &task, &cfg, 8, &[1], 8).unwrap();
    assert!(env.set_level(&g, 1, 0).is_err());
    let small = g.storage("small", 16, "").unwrap();
    let mut enc = g.encoder("bad");
    let e = env
        .encode_step(&mut enc, &small)
        .expect_err("short actions buffer");
    assert!(e.to_string().contains("actions"), "{e}");
    drop(enc);
    // past the capacity the count goes on and the first episodes are kept
    let short = EnvConfig {
        episode_steps: Some(5),
        ..EnvConfig::default()
    };
    let env = GpuEnv::new(&g, &[&v], &task, &short, 8, &[1], 8).unwrap();
    let h = Dynamics::new(&v, short.model, short.dt).hover_throttle();
    let act = g
        .storage_init("hover", &[h, 0.0, 0.0, 0.0].repeat(8), "")
        .unwrap();
    let mut enc = g.encoder("steps");
    for _ in 0..12 {
        env.encode_step(&mut enc, &act).unwrap();
    }
    g.submit(enc).unwrap();
    assert_eq!(env.read_episode_counts(&g).unwrap(), vec![16]);
    let eps = env.read_episodes(&g).unwrap();
    assert_eq!(eps[0].len(), 8);
    assert!(
        eps[0]
            .iter()
            .enumerate()
            .all(|(i, e)| e.clock == 4 && e.env == i && e.length == 5 && !e.crashed)
    );
}

#[test]
fn bench_steps_reports_a_rate() {
    let g = gpu();
    let v = Vehicle::default_450();
    let task = Task::from_name("figure8").unwrap();
    let r = flyby_gpu::testing::bench_steps(&g, &v, &task, &EnvConfig::default(), 4096, 10, 2).unwrap();
    eprintln!("bench_steps on {}: {r:.3e} env steps/s (4096 envs)", g.info());
    assert!(r.is_finite() && r > 0.0);
}

/// 2^20 envs (K = 2 x N = 2^19) in one dispatch: every env's observation, reward and flags
/// after two steps against the CPU.
#[test]
fn a_million_envs_match_the_cpu() {
    let t0 = std::time::Instant::now();
    let vs = [Vehicle::default_450(), Vehicle::preset("crazyflie").unwrap()];
    let n = 1 << 19;
    let cfg = EnvConfig::default();
    let mut c = Case::new(&vs, "hover", &cfg, n, &[1, 2], n);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let bias = biases(vs.len(), n, &mut rng);
    let mut worst = Errs::default();
    for t in 0..2 {
        let act = actions(&vs, &cfg, n, &mut rng, &bias);
        worst.max(&c.step(&act, t));
    }
    eprintln!(
        "2^20 envs, 2 steps: {worst:?}; {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    // Rotor speeds come out bit-identical here; a few in 10^4 of the crazyflie's envs differ by
    // ~1.3e-6 rad/s in p after the first step: their spawn angles (Cephes asin / atan2 on the
    // GPU, libm on the CPU) differ by an ulp, which can move one rotor's thrust by an ulp,
    // and with the 29 g quad's inertia one thrust ulp is 3.3e-7 rad/s of roll rate
    // (y T_ulp dt / I_x). Hence 5e-6 here; the 1e-6 one-step checks above hold for their envs.
    assert!(worst.obs <= 5e-6 && worst.reward_rel <= 1e-5, "{worst:?}");
}

/// Throughput of `bench_steps` at a few sizes (`cargo test -p flyby-gpu --test env --
/// --ignored --nocapture bench_sizes`).
#[test]
#[ignore]
fn bench_sizes() {
    let g = gpu();
    let v = Vehicle::default_450();
    let task = Task::from_name("figure8").unwrap();
    for (envs, steps, submits) in [(4096, 20, 3), (65536, 10, 2), (1 << 20, 2, 2)] {
        let r = flyby_gpu::testing::bench_steps(&g, &v, &task, &EnvConfig::default(), envs, steps, submits)
            .unwrap();
        eprintln!("bench_steps on {}: {envs} envs: {r:.3e} env steps/s", g.info());
    }
}
