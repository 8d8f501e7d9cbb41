//! The batched environment: reward terms against hand computation, success and crash rules,
//! curriculum data against the paper's Tables I and II, determinism across threads and batch sizes.

use std::sync::OnceLock;

use flyby_sim::reward::*;
use flyby_sim::{ACT_DIM, BatchEnv, EnvConfig, Model, OBS_DIM, RigidState, StepOutput, Task, Vehicle};
use rand::{Rng, SeedableRng};

fn quad() -> &'static Vehicle {
    static V: OnceLock<Vehicle> = OnceLock::new();
    V.get_or_init(Vehicle::default_450)
}

fn ideal() -> EnvConfig {
    EnvConfig {
        model: Model::Ideal,
        ..EnvConfig::default()
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1.0)
}

#[test]
fn reward_terms_match_hand_computation() {
    assert_eq!(r_time(), -0.05);
    assert!(close(f64::from(r_progress(3.0, 2.0, 1.5)), 1.5, 1e-7));
    assert!(close(f64::from(r_progress(2.0, 1.0, 1.25)), -0.5, 1e-7));
    // velocity at 60 deg to the target direction: 0.5 cos 60 = 0.25
    let d = [1.0, 0.0, 0.0];
    let v = [1.0, 3f32.sqrt(), 0.0];
    assert!(close(f64::from(r_smoothness(v, d)), 0.25, 1e-6));
    assert!(close(
        f64::from(r_smoothness([0.0, -2.0, 0.0], [0.0, 1.0, 0.0])),
        -0.5,
        1e-6
    ));
    assert_eq!(r_smoothness([0.0; 3], d), 0.0);
    // speed term peaks at v_opt = 3 with 0.3; at 4 m/s: 0.3 exp(-0.5)
    assert!(close(f64::from(r_speed(3.0, 3.0)), 0.3, 1e-7));
    assert!(close(f64::from(r_speed(4.0, 3.0)), 0.3 * (-0.5f64).exp(), 1e-6));
    assert!(close(f64::from(r_speed(1.0, 3.0)), 0.3 * (-2.0f64).exp(), 1e-6));
    // time factor clip(1 - t / T, 0.5, 1)
    assert_eq!(time_factor(0.0, 700.0), 1.0);
    assert!(close(f64::from(time_factor(175.0, 700.0)), 0.75, 1e-7));
    assert_eq!(time_factor(600.0, 700.0), 0.5);
    // eq. 24 and eq. 19
    assert_eq!(waypoint_weight(10.0, 20.0, false), 10.0);
    assert_eq!(waypoint_weight(10.0, 20.0, true), 70.0);
    assert!(close(f64::from(r_waypoint(70.0, 0.75)), 52.5, 1e-7));
    // eq. 20
    assert!(close(f64::from(r_completion(200.0, 700.0)), 100.0, 1e-7));
    // eq. 22 and 23
    assert!(close(f64::from(r_height(3.0, 3.0)), 0.2, 1e-7));
    assert!(close(f64::from(r_height(3.5, 3.0)), 0.2 * (-1.0f64).exp(), 1e-6));
    assert!(close(f64::from(r_height(2.5, 3.0)), 0.2 * (-1.0f64).exp(), 1e-6));
    assert!(close(
        f64::from(r_alignment([2.0, 2.0, 0.0], [1.0, 0.0, 0.0])),
        0.3 / 2f64.sqrt(),
        1e-6
    ));
}

/// Places env 0 at a state and steps once with the ideal hover action (so the velocity is
/// unchanged and the next position is p + v dt exactly).
fn one_step(env: &mut BatchEnv, pos: [f32; 3], vel: [f32; 3], euler: [f32; 3]) -> StepOutput {
    let s = RigidState {
        pos,
        vel,
        euler,
        rates: [0.0; 3],
        motors: [0.0; 4],
    };
    env.set_env_state(0, &s);
    let mut out = StepOutput::default();
    env.step(&[0.5, 0.0, 0.0, 0.0], &mut out);
    out
}

#[test]
fn reaching_the_last_waypoint_pays_eqs_14_to_20() {
    let task = Task::from_name("figure8").unwrap();
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 5).unwrap();
    let w = env.level_targets(0)[0];
    assert_eq!(env.env_target(0), w);
    // 0.9 m short of the single level-0 waypoint, flying at it at 6 m/s: one step covers 0.12 m
    let p0 = [w[0] - 0.9, w[1], w[2]];
    let out = one_step(&mut env, p0, [6.0, 0.0, 0.0], [0.0; 3]);
    let (d_prev, d_curr) = (0.9f64, 0.78f64);
    let t_max = 700.0;
    let expect = -0.05
        + 3.0 * (d_prev - d_curr)
        + 0.5
        + 0.3 * (-0.5f64 * 9.0).exp()
        + (5.0 * 20.0 + 20.0) * (1.0 - 1.0 / t_max)
        + (t_max - 1.0) * 0.2;
    assert!(
        close(f64::from(out.reward[0]), expect, 1e-5),
        "reward {} vs {expect}",
        out.reward[0]
    );
    assert!(out.terminated[0] && !out.truncated[0]);
    assert_eq!(out.finished.len(), 1);
    let ep = &out.finished[0];
    assert!(ep.success && !ep.crashed && ep.length == 1 && ep.level == 0);
    assert!(close(f64::from(ep.episode_return), expect, 1e-5));
    assert!(close(f64::from(ep.final_obs[0]), f64::from(p0[0]) + 0.12, 1e-5));
}

#[test]
fn intermediate_waypoint_and_level_1_3_special_terms() {
    let task = Task::from_name("figure8").unwrap();
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 5).unwrap();
    env.set_level(2); // difficulty 1.3
    env.reset_all();
    let wps = env.level_targets(2);
    assert_eq!(wps.len(), 4);
    let w = wps[0];
    // 1 m from the first waypoint along -y, moving at (2, 2, 0): no waypoint reached
    let p0 = [w[0], w[1] - 1.0, w[2]];
    let v = [2.0f32, 2.0, 0.0];
    let out = one_step(&mut env, p0, v, [0.0; 3]);
    let p1 = [f64::from(p0[0]) + 0.04, f64::from(p0[1]) + 0.04, f64::from(p0[2])];
    let dv = [
        f64::from(w[0]) - p1[0],
        f64::from(w[1]) - p1[1],
        f64::from(w[2]) - p1[2],
    ];
    let d_curr = (dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2]).sqrt();
    let speed = 8f64.sqrt();
    let cos = (2.0 * dv[0] + 2.0 * dv[1]) / (speed * d_curr);
    let expect = -0.05
        + 2.5 * (1.0 - d_curr)
        + 0.5 * cos
        + 0.3 * (-0.5 * (speed - 3.0).powi(2)).exp()
        + 0.2 * (-2.0 * (f64::from(p0[2]) - 3.0).abs()).exp()
        + 0.3 * cos;
    assert!(
        close(f64::from(out.reward[0]), expect, 2e-5),
        "reward {} vs {expect}",
        out.reward[0]
    );
    assert!(!out.terminated[0] && !out.truncated[0]);

    // now reach it (threshold 0.7 m at level 1.3): an intermediate waypoint pays w_base t_f
    let p0 = [w[0] - 0.75, w[1], w[2]];
    let out = one_step(&mut env, p0, [3.0, 0.0, 0.0], [0.0; 3]);
    let t = 2.0; // second step of the episode
    let expect = -0.05 + 2.5 * 0.06 + 0.5 + 0.3 + 0.2 + 0.3 + 15.0 * (1.0 - t / 700.0);
    assert!(
        close(f64::from(out.reward[0]), expect, 2e-5),
        "reward {} vs {expect}",
        out.reward[0]
    );
    assert!(!out.terminated[0]);
    assert_eq!(env.env_target(0), wps[1]);
    let mut obs = vec![0.0; OBS_DIM];
    env.observe(&mut obs);
    assert_eq!(obs[15], 1.0, "waypoint index advances");
    assert_eq!(&obs[..OBS_DIM], &out.obs[..]);
}

#[test]
fn hover_success_needs_the_last_two_seconds_inside_the_hold_region() {
    let task = Task::from_name("hover").unwrap();
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 9).unwrap();
    let s = RigidState {
        pos: [0.0, 0.0, 3.0],
        ..RigidState::default()
    };
    env.set_env_state(0, &s);
    let mut out = StepOutput::default();
    let mut total = 0.0f64;
    for k in 0..500 {
        env.step(&[0.5, 0.0, 0.0, 0.0], &mut out);
        // at the point, at rest: time + speed (v_opt = 0) + hold share w_base / 100
        assert!(
            close(f64::from(out.reward[0]), -0.05 + 0.3 + 0.2, 1e-6),
            "step {k}: {}",
            out.reward[0]
        );
        total += f64::from(out.reward[0]);
        if k < 499 {
            assert!(!out.terminated[0] && !out.truncated[0]);
        }
    }
    assert!(out.truncated[0] && !out.terminated[0]);
    let ep = &out.finished[0];
    assert!(ep.success && ep.length == 500);
    assert!(close(f64::from(ep.episode_return), total, 1e-4));

    // leaving the region at the very end fails the episode
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 9).unwrap();
    env.set_env_state(0, &s);
    for _ in 0..499 {
        env.step(&[0.5, 0.0, 0.0, 0.0], &mut out);
    }
    let st = env.env_state(0);
    env.set_env_state(
        0,
        &RigidState {
            pos: [0.3, 0.0, 3.0],
            ..st
        },
    );
    env.step(&[0.5, 0.0, 0.0, 0.0], &mut out);
    assert!(out.truncated[0] && !out.finished[0].success);
}

#[test]
fn crashes_terminate_with_the_penalty() {
    let task = Task::from_name("figure8").unwrap();
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 3).unwrap();
    // ground
    let out = one_step(&mut env, [5.0, 0.0, 0.05], [0.0, 0.0, -5.0], [0.0; 3]);
    assert!(out.terminated[0] && out.finished[0].crashed && !out.finished[0].success);
    assert!(out.reward[0] < -9.0);
    // tilt beyond 80 degrees
    let out = one_step(
        &mut env,
        [5.0, 0.0, 3.0],
        [0.0; 3],
        [81f32.to_radians(), 0.0, 0.0],
    );
    assert!(out.terminated[0] && out.finished[0].crashed);
    // out of bounds (x > 10)
    let out = one_step(&mut env, [9.99, 0.0, 3.0], [2.0, 0.0, 0.0], [0.0; 3]);
    assert!(out.terminated[0] && out.finished[0].crashed);
    // the reset observation is a fresh spawn near (5, 0, 3)
    assert!((out.obs[0] - 5.0).abs() < 0.31 && (out.obs[2] - 3.0).abs() < 0.31);
}

#[test]
fn gates_are_passed_only_through_the_opening_and_along_the_normal() {
    let task = Task::from_name("gates9").unwrap();
    assert_eq!(task.num_levels(), 8);
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 3).unwrap();
    let g = env.level_targets(0)[0];
    assert_eq!(g, [3.0, 0.0, 2.0]);
    // level 0: opening 1.2 m x 2.0 scale -> half width 1.2 m; gate normal +x
    let out = one_step(&mut env, [2.95, 1.1, 2.0], [5.0, 0.0, 0.0], [0.0; 3]);
    assert!(out.terminated[0] && out.finished[0].success, "inside the opening");
    let out = one_step(&mut env, [2.95, 1.3, 2.0], [5.0, 0.0, 0.0], [0.0; 3]);
    assert!(!out.terminated[0], "outside the opening");
    let out = one_step(&mut env, [3.05, 0.0, 2.0], [-5.0, 0.0, 0.0], [0.0; 3]);
    assert!(!out.terminated[0], "wrong direction");
}

#[test]
fn curriculum_levels_match_tables_i_and_ii() {
    let task = Task::from_name("figure8").unwrap();
    let env = BatchEnv::new(quad(), &task, &EnvConfig::default(), 2, 1).unwrap();
    assert_eq!(env.num_levels(), 8);
    let difficulty = [0.0, 1.0, 1.3, 1.5, 1.7, 2.0, 3.0, 4.0];
    let waypoints = [1, 3, 4, 4, 5, 5, 8, 12];
    let threshold = [0.8, 0.7, 0.7, 0.6, 0.55, 0.5, 0.5, 0.5];
    let reward = [20.0, 15.0, 15.0, 12.0, 11.0, 10.0, 10.0, 10.0];
    let progress = [3.0, 2.8, 2.5, 2.3, 2.2, 2.0, 2.0, 2.0];
    let success = [0.8f32, 0.7, 0.6, 0.5, 0.6, 0.4, 0.4, 0.4];
    for (k, lv) in task.spec.level.iter().enumerate() {
        assert_eq!(lv.difficulty, difficulty[k]);
        assert_eq!(lv.waypoints.len(), waypoints[k]);
        assert_eq!(env.level_targets(k).len(), waypoints[k]);
        assert_eq!(lv.waypoint_threshold_m, threshold[k]);
        assert_eq!(lv.waypoint_reward, reward[k]);
        assert_eq!(lv.progress_scale, progress[k]);
        assert_eq!(lv.special, k == 2, "eq. 21 special terms only at level 1.3");
        assert_eq!(env.level_success_threshold(k), success[k]);
        // the figure-8 lives in x in [3, 7], y in [-2, 2], z about 3 m
        for w in &lv.waypoints {
            assert!((3.0..=7.0).contains(&w[0]) && (-2.0..=2.0).contains(&w[1]) && (w[2] - 3.0).abs() <= 0.4);
        }
    }
    let gates = Task::from_name("gates9").unwrap();
    let genv = BatchEnv::new(quad(), &gates, &EnvConfig::default(), 1, 1).unwrap();
    for (k, want) in success.iter().enumerate() {
        assert_eq!(genv.level_success_threshold(k), *want);
    }
    assert_eq!(genv.level_targets(7).len(), 9);
    for name in ["hover", "reach-2", "reach-5", "reach-10"] {
        let t = Task::from_name(name).unwrap();
        assert_eq!(
            BatchEnv::new(quad(), &t, &EnvConfig::default(), 1, 1)
                .unwrap()
                .num_levels(),
            1
        );
    }
}

#[test]
fn set_level_applies_to_episodes_started_afterwards() {
    let task = Task::from_name("figure8").unwrap();
    let mut env = BatchEnv::new(quad(), &task, &ideal(), 1, 3).unwrap();
    env.set_level(6);
    assert_eq!(env.level(), 6);
    assert_eq!(
        env.env_target(0),
        env.level_targets(0)[0],
        "running episode keeps its level"
    );
    let out = one_step(&mut env, [5.0, 0.0, 0.05], [0.0, 0.0, -5.0], [0.0; 3]);
    assert_eq!(out.finished[0].level, 0);
    assert_eq!(env.env_target(0), env.level_targets(6)[0]);
    env.set_level(99);
    assert_eq!(env.level(), 7);
}

#[test]
fn reach_targets_lie_at_the_task_distance() {
    for (name, d) in [("reach-2", 2.0f32), ("reach-5", 5.0), ("reach-10", 10.0)] {
        let task = Task::from_name(name).unwrap();
        let env = BatchEnv::new(quad(), &task, &EnvConfig::default(), 100, 4).unwrap();
        let mut headings = Vec::new();
        for i in 0..100 {
            let t = env.env_target(i);
            assert!(((t[0] * t[0] + t[1] * t[1]).sqrt() - d).abs() < 1e-4 && t[2] == 3.0);
            headings.push(t[1].atan2(t[0]));
        }
        assert!(
            headings.iter().any(|h| *h > 1.0) && headings.iter().any(|h| *h < -1.0),
            "headings vary"
        );
    }
}

/// Random actions from a per-env stream, so env i sees the same actions in any batch.
fn run(n: usize, steps: usize, model: Model, task: &Task) -> Trace {
    run_cfg(
        n,
        steps,
        &EnvConfig {
            model,
            ..EnvConfig::default()
        },
        task,
    )
}

/// Observations and rewards per step, and the finished-episode summaries.
type Trace = (Vec<Vec<f32>>, Vec<Vec<f32>>, Vec<String>);

fn run_cfg(n: usize, steps: usize, cfg: &EnvConfig, task: &Task) -> Trace {
    let mut env = BatchEnv::new(quad(), task, cfg, n, 42).unwrap();
    env.set_level(3);
    let mut rngs: Vec<_> = (0..n)
        .map(|i| {
            let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            r.set_stream(i as u64);
            r
        })
        .collect();
    let mut out = StepOutput::default();
    let mut actions = vec![0.0f32; n * ACT_DIM];
    let (mut obs, mut rew, mut fin) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        for (i, r) in rngs.iter_mut().enumerate() {
            actions[i * ACT_DIM] = r.random_range(0.2..0.8);
            for k in 1..ACT_DIM {
                actions[i * ACT_DIM + k] = r.random_range(-0.3..0.3);
            }
        }
        env.step(&actions, &mut out);
        obs.push(out.obs.clone());
        rew.push(out.reward.clone());
        fin.extend(out.finished.iter().map(|e| format!("{e:?}")));
        assert!(out.obs.iter().all(|x| x.is_finite()) && out.reward.iter().all(|x| x.is_finite()));
    }
    (obs, rew, fin)
}

#[test]
fn batched_stepping_is_bit_identical_across_threads_and_batch_sizes() {
    let task = Task::from_name("figure8").unwrap();
    for model in [Model::Bem, Model::Ideal] {
        let pool = |k| rayon::ThreadPoolBuilder::new().num_threads(k).build().unwrap();
        let one = pool(1).install(|| run(1000, 300, model, &task));
        let two = pool(2).install(|| run(1000, 300, model, &task));
        assert!(!one.2.is_empty(), "episodes must end (and reset) during the run");
        assert_eq!(
            one.0, two.0,
            "{model:?}: observations differ between 1 and 2 threads"
        );
        assert_eq!(one.1, two.1);
        assert_eq!(one.2, two.2);
        let single = run(1, 300, model, &task);
        for k in 0..300 {
            assert_eq!(
                single.0[k][..],
                one.0[k][..OBS_DIM],
                "{model:?} step {k}: env 0 alone differs"
            );
            assert_eq!(single.1[k][0], one.1[k][0]);
        }
    }
}

#[test]
fn randomised_batches_are_bit_identical_across_threads_and_batch_sizes() {
    let task = Task::from_name("figure8").unwrap();
    let mut cfg = EnvConfig::default();
    cfg.randomization.mass_frac = 0.2;
    cfg.randomization.inertia_frac = 0.2;
    cfg.randomization.motor_tau_frac = 0.3;
    cfg.randomization.thrust_frac = 0.1;
    cfg.randomization.init_scale = 1.5;
    let pool = |k| rayon::ThreadPoolBuilder::new().num_threads(k).build().unwrap();
    let one = pool(1).install(|| run_cfg(300, 200, &cfg, &task));
    let two = pool(2).install(|| run_cfg(300, 200, &cfg, &task));
    assert_eq!(one, two);
    let single = run_cfg(1, 200, &cfg, &task);
    for k in 0..200 {
        assert_eq!(
            single.0[k][..],
            one.0[k][..OBS_DIM],
            "step {k}: env 0 alone differs"
        );
    }
    // and randomisation really changes the trajectories
    let plain = run(300, 200, Model::Bem, &task);
    assert_ne!(plain.0, one.0);
}

#[test]
fn extreme_and_nan_actions_never_produce_nan() {
    let task = Task::from_name("gates9").unwrap();
    let n = 256;
    let mut env = BatchEnv::new(quad(), &task, &EnvConfig::default(), n, 1).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut out = StepOutput::default();
    let mut ended = 0;
    for _ in 0..400 {
        let actions: Vec<f32> = (0..n * ACT_DIM)
            .map(|_| match rng.random_range(0..10) {
                0 => f32::NAN,
                1 => f32::INFINITY,
                2 => -1e30,
                _ => rng.random_range(-3.0..3.0),
            })
            .collect();
        env.step(&actions, &mut out);
        assert!(out.obs.iter().all(|x| x.is_finite()) && out.reward.iter().all(|x| x.is_finite()));
        ended += out.finished.len();
    }
    assert!(ended > n, "random flight must crash and reset");
}

#[test]
fn domain_randomisation_is_off_by_default_and_changes_dynamics_when_on() {
    let task = Task::from_name("hover").unwrap();
    let base = EnvConfig::default();
    assert!(base.randomization == flyby_sim::DomainRandomization::default());
    let mut dr = base.clone();
    dr.randomization.mass_frac = 0.2;
    dr.randomization.thrust_frac = 0.1;
    let mut out_a = StepOutput::default();
    let mut out_b = StepOutput::default();
    let mut a = BatchEnv::new(quad(), &task, &base, 8, 3).unwrap();
    let mut b = BatchEnv::new(quad(), &task, &dr, 8, 3).unwrap();
    let act = vec![0.3f32; 8 * ACT_DIM];
    a.step(&act, &mut out_a);
    b.step(&act, &mut out_b);
    assert_ne!(out_a.obs, out_b.obs);
    let mut bad = base.clone();
    bad.randomization.mass_frac = 1.5;
    assert!(BatchEnv::new(quad(), &task, &bad, 8, 3).is_err());
}
