//! Issue 12 in the simulator: sizes and budgets checked before work starts, states outside the
//! model's range refused up front, a state that turns non-finite stops with its step, task
//! targets inside their own bounds.

use flyby_sim::MAX_ENVS;
use flyby_sim::MAX_EPISODE_STEPS;
use flyby_sim::{BatchEnv, Dynamics, EnvConfig, Model, RigidState, SimError, Task, Vehicle};
use flyby_sim::{MAX_ANGLE_RAD, RATE_LIMIT, THETA_LIMIT};

fn hover_text() -> String {
    flyby_sim::BUILTIN_TASKS
        .iter()
        .find(|(n, _)| *n == "hover")
        .unwrap()
        .1
        .to_string()
}

#[test]
fn oversized_env_requests_are_refused_before_allocating() {
    let v = Vehicle::default_450();
    let t = Task::from_name("hover").unwrap();
    let cfg = EnvConfig {
        model: Model::Ideal,
        ..EnvConfig::default()
    };
    for n in [MAX_ENVS + 1, 10_000_000_000, usize::MAX] {
        let e = BatchEnv::new(&v, &t, &cfg, n, 0).err().expect("refused");
        let msg = e.to_string();
        assert!(msg.contains("maximum") && msg.contains("GB"), "{msg}");
    }
    let e = BatchEnv::new(&v, &t, &cfg, 0, 0).err().unwrap();
    assert!(e.to_string().contains("num_envs"), "{e}");
}

#[test]
fn non_finite_and_absurd_env_settings_are_refused() {
    let v = Vehicle::default_450();
    let t = Task::from_name("hover").unwrap();
    let mut bad = Vec::new();
    for dt in [f64::NAN, f64::INFINITY, -0.01, 0.5] {
        bad.push((
            EnvConfig {
                dt,
                ..EnvConfig::default()
            },
            "dt",
        ));
    }
    let mut c = EnvConfig::default();
    c.randomization.init_scale = 1e6;
    bad.push((c.clone(), "init_scale"));
    c.randomization.init_scale = f64::NAN;
    bad.push((c, "init_scale"));
    let mut c = EnvConfig::default();
    c.randomization.mass_frac = f64::NAN;
    bad.push((c, "mass_frac"));
    bad.push((
        EnvConfig {
            episode_steps: Some(MAX_EPISODE_STEPS + 1),
            ..EnvConfig::default()
        },
        "episode_steps",
    ));
    // an init scale within its range that pushes the hover spawn ball (1 m) out of the 5 m box
    let mut c = EnvConfig::default();
    c.randomization.init_scale = 4.0;
    bad.push((c, "bounds"));
    for (cfg, needle) in bad {
        let msg = BatchEnv::new(&v, &t, &cfg, 1, 0)
            .err()
            .expect("refused")
            .to_string();
        assert!(msg.contains(needle), "{needle}: {msg}");
        if needle != "bounds" {
            assert!(cfg.validate("x").is_err());
        }
    }
}

#[test]
fn bench_budgets_are_checked_before_timing() {
    let v = Vehicle::default_450();
    let t = Task::from_name("hover").unwrap();
    let cfg = EnvConfig {
        model: Model::Ideal,
        ..EnvConfig::default()
    };
    for (envs, threads, secs, needle) in [
        (8, 1, f64::NAN, "seconds"),
        (8, 1, f64::INFINITY, "seconds"),
        (8, 1, -1.0, "seconds"),
        (8, 1, 1e9, "seconds"),
        (8, 0, 0.01, "threads"),
        (8, usize::MAX, 0.01, "threads"),
        (usize::MAX, 1, 0.01, "envs"),
    ] {
        let msg = flyby_sim::bench::measure(&v, &t, &cfg, envs, threads, secs)
            .expect_err("refused")
            .to_string();
        assert!(msg.contains(needle), "{needle}: {msg}");
    }
}

#[test]
fn initial_states_outside_the_model_range_are_refused() {
    let d = Dynamics::new(&Vehicle::default_450(), Model::Bem, 0.02);
    let ok = RigidState::from_state12(
        [0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.1, -0.2, 3.0, 0.0, 0.0, 0.0],
        d.hover_motors(),
    );
    ok.check_range("init").unwrap();
    for (k, v, needle) in [
        (6, 1e20, "phi"),
        (8, -1e20, "psi"),
        (6, MAX_ANGLE_RAD * 1.01, "phi"),
        (7, THETA_LIMIT, "theta"),
        (9, RATE_LIMIT * 2.0, "`p`"),
        (0, f32::NAN, "`x`"),
        (4, f32::INFINITY, "vy"),
        (2, 1e9, "`z`"),
    ] {
        let mut s = ok.state12();
        s[k] = v;
        let st = RigidState::from_state12(s, d.hover_motors());
        let msg = st.check_range("--init").unwrap_err().to_string();
        assert!(
            msg.starts_with("--init") && msg.contains(needle),
            "{needle}: {msg}"
        );
    }
    // radians are reported as radians
    let mut s = ok.state12();
    s[6] = 100.0;
    let msg = RigidState::from_state12(s, d.hover_motors())
        .check_range("--init")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("100 rad") && !msg.contains("deg"), "{msg}");
}

#[test]
fn a_state_that_turns_non_finite_stops_with_its_step() {
    for model in [Model::Bem, Model::Ideal] {
        let d = Dynamics::new(&Vehicle::default_450(), model, 0.02);
        let mut s = RigidState::from_state12([0.0; 12], d.hover_motors());
        s.pos[2] = 3.0;
        for k in 1..=5 {
            d.step_checked(&mut s, [0.5, 0.0, 0.0, 0.0], k).unwrap();
        }
        // a velocity at the edge of f32 overflows on the next position update
        s.vel[0] = f32::MAX;
        s.pos[0] = f32::MAX;
        let e = d.step_checked(&mut s, [0.5, 0.0, 0.0, 0.0], 6).unwrap_err();
        assert!(matches!(e, SimError::NonFinite { step: 6, .. }), "{e}");
        assert!(
            e.to_string().contains("step 6") && e.to_string().contains("`x`"),
            "{e}"
        );
        let mut s = RigidState::from_state12([0.0; 12], d.hover_motors());
        let e = d.step_checked(&mut s, [f32::NAN, 0.0, 0.0, 0.0], 1).unwrap_err();
        assert!(e.to_string().contains("action"), "{e}");
    }
}

#[test]
fn task_targets_outside_their_bounds_are_refused_when_loaded() {
    let reach = flyby_sim::BUILTIN_TASKS
        .iter()
        .find(|(n, _)| *n == "reach-10")
        .unwrap()
        .1;
    for (from, to, needle) in [
        // the reach circle (10 m around the spawn centre) leaves a 12 m box
        (
            "bounds_min_m = [-16.0, -16.0, 0.0]",
            "bounds_min_m = [-12.0, -8.0, 0.0]",
            "reach_distance_m",
        ),
        // the spawn ball reaches the floor
        ("pos_radius_m = 0.3", "pos_radius_m = 3.5", "spawn.pos_radius_m"),
        (
            "center_m = [0.0, 0.0, 3.0]",
            "center_m = [0.0, 0.0, 30.0]",
            "spawn.center_m",
        ),
        (
            "episode_steps = 700",
            "episode_steps = 4000000000",
            "episode_steps",
        ),
        ("final_bonus = 20.0", "final_bonus = 1e300", "final_bonus"),
        (
            "bounds_max_m = [16.0, 16.0, 8.0]",
            "bounds_max_m = [16.0, 16.0, 1e300]",
            "bounds_max_m[2]",
        ),
    ] {
        let text = reach.replace(from, to);
        assert_ne!(text, reach, "{from}");
        let msg = Task::from_toml_str(&text, "r.toml").unwrap_err().to_string();
        assert!(
            msg.starts_with("r.toml") && msg.contains(needle),
            "{needle}: {msg}"
        );
    }
    // the hover (hold) point
    let text = hover_text().replace("waypoints = [[0.0, 0.0, 3.0]]", "waypoints = [[0.0, 0.0, 9.0]]");
    let msg = Task::from_toml_str(&text, "h.toml").unwrap_err().to_string();
    assert!(
        msg.contains("waypoints[0]") && msg.contains("inside the bounds"),
        "{msg}"
    );
    for (n, _) in flyby_sim::BUILTIN_TASKS {
        Task::from_name(n).unwrap();
    }
}
