//! Property-based tests of the learner's loaders (issue 12): policy files (random bytes,
//! mutated files, crafted metadata with a recomputed hash) and training TOML. Every input
//! gives `Ok` or an error, never a panic; what loads is usable (finite actions). Case counts
//! are bounded so the suite stays within a few seconds.

use std::path::Path;

use flyby_rl::{Policy, TrainConfig};
use proptest::prelude::*;

mod common;
use common::{craft, trained};

fn valid() -> &'static [u8] {
    static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    BYTES.get_or_init(|| trained(true).to_bytes().unwrap())
}

/// What a loaded policy must allow: a forward pass with finite actions.
fn usable(p: &Policy) {
    let a = p.arch();
    let obs = vec![0.5f32; a.obs_dim * 3];
    let mut out = vec![0.0f32; a.act_dim * 3];
    p.act_mean(&obs, 3, &mut p.workspace(3), &mut out);
    assert!(out.iter().all(|v| v.is_finite()), "{out:?}");
}

/// Values a forger might put into a metadata entry.
fn meta_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        Just("none".to_string()),
        Just("null".to_string()),
        any::<u64>().prop_map(|v| v.to_string()),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| v.to_string()),
        (any::<f64>(), any::<f64>()).prop_map(|(c, k)| format!(r#"{{"count":{c},"clip":{k}}}"#)),
        (0u64..5000, 0u64..20, 0u64..20, 0u64..40).prop_map(|(h, l, o, a)| format!(
            r#"{{"obs_dim":{o},"act_dim":{a},"hidden":{h},"layers":{l}}}"#
        )),
        (-1.0f64..1.0, -5.0f64..50.0).prop_map(|(dt, s)| format!(
            r#"{{"model":"bem","dt":{dt},"episode_steps":7,"randomization":{{"mass_frac":0.0,"inertia_frac":0.0,"motor_tau_frac":0.0,"thrust_frac":0.0,"init_scale":{s}}}}}"#
        )),
        "\\PC{0,40}",
    ]
}

const KEYS: [&str; 14] = [
    "format",
    "format_version",
    "arch",
    "obs_norm",
    "vehicle",
    "task",
    "env_config",
    "train_config",
    "seed",
    "steps",
    "level",
    "code_version",
    "content_sha256",
    "extra",
];

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = Policy::from_bytes(&bytes, Path::new("r"));
        // with a plausible header length too
        let mut b = (bytes.len() as u64).saturating_sub(8).to_le_bytes().to_vec();
        b.extend_from_slice(&bytes);
        let _ = Policy::from_bytes(&b, Path::new("r"));
    }

    #[test]
    fn mutated_files_never_panic(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let mut b = valid().to_vec();
        for (i, x) in &flips {
            let k = i.index(b.len());
            b[k] ^= x | 1;
        }
        if truncate {
            b.truncate(cut.index(b.len()));
        }
        if let Ok(p) = Policy::from_bytes(&b, Path::new("m")) {
            usable(&p);
        }
    }

    #[test]
    fn crafted_metadata_with_a_recomputed_hash_is_ok_or_an_error(
        edits in proptest::collection::vec((0..KEYS.len(), meta_value()), 1..4),
    ) {
        let b = craft(
            valid(),
            |m| {
                for (k, v) in edits {
                    m.insert(KEYS[k].to_string(), v);
                }
            },
            |_, _| {},
            true,
        );
        match Policy::from_bytes(&b, Path::new("c.safetensors")) {
            Ok(p) => usable(&p),
            Err(e) => prop_assert!(e.to_string().contains("c.safetensors"), "{}", e),
        }
    }

    #[test]
    fn crafted_tensor_values_are_ok_or_an_error(
        values in proptest::collection::vec((any::<prop::sample::Index>(), any::<u32>()), 1..8),
    ) {
        let b = craft(
            valid(),
            |_| {},
            |_, d| {
                for (i, bits) in &values {
                    let k = i.index(d.len() / 4) * 4;
                    d[k..k + 4].copy_from_slice(&bits.to_le_bytes());
                }
            },
            true,
        );
        if let Ok(p) = Policy::from_bytes(&b, Path::new("t")) {
            usable(&p);
        }
    }

    #[test]
    fn training_toml_is_ok_or_an_error_naming_the_source(
        lines in proptest::collection::vec(
            (
                prop_oneof![
                    Just("learning_rate"), Just("num_envs"), Just("rollout_steps"), Just("epochs"),
                    Just("minibatches"), Just("clip"), Just("gamma"), Just("gae_lambda"),
                    Just("total_steps"), Just("hidden"), Just("layers"), Just("log_std_init"),
                    Just("curriculum_window"), Just("start_level"), Just("normalize_obs"), Just("bogus"),
                ],
                prop_oneof![
                    any::<i64>().prop_map(|v| v.to_string()),
                    any::<f64>().prop_map(|v| format!("{v:?}")),
                    (1u64..100_000).prop_map(|v| v.to_string()),
                    Just("nan".to_string()), Just("inf".to_string()), Just("-inf".to_string()),
                    Just("true".to_string()), Just("\"x\"".to_string()), Just("[1, 2]".to_string()),
                    "\\PC{0,12}",
                ],
            ),
            0..6,
        ),
    ) {
        let text: String = lines.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
        match TrainConfig::from_toml_str(&text, "fuzz.toml") {
            Ok(c) => {
                c.validate("again").unwrap();
                prop_assert!(c.total_steps <= flyby_rl::MAX_TOTAL_STEPS);
                prop_assert!(c.memory_estimate(16, 4) <= flyby_rl::MAX_TRAIN_MEMORY_BYTES);
            }
            Err(e) => prop_assert!(e.to_string().starts_with("fuzz.toml"), "{}", e),
        }
    }
}
