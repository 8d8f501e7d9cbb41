//! Trained policies: a `safetensors` file holding the network's tensors (f32),
//! the observation normalisation (f64) and, in the metadata, the architecture,
//! the vehicle and task it was trained on, the training configuration, the code
//! version and a SHA-256 over all of it. Evaluation with the mean action.
//!
//! # A policy file is untrusted input
//!
//! Policy files travel between machines (workers upload them, users download them), so
//! [`Policy::from_bytes`] treats every byte as hostile and checks, before allocating
//! anything sized by the file:
//!
//! - the file is at most [`MAX_POLICY_FILE_BYTES`]; `format` is `flyby-policy` and
//!   `format_version` is [`FORMAT_VERSION`] (2). Version 1 files are refused: their hash
//!   covered only the tensors, so their metadata cannot be told from an edited one;
//! - `content_sha256` matches the SHA-256 of every metadata entry (key and value, sorted by
//!   key) and every tensor (name, dtype, shape and bytes, sorted by name). It detects
//!   corruption, not forgery: anyone can recompute it, so every field below is also checked;
//! - `arch`: `obs_dim` in 1..=[`MAX_OBS_DIM`], `act_dim` in 1..=[`MAX_ACT_DIM`], `hidden` in
//!   1..=[`crate::config::MAX_HIDDEN`], `layers` in 1..=[`crate::config::MAX_LAYERS`]; the file
//!   holds exactly the tensors this architecture names, with their dtype and shape;
//! - weights finite with |w| <= [`MAX_ABS_WEIGHT`], `log_std` in
//!   [[`LOG_STD_MIN`], [`LOG_STD_MAX`]];
//! - `obs_norm`: `none`, or `count` finite in (0, 1e15], `clip` finite in
//!   [[`crate::norm::MIN_CLIP`], [`crate::norm::MAX_CLIP`]], means finite with
//!   |mean| <= [`crate::norm::MAX_ABS_MEAN`], variances finite in [0, [`crate::norm::MAX_VAR`]];
//! - `train_config`: `null` or a configuration that passes [`TrainConfig::validate`] and whose
//!   `hidden` / `layers` equal the architecture's;
//! - `env_config`: empty, or a `flyby_sim::EnvConfig` that passes its `validate` (dt, episode
//!   length, randomisation);
//! - `vehicle`, `task`, `code_version`: at most [`MAX_META_STRING`] bytes each; `seed` and
//!   `steps` u64 (`steps` at most [`crate::config::MAX_TOTAL_STEPS`] plus one rollout);
//!   `level` at most [`crate::config::MAX_LEVEL`]; whether the task has that level is checked
//!   against the environment by [`Policy::eval_level`].
//!
//! Every error names the file, the metadata field or tensor, the value and the rule.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{MAX_BATCH_SAMPLES, MAX_HIDDEN, MAX_LAYERS, MAX_LEVEL, MAX_TOTAL_STEPS, TrainConfig};
use crate::env::{VecEnv, VecStep};
use crate::error::{Result, RlError};
use crate::net::{ActorCritic, Arch, Workspace};
use crate::norm::ObsNorm;
use crate::trainer::Trainer;

/// `format` metadata value of a FlyBy policy file.
pub(crate) const FORMAT: &str = "flyby-policy";
/// Version of the layout written (and the only one read) by this code. Version 2 hashes
/// the metadata as well as the tensors (`content_sha256`).
pub(crate) const FORMAT_VERSION: u32 = 2;
/// Largest policy file read, bytes (2 GiB; the largest architecture the limits allow,
/// 1024 observations into 16 x 4096, takes about 1 GiB).
pub(crate) const MAX_POLICY_FILE_BYTES: u64 = 1 << 31;
/// Largest observation size of a policy.
pub(crate) const MAX_OBS_DIM: usize = 1024;
/// Largest action size of a policy.
pub(crate) const MAX_ACT_DIM: usize = 16;
/// Largest |weight| accepted from a file (trained weights are O(1)).
pub(crate) const MAX_ABS_WEIGHT: f32 = 1e4;
/// Range of the policy's log standard deviation accepted from a file.
pub(crate) const LOG_STD_MIN: f32 = -20.0;
/// See [`LOG_STD_MIN`].
pub(crate) const LOG_STD_MAX: f32 = 5.0;
/// Largest `vehicle`, `task`, `env_config`, `train_config` or `code_version` metadata value, bytes.
pub(crate) const MAX_META_STRING: usize = 1 << 20;

/// Version of the code that wrote a file (crate version, plus the git revision when
/// the build sets `FLYBY_GIT_REV`).
pub fn code_version() -> String {
    match option_env!("FLYBY_GIT_REV") {
        Some(rev) => format!("flyby-rl {} ({rev})", env!("CARGO_PKG_VERSION")),
        None => format!("flyby-rl {}", env!("CARGO_PKG_VERSION")),
    }
}

/// Where a policy came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyInfo {
    /// The vehicle description it was trained on (e.g. the vehicle TOML or its name).
    pub vehicle: String,
    /// The task name or description.
    pub task: String,
    /// The environment settings (dynamics model, dt, episode length...), as the
    /// environment crate serialises them (JSON); empty when not applicable.
    pub env_config: String,
    pub train_config: Option<TrainConfig>,
    pub seed: u64,
    pub steps: u64,
    /// Curriculum level reached.
    pub level: usize,
    pub code_version: String,
}

/// A deployable policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    pub net: ActorCritic<f32>,
    pub obs_norm: Option<ObsNorm>,
    pub info: PolicyInfo,
}

fn bad(path: &Path, reason: impl ToString) -> RlError {
    RlError::PolicyFormat {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// A metadata field that breaks its rule.
fn bad_field(path: &Path, field: &str, value: impl std::fmt::Display, rule: &str) -> RlError {
    let mut v = value.to_string();
    if v.len() > 80 {
        let mut cut = 77;
        while !v.is_char_boundary(cut) {
            cut -= 1;
        }
        v.truncate(cut);
        v.push_str("...");
    }
    bad(path, format!("metadata `{field}` = {v}: {rule}"))
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The SHA-256 of format version 2: every metadata entry but the hash itself (sorted by key),
/// then every tensor (sorted by name) with its dtype and shape, each item length-prefixed so
/// that no two different contents hash the same bytes.
fn content_hash<'a>(
    meta: &BTreeMap<String, String>,
    tensors: impl IntoIterator<Item = (&'a str, &'a str, &'a [usize], &'a [u8])>,
) -> String {
    let mut h = Sha256::new();
    let mut put = |b: &[u8]| {
        h.update((b.len() as u64).to_le_bytes());
        h.update(b);
    };
    put(b"flyby-policy v2 metadata");
    for (k, v) in meta {
        if k != HASH_KEY {
            put(k.as_bytes());
            put(v.as_bytes());
        }
    }
    put(b"tensors");
    let mut ts: Vec<_> = tensors.into_iter().collect();
    ts.sort_by(|a, b| a.0.cmp(b.0));
    for (name, dtype, shape, data) in ts {
        put(name.as_bytes());
        put(dtype.as_bytes());
        let dims: Vec<u8> = shape.iter().flat_map(|d| (*d as u64).to_le_bytes()).collect();
        put(&dims);
        put(data);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 (lowercase hex) of a policy file's bytes: the digest the store keeps beside a
/// policy and a warm start names it by.
pub fn file_sha256(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// Metadata key of the content hash.
const HASH_KEY: &str = "content_sha256";

/// Writes `bytes` to `path` atomically: into a new temporary file with a unique name in the
/// target's folder (`.NAME.PID-N.tmp`, created exclusively, so concurrent writers never
/// share one), flushed to disk, then renamed over the target. On any error the temporary
/// file is removed and an existing target is left as it was. A directory target is refused
/// before anything is written.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let io = |p: &Path, e: std::io::Error| RlError::Io {
        path: p.to_path_buf(),
        source: e,
    };
    if path.is_dir() {
        return Err(io(
            path,
            std::io::Error::new(
                std::io::ErrorKind::IsADirectory,
                "is a directory, not a file name",
            ),
        ));
    }
    let name = path.file_name().ok_or_else(|| {
        io(
            path,
            std::io::Error::new(std::io::ErrorKind::InvalidInput, "has no file name"),
        )
    })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let (tmp, mut file) = loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".{}-{n}.tmp", std::process::id()));
        let tmp = dir.join(tmp_name);
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => break (tmp, f),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(io(&tmp, e)),
        }
    };
    let res = file
        .write_all(bytes)
        .and_then(|()| file.sync_all())
        .map_err(|e| io(&tmp, e))
        .and_then(|()| {
            drop(file);
            std::fs::rename(&tmp, path).map_err(|e| io(path, e))
        });
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    res
}

impl Policy {
    /// Snapshot a trainer's current policy.
    pub fn from_trainer<E: VecEnv>(t: &Trainer<E>, vehicle: &str, task: &str) -> Policy {
        Policy {
            net: t.net().clone(),
            obs_norm: t.obs_norm().cloned(),
            info: PolicyInfo {
                vehicle: vehicle.to_string(),
                task: task.to_string(),
                env_config: String::new(),
                train_config: Some(t.config().clone()),
                seed: t.seed(),
                steps: t.steps_done(),
                level: t.level(),
                code_version: code_version(),
            },
        }
    }

    pub fn arch(&self) -> Arch {
        self.net.arch
    }

    /// Serialise to the safetensors byte format.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let arch = self.net.arch;
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = arch
            .tensors()
            .into_iter()
            .map(|(name, off, shape)| {
                let len: usize = shape.iter().product();
                (
                    name,
                    Dtype::F32,
                    shape,
                    f32_bytes(&self.net.params[off..off + len]),
                )
            })
            .collect();
        if let Some(n) = &self.obs_norm {
            owned.push((
                "obs_norm.mean".into(),
                Dtype::F64,
                vec![n.dim()],
                f64_bytes(&n.mean),
            ));
            owned.push((
                "obs_norm.var".into(),
                Dtype::F64,
                vec![n.dim()],
                f64_bytes(&n.var),
            ));
        }
        let dtype_name = |dt: &Dtype| match dt {
            Dtype::F32 => Ok("F32"),
            Dtype::F64 => Ok("F64"),
            other => Err(bad(Path::new("<memory>"), format!("unexpected dtype {other:?}"))),
        };
        let mut meta = BTreeMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
        meta.insert("arch".to_string(), json(&arch));
        meta.insert(
            "obs_norm".to_string(),
            match &self.obs_norm {
                Some(n) => serde_json::json!({ "count": n.count, "clip": n.clip }).to_string(),
                None => "none".to_string(),
            },
        );
        meta.insert("vehicle".to_string(), self.info.vehicle.clone());
        meta.insert("task".to_string(), self.info.task.clone());
        meta.insert("env_config".to_string(), self.info.env_config.clone());
        meta.insert("train_config".to_string(), json(&self.info.train_config));
        meta.insert("seed".to_string(), self.info.seed.to_string());
        meta.insert("steps".to_string(), self.info.steps.to_string());
        meta.insert("level".to_string(), self.info.level.to_string());
        meta.insert("code_version".to_string(), self.info.code_version.clone());
        let mut named = Vec::with_capacity(owned.len());
        for (name, dt, shape, data) in &owned {
            named.push((name.as_str(), dtype_name(dt)?, shape.as_slice(), data.as_slice()));
        }
        let digest = content_hash(&meta, named);
        meta.insert(HASH_KEY.to_string(), digest);
        // Written by hand (the format is an 8-byte little-endian header length, a JSON
        // header, then the tensor bytes) so that the bytes are a pure function of the
        // policy: `safetensors::serialize` takes the metadata as a HashMap, whose
        // iteration order differs between processes.
        owned.sort_by(|a, b| a.0.cmp(&b.0));
        let mut header = serde_json::Map::new();
        header.insert(
            "__metadata__".into(),
            serde_json::to_value(&meta).expect("strings"),
        );
        let mut offset = 0usize;
        for (name, dt, shape, data) in &owned {
            header.insert(
                name.clone(),
                serde_json::json!({ "dtype": dtype_name(dt)?, "shape": shape, "data_offsets": [offset, offset + data.len()] }),
            );
            offset += data.len();
        }
        let mut head = serde_json::to_vec(&serde_json::Value::Object(header)).expect("plain JSON");
        while !head.len().is_multiple_of(8) {
            head.push(b' ');
        }
        let mut bytes = Vec::with_capacity(8 + head.len() + offset);
        bytes.extend_from_slice(&(head.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&head);
        for (_, _, _, data) in &owned {
            bytes.extend_from_slice(data);
        }
        // Self-check with the reference reader.
        SafeTensors::deserialize(&bytes)
            .map_err(|e| bad(Path::new("<memory>"), format!("serialise: {e:?}")))?;
        Ok(bytes)
    }

    /// Write atomically through [`write_atomic`]: a unique temporary file in the target's
    /// folder, renamed over the target, so an interrupted or failed save leaves the previous
    /// file as it was and no temporary file behind. A directory target is refused.
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        write_atomic(path, &bytes)
    }

    /// Read and verify a policy file (at most [`MAX_POLICY_FILE_BYTES`]); see the module
    /// documentation for every rule.
    pub fn load(path: &Path) -> Result<Policy> {
        let io = |e| RlError::Io {
            path: path.to_path_buf(),
            source: e,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        if len > MAX_POLICY_FILE_BYTES {
            return Err(bad(
                path,
                format!("file is {len} bytes, above the limit of {MAX_POLICY_FILE_BYTES}"),
            ));
        }
        let mut bytes = Vec::with_capacity(len as usize);
        std::io::Read::read_to_end(
            &mut std::io::Read::take(file, MAX_POLICY_FILE_BYTES + 1),
            &mut bytes,
        )
        .map_err(io)?;
        Self::from_bytes(&bytes, path)
    }

    /// Parse and verify a policy file's bytes (`path` only names it in errors). Every
    /// metadata field is checked against its documented range (module documentation)
    /// before anything sized by the file is allocated.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Policy> {
        if bytes.len() as u64 > MAX_POLICY_FILE_BYTES {
            return Err(bad(
                path,
                format!(
                    "file is {} bytes, above the limit of {MAX_POLICY_FILE_BYTES}",
                    bytes.len()
                ),
            ));
        }
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(path, format!("not a safetensors file ({e:?})")))?;
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| bad(path, format!("corrupt safetensors ({e:?})")))?;
        let meta: HashMap<String, String> = header
            .metadata()
            .clone()
            .ok_or_else(|| bad(path, "no metadata (not a FlyBy policy)"))?;
        let get = |k: &str| {
            meta.get(k)
                .ok_or_else(|| bad(path, format!("metadata key `{k}` missing")))
        };
        if get("format")? != FORMAT {
            return Err(bad(path, format!("metadata `format` is not `{FORMAT}`")));
        }
        let ver = get("format_version")?;
        match ver.parse::<u32>() {
            Ok(FORMAT_VERSION) => {}
            Ok(1) => {
                return Err(bad(
                    path,
                    "format_version 1 is no longer read: its hash covers the weights only, so its \
                     metadata cannot be trusted; save the policy again with this version (or retrain)",
                ));
            }
            _ => {
                return Err(bad_field(
                    path,
                    "format_version",
                    ver,
                    &format!("this build reads version {FORMAT_VERSION}"),
                ));
            }
        }
        let sorted: BTreeMap<String, String> = meta.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let mut named = Vec::new();
        for (name, view) in st.tensors() {
            let dtype = match view.dtype() {
                Dtype::F32 => "F32",
                Dtype::F64 => "F64",
                other => {
                    return Err(bad(
                        path,
                        format!("tensor `{name}` has dtype {other:?} (only F32 and F64 are used)"),
                    ));
                }
            };
            named.push((name, dtype, view.shape().to_vec(), view.data()));
        }
        let digest = content_hash(
            &sorted,
            named
                .iter()
                .map(|(n, d, s, b)| (n.as_str(), *d, s.as_slice(), *b)),
        );
        if get(HASH_KEY)? != &digest {
            return Err(bad(
                path,
                "contents do not match their SHA-256 (metadata `content_sha256`): file corrupted or edited",
            ));
        }
        let known = [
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
            HASH_KEY,
        ];
        if let Some(k) = sorted.keys().find(|k| !known.contains(&k.as_str())) {
            return Err(bad(path, format!("unknown metadata key `{k}`")));
        }
        for k in [
            "vehicle",
            "task",
            "env_config",
            "train_config",
            "code_version",
            "arch",
            "obs_norm",
        ] {
            let v = get(k)?;
            if v.len() > MAX_META_STRING {
                return Err(bad(
                    path,
                    format!(
                        "metadata `{k}` is {} bytes, above the limit of {MAX_META_STRING}",
                        v.len()
                    ),
                ));
            }
        }
        // architecture, bounded before anything is sized by it
        let arch_text = get("arch")?;
        let arch: Arch =
            serde_json::from_str(arch_text).map_err(|e| bad(path, format!("metadata `arch`: {e}")))?;
        for (field, v, max) in [
            ("arch.obs_dim", arch.obs_dim, MAX_OBS_DIM),
            ("arch.act_dim", arch.act_dim, MAX_ACT_DIM),
            ("arch.hidden", arch.hidden, MAX_HIDDEN),
            ("arch.layers", arch.layers, MAX_LAYERS),
        ] {
            if v == 0 || v > max {
                return Err(bad_field(path, field, v, &format!("must be in 1..={max}")));
            }
        }
        // the file holds exactly the tensors of this architecture, with their dtype and shape
        let norm_meta = get("obs_norm")?;
        let mut expected: Vec<(String, Dtype, Vec<usize>)> = arch
            .tensors()
            .into_iter()
            .map(|(name, _, shape)| (name, Dtype::F32, shape))
            .collect();
        if norm_meta != "none" {
            expected.push(("obs_norm.mean".into(), Dtype::F64, vec![arch.obs_dim]));
            expected.push(("obs_norm.var".into(), Dtype::F64, vec![arch.obs_dim]));
        }
        for (name, dt, shape) in &expected {
            let t = st
                .tensor(name)
                .map_err(|_| bad(path, format!("tensor `{name}` missing")))?;
            if t.dtype() != *dt || t.shape() != shape.as_slice() {
                return Err(bad(
                    path,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected {dt:?} {shape:?}",
                        t.dtype(),
                        t.shape()
                    ),
                ));
            }
        }
        if named.len() != expected.len() {
            let extra = named
                .iter()
                .map(|t| t.0.as_str())
                .find(|n| !expected.iter().any(|e| e.0 == *n))
                .unwrap_or("?");
            return Err(bad(
                path,
                format!("unexpected tensor `{extra}` (not part of architecture {arch:?})"),
            ));
        }
        // now the sizes are those of tensors present in the file: allocation is bounded by it
        let mut params = vec![0.0f32; arch.num_params()];
        for (name, off, shape) in arch.tensors() {
            let t = st.tensor(&name).expect("checked above");
            let len: usize = shape.iter().product();
            for (p, c) in params[off..off + len].iter_mut().zip(t.data().chunks_exact(4)) {
                *p = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            }
        }
        for (name, off, shape) in arch.tensors() {
            let len: usize = shape.iter().product();
            for (k, &p) in params[off..off + len].iter().enumerate() {
                if name == "log_std" {
                    if !(LOG_STD_MIN..=LOG_STD_MAX).contains(&p) {
                        return Err(bad(
                            path,
                            format!(
                                "tensor `log_std`[{k}] = {p}: must be finite and in [{LOG_STD_MIN}, {LOG_STD_MAX}]"
                            ),
                        ));
                    }
                } else if !(p.is_finite() && p.abs() <= MAX_ABS_WEIGHT) {
                    return Err(bad(
                        path,
                        format!(
                            "tensor `{name}`[{k}] = {p}: weights must be finite with |w| <= {MAX_ABS_WEIGHT}"
                        ),
                    ));
                }
            }
        }
        let obs_norm = if norm_meta == "none" {
            None
        } else {
            #[derive(Deserialize)]
            #[serde(deny_unknown_fields)]
            struct NormMeta {
                count: f64,
                clip: f64,
            }
            let nm: NormMeta = serde_json::from_str(norm_meta)
                .map_err(|e| bad(path, format!("metadata `obs_norm`: {e}")))?;
            let read_f64 = |name: &str| -> Vec<f64> {
                st.tensor(name)
                    .expect("checked above")
                    .data()
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                    .collect()
            };
            let n = ObsNorm::try_from_stats(
                read_f64("obs_norm.mean"),
                read_f64("obs_norm.var"),
                nm.count,
                nm.clip,
            )
            .map_err(|(field, value, rule)| bad_field(path, &format!("obs_norm.{field}"), value, &rule))?;
            Some(n)
        };
        let train_config: Option<TrainConfig> = serde_json::from_str(get("train_config")?)
            .map_err(|e| bad(path, format!("metadata `train_config`: {e}")))?;
        if let Some(tc) = &train_config {
            tc.validate("train_config")
                .map_err(|e| bad(path, format!("metadata {e}")))?;
            if tc.hidden != arch.hidden || tc.layers != arch.layers {
                return Err(bad(
                    path,
                    format!(
                        "metadata `train_config` asks for {} x {} but `arch` is {} x {}",
                        tc.layers, tc.hidden, arch.layers, arch.hidden
                    ),
                ));
            }
        }
        let env_config = get("env_config")?;
        if !env_config.is_empty() {
            let ec: flyby_sim::EnvConfig = serde_json::from_str(env_config)
                .map_err(|e| bad(path, format!("metadata `env_config`: {e}")))?;
            ec.validate("env_config")
                .map_err(|e| bad(path, format!("metadata {e}")))?;
        }
        let num = |k: &str, max: u64| -> Result<u64> {
            let v = get(k)?;
            let n: u64 = v
                .parse()
                .map_err(|_| bad_field(path, k, v, "must be an unsigned integer"))?;
            if n > max {
                return Err(bad_field(path, k, n, &format!("must be at most {max}")));
            }
            Ok(n)
        };
        let level = num("level", MAX_LEVEL as u64)? as usize;
        Ok(Policy {
            net: ActorCritic { arch, params },
            obs_norm,
            info: PolicyInfo {
                vehicle: get("vehicle")?.clone(),
                task: get("task")?.clone(),
                env_config: env_config.clone(),
                train_config,
                seed: num("seed", u64::MAX)?,
                steps: num("steps", MAX_TOTAL_STEPS + MAX_BATCH_SAMPLES as u64)?,
                level,
                code_version: get("code_version")?.clone(),
            },
        })
    }

    /// The curriculum level to evaluate at: `requested` when given, else the level the
    /// policy reached (its metadata), checked against the environment's `num_levels`. The
    /// error says where the level came from (`origin` of a request, e.g. `--level`, or the
    /// policy file's metadata), so a level read from a file is not blamed on a flag.
    pub fn eval_level(
        &self,
        requested: Option<(usize, &str)>,
        num_levels: usize,
        task: &str,
        path: &Path,
    ) -> Result<usize> {
        let (level, origin) = match requested {
            Some((l, origin)) => (l, origin.to_string()),
            None => (
                self.info.level,
                format!(
                    "policy file {}: metadata `level` (the level the policy reached; choose another to evaluate at)",
                    path.display()
                ),
            ),
        };
        if level >= num_levels {
            return Err(RlError::LevelOutOfRange {
                origin,
                level,
                task: task.to_string(),
                levels: num_levels,
            });
        }
        Ok(level)
    }

    /// Refuse a policy for an environment with other observation or action sizes.
    pub fn check_dims(&self, obs_dim: usize, act_dim: usize, path: &Path) -> Result<()> {
        let a = self.net.arch;
        if a.obs_dim != obs_dim {
            return Err(RlError::ShapeMismatch {
                path: path.into(),
                what: "observation size",
                found: a.obs_dim,
                expected: obs_dim,
            });
        }
        if a.act_dim != act_dim {
            return Err(RlError::ShapeMismatch {
                path: path.into(),
                what: "action size",
                found: a.act_dim,
                expected: act_dim,
            });
        }
        Ok(())
    }

    /// Mean actions for `rows` raw observations. `ws` must have capacity >= rows
    /// (see [`Policy::workspace`]).
    pub fn act_mean(&self, obs: &[f32], rows: usize, ws: &mut Workspace<f32>, out: &mut [f32]) {
        let od = self.net.arch.obs_dim;
        let ad = self.net.arch.act_dim;
        match &self.obs_norm {
            Some(n) => n.normalize(&obs[..rows * od], &mut ws.x[..rows * od]),
            None => ws.x[..rows * od].copy_from_slice(&obs[..rows * od]),
        }
        self.net.forward(None, rows, ws);
        for r in 0..rows {
            out[r * ad..(r + 1) * ad].copy_from_slice(&ws.out[r * (ad + 1)..r * (ad + 1) + ad]);
        }
    }

    /// State values for `rows` raw observations (e.g. for value heatmaps).
    pub fn values(&self, obs: &[f32], rows: usize, ws: &mut Workspace<f32>, out: &mut [f32]) {
        let od = self.net.arch.obs_dim;
        let ad = self.net.arch.act_dim;
        match &self.obs_norm {
            Some(n) => n.normalize(&obs[..rows * od], &mut ws.x[..rows * od]),
            None => ws.x[..rows * od].copy_from_slice(&obs[..rows * od]),
        }
        self.net.forward(None, rows, ws);
        for r in 0..rows {
            out[r] = ws.out[r * (ad + 1) + ad];
        }
    }

    pub fn workspace(&self, rows: usize) -> Workspace<f32> {
        Workspace::new(&self.net.arch, rows)
    }
}

fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("plain data serialises")
}

/// Result of evaluating a policy.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    pub success_rate: f64,
    pub mean_return: f64,
    /// Mean episode length over all episodes, steps.
    pub mean_length: f64,
    /// Mean length of the successful episodes, steps (`None` when none succeeded).
    pub mean_success_length: Option<f64>,
    pub episodes: usize,
    /// Standard errors of the success rate and the mean return over the episodes.
    pub success_rate_stderr: f64,
    pub mean_return_stderr: f64,
    /// Flight metrics over the episodes (`None` from environments without them).
    pub flight: Option<FlightReport>,
}

/// A mean over evaluation episodes with its standard error (sample standard deviation over
/// `sqrt(n)`; 0 for a single episode).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    pub stderr: f64,
}

impl Stat {
    /// The mean of `values` and its standard error; `values` must not be empty.
    pub fn of(values: &[f64]) -> Stat {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let stderr = if values.len() > 1 {
            let ss: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
            (ss / (n - 1.0) / n).sqrt()
        } else {
            0.0
        };
        Stat { mean, stderr }
    }
}

/// The flight metrics of an evaluation, each a mean over its episodes with a standard error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FlightReport {
    /// Electrical energy drawn from the pack per episode, Wh (`None` without an electrical
    /// drive; short, crashed episodes cost less: pair it with the success rate).
    pub mission_energy_wh: Option<Stat>,
    /// Mean electrical power of each episode (its energy over its duration), W.
    pub mean_power_w: Option<Stat>,
    /// Usable pack energy over the mean power, min: how long this airframe flies this
    /// mission with this controller (standard error by the delta method).
    pub flight_endurance_min: Option<Stat>,
    /// Energy per lap, Wh (tracks only): the episodes' energy over their laps, a failed
    /// episode counting the fraction of its targets it passed (a ratio estimator with its
    /// delta-method standard error; at least one target is counted); `None` on hover.
    pub energy_per_lap_wh: Option<Stat>,
    /// Root-mean-square distance to the reference path, m.
    pub position_rmse_m: Stat,
    /// Largest tilt from vertical, deg.
    pub max_tilt_deg: Stat,
    /// Lap time, s, a failed episode counting the time limit (`None` on hover).
    pub lap_time_s: Option<Stat>,
}

impl FlightReport {
    /// The report over `eps` (every one with its flight metrics, at least one), for a pack of
    /// `usable_energy_j` and a track (`laps`) or hover task.
    fn of(eps: &[flyby_sim::FlightStats], usable_energy_j: Option<f64>, laps: bool) -> FlightReport {
        let col = |f: &dyn Fn(&flyby_sim::FlightStats) -> f64| eps.iter().map(f).collect::<Vec<f64>>();
        let energy: Option<Vec<f64>> = eps.iter().map(|e| e.energy_j).collect();
        let power = energy.as_ref().map(|en| {
            let p: Vec<f64> = en.iter().zip(eps).map(|(e, s)| e / s.duration_s).collect();
            Stat::of(&p)
        });
        let endurance = match (power, usable_energy_j) {
            (Some(p), Some(u)) if p.mean > 0.0 => Some(Stat {
                mean: u / p.mean / 60.0,
                stderr: u * p.stderr / (p.mean * p.mean) / 60.0,
            }),
            _ => None,
        };
        let per_lap = energy.as_ref().filter(|_| laps).map(|en| {
            let frac = col(&|s| f64::from(s.targets_passed) / f64::from(s.targets_total.max(1)));
            let (se, mut sf): (f64, f64) = (en.iter().sum(), frac.iter().sum());
            // no episode passed a target: count one target, so the value stays finite and
            // grows with the energy spent going nowhere
            sf = sf.max(1.0 / f64::from(eps[0].targets_total.max(1)));
            let n = en.len() as f64;
            let r = se / sf;
            let stderr = if en.len() > 1 {
                let ss: f64 = en.iter().zip(&frac).map(|(e, f)| (e - r * f).powi(2)).sum();
                (ss / (n * (n - 1.0))).sqrt() / (sf / n)
            } else {
                0.0
            };
            Stat {
                mean: r / 3600.0,
                stderr: stderr / 3600.0,
            }
        });
        FlightReport {
            mission_energy_wh: energy.as_ref().map(|en| {
                let wh: Vec<f64> = en.iter().map(|e| e / 3600.0).collect();
                Stat::of(&wh)
            }),
            mean_power_w: power,
            flight_endurance_min: endurance,
            energy_per_lap_wh: per_lap,
            position_rmse_m: Stat::of(&col(&|s| s.position_rmse_m)),
            max_tilt_deg: Stat::of(&col(&|s| s.max_tilt_deg)),
            lap_time_s: eps
                .iter()
                .map(|s| s.lap_time_s)
                .collect::<Option<Vec<f64>>>()
                .map(|v| Stat::of(&v)),
        }
    }
}

/// Largest number of evaluation episodes (one per environment) of [`evaluate`].
pub(crate) const MAX_EVAL_EPISODES: usize = 1 << 20;
/// Largest `max_steps` of [`evaluate`] (the longest episode the simulator allows plus slack).
pub(crate) const MAX_EVAL_STEPS: usize = 2_000_000;
/// Rows of one policy forward pass in [`evaluate`] (bounds its workspace).
const EVAL_BLOCK_ROWS: usize = 4096;

/// Run the first episode of every env of `env` with the mean action and report
/// over those `env.num_envs()` episodes (one per env, so short failing episodes
/// are not over-counted). Stops with an error if some env has not finished after
/// `max_steps` steps. Refuses 0 or more than [`MAX_EVAL_EPISODES`] episodes and
/// `max_steps` above [`MAX_EVAL_STEPS`] before doing any work; the policy runs on blocks of
/// at most 4096 rows, so its workspace does not grow with the episode count.
pub fn evaluate(policy: &Policy, env: &mut dyn VecEnv, max_steps: usize) -> Result<EvalReport> {
    let n = env.num_envs();
    let (od, ad) = (env.obs_dim(), env.act_dim());
    policy.check_dims(od, ad, Path::new("<policy>"))?;
    if n == 0 || n > MAX_EVAL_EPISODES {
        return Err(RlError::TooLarge {
            source_name: "evaluation".into(),
            what: format!("{n} episodes (one per environment)"),
            needed: format!("{n} episodes"),
            limit: format!("1..={MAX_EVAL_EPISODES} episodes"),
        });
    }
    if max_steps > MAX_EVAL_STEPS {
        return Err(RlError::TooLarge {
            source_name: "evaluation".into(),
            what: "an episode step limit".into(),
            needed: format!("{max_steps} steps"),
            limit: format!("{MAX_EVAL_STEPS} steps"),
        });
    }
    let rows = n.min(EVAL_BLOCK_ROWS);
    let mut ws = policy.workspace(rows);
    let mut obs = vec![0.0f32; n * od];
    let mut act = vec![0.0f32; n * ad];
    env.observe(&mut obs);
    let mut out = VecStep::default();
    let mut done = vec![false; n];
    let (mut left, mut succ, mut ret, mut len, mut succ_len) = (n, 0usize, 0.0f64, 0.0f64, 0.0f64);
    // per episode, in finish order: return, success, flight metrics
    let mut returns = Vec::with_capacity(n);
    let mut successes = Vec::with_capacity(n);
    let mut flights = Vec::with_capacity(n);
    for _ in 0..max_steps {
        if left == 0 {
            break;
        }
        for (o, a) in obs.chunks(rows * od).zip(act.chunks_mut(rows * ad)) {
            policy.act_mean(o, o.len() / od, &mut ws, a);
        }
        out.resize(n, od);
        env.step(&act, &mut out);
        for ep in &out.finished {
            if ep.env < n && !done[ep.env] {
                done[ep.env] = true;
                left -= 1;
                succ += ep.success as usize;
                ret += ep.episode_return as f64;
                returns.push(ep.episode_return as f64);
                successes.push(if ep.success { 1.0 } else { 0.0 });
                flights.extend(ep.flight);
                len += ep.length as f64;
                if ep.success {
                    succ_len += ep.length as f64;
                }
            }
        }
        std::mem::swap(&mut obs, &mut out.obs);
    }
    if left > 0 {
        return Err(RlError::Env(format!(
            "{left} of {n} evaluation episodes did not end within {max_steps} steps"
        )));
    }
    let nf = n as f64;
    Ok(EvalReport {
        success_rate: succ as f64 / nf,
        mean_return: ret / nf,
        mean_length: len / nf,
        mean_success_length: (succ > 0).then(|| succ_len / succ as f64),
        episodes: n,
        success_rate_stderr: Stat::of(&successes).stderr,
        mean_return_stderr: Stat::of(&returns).stderr,
        flight: (flights.len() == n).then(|| {
            let laps = flights[0].task != flyby_sim::TaskKind::Hover;
            FlightReport::of(&flights, env.usable_energy_j(), laps)
        }),
    })
}
