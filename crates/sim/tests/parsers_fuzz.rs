//! Property-based tests of every text and file loader reachable from the simulator (issue 12):
//! task TOML, vehicle TOML (parse and validation of the spec), the action CSV, and the rotor
//! crate's polar, UIUC geometry, measured-data and lookup-table readers. Random and mutated
//! inputs give `Ok` or an error, never a panic, and stay small (bounded case counts, inputs of
//! at most a few kB).

use flyby_sim::BUILTIN_TASKS;
use flyby_sim::parse_actions;
use flyby_sim::rotor::{self as rotor, RotorTable};
use flyby_sim::{Task, VehicleSpec};
use proptest::prelude::*;

const QUAD450: &str = include_str!("../../../configs/vehicles/quad450.toml");
const CRAZYFLIE: &str = include_str!("../../../configs/vehicles/crazyflie.toml");

/// Numbers a hostile file might hold.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>().prop_map(|v| format!("{v:?}")),
        any::<i64>().prop_map(|v| v.to_string()),
        (-100.0f64..100.0).prop_map(|v| format!("{v}")),
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("1e308".to_string()),
        Just("-0.0".to_string()),
        Just("0".to_string()),
        Just("4294967296".to_string()),
    ]
}

/// A text with some of its numbers replaced, some lines dropped or duplicated, and a few bytes
/// changed.
fn mutate(text: &str, numbers: Vec<String>, drops: Vec<usize>, flips: Vec<(usize, u8)>) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut numbers = numbers.into_iter();
    for line in lines.iter_mut() {
        if let Some(eq) = line.find('=') {
            let value = line[eq + 1..].trim_start();
            if value.starts_with(|c: char| c.is_ascii_digit() || c == '-')
                && let Some(n) = numbers.next()
            {
                let end = value.find([',', ']', ' ', '#']).unwrap_or(value.len());
                let start = eq + 1 + (line[eq + 1..].len() - value.len());
                line.replace_range(start..start + end, &n);
            }
        }
    }
    for d in drops {
        if !lines.is_empty() {
            let k = d % lines.len();
            if d % 2 == 0 {
                lines.remove(k);
            } else {
                let l = lines[k].clone();
                lines.insert(k, l);
            }
        }
    }
    let mut bytes = lines.join("\n").into_bytes();
    for (i, b) in flips {
        if !bytes.is_empty() {
            let k = i % bytes.len();
            bytes[k] = b;
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

fn mutation() -> impl Strategy<Value = (Vec<String>, Vec<usize>, Vec<(usize, u8)>)> {
    (
        proptest::collection::vec(number(), 0..6),
        proptest::collection::vec(any::<usize>(), 0..3),
        proptest::collection::vec((any::<usize>(), any::<u8>()), 0..3),
    )
}

/// A tiny lookup table's bytes (built once): mutations of it exercise `RotorTable::from_bytes`.
fn table_bytes() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| {
        let r = rotor::Rotor::apc_10x4_7();
        let spec = rotor::TableSpec {
            dv_coarse: 4.0,
            dv_fine: 1.0,
            omega_cells: 3,
            ..rotor::TableSpec::for_rotor(&r)
        };
        RotorTable::build(&r, &spec).unwrap().to_bytes()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn task_toml_is_ok_or_an_error((numbers, drops, flips) in mutation(), which in 0..BUILTIN_TASKS.len()) {
        let text = mutate(BUILTIN_TASKS[which].1, numbers, drops, flips);
        match Task::from_toml_str(&text, "fuzz.toml") {
            Ok(t) => {
                // a task that loads keeps its targets and spawn centre inside its bounds
                let s = &t.spec;
                let inside = |p: [f64; 3]| (0..3).all(|k| p[k] > s.bounds_min_m[k] && p[k] < s.bounds_max_m[k]);
                prop_assert!(inside(s.spawn.center_m));
                for l in &s.level {
                    for w in &l.waypoints {
                        prop_assert!(inside(*w));
                    }
                }
                prop_assert!(s.episode_steps <= flyby_sim::MAX_EPISODE_STEPS);
            }
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.toml"), "{}", e),
        }
    }

    #[test]
    fn vehicle_toml_is_ok_or_an_error((numbers, drops, flips) in mutation(), which in any::<bool>()) {
        let text = mutate(if which { QUAD450 } else { CRAZYFLIE }, numbers, drops, flips);
        if let Err(e) = VehicleSpec::from_toml_str(&text, "v.toml") {
            prop_assert!(e.to_string().starts_with("v.toml"), "{}", e);
        }
    }

    #[test]
    fn action_csv_is_ok_or_an_error(
        rows in proptest::collection::vec(
            proptest::collection::vec(prop_oneof![number(), "\\PC{0,6}"], 0..6),
            0..12,
        ),
        header in any::<bool>(),
    ) {
        let mut text = if header { "T,tx,ty,tz\n".to_string() } else { String::new() };
        for r in &rows {
            text.push_str(&r.join(","));
            text.push('\n');
        }
        match parse_actions(&text, "a.csv") {
            Ok(rows) => prop_assert!(rows.iter().flatten().all(|v| v.is_finite())),
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.starts_with("a.csv"), "{}", msg);
                prop_assert!(!msg.contains(":0:"), "{}", msg);
            }
        }
    }

    #[test]
    fn polar_text_is_ok_or_an_error(
        rows in proptest::collection::vec(proptest::collection::vec(number(), 0..8), 0..20),
        preamble in prop_oneof![
            Just(""), Just("Re = 100000\n"), Just("Reynolds number: 0\n"), Just("Re = -5e4\n"),
            Just("  alpha    CL        CD       CDp       CM     Top_Xtr  Bot_Xtr\n ------ -------- --------- --------- -------- -------- --------\n"),
        ],
    ) {
        let mut text = preamble.to_string();
        for r in &rows {
            text.push_str(&r.join("  "));
            text.push('\n');
        }
        let _ = rotor::parse_polar(&text, "p.txt");
    }

    #[test]
    fn geometry_and_measured_text_are_ok_or_an_error(
        rows in proptest::collection::vec(proptest::collection::vec(number(), 0..5), 0..16),
        header in prop_oneof![Just(""), Just("r/R c/R beta\n"), Just("RPM CT CP\n"), Just("J CT CP eta\n")],
        rpm in number(),
    ) {
        let mut text = header.to_string();
        for r in &rows {
            text.push_str(&r.join(" "));
            text.push('\n');
        }
        let _ = rotor::parse_uiuc_geometry(&text, "g.txt");
        let _ = rotor::measured::parse_static(&text, "s.txt");
        let _ = rotor::measured::parse_sweep(&text, "j.txt", rpm.parse().unwrap_or(f64::NAN));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn rotor_table_bytes_are_ok_or_an_error(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
        junk in proptest::collection::vec(any::<u8>(), 0..64),
    ) {
        let mut b = table_bytes().to_vec();
        for (i, x) in &flips {
            let k = i.index(b.len());
            b[k] ^= x | 1;
        }
        if truncate {
            b.truncate(cut.index(b.len()));
        }
        let _ = RotorTable::from_bytes(&b, None);
        let _ = RotorTable::from_bytes(&junk, None);
        let mut json = b"{\"format\":\"flyby-rotor-table\",\"version\":1,".to_vec();
        json.extend_from_slice(&junk);
        let _ = RotorTable::from_bytes(&json, None);
    }
}
