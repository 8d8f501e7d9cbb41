//! Study files: every bundled one is valid, bad input names the key and the rule, a genome maps
//! onto the vehicle as documented, and an infeasible genome gets margins instead of a job.

use flyby_codesign::{Gene, Margins, Recipe, Study, bundled_config};

const BASE: &str = r#"
name = "t"
[search]
population = 4
generations = 2
seed = 3
[vehicle]
base = "quad450"
[training]
task = "hover"
steps = 4096
envs = 64
[evaluation]
episodes = 16
seed = 9
[[genome]]
name = "arm_length_m"
lower = 0.2
upper = 0.3
[[genome]]
name = "rotor_radius_m"
lower = 0.10
upper = 0.13
[[genome]]
name = "blades"
lower = 2
upper = 3
[[objective]]
name = "mass_kg"
direction = "minimize"
[[objective]]
name = "success_rate"
direction = "maximize"
"#;

/// `text` on the fixed-speed micro quad (no motor model, no battery), its genome without
/// rotor genes.
fn crazyflie(text: &str) -> String {
    let s = text.replace("base = \"quad450\"", "base = \"crazyflie\"");
    let cut = s.find("[[genome]]").unwrap();
    let end = s.find("[[objective]]").unwrap();
    format!(
        "{}[[genome]]\nname = \"arm_length_m\"\nlower = 0.03\nupper = 0.05\n{}",
        &s[..cut],
        &s[end..]
    )
}

#[test]
fn flight_metrics_are_objectives_where_the_task_and_vehicle_give_them() {
    // tracks give laps and energy; any vehicle gives tracking and tilt
    let track = BASE.replace("task = \"hover\"", "task = \"figure8\"").replace(
        "name = \"success_rate\"",
        "name = \"energy_per_lap_wh\"\ndirection = \"minimize\"\n[[objective]]\nname = \"position_rmse_m\"",
    );
    Study::from_toml_str(&track, "t.toml").unwrap();
    let micro = crazyflie(&BASE.replace("name = \"success_rate\"", "name = \"max_tilt_deg\""));
    Study::from_toml_str(&micro, "t.toml").unwrap();
}

fn err(text: &str) -> String {
    match Study::from_toml_str(text, "study.toml") {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bundled_studies_are_valid() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/studies");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let s = Study::from_path(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(s.file.search.population >= 4);
            n += 1;
        }
    }
    assert!(n >= 2, "expected the quickstart and the larger example");
}

#[test]
fn bad_input_names_the_key_and_the_rule() {
    let cases: Vec<(String, &[&str])> = vec![
        (BASE.replace("seed = 3", "seed = 3\nfoo = 1"), &["foo"]),
        (
            BASE.replace("lower = 0.2\nupper = 0.3", "lower = 0.3\nupper = 0.2"),
            &["genome[0]", "above"],
        ),
        (
            BASE.replace("name = \"mass_kg\"", "name = \"speed\""),
            &["objective[0].name", "speed", "mass_kg"],
        ),
        (
            BASE.replace("population = 4", "population = 3"),
            &["search.population", "4"],
        ),
        (
            BASE.replace(
                "name = \"blades\"\nlower = 2\nupper = 3",
                "name = \"motor\"\nlower = 0\nupper = 999",
            ),
            &["genome[2]", "motor", "catalogue"],
        ),
        (
            BASE.replace(
                "name = \"blades\"\nlower = 2\nupper = 3",
                "name = \"blades\"\nlower = 2\nupper = 9",
            ),
            &["genome[2]", "blades"],
        ),
        (
            BASE.replace(
                "name = \"blades\"\nlower = 2\nupper = 3",
                "name = \"blades\"\nlower = 2.5\nupper = 3",
            ),
            &["integral"],
        ),
        (
            BASE.replace("name = \"blades\"", "name = \"arm_length_m\""),
            &["appears twice"],
        ),
        (
            BASE.replace("task = \"hover\"", "task = \"moon\""),
            &["training.task", "moon"],
        ),
        (
            BASE.replace("base = \"quad450\"", "base = \"zeppelin\""),
            &["vehicle.base", "zeppelin"],
        ),
        (
            BASE.replace("episodes = 16", "episodes = 0"),
            &["evaluation.episodes"],
        ),
        (
            BASE.replace("steps = 4096", "steps = 4096\nseeds = 0"),
            &["training.seeds"],
        ),
        // the key the user wrote, not the learner's field it sets
        (
            BASE.replace("steps = 4096", "steps = 99999999999999"),
            &["training.steps", "99999999999999", "1..=10000000000"],
        ),
        // warm starts that cannot work
        (
            BASE.replace("steps = 4096", "steps = 4096\ninherit = \"grandparent\""),
            &["training.inherit", "grandparent", "parent", "nearest"],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\ninherit = \"parent\"\ninherit_steps = 8192",
            ),
            &["training.inherit_steps", "1..=training.steps (4096)", "8192"],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\ninherit = \"nearest\"\ninherit_steps = 0",
            ),
            &["training.inherit_steps", "1..="],
        ),
        (
            BASE.replace("steps = 4096", "steps = 4096\ninherit_steps = 1024"),
            &["training.inherit_steps", "training.inherit"],
        ),
        // races that cannot work
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\nracing = { rungs = [0.5, 0.25], keep = 0.5 }",
            ),
            &["training.racing.rungs[1]", "strictly increasing"],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\nracing = { rungs = [0.25, 1.0], keep = 0.5 }",
            ),
            &[
                "training.racing.rungs[1]",
                "(0, 1)",
                "full budget is the last rung",
            ],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\nracing = { rungs = [], keep = 0.5 }",
            ),
            &["training.racing.rungs", "at least one"],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\nracing = { rungs = [0.25], keep = 1.0 }",
            ),
            &["training.racing.keep", "(0, 1)", "1"],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\nracing = { rungs = [0.25], keep = 0 }",
            ),
            &["training.racing.keep", "(0, 1)"],
        ),
        (
            BASE.replace("steps = 4096", "steps = 4096\nracing = { rungs = [0.25] }"),
            &["training.racing", "keep"],
        ),
        (
            BASE.replace(
                "steps = 4096",
                "steps = 4096\nracing = { rungs = [0.25], keep = 0.5, prune = true }",
            ),
            &["training.racing", "prune"],
        ),
        (
            format!("{BASE}[constraints]\nthrust_to_weight_min = 0.5\n"),
            &["thrust_to_weight_min", ">= 1"],
        ),
        (
            format!("{BASE}[constraints]\ntip_mach_max = 0.9\n"),
            &["tip_mach_max"],
        ),
        (
            BASE.replace("name = \"success_rate\"", "name = \"lap_time_s\""),
            &["objective[1].name", "lap_time_s", "hover"],
        ),
        // a flight metric the task cannot produce, one the vehicle cannot meter
        (
            BASE.replace("name = \"success_rate\"", "name = \"energy_per_lap_wh\""),
            &["objective[1].name", "energy_per_lap_wh", "hover has no lap"],
        ),
        (
            crazyflie(&BASE.replace("name = \"success_rate\"", "name = \"mission_energy_wh\"")),
            &["objective[1].name", "mission_energy_wh", "electrical motor"],
        ),
        (
            crazyflie(&BASE.replace("name = \"success_rate\"", "name = \"flight_endurance_min\"")),
            &["objective[1].name", "flight_endurance_min", "battery"],
        ),
    ];
    for (text, needles) in cases {
        let e = err(&text);
        for n in needles {
            assert!(e.contains(n), "error `{e}` lacks `{n}`");
        }
    }
    // An empty genome and no objective at all.
    let no_genes: String = {
        let start = BASE.find("[[genome]]").unwrap();
        let end = BASE.find("[[objective]]").unwrap();
        format!("genome = []\n{}{}", &BASE[..start], &BASE[end..])
    };
    let e = err(&no_genes);
    assert!(e.contains("`genome`") && e.contains("at least one"), "{e}");
}

#[test]
fn recipes_are_the_bundled_configs() {
    let hover = flyby_sim::Task::from_name("hover").unwrap();
    let r = Recipe::for_task(&hover);
    assert_eq!(r.config, bundled_config("hover").unwrap());
    assert_eq!(r.config.rollout_steps, 32);
    let f8 = flyby_sim::Task::from_name("figure8").unwrap();
    assert!(Recipe::for_task(&f8).config.curriculum);
    assert!(bundled_config("nope").is_err());
}

#[test]
fn genome_maps_onto_the_vehicle() {
    let s = Study::from_toml_str(BASE, "t").unwrap();
    let spec = s.evo_spec();
    assert_eq!(spec.variables.len(), 3);
    assert!(spec.variables[2].is_integer());
    // the vehicle's margins and the mission constraint
    assert_eq!(spec.n_constraints, Margins::NAMES.len() + 1);
    let p = s.prepare(&[0.25, 0.115, 3.0]);
    assert_eq!(p.genome["arm_length_m"], 0.25);
    assert_eq!(p.genome["blades"], 3);
    let job = p.job.expect("a 0.25 m arm with 0.115 m rotors is feasible");
    assert_eq!(job.vehicle.arm_length_m, 0.25);
    assert_eq!(job.vehicle.rotor.radius_m, Some(0.115));
    assert_eq!(job.vehicle.rotor.blades, Some(3));
    let v = p.vehicle.unwrap();
    assert!(
        (v.span_m - 2.0 * (0.25 + 0.115)).abs() < 1e-9,
        "span {}",
        v.span_m
    );
    assert!(p.margins.unwrap().feasible());
    // Every gene name round-trips.
    for g in Gene::ALL {
        assert_eq!(Gene::from_name(g.name()), Some(g));
    }
}

#[test]
fn overlapping_rotors_are_not_trained_and_keep_their_margins() {
    let text = BASE.replace("lower = 0.2\nupper = 0.3", "lower = 0.05\nupper = 0.3");
    let s = Study::from_toml_str(&text, "t").unwrap();
    // 0.06 m arms with 0.13 m rotors: neighbouring disks overlap by far.
    let p = s.prepare(&[0.06, 0.13, 2.0]);
    assert!(p.job.is_none());
    let m = p.margins.expect("margins even when infeasible");
    assert!(m.rotor_clearance > 0.5, "{m:?}");
    assert!(p.reason.unwrap().contains("rotor_clearance"));
    // The margin grows with the overlap, so the search has a direction.
    let q = s.prepare(&[0.09, 0.13, 2.0]).margins.unwrap();
    assert!(
        q.rotor_clearance < m.rotor_clearance && q.rotor_clearance > 0.0,
        "{q:?} vs {m:?}"
    );
    let r = s.eval_result(7, None, None, Some(&m), None);
    match r.outcome {
        flyby_evo::Outcome::Evaluated { constraints, .. } => {
            // never trained, so never flown: the mission constraint is violated by success_min
            let mut want = m.to_array().to_vec();
            want.push(flyby_codesign::DEFAULT_SUCCESS_MIN);
            assert_eq!(constraints, want);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_controller_that_does_not_fly_the_mission_is_infeasible_and_loses_to_one_that_does() {
    let text = BASE.replace("seed = 9\n", "seed = 9\nsuccess_min = 0.8\n");
    assert!(text.contains("success_min = 0.8"));
    let s = Study::from_toml_str(&text, "t").unwrap();
    let m = s.prepare(&[0.25, 0.115, 3.0]).margins.unwrap();
    assert!(m.feasible());
    let objectives = |o: &[f64]| -> std::collections::BTreeMap<String, f64> {
        s.objectives
            .iter()
            .zip(o)
            .map(|((k, _), v)| (k.name().to_string(), *v))
            .collect()
    };
    let g_of = |r: &flyby_evo::EvalResult| match &r.outcome {
        flyby_evo::Outcome::Evaluated { constraints, .. } => constraints.clone(),
        other => panic!("{other:?}"),
    };
    let n = s.objectives.len();
    // the same objectives; success 0.3 and 0.9 of the held-out episodes
    let o = objectives(&vec![1.0; n]);
    let fails = s.eval_result(1, Some(&o), Some(0.3), Some(&m), None);
    let flies = s.eval_result(2, Some(&o), Some(0.9), Some(&m), None);
    assert!((g_of(&fails)[4] - 0.5).abs() < 1e-12, "{:?}", g_of(&fails));
    assert!((g_of(&flies)[4] + 0.1).abs() < 1e-12, "{:?}", g_of(&flies));
    assert!(!s.flies_mission(0.3) && s.flies_mission(0.8) && s.flies_mission(0.9));
    // a trained result without its success rate cannot be judged
    assert!(matches!(
        s.eval_result(3, Some(&o), None, Some(&m), None).outcome,
        flyby_evo::Outcome::Failed { .. }
    ));
    // NSGA-II (Deb's rules): the mission-failing candidate loses to a feasible one even when
    // its objectives are better in every sense
    let spec = s.evo_spec();
    let mut opt = s.new_optimizer().unwrap();
    let asked = opt.ask(spec_population(&s));
    let better: Vec<f64> = s
        .objectives
        .iter()
        .map(|(_, d)| {
            if d.sense() == flyby_evo::Sense::Minimize {
                -1e3
            } else {
                1e3
            }
        })
        .collect();
    let results: Vec<flyby_evo::EvalResult> = asked
        .iter()
        .enumerate()
        .map(|(i, c)| {
            if i == 0 {
                s.eval_result(c.id, Some(&objectives(&better)), Some(0.0), Some(&m), None)
            } else {
                s.eval_result(c.id, Some(&o), Some(1.0), Some(&m), None)
            }
        })
        .collect();
    let first = asked[0].id;
    opt.tell(results).unwrap();
    let front = opt.front();
    assert!(!front.is_empty() && spec.n_constraints == 5);
    assert!(
        front.iter().all(|c| c.id != first),
        "the candidate that never flew must not be on the front"
    );
}

fn spec_population(s: &Study) -> usize {
    s.nsga2_config().population
}

#[test]
fn an_overspeeding_rotor_gets_a_tip_mach_margin_not_an_error() {
    // A rotor driven past what the BEM model holds (tip Mach 1.3): infeasible with a finite,
    // positive tip-Mach margin, so NSGA-II sees how far off it is.
    let mut spec = flyby_sim::VehicleSpec::preset("crazyflie").unwrap();
    spec.motor.max_speed_rad_s = Some(20_000.0);
    let f = flyby_sim::feasibility(&spec, &flyby_sim::FeasibilityLimits::vehicle())
        .expect("margins, not an error");
    assert!(
        f.margins.tip_mach > 0.8 && f.margins.tip_mach.is_finite(),
        "{:?}",
        f.margins
    );
    assert!(f.thrust_to_weight.is_finite() && f.thrust_to_weight > 1.0);
    // Slower, the margin shrinks: the search has a direction.
    spec.motor.max_speed_rad_s = Some(12_000.0);
    let g = flyby_sim::feasibility(&spec, &flyby_sim::FeasibilityLimits::vehicle()).unwrap();
    assert!(g.margins.tip_mach < f.margins.tip_mach && g.margins.tip_mach > 0.0);
}

#[test]
fn the_study_files_constraint_rule_is_the_vehicles() {
    use flyby_sim::FeasibilityLimits;
    let study = FeasibilityLimits::study();
    let parse = |extra: &str| Study::from_toml_str(&format!("{BASE}{extra}"), "study.toml");
    // absent keys take the study's defaults, not the vehicle's
    assert_eq!(parse("").unwrap().file.constraints, study);
    assert_eq!(
        parse("[constraints]\ntip_mach_max = 0.6\n")
            .unwrap()
            .file
            .constraints,
        FeasibilityLimits {
            tip_mach_max: 0.6,
            ..study
        }
    );
    assert!(FeasibilityLimits::vehicle().check().is_ok());
    let cases: [(&str, &[f64]); 3] = [
        ("thrust_to_weight_min", &[-1.0, 0.0, 0.5, 0.999, 1.0, 1.5, 20.0]),
        ("rotor_clearance_min", &[-0.1, 0.0, 0.05, 10.0, 10.5]),
        ("tip_mach_max", &[-0.1, 0.0, 0.3, 0.7, 0.71, 0.9]),
    ];
    for (key, values) in cases {
        for &v in values {
            let mut lim = study;
            *match key {
                "thrust_to_weight_min" => &mut lim.thrust_to_weight_min,
                "rotor_clearance_min" => &mut lim.rotor_clearance_min,
                _ => &mut lim.tip_mach_max,
            } = v;
            match (lim.check(), parse(&format!("[constraints]\n{key} = {v:?}\n"))) {
                (Ok(()), Ok(s)) => assert_eq!(s.file.constraints, lim),
                (Err((k, rule)), Err(e)) => {
                    let e = e.to_string();
                    assert!(
                        e.contains(&format!("constraints.{k}")) && e.contains(&rule),
                        "{e}"
                    );
                }
                (a, b) => panic!(
                    "{key} = {v}: the vehicle's rule says {a:?}, the study file {:?}",
                    b.err()
                ),
            }
        }
    }
}

#[test]
fn the_learning_rate_anneals_to_zero_over_the_study_budget() {
    let s = Study::from_toml_str(BASE, "t").unwrap();
    let c = &s.train_config;
    assert_eq!(c.total_steps, 4096);
    let n = c.num_updates();
    assert_eq!(c.learning_rate_at(0), c.learning_rate);
    let end = c.learning_rate_at(n - 1);
    assert!((end - c.learning_rate / n as f64).abs() < 1e-15, "{end}");
}

/// BASE with the quad450 preset written inline as `[vehicle.spec]`, `edit` applied to it.
fn inline_vehicle(edit: impl FnOnce(&mut toml::Table)) -> String {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/vehicles/quad450.toml"
    ))
    .unwrap();
    let mut spec: toml::Table = toml::from_str(&text).unwrap();
    edit(&mut spec);
    let mut study: toml::Table = toml::from_str(BASE).unwrap();
    let mut vehicle = toml::Table::new();
    vehicle.insert("spec".into(), toml::Value::Table(spec));
    study.insert("vehicle".into(), toml::Value::Table(vehicle));
    toml::to_string(&study).unwrap()
}

#[test]
fn an_inline_vehicle_that_breaks_a_vehicle_rule_is_refused_when_the_file_is_read() {
    // The preset written inline is the preset.
    let same = Study::from_toml_str(&inline_vehicle(|_| {}), "inline.toml").unwrap();
    let preset = Study::from_toml_str(BASE, "base.toml").unwrap();
    assert_eq!(
        serde_json::to_value(&same.base_vehicle).unwrap(),
        serde_json::to_value(&preset.base_vehicle).unwrap()
    );
    // A negative arm, a negative hub mass: refused naming the key under vehicle.spec.
    let arm = inline_vehicle(|t| {
        t.insert("arm_length_m".into(), toml::Value::Float(-0.2));
    });
    let e = Study::from_toml_str(&arm, "inline.toml").unwrap_err().to_string();
    assert!(
        e.contains("vehicle.spec.arm_length_m") && e.contains("must be > 0"),
        "{e}"
    );
    let hub = inline_vehicle(|t| {
        t["mass"]
            .as_table_mut()
            .unwrap()
            .insert("hub_kg".into(), toml::Value::Float(-1.0));
    });
    let e = Study::from_toml_str(&hub, "inline.toml").unwrap_err().to_string();
    assert!(e.contains("vehicle.spec.mass.hub_kg"), "{e}");
}

#[test]
fn a_child_inherits_from_its_nearer_usable_parent_or_the_nearest_relative() {
    use flyby_codesign::{Inheritance, Relative};
    let with = |rule: &str| {
        Study::from_toml_str(
            &BASE.replace("steps = 4096", &format!("steps = 4096\ninherit = \"{rule}\"")),
            "t.toml",
        )
        .unwrap()
    };
    let none = Study::from_toml_str(BASE, "t.toml").unwrap();
    assert_eq!(none.inheritance(), Inheritance::None);
    let (parent, nearest) = (with("parent"), with("nearest"));
    assert_eq!(parent.inherit_steps(), 1024, "a quarter of steps by default");
    // genes: arm 0.2..0.3, radius 0.10..0.13, blades 2..3; a radius step of 0.03 is as far
    // as an arm step of 0.1 once normalised
    let rel = |candidate: i64, evo_id: u64, genome: [f64; 3]| Relative {
        candidate,
        evo_id,
        genome: genome.to_vec(),
        policy_sha256: format!("{candidate:064}"),
    };
    let pool = vec![
        rel(10, 0, [0.20, 0.10, 2.0]),
        rel(11, 1, [0.30, 0.13, 3.0]),
        rel(12, 2, [0.25, 0.115, 2.0]),
        rel(13, 3, [0.25, 0.115, 2.0]),
    ];
    let x = [0.24, 0.112, 2.0];
    assert_eq!(none.choose_relative(&x, &[0, 1], &pool), None);
    // parent: only the two parents count, the nearer one wins
    assert_eq!(parent.choose_relative(&x, &[1, 0], &pool).unwrap().candidate, 10);
    assert_eq!(
        parent
            .choose_relative(&[0.29, 0.125, 3.0], &[0, 1], &pool)
            .unwrap()
            .candidate,
        11
    );
    // a parent without a usable policy (not in the pool) leaves the other; none: scratch
    assert_eq!(parent.choose_relative(&x, &[1, 7], &pool).unwrap().candidate, 11);
    assert_eq!(parent.choose_relative(&x, &[7, 8], &pool), None);
    assert_eq!(
        parent.choose_relative(&x, &[], &pool),
        None,
        "generation 0 trains from scratch"
    );
    // nearest: anyone, ties to the lower candidate id
    assert_eq!(nearest.choose_relative(&x, &[0, 1], &pool).unwrap().candidate, 12);
    let mut shuffled = pool.clone();
    shuffled.reverse();
    assert_eq!(nearest.choose_relative(&x, &[], &shuffled).unwrap().candidate, 12);
    assert_eq!(nearest.choose_relative(&x, &[], &[]), None);
    // normalised: 0.03 of radius is a whole span, 0.03 of arm is 0.3 of one
    assert!(
        nearest.gene_distance(&[0.2, 0.10, 2.0], &[0.2, 0.13, 2.0])
            > nearest.gene_distance(&[0.2, 0.10, 2.0], &[0.23, 0.10, 2.0])
    );
    // the job records the choice and the budget
    let prepared = nearest.prepare(&[0.25, 0.115, 2.0]);
    let mut job = prepared.job.expect("a feasible genome gets a job");
    assert!(job.inherit.is_none());
    nearest.inherit_into(&mut job, &pool[2]);
    let i = job.inherit.clone().unwrap();
    assert_eq!(
        (i.candidate, i.steps, i.policy_sha256.as_str()),
        (12, 1024, pool[2].policy_sha256.as_str())
    );
    let text = serde_json::to_string(&job).unwrap();
    let back: flyby_codesign::CandidateSpec = serde_json::from_str(&text).unwrap();
    assert_eq!(back, job);
    // the stored genome reads back as the vector
    assert_eq!(
        nearest.genome_vector(&prepared.genome).unwrap(),
        vec![0.25, 0.115, 2.0]
    );
}

/// A race splits a candidate's budget into rungs at the file's shares: each rung trains on
/// from where the one before stopped, the rungs add up to the whole budget, the last is full
/// fidelity; the next rung's job continues from the candidate's own policy with that rung's
/// samples. A warm-started child races over its own (inherit) budget.
#[test]
fn a_race_splits_the_budget_into_rungs_that_add_up_to_it() {
    let text = BASE.replace(
        "steps = 4096",
        "steps = 400000\nracing = { rungs = [0.1, 0.35], keep = 0.5 }",
    );
    let study = Study::from_toml_str(&text, "race.toml").unwrap();
    let race = study.racing().unwrap();
    assert_eq!(race.len(), 3);
    assert_eq!((race.kept(4), race.kept(5), race.kept(1)), (2, 3, 1));
    for budget in [400_000u64, 100_000, 7, 3] {
        let rungs: Vec<_> = (0..3).map(|i| study.rung(budget, i).unwrap()).collect();
        assert!(study.rung(budget, 3).is_none());
        assert_eq!(rungs.iter().map(|r| r.steps).sum::<u64>(), budget, "{rungs:?}");
        let mut before = 0;
        for r in &rungs {
            assert_eq!(r.before, before);
            assert!(r.steps >= 1);
            before += r.steps;
        }
        assert_eq!(
            rungs.iter().map(|r| r.fidelity).collect::<Vec<_>>(),
            [0.1, 0.35, 1.0]
        );
        assert_eq!(rungs[2].index + 1, rungs[2].of);
    }
    assert_eq!(study.rung(400_000, 0).unwrap().steps, 40_000);
    assert_eq!(study.rung(400_000, 1).unwrap().steps, 100_000);
    // a job enters at rung 0 and moves on from its own policy
    let p = study.prepare(&[0.25, 0.115, 3.0]);
    let mut job = p.job.expect("a feasible genome trains");
    study.start_race(&mut job);
    assert_eq!(job.steps_per_seed(), 40_000);
    assert_eq!(job.fidelity(), 0.1);
    let next = study.next_rung(&job, 17, &"ab".repeat(32)).unwrap();
    assert_eq!(next.steps_per_seed(), 100_000);
    assert_eq!(next.rung.as_ref().unwrap().before, 40_000);
    let from = next.inherit.as_ref().unwrap();
    assert_eq!((from.candidate, from.steps), (17, 100_000));
    let last = study.next_rung(&next, 17, &"cd".repeat(32)).unwrap();
    assert_eq!(last.fidelity(), 1.0);
    assert!(study.next_rung(&last, 17, &"cd".repeat(32)).is_err());
    // the job survives the wire
    let back: flyby_codesign::CandidateSpec =
        serde_json::from_str(&serde_json::to_string(&last).unwrap()).unwrap();
    assert_eq!(back, last);
}

/// A stored policy scored again (`rescore`) on the study's own evaluation episodes gives the
/// objectives and success rate training reported (a second path to the same numbers), and on
/// another seed's episodes other values of the same kinds.
#[test]
fn a_policy_scored_again_on_its_own_episodes_gives_what_training_reported() {
    struct Quiet;
    impl flyby_codesign::CandidateHooks for Quiet {}
    let text = BASE.replace(
        "name = \"success_rate\"\ndirection = \"maximize\"",
        "name = \"position_rmse_m\"\ndirection = \"minimize\"\n[[objective]]\nname = \"success_rate\"\ndirection = \"maximize\"",
    );
    let study = Study::from_toml_str(&text, "t.toml").unwrap();
    let spec = study
        .prepare(&study.center_genome())
        .job
        .expect("the centre genome is trained");
    let tables = flyby_sim::TableCache::default();
    let trained = flyby_codesign::train_candidate(&spec, None, &tables, &mut Quiet).unwrap();
    let same = flyby_codesign::rescore(&spec, &trained.policy, spec.eval_seed, &tables).unwrap();
    assert_eq!(same.objectives, trained.objectives);
    assert_eq!(same.success_rate, trained.seeds[0].eval.success_rate);
    let fresh = flyby_codesign::rescore(&spec, &trained.policy, spec.eval_seed + 1, &tables).unwrap();
    assert_eq!(
        fresh.objectives.keys().collect::<Vec<_>>(),
        ["position_rmse_m", "success_rate"]
    );
    assert_ne!(
        fresh.objectives["position_rmse_m"],
        same.objectives["position_rmse_m"]
    );
}
