//! Policy files are untrusted input (issue 12): edited metadata is detected, and crafted
//! metadata whose hash was recomputed (anyone can) is refused field by field with the file,
//! the field and the rule named, never a panic or an unbounded allocation. Also: atomic
//! saves with unique temporary names, and training / evaluation budgets checked up front.

use std::path::Path;

use flyby_rl::{PointMass, Policy, RlError, TrainConfig, evaluate};

mod common;
use common::{craft, trained};

fn meta_only(bytes: &[u8], key: &str, value: &str) -> Vec<u8> {
    craft(
        bytes,
        |m| {
            m.insert(key.into(), value.into());
        },
        |_, _| {},
        true,
    )
}

fn refused(bytes: &[u8]) -> String {
    match Policy::from_bytes(bytes, Path::new("crafted.safetensors")) {
        Ok(_) => panic!("crafted file accepted"),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.contains("crafted.safetensors"),
                "error does not name the file: {msg}"
            );
            msg
        }
    }
}

#[test]
fn the_hash_covers_the_metadata() {
    let bytes = trained(true).to_bytes().unwrap();
    // the unchanged craft round trip is accepted (the test's hash is the documented one)
    let same = craft(&bytes, |_| {}, |_, _| {}, true);
    assert_eq!(Policy::from_bytes(&same, Path::new("x")).unwrap(), trained(true));
    for (key, value) in [("vehicle", "another vehicle"), ("level", "0 "), ("seed", "5")] {
        let edited = craft(
            &bytes,
            |m| {
                m.insert(key.into(), value.into());
            },
            |_, _| {},
            false,
        );
        let msg = refused(&edited);
        assert!(msg.contains("SHA-256"), "{key}: {msg}");
    }
}

#[test]
fn crafted_metadata_is_refused_naming_the_field() {
    let bytes = trained(true).to_bytes().unwrap();
    let arch = |h: u64, l: u64| format!(r#"{{"obs_dim":6,"act_dim":3,"hidden":{h},"layers":{l}}}"#);
    let ec = |dt: &str, scale: &str, steps: &str| {
        format!(
            r#"{{"model":"ideal","dt":{dt},"episode_steps":{steps},"randomization":{{"mass_frac":0.0,"inertia_frac":0.0,"motor_tau_frac":0.0,"thrust_frac":0.0,"init_scale":{scale}}}}}"#
        )
    };
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "obs_norm",
            r#"{"count":100.0,"clip":-10.0}"#.into(),
            "obs_norm.clip",
        ),
        (
            "obs_norm",
            r#"{"count":100.0,"clip":0.0}"#.into(),
            "obs_norm.clip",
        ),
        (
            "obs_norm",
            r#"{"count":-1.0,"clip":10.0}"#.into(),
            "obs_norm.count",
        ),
        ("arch", arch(4_000_000_000, 1), "arch.hidden"),
        ("arch", arch(8, 1_000_000), "arch.layers"),
        ("arch", arch(u64::MAX, u64::MAX), "arch.hidden"),
        ("arch", arch(16, 1), "tensor"),
        ("env_config", ec("5.0", "1.0", "null"), "dt"),
        ("env_config", ec("0.02", "1000000.0", "null"), "init_scale"),
        ("env_config", ec("0.02", "1.0", "4000000000"), "episode_steps"),
        ("level", "99999".into(), "level"),
        ("level", "-1".into(), "level"),
        ("steps", "18446744073709551615".into(), "steps"),
        ("format_version", "1".into(), "format_version 1"),
        ("format_version", "3".into(), "format_version"),
    ];
    for (key, value, needle) in cases {
        let msg = refused(&meta_only(&bytes, key, &value));
        assert!(msg.contains(needle), "{key} = {value}: {msg}");
    }
    // the training configuration inside is validated too
    let mut tc = trained(true).info.train_config.unwrap();
    tc.log_std_init = 1e6;
    let msg = refused(&meta_only(
        &bytes,
        "train_config",
        &serde_json::to_string(&tc).unwrap(),
    ));
    assert!(msg.contains("log_std_init"), "{msg}");
    tc.log_std_init = 0.0;
    tc.hidden = 64;
    let msg = refused(&meta_only(
        &bytes,
        "train_config",
        &serde_json::to_string(&tc).unwrap(),
    ));
    assert!(msg.contains("train_config") && msg.contains("arch"), "{msg}");
    // an unknown metadata key
    let msg = refused(&meta_only(&bytes, "surprise", "1"));
    assert!(msg.contains("surprise"), "{msg}");
}

#[test]
fn crafted_weights_and_statistics_are_refused() {
    let bytes = trained(true).to_bytes().unwrap();
    let set_f32 = |name: &'static str, v: f32| {
        move |h: &serde_json::Map<String, serde_json::Value>, d: &mut Vec<u8>| {
            let off = h[name]["data_offsets"][0].as_u64().unwrap() as usize;
            d[off..off + 4].copy_from_slice(&v.to_le_bytes());
        }
    };
    for (name, v, needle) in [
        ("trunk.0.weight", 1e6f32, "trunk.0.weight"),
        ("head.bias", f32::NAN, "head.bias"),
        ("log_std", 50.0, "log_std"),
    ] {
        let msg = refused(&craft(&bytes, |_| {}, set_f32(name, v), true));
        assert!(msg.contains(needle), "{name}: {msg}");
    }
    let var_neg = |h: &serde_json::Map<String, serde_json::Value>, d: &mut Vec<u8>| {
        let off = h["obs_norm.var"]["data_offsets"][0].as_u64().unwrap() as usize;
        d[off..off + 8].copy_from_slice(&(-1.0f64).to_le_bytes());
    };
    let msg = refused(&craft(&bytes, |_| {}, var_neg, true));
    assert!(msg.contains("obs_norm.var[0]"), "{msg}");
}

#[test]
fn a_level_from_the_file_is_not_blamed_on_a_flag() {
    let mut p = trained(false);
    p.info.level = 7;
    let e = p
        .eval_level(None, 1, "hover", Path::new("p.safetensors"))
        .unwrap_err();
    assert!(matches!(
        e,
        RlError::LevelOutOfRange {
            level: 7,
            levels: 1,
            ..
        }
    ));
    let msg = e.to_string();
    assert!(
        msg.contains("policy file p.safetensors")
            && msg.contains("metadata `level`")
            && !msg.contains("--level"),
        "{msg}"
    );
    let msg = p
        .eval_level(Some((3, "--level")), 2, "figure8", Path::new("p"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.starts_with("--level: level 3") && msg.contains("figure8"),
        "{msg}"
    );
    assert_eq!(
        p.eval_level(Some((1, "--level")), 2, "t", Path::new("p"))
            .unwrap(),
        1
    );
    p.info.level = 0;
    assert_eq!(p.eval_level(None, 1, "t", Path::new("p")).unwrap(), 0);
}

#[test]
fn saves_are_atomic_with_unique_temporary_names() {
    let dir = tempfile::tempdir().unwrap();
    let p = trained(true);
    // a directory target is refused and nothing is left behind
    let e = p.save(dir.path()).unwrap_err();
    assert!(matches!(e, RlError::Io { .. }), "{e}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // concurrent saves to one target never share a temporary file
    let target = dir.path().join("run.safetensors");
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                for _ in 0..25 {
                    p.save(&target).unwrap();
                }
            });
        }
    });
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["run.safetensors".to_string()]);
    assert_eq!(Policy::load(&target).unwrap(), p);
    // a failed save (missing folder) leaves an existing file untouched
    let before = std::fs::read(&target).unwrap();
    assert!(p.save(&dir.path().join("no/such/dir/x.safetensors")).is_err());
    assert_eq!(std::fs::read(&target).unwrap(), before);
}

#[test]
fn oversized_and_non_finite_budgets_are_refused_before_work() {
    let base = TrainConfig::default();
    for (cfg, needle) in [
        (
            TrainConfig {
                total_steps: u64::MAX,
                ..base.clone()
            },
            "total_steps",
        ),
        (
            TrainConfig {
                num_envs: 65_536,
                rollout_steps: 65_536,
                ..base.clone()
            },
            "would need",
        ),
        (
            TrainConfig {
                num_envs: 4096,
                rollout_steps: 1024,
                minibatches: 1,
                hidden: 4096,
                layers: 16,
                ..base.clone()
            },
            "would need",
        ),
        (
            TrainConfig {
                learning_rate: f64::NAN,
                ..base.clone()
            },
            "learning_rate",
        ),
        (
            TrainConfig {
                curriculum_window: usize::MAX,
                ..base.clone()
            },
            "curriculum_window",
        ),
    ] {
        let msg = cfg.validate("t.toml").unwrap_err().to_string();
        assert!(msg.starts_with("t.toml") && msg.contains(needle), "{msg}");
    }
    let e = TrainConfig::from_toml_str("total_steps = 1e30", "a.toml").unwrap_err();
    assert!(e.to_string().contains("a.toml"), "{e}");
    // evaluation: an unbounded step limit is refused before stepping
    let p = trained(false);
    let e = evaluate(&p, &mut PointMass::new(4, 1), usize::MAX).unwrap_err();
    assert!(matches!(e, RlError::TooLarge { .. }), "{e}");
}

#[test]
fn version_one_files_are_refused_with_a_clear_message() {
    let bytes = trained(false).to_bytes().unwrap();
    let v1 = craft(
        &bytes,
        |m| {
            m.insert("format_version".into(), "1".into());
            m.remove("content_sha256");
            m.insert("weights_sha256".into(), "0".repeat(64));
        },
        |_, _| {},
        false,
    );
    let msg = refused(&v1);
    assert!(
        msg.contains("format_version 1") && msg.contains("save the policy again"),
        "{msg}"
    );
}
