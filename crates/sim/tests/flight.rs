//! Flight metrics of finished episodes (`EpisodeSummary::flight`) against independent
//! results: the vehicle's direct-BEM hover power, the positions and attitudes the
//! observations report step by step, and the energy of shorter prefixes of the same flight.

use std::sync::OnceLock;

use flyby_sim::{
    ACT_DIM, BatchEnv, EnvConfig, EpisodeSummary, FlightStats, Model, OBS_DIM, StepOutput, Task, Vehicle,
};
use rand::{Rng, SeedableRng};

fn quad() -> &'static Vehicle {
    static V: OnceLock<Vehicle> = OnceLock::new();
    V.get_or_init(Vehicle::default_450)
}

fn hover_task() -> Task {
    Task::from_name("hover").unwrap()
}

/// The collective that asks each rotor for a quarter of the weight.
fn hover_collective(v: &Vehicle) -> f32 {
    (v.mass.total_kg * 9.81 / 4.0 / v.derived.max_thrust_per_rotor_n) as f32
}

/// Runs `n` environments until each finished one episode, with `action(env, step)`;
/// returns each env's first summary and, per env, the (position, cos tilt) after every step
/// of that episode as the observations report them.
#[allow(clippy::type_complexity)]
fn fly(
    v: &Vehicle,
    task: &Task,
    cfg: &EnvConfig,
    n: usize,
    mut action: impl FnMut(usize, u32) -> [f32; 4],
) -> (Vec<EpisodeSummary>, Vec<Vec<([f32; 3], f32)>>) {
    let mut env = BatchEnv::new(v, task, cfg, n, 7).unwrap();
    let mut out = StepOutput::default();
    let mut first: Vec<Option<EpisodeSummary>> = vec![None; n];
    let mut track: Vec<Vec<([f32; 3], f32)>> = vec![Vec::new(); n];
    let mut acts = vec![0.0f32; n * ACT_DIM];
    let mut step = 0u32;
    while first.iter().any(Option::is_none) {
        for e in 0..n {
            acts[e * ACT_DIM..(e + 1) * ACT_DIM].copy_from_slice(&action(e, step));
        }
        env.step(&acts, &mut out);
        let mut obs_of: Vec<[f32; OBS_DIM]> = (0..n)
            .map(|e| out.obs[e * OBS_DIM..(e + 1) * OBS_DIM].try_into().unwrap())
            .collect();
        for s in &out.finished {
            obs_of[s.env] = s.final_obs;
        }
        for e in 0..n {
            if first[e].is_none() {
                let o = obs_of[e];
                track[e].push(([o[0], o[1], o[2]], o[6].cos() * o[7].cos()));
            }
        }
        for s in &out.finished {
            if first[s.env].is_none() {
                first[s.env] = Some(s.clone());
            }
        }
        step += 1;
        assert!(step < 100_000, "episodes never ended");
    }
    (first.into_iter().map(Option::unwrap).collect(), track)
}

fn still() -> EnvConfig {
    let mut cfg = EnvConfig::default();
    cfg.randomization.init_scale = 0.0;
    cfg
}

fn mean_power_w(f: &FlightStats) -> f64 {
    f.energy_j.expect("an electrical vehicle meters energy") / f.duration_s
}

#[test]
fn a_steady_hover_draws_the_vehicles_hover_electrical_power() {
    let v = quad();
    let a0 = hover_collective(v);
    let (sums, _) = fly(v, &hover_task(), &still(), 3, |_, _| [a0, 0.0, 0.0, 0.0]);
    let want = v.derived.hover_electrical_power_w.expect("quad450 is electrical");
    for s in &sums {
        let f = s.flight;
        let p = mean_power_w(&f);
        // the table against the direct BEM solve, the lag's first steps: within a few percent,
        // and a hover costs no less than the trimmed figure
        assert!(
            p >= 0.99 * want && p <= 1.03 * want,
            "{p} W flown, hover figure {want} W"
        );
        assert!(f.position_rmse_m < 0.01, "{f:?}");
        assert!(f.max_tilt_deg < 0.1, "{f:?}");
        assert_eq!((f.targets_passed, f.targets_total), (1, 1), "the hold succeeds");
        assert!(s.success);
        assert!((f.duration_s - f64::from(s.length) * 0.02).abs() < 1e-12);
    }
}

#[test]
fn working_the_attitude_costs_more_energy_than_holding_it() {
    let v = quad();
    let a0 = hover_collective(v);
    let (calm, _) = fly(v, &hover_task(), &still(), 1, |_, _| [a0, 0.0, 0.0, 0.0]);
    // the same collective with the yaw torque switched +-0.15 every 25 steps (slower than the
    // motors' lag, so the thrust stays the weight): the rotor pairs trade thrust, and power
    // grows faster than thrust
    let (busy, _) = fly(v, &hover_task(), &still(), 1, |_, t| {
        let yaw = if (t / 25) % 2 == 0 { 0.15 } else { -0.15 };
        [a0, 0.0, 0.0, yaw]
    });
    assert!(!calm[0].crashed && !busy[0].crashed, "{calm:?} {busy:?}");
    assert_eq!(calm[0].length, busy[0].length);
    let (e_calm, e_busy) = (calm[0].flight.energy_j.unwrap(), busy[0].flight.energy_j.unwrap());
    assert!(e_busy > 1.002 * e_calm, "busy {e_busy} J, calm {e_calm} J");
}

#[test]
fn rmse_and_tilt_match_the_flown_positions_and_attitudes() {
    let v = quad();
    let task = hover_task();
    // random spawns (offsets, tilts) and random actions around the hover collective
    let cfg = EnvConfig::default();
    let a0 = hover_collective(v);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let noise: Vec<[f32; 4]> = (0..4 * 600)
        .map(|_| {
            [
                a0 + rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
            ]
        })
        .collect();
    let (sums, track) = fly(v, &task, &cfg, 4, |e, t| {
        noise[(e * 600 + t as usize) % noise.len()]
    });
    let env = BatchEnv::new(v, &task, &cfg, 4, 7).unwrap();
    for (e, s) in sums.iter().enumerate() {
        let hold = env.env_target(e);
        let steps = &track[e];
        assert_eq!(steps.len(), s.length as usize);
        let d2: f64 = steps
            .iter()
            .map(|(p, _)| (0..3).map(|k| f64::from(p[k] - hold[k]).powi(2)).sum::<f64>())
            .sum();
        let rmse = (d2 / steps.len() as f64).sqrt();
        let cmin = steps.iter().map(|&(_, c)| c).fold(1.0f32, f32::min);
        let tilt = f64::from(cmin.clamp(-1.0, 1.0)).acos().to_degrees();
        assert!(
            (s.flight.position_rmse_m - rmse).abs() <= 1e-5 * rmse.max(1.0),
            "{} vs {rmse}",
            s.flight.position_rmse_m
        );
        assert!(
            (s.flight.max_tilt_deg - tilt).abs() < 1e-2,
            "{} vs {tilt}",
            s.flight.max_tilt_deg
        );
        assert!(s.flight.max_tilt_deg > 0.5, "random spawns tilt: {:?}", s.flight);
    }
}

#[test]
fn energy_only_accumulates_and_the_same_flight_costs_the_same() {
    let v = quad();
    let task = hover_task();
    let a0 = hover_collective(v);
    let action = |e: usize, t: u32| {
        let k = (e as f32 + 1.0) * 0.01;
        [a0 + k * ((t as f32) * 0.3).sin(), k, -k, 2.0 * k]
    };
    // the same seed and actions, stopped after more and more steps: a prefix of the same
    // flight, so the energy can only grow
    let mut last = [0.0f64; 3];
    for steps in [1u32, 10, 50, 200, 500] {
        let cfg = EnvConfig {
            episode_steps: Some(steps),
            ..EnvConfig::default()
        };
        let (a, _) = fly(v, &task, &cfg, 3, action);
        let (b, _) = fly(v, &task, &cfg, 3, action);
        assert_eq!(a, b, "a replay must give the same summaries, bit for bit");
        for (e, s) in a.iter().enumerate() {
            if s.crashed || s.length < steps {
                continue;
            }
            let energy = s.flight.energy_j.unwrap();
            assert!(
                energy > last[e],
                "env {e}: {energy} J after {steps} steps, {} before",
                last[e]
            );
            last[e] = energy;
        }
    }
    assert!(last.iter().all(|&e| e > 0.0));
}

#[test]
fn no_electrical_drive_or_the_ideal_model_meters_no_energy() {
    let fixed = Vehicle::preset("crazyflie").unwrap();
    let (s, _) = fly(&fixed, &hover_task(), &still(), 1, |_, _| [0.5, 0.0, 0.0, 0.0]);
    assert_eq!(s[0].flight.energy_j, None);
    let ideal = EnvConfig {
        model: Model::Ideal,
        ..still()
    };
    let (s, _) = fly(quad(), &hover_task(), &ideal, 1, |_, _| [0.5, 0.0, 0.0, 0.0]);
    assert_eq!(s[0].flight.energy_j, None);
    assert!(s[0].flight.position_rmse_m < 1e-6);
}

#[test]
fn a_heavier_pack_of_the_same_chemistry_costs_more_energy_for_the_same_flight() {
    let with_pack = |name: &str| {
        let text = flyby_sim::DEFAULT_450_TOML
            .replace("catalogue = \"3s-3000\"", &format!("catalogue = \"{name}\""));
        assert!(text.contains(&format!("\"{name}\"")));
        let spec = flyby_sim::VehicleSpec::from_toml_str(&text, "quad450.toml").unwrap();
        Vehicle::from_spec(spec, "quad450.toml").unwrap()
    };
    let (light, heavy) = (with_pack("3s-1300"), with_pack("3s-3000"));
    assert!(heavy.mass.total_kg > light.mass.total_kg);
    let energy = |v: &Vehicle| {
        let a0 = hover_collective(v);
        let (s, _) = fly(v, &hover_task(), &still(), 1, |_, _| [a0, 0.0, 0.0, 0.0]);
        assert!(s[0].success);
        s[0].flight.energy_j.unwrap()
    };
    let (e_light, e_heavy) = (energy(&light), energy(&heavy));
    // hover power grows like m^1.5: the heavier pack costs more over the same 10 s
    assert!(e_heavy > 1.05 * e_light, "heavy {e_heavy} J, light {e_light} J");
}

/// A cascaded controller written from the rigid-body model alone (no learning): fly towards
/// the current target at `speed` (velocity loop), tilt for the acceleration that needs
/// (small-angle inversion of the body-z thrust direction), PD attitude loops at 12 rad/s.
/// It reads only the observation: position, velocity, attitude, rates, and the unit
/// direction to the target.
fn pursuit(v: &Vehicle, speed: f32) -> impl Fn(&[f32]) -> [f32; 4] {
    let (m, g) = (v.mass.total_kg as f32, 9.81f32);
    let t_max = 4.0 * v.derived.max_thrust_per_rotor_n as f32;
    let i = v.mass.inertia_kg_m2.map(|x| x as f32);
    let (txy, tz) = (
        v.derived.torque_max_xy_nm as f32,
        v.derived.torque_max_z_nm as f32,
    );
    move |o: &[f32]| {
        let (vel, (phi, theta, psi), rate) = ([o[3], o[4], o[5]], (o[6], o[7], o[8]), [o[9], o[10], o[11]]);
        let dir = [o[12], o[13], o[14]];
        let mut acc = [0.0f32; 3];
        for k in 0..3 {
            acc[k] = 2.5 * (speed * dir[k] - vel[k]);
        }
        let h = (acc[0] * acc[0] + acc[1] * acc[1]).sqrt();
        if h > 4.0 {
            acc[0] *= 4.0 / h;
            acc[1] *= 4.0 / h;
        }
        // body_z = (cos psi sin theta + sin psi sin phi, sin psi sin theta - cos psi sin phi, ..)
        let (bx, by) = (
            acc[0] * psi.cos() + acc[1] * psi.sin(),
            -acc[0] * psi.sin() + acc[1] * psi.cos(),
        );
        let (theta_d, phi_d) = ((bx / g).clamp(-0.5, 0.5), (-by / g).clamp(-0.5, 0.5));
        let collective = m * (g + acc[2]) / (phi.cos() * theta.cos()) / t_max;
        let (w, zeta) = (12.0f32, 0.8f32);
        let pd =
            |e: f32, rate: f32, inertia: f32, tau: f32| inertia * (w * w * e - 2.0 * zeta * w * rate) / tau;
        [
            collective,
            pd(phi_d - phi, rate[0], i[0], txy),
            pd(theta_d - theta, rate[1], i[1], txy),
            pd(-psi, rate[2], i[2], tz),
        ]
    }
}

/// The first episode of each of `n` environments at the task's top curriculum level, flown
/// by `control` from each step's observation.
fn fly_closed(
    v: &Vehicle,
    task: &Task,
    n: usize,
    control: impl Fn(&[f32]) -> [f32; 4],
) -> Vec<EpisodeSummary> {
    let mut env = BatchEnv::new(v, task, &EnvConfig::default(), n, 11).unwrap();
    env.set_level(env.num_levels() - 1);
    env.reset_all();
    let mut obs = vec![0.0f32; n * OBS_DIM];
    env.observe(&mut obs);
    let mut out = StepOutput::default();
    let mut first: Vec<Option<EpisodeSummary>> = vec![None; n];
    let mut acts = vec![0.0f32; n * ACT_DIM];
    for _ in 0..10_000 {
        for e in 0..n {
            acts[e * ACT_DIM..(e + 1) * ACT_DIM]
                .copy_from_slice(&control(&obs[e * OBS_DIM..(e + 1) * OBS_DIM]));
        }
        env.step(&acts, &mut out);
        obs.copy_from_slice(&out.obs);
        for s in &out.finished {
            first[s.env].get_or_insert_with(|| s.clone());
        }
        if first.iter().all(Option::is_some) {
            return first.into_iter().map(Option::unwrap).collect();
        }
    }
    panic!("episodes never ended");
}

#[test]
fn a_figure8_lap_costs_more_power_than_hover_and_a_heavier_pack_more_energy_per_lap() {
    let task = Task::from_name("figure8").unwrap();
    let with_pack = |name: &str| {
        let text = flyby_sim::DEFAULT_450_TOML
            .replace("catalogue = \"3s-3000\"", &format!("catalogue = \"{name}\""));
        let spec = flyby_sim::VehicleSpec::from_toml_str(&text, "quad450.toml").unwrap();
        Vehicle::from_spec(spec, "quad450.toml").unwrap()
    };
    // mean power over a lap and energy per lap of the laps flown, for each pack
    let laps = |v: &Vehicle| {
        let sums = fly_closed(v, &task, 4, pursuit(v, 2.5));
        let mut out = Vec::new();
        for s in &sums {
            let f = s.flight;
            assert!(
                s.success && !s.crashed,
                "the pursuit controller flies the lap: {s:?}"
            );
            assert_eq!(f.targets_passed, f.targets_total);
            assert_eq!(f.targets_total, 12, "the top level's waypoints");
            let lap = f.lap_time_s.expect("a completed lap has a lap time");
            assert!((lap - f.duration_s).abs() < 1e-9, "the episode ends with the lap");
            out.push((mean_power_w(&f), f.energy_j.unwrap()));
        }
        out
    };
    let heavy = with_pack("3s-3000");
    let hover = heavy.derived.hover_electrical_power_w.unwrap();
    let flown = laps(&heavy);
    for &(p, _) in &flown {
        // banking to turn needs more thrust than the weight, and the rotors climb along their
        // axes when the tilted vehicle flies forward: the lap draws more than the hover figure
        assert!(p > 1.03 * hover, "lap at {p} W, hover {hover} W");
    }
    let light = with_pack("3s-1300");
    assert!(heavy.mass.total_kg > light.mass.total_kg + 0.1);
    let e = |l: &[(f64, f64)]| l.iter().map(|x| x.1).sum::<f64>() / l.len() as f64;
    let (e_heavy, e_light) = (e(&flown), e(&laps(&light)));
    assert!(
        e_heavy > 1.05 * e_light,
        "per lap: heavy {e_heavy} J, light {e_light} J"
    );
}
