//! Shared helpers of the policy-file tests: a small trained policy and a forger's tools (edit
//! the metadata or tensor bytes of a file, recompute the documented content hash).
#![allow(dead_code)]

use std::collections::BTreeMap;

use flyby_rl::{PointMass, Policy, TrainConfig, Trainer};
use sha2::{Digest, Sha256};

pub(crate) fn trained(normalize: bool) -> Policy {
    let cfg = TrainConfig {
        num_envs: 8,
        rollout_steps: 16,
        total_steps: 8 * 16,
        hidden: 8,
        layers: 1,
        normalize_obs: normalize,
        ..TrainConfig::default()
    };
    let mut t = Trainer::new(PointMass::new(8, 4), cfg, 4).unwrap();
    t.run(|_| {}).unwrap();
    let mut p = Policy::from_trainer(&t, "point-mass (test)", "reach-origin");
    p.info.env_config = r#"{"model":"ideal","dt":0.02,"episode_steps":null,"randomization":{"mass_frac":0.0,"inertia_frac":0.0,"motor_tau_frac":0.0,"thrust_frac":0.0,"init_scale":1.0}}"#.into();
    p
}

/// The documented content hash of format version 2 (module docs of `flyby_rl::policy`).
pub(crate) fn content_hash(
    meta: &BTreeMap<String, String>,
    header: &serde_json::Map<String, serde_json::Value>,
    data: &[u8],
) -> String {
    let mut h = Sha256::new();
    let mut put = |b: &[u8]| {
        h.update((b.len() as u64).to_le_bytes());
        h.update(b);
    };
    put(b"flyby-policy v2 metadata");
    for (k, v) in meta {
        if k != "content_sha256" {
            put(k.as_bytes());
            put(v.as_bytes());
        }
    }
    put(b"tensors");
    let mut names: Vec<&String> = header.keys().filter(|k| *k != "__metadata__").collect();
    names.sort();
    for name in names {
        let t = &header[name];
        put(name.as_bytes());
        put(t["dtype"].as_str().unwrap().as_bytes());
        let dims: Vec<u8> = t["shape"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|d| d.as_u64().unwrap().to_le_bytes())
            .collect();
        put(&dims);
        let off = t["data_offsets"].as_array().unwrap();
        put(&data[off[0].as_u64().unwrap() as usize..off[1].as_u64().unwrap() as usize]);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Edits a policy file's metadata (and optionally its tensor bytes), then recomputes the hash
/// when `resign` (as a forger would).
pub(crate) fn craft(
    bytes: &[u8],
    edit_meta: impl FnOnce(&mut BTreeMap<String, String>),
    edit_data: impl FnOnce(&serde_json::Map<String, serde_json::Value>, &mut Vec<u8>),
    resign: bool,
) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut data = bytes[8 + n..].to_vec();
    let mut meta: BTreeMap<String, String> = serde_json::from_value(header["__metadata__"].clone()).unwrap();
    edit_meta(&mut meta);
    edit_data(&header, &mut data);
    if resign {
        let d = content_hash(&meta, &header, &data);
        meta.insert("content_sha256".into(), d);
    }
    header.insert("__metadata__".into(), serde_json::to_value(&meta).unwrap());
    let mut head = serde_json::to_vec(&serde_json::Value::Object(header)).unwrap();
    while !head.len().is_multiple_of(8) {
        head.push(b' ');
    }
    let mut out = (head.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&head);
    out.extend_from_slice(&data);
    out
}
