//! Training behaviour on the analytic point-mass environment: learning progress
//! within a tiny budget, bit-exact determinism across thread counts, the
//! multi-agent API, divergence handling and the curriculum.

use flyby_rl::{AgentJob, PointMass, RlError, TrainConfig, Trainer, VecEnv, train_many};

fn small_cfg(num_envs: usize, total_steps: u64) -> TrainConfig {
    TrainConfig {
        num_envs,
        rollout_steps: 64,
        total_steps,
        hidden: 64,
        layers: 2,
        learning_rate: 3e-3,
        ..TrainConfig::default()
    }
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

#[test]
fn return_improves_on_point_mass() {
    let cfg = small_cfg(32, 32 * 64 * 40);
    let mut t = Trainer::new(PointMass::new(32, 1), cfg, 1).unwrap();
    let metrics = t.run(|_| {}).unwrap();
    let ret = |ms: &[flyby_rl::UpdateMetrics]| {
        let v: Vec<f64> = ms.iter().filter_map(|m| m.mean_return).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let first = ret(&metrics[..5]);
    let last = ret(&metrics[metrics.len() - 5..]);
    eprintln!("point mass: mean return first 5 updates {first:.1}, last 5 {last:.1}");
    // Standing still at the mean start distance (~0.48 m at level 0) scores about -4.8;
    // flying straight to the origin at 1 m/s and holding it scores about -0.3.
    assert!(last > first + 1.0, "return did not improve: {first} -> {last}");
    assert!(last > -2.0, "final return {last}");
}

fn params_after(threads: usize, seed: u64, normalize: bool) -> Vec<u32> {
    pool(threads).install(|| {
        let cfg = TrainConfig {
            normalize_obs: normalize,
            normalize_reward: normalize,
            minibatches: 2,
            ..small_cfg(40, 40 * 64 * 3)
        };
        let mut t = Trainer::new(PointMass::new(40, seed), cfg, seed).unwrap();
        t.run(|_| {}).unwrap();
        t.net().params.iter().map(|p| p.to_bits()).collect()
    })
}

#[test]
fn bit_identical_across_thread_counts() {
    for normalize in [false, true] {
        let a = params_after(1, 5, normalize);
        let b = params_after(2, 5, normalize);
        let c = params_after(3, 5, normalize);
        assert!(
            a == b && b == c,
            "normalize_obs={normalize}: policies differ across thread counts"
        );
    }
    assert_ne!(
        params_after(2, 5, false),
        params_after(2, 6, false),
        "different seeds must differ"
    );
}

#[test]
fn many_agents_equal_each_alone() {
    let mk = |seed: u64| AgentJob {
        env: PointMass::new(24, seed),
        cfg: TrainConfig {
            minibatches: 3,
            ..small_cfg(24, 24 * 64 * 2)
        },
        seed,
    };
    let together: Vec<Vec<f32>> = pool(2)
        .install(|| train_many(vec![mk(1), mk(2), mk(3)]))
        .into_iter()
        .map(|r| r.unwrap().trainer.net().params.clone())
        .collect();
    for (i, seed) in [1u64, 2, 3].into_iter().enumerate() {
        let job = mk(seed);
        let mut alone = pool(1).install(|| Trainer::new(job.env, job.cfg, job.seed).unwrap());
        pool(1).install(|| alone.run(|_| {}).unwrap());
        assert_eq!(
            alone.net().params,
            together[i],
            "agent {seed} differs when trained in a batch"
        );
    }
}

#[test]
fn nan_reward_stops_with_clear_error_and_keeps_last_good_policy() {
    let mut env = PointMass::new(16, 3);
    env.nan_at_step = Some(64 * 2 + 10); // during the third rollout
    let mut t = Trainer::new(env, small_cfg(16, 16 * 64 * 10), 3).unwrap();
    t.iterate().unwrap();
    t.iterate().unwrap();
    let good = t.net().params.clone();
    let err = t.iterate().unwrap_err();
    assert!(matches!(err, RlError::NonFinite { update: 2, .. }), "{err}");
    assert!(err.to_string().contains("reward"), "{err}");
    assert_eq!(t.net().params, good);
}

#[test]
fn curriculum_advances_levels_and_records_them() {
    let cfg = TrainConfig {
        curriculum: true,
        curriculum_window: 32,
        ..small_cfg(32, 32 * 64 * 60)
    };
    let mut t = Trainer::new(PointMass::new(32, 9), cfg, 9).unwrap();
    let ms = t.run(|_| {}).unwrap();
    let max_level = ms.iter().map(|m| m.next_level).max().unwrap();
    assert!(
        max_level >= 1,
        "never advanced; final success {}",
        ms.last().unwrap().success_rate
    );
    // the level recorded is monotone and matches the env
    assert!(
        ms.windows(2)
            .all(|w| w[1].level >= w[0].level && w[1].level == w[0].next_level)
    );
    assert_eq!(t.env().level(), ms.last().unwrap().next_level);
    // the advance happened only when the windowed success rate crossed the threshold (0.5)
    for m in ms.iter().filter(|m| m.next_level > m.level) {
        assert!(m.success_rate > 0.5, "{m:?}");
    }
}

#[test]
fn mismatched_env_and_start_level_are_errors() {
    let e = Trainer::new(PointMass::new(8, 0), small_cfg(16, 1000), 0)
        .err()
        .unwrap();
    assert!(e.to_string().contains("num_envs"), "{e}");
    let cfg = TrainConfig {
        start_level: 7,
        ..small_cfg(8, 1000)
    };
    let e = Trainer::new(PointMass::new(8, 0), cfg, 0).err().unwrap();
    assert!(e.to_string().contains("start_level"), "{e}");
}

#[test]
fn a_warm_start_continues_the_policy_with_its_own_budget() {
    use flyby_rl::{Policy, Start};
    let cfg = TrainConfig {
        normalize_obs: true,
        curriculum: true,
        curriculum_window: 32,
        ..small_cfg(32, 32 * 64 * 40)
    };
    let mean = |ms: &[flyby_rl::UpdateMetrics]| {
        let v: Vec<f64> = ms.iter().filter_map(|m| m.mean_return).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let mut parent = Trainer::new(PointMass::new(32, 1), cfg.clone(), 1).unwrap();
    let scratch = parent.run(|_| {}).unwrap();
    let p = Policy::from_trainer(&parent, "point mass", "point mass");
    // A child of another seed starts exactly where the parent ended.
    let steps = 32 * 64 * 8;
    let start = Start {
        policy: Some(&p),
        steps: Some(steps),
    };
    let mut child = Trainer::starting(PointMass::new(32, 2), cfg.clone(), 2, start).unwrap();
    assert_eq!(
        child.net(),
        &p.net,
        "parameters, action noise and value head carry over"
    );
    assert_eq!(
        child.obs_norm(),
        p.obs_norm.as_ref(),
        "observation statistics carry over"
    );
    assert_eq!(
        child.level(),
        p.info.level,
        "the curriculum starts at the parent's level"
    );
    assert_eq!(child.env().level(), p.info.level);
    assert_eq!(child.num_updates(), 8, "its own budget");
    let warm = child.run(|_| {}).unwrap();
    assert_eq!(warm.len(), 8);
    assert_eq!(child.steps_done(), steps);
    // From the first update on, the child flies like the trained parent, not like a fresh
    // network (whose first updates stand still at about -4.8).
    let (fresh, inherited) = (mean(&scratch[..3]), mean(&warm[..3]));
    eprintln!("first 3 updates: scratch {fresh:.2}, warm start {inherited:.2}");
    assert!(inherited > fresh + 1.0, "warm {inherited} vs scratch {fresh}");
    // And it keeps what the parent could (the returns of the parent's last updates, at the
    // level both fly).
    let (end, kept) = (mean(&scratch[scratch.len() - 3..]), mean(&warm[5..]));
    eprintln!(
        "last 3 updates: parent {end:.2} (level {}), child {kept:.2}",
        p.info.level
    );
    assert!(
        kept > end - 1.0 && kept > fresh + 1.0,
        "child {kept} vs parent {end}"
    );
    // The same start gives the same run.
    let mut again = Trainer::starting(PointMass::new(32, 2), cfg.clone(), 2, start).unwrap();
    again.run(|_| {}).unwrap();
    assert_eq!(again.net(), child.net());

    // Starts that cannot work name the rule.
    let err = |cfg: TrainConfig, start: Start<'_>| {
        Trainer::starting(PointMass::new(32, 2), cfg, 2, start)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    for bad in [0, cfg.total_steps + 1] {
        let e = err(
            cfg.clone(),
            Start {
                policy: None,
                steps: Some(bad),
            },
        );
        assert!(e.contains("steps") && e.contains("1..=total_steps"), "{e}");
    }
    let wider = TrainConfig {
        hidden: 32,
        ..cfg.clone()
    };
    let e = err(wider, start);
    assert!(e.contains("arch"), "{e}");
    let raw = TrainConfig {
        normalize_obs: false,
        ..cfg.clone()
    };
    let e = err(raw, start);
    assert!(e.contains("obs_norm") && e.contains("normalize_obs"), "{e}");
}
