//! The GPU trainer against the CPU trainer (on whatever adapter the machine has; CI: Mesa
//! lavapipe). No adapter fails these tests: they never pass by being skipped.

use std::sync::Arc;

use flyby_gpu::{AdapterChoice, AgentSpec, Gpu, GpuTrainer};
use flyby_rl::{SimVecEnv, TrainConfig, Trainer, UpdateMetrics};
use flyby_sim::{EnvConfig, Task, Vehicle};

fn gpu() -> Arc<Gpu> {
    Arc::new(Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!("the GPU tests need a Vulkan adapter (CI installs mesa-vulkan-drivers): {e}")
    }))
}

/// The hover recipe (configs/train/hover.toml) on a smaller network and batch, so that a
/// software adapter trains it in seconds.
fn small(updates: usize) -> TrainConfig {
    let mut c = flyby_codesign::bundled_config("hover").unwrap();
    c.num_envs = 64;
    c.hidden = 64;
    c.layers = 2;
    c.total_steps = (c.batch_size() * updates) as u64;
    c
}

fn eval(p: &flyby_rl::Policy, v: &Vehicle, task: &Task) -> flyby_rl::EvalReport {
    flyby_codesign::evaluate_policy(p, v, task, &EnvConfig::default(), 64, 99, 0).unwrap()
}

fn mean_return(ms: &[UpdateMetrics]) -> f64 {
    let v: Vec<f64> = ms.iter().filter_map(|m| m.mean_return).collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

#[test]
fn hover_training_improves_on_the_gpu_as_on_the_cpu() {
    let g = gpu();
    let task = Task::from_name("hover").unwrap();
    let v = Vehicle::default_450();
    let cfg = small(50);
    let mut t = GpuTrainer::new(
        g,
        &[AgentSpec {
            vehicle: &v,
            seed: 3,
            start: Default::default(),
        }],
        &task,
        &EnvConfig::default(),
        cfg.clone(),
    )
    .unwrap();
    let p0 = t.policy(0, "quad450", "hover").unwrap();
    let mut gpu_ms = Vec::new();
    while !t.is_done() {
        let u = t.iterate().unwrap();
        gpu_ms.push(u.into_iter().next().unwrap().unwrap().unwrap());
    }
    let p_gpu = t.policy(0, "quad450", "hover").unwrap();
    let env = SimVecEnv::new(&v, &task, &EnvConfig::default(), cfg.num_envs, 3).unwrap();
    let mut c = Trainer::new(env, cfg, 3).unwrap();
    let cpu_ms = c.run(|_| {}).unwrap();
    let p_cpu = flyby_rl::Policy::from_trainer(&c, "quad450", "hover");
    assert_eq!(
        p0.net.params,
        flyby_rl::initial_net(c.config(), 16, &[0.5, 0.0, 0.0, 0.0], 3)
            .unwrap()
            .0
            .params,
        "both start from the seed's network"
    );
    let (e0, eg, ec) = (
        eval(&p0, &v, &task),
        eval(&p_gpu, &v, &task),
        eval(&p_cpu, &v, &task),
    );
    let (g0, g1) = (
        mean_return(&gpu_ms[..4]),
        mean_return(&gpu_ms[gpu_ms.len() - 4..]),
    );
    let (c0, c1) = (
        mean_return(&cpu_ms[..4]),
        mean_return(&cpu_ms[cpu_ms.len() - 4..]),
    );
    eprintln!("training return, first 4 -> last 4 updates: gpu {g0:.2} -> {g1:.2}, cpu {c0:.2} -> {c1:.2}");
    eprintln!(
        "held-out (mean action, 64 episodes): initial {:.2} (success {:.2}), gpu {:.2} ({:.2}), cpu {:.2} ({:.2})",
        e0.mean_return, e0.success_rate, eg.mean_return, eg.success_rate, ec.mean_return, ec.success_rate
    );
    for m in gpu_ms.iter().step_by(5) {
        eprintln!(
            "gpu update {}: return {:?} len {:?} kl {:.4} rollout {:.2}s update {:.2}s",
            m.update, m.mean_return, m.mean_length, m.approx_kl, m.rollout_s, m.update_s
        );
    }
    assert!(c1 > c0 && ec.mean_return > e0.mean_return, "the CPU run improves");
    assert!(g1 > g0, "the GPU run's training return improves: {g0} -> {g1}");
    // As much as the CPU run gains, within noise: at least half of its held-out improvement.
    let (gain_gpu, gain_cpu) = (eg.mean_return - e0.mean_return, ec.mean_return - e0.mean_return);
    assert!(
        gain_gpu > 0.5 * gain_cpu,
        "GPU held-out gain {gain_gpu:.2} vs the CPU's {gain_cpu:.2}"
    );
}

fn quad_variant(from: &str, to: &str) -> Vehicle {
    let text = include_str!("../../../configs/vehicles/quad450.toml").replace(from, to);
    Vehicle::from_toml_str(&text, "test variant").unwrap()
}

#[test]
fn a_cohort_of_four_vehicles_trains_each_agent_as_alone() {
    let g = gpu();
    let task = Task::from_name("hover").unwrap();
    let vehicles = [
        Vehicle::default_450(),
        Vehicle::preset("crazyflie").unwrap(),
        quad_variant("arm_length_m = 0.225", "arm_length_m = 0.30"),
        quad_variant("layout = \"x\"", "layout = \"plus\""),
    ];
    let seeds = [11u64, 12, 13, 14];
    let cfg = small(3);
    let specs: Vec<AgentSpec<'_>> = vehicles
        .iter()
        .zip(seeds)
        .map(|(vehicle, seed)| AgentSpec {
            vehicle,
            seed,
            start: Default::default(),
        })
        .collect();
    let run = |specs: &[AgentSpec<'_>]| {
        let mut t = GpuTrainer::new(g.clone(), specs, &task, &EnvConfig::default(), cfg.clone()).unwrap();
        let mut ms = vec![Vec::new(); specs.len()];
        while !t.is_done() {
            for (a, u) in t.iterate().unwrap().into_iter().enumerate() {
                ms[a].push(u.unwrap().unwrap());
            }
        }
        let nets: Vec<Vec<f32>> = (0..specs.len()).map(|a| t.net(a).unwrap().params).collect();
        let norms: Vec<_> = (0..specs.len())
            .map(|a| t.obs_norm(a).unwrap().unwrap())
            .collect();
        (ms, nets, norms)
    };
    let (pop_ms, pop_nets, pop_norms) = run(&specs);
    for a in 0..specs.len() {
        let (ms, nets, norms) = run(&specs[a..a + 1]);
        let (p, q) = (&pop_nets[a], &nets[0]);
        let scale = q.iter().map(|x| x.abs()).fold(0.0f32, f32::max);
        let err = p.iter().zip(q).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale;
        eprintln!("agent {a}: parameters in the cohort vs alone: max rel err {err:.2e}");
        assert!(err <= 1e-4, "agent {a}: cohort and alone differ by {err:.2e}");
        for (m, n) in pop_ms[a].iter().zip(&ms[0]) {
            assert_eq!(m.episodes, n.episodes, "agent {a}: same episodes");
            assert_eq!(m.steps, n.steps);
            let (r, s) = (m.mean_return.unwrap_or(0.0), n.mean_return.unwrap_or(0.0));
            assert!(
                (r - s).abs() <= 1e-4 * s.abs().max(1.0),
                "agent {a}: return {r} vs {s}"
            );
            assert!(
                (m.loss - n.loss).abs() <= 1e-4 * n.loss.abs().max(1.0),
                "agent {a}: loss"
            );
        }
        assert_eq!(pop_norms[a].count, norms[0].count);
        for (x, y) in pop_norms[a].mean.iter().zip(&norms[0].mean) {
            assert!(
                (x - y).abs() <= 1e-5 * y.abs().max(1.0),
                "agent {a}: obs mean {x} vs {y}"
            );
        }
    }
    // Different vehicles learn different things: the cohort is not one agent copied.
    assert_ne!(pop_nets[0], pop_nets[1]);
}

#[test]
fn oversized_cohorts_and_a_lost_device_are_clear_errors() {
    let g = gpu();
    let task = Task::from_name("hover").unwrap();
    let v = Vehicle::default_450();
    // A rollout buffer past the device's largest binding: refused before anything runs,
    // naming the buffer, the limit and what to reduce.
    let mut big = small(1);
    big.rollout_steps = 512;
    big.num_envs = 8192;
    big.minibatches = 64;
    big.total_steps = big.batch_size() as u64;
    let per_agent = (big.rollout_steps * big.num_envs * 16 * 4) as u64;
    let agents = (g.max_binding() / per_agent + 1) as usize;
    let specs: Vec<AgentSpec<'_>> = (0..agents)
        .map(|a| AgentSpec {
            vehicle: &v,
            seed: a as u64,
            start: Default::default(),
        })
        .collect();
    match GpuTrainer::new(g.clone(), &specs, &task, &EnvConfig::default(), big) {
        Ok(_) => panic!("an oversized rollout is refused"),
        Err(e) => {
            let msg = e.to_string();
            eprintln!("{msg}");
            assert!(
                msg.contains("max_") && msg.contains("bytes") && msg.contains("fewer"),
                "{msg}"
            );
        }
    }
    // A device lost mid-training: the next iteration fails with the device's error instead
    // of hanging or returning garbage.
    let mut t = GpuTrainer::new(
        g.clone(),
        &[AgentSpec {
            vehicle: &v,
            seed: 1,
            start: Default::default(),
        }],
        &task,
        &EnvConfig::default(),
        small(4),
    )
    .unwrap();
    t.iterate().unwrap();
    g.set_fault("simulated: the GPU fell off the bus");
    let Err(e) = t.iterate() else {
        panic!("a lost device is an error")
    };
    assert!(
        matches!(e, flyby_gpu::GpuError::DeviceLost { .. }) && e.to_string().contains("fell off the bus"),
        "{e}"
    );
}

#[test]
fn warm_started_agents_with_their_own_budgets_share_a_cohort_with_fresh_ones() {
    let g = gpu();
    let task = Task::from_name("hover").unwrap();
    let v = Vehicle::default_450();
    let other = quad_variant("arm_length_m = 0.225", "arm_length_m = 0.25");
    let cfg = small(6);
    // The parent: trained on the CPU, as a study's earlier generation may have been.
    let env = SimVecEnv::new(&v, &task, &EnvConfig::default(), cfg.num_envs, 5).unwrap();
    let mut parent = Trainer::new(env, small(40), 5).unwrap();
    parent.run(|_| {}).unwrap();
    let p = flyby_rl::Policy::from_trainer(&parent, "quad450", "hover");
    let warm = flyby_rl::Start {
        policy: Some(&p),
        steps: Some((cfg.batch_size() * 2) as u64),
    };
    let specs = [
        AgentSpec {
            vehicle: &v,
            seed: 21,
            start: Default::default(),
        },
        AgentSpec {
            vehicle: &other,
            seed: 22,
            start: warm,
        },
    ];
    let run = |specs: &[AgentSpec<'_>]| {
        let mut t = GpuTrainer::new(g.clone(), specs, &task, &EnvConfig::default(), cfg.clone()).unwrap();
        let first: Vec<_> = (0..specs.len())
            .map(|a| (t.net(a).unwrap(), t.obs_norm(a).unwrap().unwrap(), t.level(a)))
            .collect();
        let mut ms = vec![Vec::new(); specs.len()];
        while !t.is_done() {
            for (a, u) in t.iterate().unwrap().into_iter().enumerate() {
                if let Some(u) = u {
                    ms[a].push(u.unwrap());
                }
            }
        }
        let nets: Vec<Vec<f32>> = (0..specs.len()).map(|a| t.net(a).unwrap().params).collect();
        (first, ms, nets)
    };
    let (first, ms, nets) = run(&specs);
    // The warm agent starts as the parent ended: parameters exactly, statistics to f32.
    assert_eq!(first[1].0, p.net);
    let pn = p.obs_norm.as_ref().unwrap();
    assert_eq!(first[1].1.count.round(), pn.count.round());
    for (x, y) in first[1].1.mean.iter().zip(&pn.mean) {
        assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0), "obs mean {x} vs {y}");
    }
    assert_eq!(first[1].2, p.info.level);
    assert_eq!(first[0].2, 0, "the fresh agent starts at the config's level");
    // Each trains to its own budget; the warm one stops alone.
    assert_eq!((ms[0].len(), ms[1].len()), (6, 2));
    // The warm agent flies like its parent from its first update; the fresh one does not.
    let (fresh, inherited) = (mean_return(&ms[0][..2]), mean_return(&ms[1]));
    eprintln!("first 2 updates: fresh {fresh:.2}, warm start {inherited:.2}");
    assert!(inherited > fresh, "warm {inherited} vs fresh {fresh}");
    // In the mixed cohort each agent is what it would be alone.
    for a in 0..2 {
        let (_, alone_ms, alone) = run(&specs[a..a + 1]);
        assert_eq!(alone_ms[0].len(), ms[a].len());
        let scale = alone[0].iter().map(|x| x.abs()).fold(0.0f32, f32::max);
        let err = nets[a]
            .iter()
            .zip(&alone[0])
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
            / scale;
        eprintln!("agent {a}: mixed cohort vs alone: max rel err {err:.2e}");
        assert!(err <= 1e-4, "agent {a}: {err:.2e}");
    }
}
