//! Vehicle presets by name, the electrical `[motor]` / `[battery]` file format, and the
//! caller-fed rotor table cache.

use flyby_sim::rotor::RotorTable;
use flyby_sim::{CRAZYFLIE_TOML, DEFAULT_450_TOML, PRESETS};
use flyby_sim::{TableCache, TableKey, Vehicle, VehicleSpec};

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
fn presets_by_name_and_load_by_name_or_path() {
    assert_eq!(
        VehicleSpec::preset("default").unwrap(),
        VehicleSpec::preset("quad450").unwrap()
    );
    assert_eq!(
        VehicleSpec::preset("crazyflie").unwrap(),
        VehicleSpec::from_toml_str(CRAZYFLIE_TOML, "x").unwrap()
    );
    for (name, _) in PRESETS {
        let v = Vehicle::load(name).unwrap();
        assert_eq!(v.spec, VehicleSpec::preset(name).unwrap());
    }
    let e = Vehicle::load("quad999").unwrap_err().to_string();
    assert!(
        e.contains("quad999") && e.contains("quad450") && e.contains("crazyflie"),
        "{e}"
    );
    let e = VehicleSpec::preset("hexa").unwrap_err().to_string();
    assert!(e.contains("known:"), "{e}");
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../configs/vehicles/crazyflie.toml"
    );
    assert_eq!(
        Vehicle::load(file).unwrap().spec,
        VehicleSpec::preset("crazyflie").unwrap()
    );
    let e = Vehicle::load("/nonexistent/v.toml").unwrap_err().to_string();
    assert!(e.contains("/nonexistent/v.toml"), "{e}");
}

#[test]
fn inline_motor_and_battery_equal_the_catalogue_entries() {
    let inline = edit(
        "catalogue = \"2212-920kv\"",
        "kv_rpm_per_v = 920.0\nresistance_ohm = 0.12\nno_load_current_a = 0.4\nmax_current_a = 15.0\nmass_kg = 0.056",
    )
    .replacen(
        "catalogue = \"3s-3000\"",
        "cells = 3\ncapacity_mah = 3000.0\ninternal_resistance_ohm = 0.024\nmass_kg = 0.245",
        1,
    );
    let a = Vehicle::from_toml_str(&inline, "inline").unwrap();
    let b = Vehicle::default_450();
    assert_eq!(a.mass, b.mass);
    assert_eq!(a.derived.loaded_max_speed_rad_s, b.derived.loaded_max_speed_rad_s);
    assert_eq!(a.derived.hover_endurance_min, b.derived.hover_endurance_min);
    assert_eq!(a.spec.motor_name().as_deref(), Some("inline"));
    // the inline pack may give its mass as mass.battery_kg instead
    let via_mass = inline.replacen("mass_kg = 0.245", "", 1).replacen(
        "payload_kg = 0.15",
        "payload_kg = 0.15\nbattery_kg = 0.245",
        1,
    );
    let c = Vehicle::from_toml_str(&via_mass, "via-mass").unwrap();
    assert_eq!(c.mass, b.mass);
    assert_eq!(c.battery().unwrap().mass_kg, 0.245);
}

#[test]
fn electrical_file_rules_name_the_field() {
    // a missing inline value
    let e = err(&edit(
        "catalogue = \"2212-920kv\"",
        "kv_rpm_per_v = 920.0\nresistance_ohm = 0.12\nno_load_current_a = 0.4\nmass_kg = 0.056",
    ));
    assert!(e.contains("motor.max_current_a") && e.contains("required"), "{e}");
    // catalogue and inline together
    let e = err(&edit(
        "catalogue = \"2212-920kv\"",
        "catalogue = \"2212-920kv\"\nkv_rpm_per_v = 900.0",
    ));
    assert!(e.contains("`motor`") && e.contains("exactly one"), "{e}");
    // unknown catalogue entry lists the known ones
    let e = err(&edit("catalogue = \"3s-3000\"", "catalogue = \"3s-9000\""));
    assert!(
        e.contains("battery.catalogue") && e.contains("3s-9000") && e.contains("4s-3000"),
        "{e}"
    );
    // the catalogue motor's mass is its own: mass.motor_kg is a double definition
    let e = err(&edit("rotor_kg = 0.014", "rotor_kg = 0.014\nmotor_kg = 0.056"));
    assert!(e.contains("mass.motor_kg") && e.contains("omitted"), "{e}");
    let e = err(&edit("rotor_kg = 0.014", "rotor_kg = 0.014\nbattery_kg = 0.3"));
    assert!(e.contains("mass.battery_kg") && e.contains("omitted"), "{e}");
    // an electrical motor needs a battery
    let e = err(&edit("[battery]\ncatalogue = \"3s-3000\"", "").replacen(
        "payload_kg = 0.15",
        "payload_kg = 0.15\nbattery_kg = 0.3",
        1,
    ));
    assert!(e.contains("`battery`") && e.contains("electrical motor"), "{e}");
    // without [battery] the battery mass is required
    let e = err(&edit("[battery]\ncatalogue = \"3s-3000\"", ""));
    assert!(
        e.contains("mass.battery_kg") && e.contains("missing field"),
        "{e}"
    );
    // negative electrical values
    let e = err(&edit(
        "catalogue = \"3s-3000\"",
        "cells = 3\ncapacity_mah = -3000.0\ninternal_resistance_ohm = 0.024\nmass_kg = 0.245",
    ));
    assert!(e.contains("battery.capacity_mah") && e.contains("> 0"), "{e}");
    // an unknown field inside [battery]
    let e = err(&edit(
        "catalogue = \"3s-3000\"",
        "catalogue = \"3s-3000\"\nvolts = 12",
    ));
    assert!(e.contains("volts") && e.contains("unknown field"), "{e}");
    // a fixed-speed motor still works and is still checked against the tip Mach limit
    let e = err(&CRAZYFLIE_TOML.replacen("max_speed_rad_s = 3400.0", "max_speed_rad_s = 20000.0", 1));
    assert!(e.contains("motor.max_speed_rad_s") && e.contains("exceed"), "{e}");
}

#[test]
fn the_spec_round_trips_through_serde() {
    // serialised specs (policy files store them) read back as the same spec
    for (name, _) in PRESETS {
        let s = VehicleSpec::preset(name).unwrap();
        let text = toml::to_string(&s).unwrap();
        assert_eq!(VehicleSpec::from_toml_str(&text, name).unwrap(), s, "{text}");
    }
}

#[test]
fn a_caller_fed_cache_gives_the_same_vehicle_and_its_bytes_back() {
    let spec = VehicleSpec::preset("crazyflie").unwrap();
    let cache = TableCache::new(2);
    assert!(cache.is_empty() && cache.capacity() == 2);
    let v = Vehicle::from_spec_with(spec.clone(), "cf", &cache).unwrap();
    assert_eq!(cache.len(), 1);
    assert_eq!(cache.hashes(), vec![v.table_hash().to_string()]);
    let bytes = cache.bytes(v.table_hash()).expect("the built table is held");
    assert_eq!(bytes, v.table_bytes());
    assert_eq!(
        RotorTable::from_bytes(&bytes, Some(v.rotor()))
            .unwrap()
            .content_hash(),
        v.table_hash()
    );
    // the spec names the key the table is kept under before it is built
    let key = spec.rotor_table_key().unwrap();
    assert!(cache.contains(&key));
    assert_eq!(cache.bytes_of(&key).unwrap(), bytes);
    assert_eq!(key, TableKey::for_rotor(v.rotor()));
    // a second cache pre-filled from the bytes serves the same table
    let fed = TableCache::default();
    let h = fed.insert_bytes(&bytes).unwrap();
    assert_eq!(h, v.table_hash());
    assert!(fed.get(v.rotor()).is_some());
    let w = Vehicle::from_spec_with(spec, "cf", &fed).unwrap();
    assert_eq!(fed.len(), 1);
    assert_eq!(w.table_hash(), v.table_hash());
    assert_eq!(w.derived.max_thrust_per_rotor_n, v.derived.max_thrust_per_rotor_n);
    // clones share the cache
    let alias = fed.clone();
    alias.clear();
    assert!(fed.is_empty());
    // corrupted bytes are refused
    let mut bad = bytes.clone();
    let n = bad.len();
    bad[n - 5] ^= 1;
    let e = fed.insert_bytes(&bad).unwrap_err().to_string();
    assert!(e.contains("table bytes") && e.contains("content hash"), "{e}");
    assert!(fed.bytes(v.table_hash()).is_none());
}

#[test]
fn the_cache_is_bounded_oldest_first() {
    // tables of three cheap distinct rotors (small grids are fine for the cache)
    let cache = TableCache::new(2);
    let mut hashes = Vec::new();
    for pitch in [0.0, 1.0, 2.0] {
        let rotor = flyby_sim::rotor::Rotor::parametric(&flyby_sim::rotor::ParametricBlade {
            radius_m: 0.05,
            pitch_delta_deg: pitch,
            ..Default::default()
        })
        .unwrap();
        let spec = flyby_sim::rotor::TableSpec {
            omega_cells: 8,
            v_min: -2.0,
            v_max: 2.0,
            ..flyby_sim::rotor::TableSpec::for_rotor(&rotor)
        };
        let t = RotorTable::build(&rotor, &spec).unwrap();
        hashes.push(cache.insert_table(t).unwrap());
    }
    assert_eq!(cache.len(), 2);
    assert_eq!(cache.hashes(), hashes[1..].to_vec());
    assert!(cache.bytes(&hashes[0]).is_none());
}

#[test]
fn a_table_key_has_a_versioned_url_safe_text_form() {
    let quad = VehicleSpec::preset("quad450").unwrap().rotor_table_key().unwrap();
    let cf = VehicleSpec::preset("crazyflie")
        .unwrap()
        .rotor_table_key()
        .unwrap();
    assert_ne!(quad, cf);
    let text = quad.to_string();
    assert_eq!(text.len(), TableKey::LEN);
    assert!(text.starts_with("rt1-"), "{text}");
    assert!(
        text[4..]
            .bytes()
            .all(|b| b.is_ascii_hexdigit() && !b.is_ascii_uppercase()),
        "{text}"
    );
    assert_eq!(text.parse::<TableKey>().unwrap(), quad);
    assert_eq!(quad.as_str(), text);
    // the same rotor on another grid is another table
    let rotor = flyby_sim::rotor::Rotor::parametric(&Default::default()).unwrap();
    let spec = flyby_sim::rotor::TableSpec::for_rotor(&rotor);
    let finer = flyby_sim::rotor::TableSpec {
        omega_cells: spec.omega_cells * 2,
        ..spec.clone()
    };
    assert_eq!(
        TableKey::new(rotor.geometry_hash(), &spec),
        TableKey::for_rotor(&rotor)
    );
    assert_ne!(
        TableKey::new(rotor.geometry_hash(), &finer),
        TableKey::for_rotor(&rotor)
    );
    // serde is the text form
    #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
    struct W {
        key: TableKey,
    }
    let w = W { key: quad.clone() };
    let t = toml::to_string(&w).unwrap();
    assert_eq!(t.trim(), format!("key = \"{text}\""));
    assert_eq!(toml::from_str::<W>(&t).unwrap(), w);
    assert!(toml::from_str::<W>("key = \"abc\"").is_err());
    // each rule is named
    let old = format!("{}|TableSpec {{ v_min: -10.0 }}", rotor.geometry_hash());
    for (bad, rule) in [
        (old.as_str(), "version prefix `rt1-`"),
        ("rt2-00", "version prefix"),
        ("rt1-00", "68 characters"),
        (&*format!("rt1-{}", "A".repeat(64)), "lowercase hex"),
        (&*format!("rt1-{}", "0".repeat(63) + "/"), "lowercase hex"),
    ] {
        let e = bad.parse::<TableKey>().unwrap_err().to_string();
        assert!(e.contains(rule) && e.contains("rotor table key"), "{bad}: {e}");
    }
}
