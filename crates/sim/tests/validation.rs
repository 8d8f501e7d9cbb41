//! Bad vehicle and task files give errors that name the field and the rule.

use flyby_sim::{CRAZYFLIE_TOML, DEFAULT_450_TOML, SimError, Task, Vehicle};

fn err(text: &str) -> String {
    match Vehicle::from_toml_str(text, "bad.toml") {
        Ok(_) => panic!("accepted a bad vehicle:\n{text}"),
        Err(e) => e.to_string(),
    }
}

fn edit(from: &str, to: &str) -> String {
    assert!(DEFAULT_450_TOML.contains(from), "{from}");
    DEFAULT_450_TOML.replacen(from, to, 1)
}

#[test]
fn bundled_vehicles_are_valid() {
    let v = Vehicle::default_450();
    assert!(v.derived.thrust_to_weight > 1.5 && v.derived.thrust_to_weight < 5.0);
    let cf = Vehicle::crazyflie();
    assert!(
        (0.02..0.04).contains(&cf.mass.total_kg),
        "Crazyflie class mass {}",
        cf.mass.total_kg
    );
    assert!(cf.derived.thrust_to_weight > 1.0);
    assert!(Vehicle::from_toml_str(CRAZYFLIE_TOML, "cf").is_ok());
    // the files in configs/ are the embedded ones
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/vehicles/");
    assert_eq!(
        std::fs::read_to_string(format!("{dir}quad450.toml")).unwrap(),
        DEFAULT_450_TOML
    );
    assert!(Vehicle::from_file(std::path::Path::new(&format!("{dir}crazyflie.toml"))).is_ok());
}

#[test]
fn unknown_field_is_named_with_its_line() {
    let e = err(&edit(
        "arm_length_m = 0.225",
        "arm_length_m = 0.225\narm_lenght = 0.3",
    ));
    assert!(
        e.contains("arm_lenght") && e.contains("unknown field") && e.contains("bad.toml:"),
        "{e}"
    );
    let e = err(&edit("time_constant_s", "tau_s"));
    assert!(e.contains("tau_s") && e.contains("unknown field"), "{e}");
}

#[test]
fn missing_field_is_named() {
    // Without its [battery] the quad's battery mass must come from mass.battery_kg.
    let e = err(&edit("[battery]\ncatalogue = \"3s-3000\"", ""));
    assert!(
        e.contains("mass.battery_kg") && e.contains("missing field"),
        "{e}"
    );
    let e = err(&edit("layout = \"x\"", ""));
    assert!(e.contains("missing field") && e.contains("layout"), "{e}");
}

#[test]
fn negative_masses_and_lengths_are_rejected() {
    let e = err(&edit("payload_kg = 0.15", "payload_kg = -0.15"));
    assert!(e.contains("mass.payload_kg") && e.contains(">= 0"), "{e}");
    let e = err(&edit("arm_length_m = 0.225", "arm_length_m = -0.225"));
    assert!(e.contains("arm_length_m") && e.contains("> 0"), "{e}");
    let e = err(&edit(
        "body_size_m = [0.15, 0.07, 0.06]",
        "body_size_m = [0.15, -0.07, 0.06]",
    ));
    assert!(e.contains("mass.body_size_m[1]") && e.contains("> 0"), "{e}");
    let e = err(&edit("time_constant_s = 0.06", "time_constant_s = 0.0"));
    assert!(e.contains("motor.time_constant_s") && e.contains("> 0"), "{e}");
    let e = err(&CRAZYFLIE_TOML.replacen("radius_m = 0.0225", "radius_m = -0.0225", 1));
    assert!(e.contains("rotor.radius_m") && e.contains("> 0"), "{e}");
}

#[test]
fn overlapping_rotors_are_rejected() {
    // 10-inch rotors (R = 0.127) need arms longer than 2 R / sqrt 2 = 0.1796 m
    let e = err(&edit("arm_length_m = 0.225", "arm_length_m = 0.17"));
    assert!(e.contains("arm_length_m") && e.contains("overlap"), "{e}");
    assert!(Vehicle::from_toml_str(&edit("arm_length_m = 0.225", "arm_length_m = 0.185"), "ok").is_ok());
}

#[test]
fn thrust_to_weight_below_one_is_rejected() {
    let e = err(&edit("payload_kg = 0.15", "payload_kg = 4.0"));
    assert!(e.contains("thrust_to_weight") && e.contains(">= 1"), "{e}");
}

#[test]
fn inconsistent_rotor_and_motor_fields_are_rejected() {
    let e = err(&edit(
        "blade = \"apc-10x4.7\"",
        "blade = \"apc-10x4.7\"\nradius_m = 0.1",
    ));
    assert!(e.contains("rotor.radius_m") && e.contains("parametric"), "{e}");
    let e = err(&CRAZYFLIE_TOML.replacen("blades = 2\n", "", 1));
    assert!(e.contains("rotor.blades") && e.contains("required"), "{e}");
    let e = err(&CRAZYFLIE_TOML.replacen("max_speed_rad_s = 3400.0", "max_speed_rad_s = 20000.0", 1));
    assert!(e.contains("motor.max_speed_rad_s") && e.contains("exceed"), "{e}");
    let e = err(&edit("min_speed_rad_s = 80.0", "min_speed_rad_s = 900.0"));
    assert!(e.contains("motor.min_speed_rad_s"), "{e}");
    let e = err(&edit("layout = \"x\"", "layout = \"hexa\""));
    assert!(e.contains("hexa") || e.contains("variant"), "{e}");
}

#[test]
fn missing_vehicle_file_names_the_path() {
    let e = Vehicle::from_file(std::path::Path::new("/nonexistent/v.toml")).unwrap_err();
    assert!(matches!(e, SimError::Io { .. }) && e.to_string().contains("/nonexistent/v.toml"));
}

#[test]
fn bad_task_files_are_rejected_with_the_field() {
    let base = flyby_sim::BUILTIN_TASKS[4].1; // figure8
    let bad = |from: &str, to: &str| {
        assert!(base.contains(from), "{from}");
        Task::from_toml_str(&base.replacen(from, to, 1), "t.toml")
            .unwrap_err()
            .to_string()
    };
    let e = bad("episode_steps = 700", "episode_steps = 0");
    assert!(e.contains("episode_steps"), "{e}");
    let e = bad("waypoint_threshold_m = 0.8", "waypoint_threshold_m = -0.8");
    assert!(e.contains("level[0].waypoint_threshold_m"), "{e}");
    let e = bad("max_tilt_deg = 80.0", "max_tilt_deg = 95.0");
    assert!(e.contains("max_tilt_deg"), "{e}");
    let e = bad("kind = \"waypoints\"", "kind = \"waypoints\"\ncolour = 1");
    assert!(e.contains("colour") && e.contains("t.toml:"), "{e}");
    let e = bad(
        "waypoints = [[6.0000, 1.7321, 3.0000]]",
        "waypoints = [[60.0, 1.7321, 3.0000]]",
    );
    assert!(e.contains("level[0].waypoints[0]") && e.contains("bounds"), "{e}");
    let e = Task::from_name("loop").unwrap_err().to_string();
    assert!(e.contains("loop") && e.contains("figure8"), "{e}");
    for (name, _) in flyby_sim::BUILTIN_TASKS {
        let t = Task::from_name(name).unwrap();
        let file = format!("{}/../../configs/tracks/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        assert_eq!(Task::from_file(std::path::Path::new(&file)).unwrap().spec, t.spec);
    }
}
