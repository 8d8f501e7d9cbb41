//! Trained policies: a `safetensors` file holding the network's tensors (f32),
//! the observation normalisation (f64) and, in the metadata, the architecture,
//! the vehicle and task it was trained on, the training configuration, the code
//! version and a SHA-256 of the tensor bytes (so a corrupted file is refused).
//! Evaluation with the mean action.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::TrainConfig;
use crate::env::{VecEnv, VecStep};
use crate::error::{Result, RlError};
use crate::net::{ActorCritic, Arch, Workspace};
use crate::norm::ObsNorm;
use crate::trainer::Trainer;

/// `format` metadata value of a FlyBy policy file.
pub const FORMAT: &str = "flyby-policy";
/// Version of the layout written by this code.
pub const FORMAT_VERSION: u32 = 1;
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

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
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
        let mut hasher = Sha256::new();
        let mut sorted: Vec<&(String, Dtype, Vec<usize>, Vec<u8>)> = owned.iter().collect();
        sorted.sort_by(|a, b| a.0.cmp(&b.0));
        for (name, _, _, data) in &sorted {
            hasher.update(name.as_bytes());
            hasher.update(data);
        }
        let digest: String = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
        let mut meta = HashMap::new();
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
        meta.insert("weights_sha256".to_string(), digest);
        // Written by hand (the format is an 8-byte little-endian header length, a JSON
        // header, then the tensor bytes) so that the bytes are a pure function of the
        // policy: `safetensors::serialize` takes the metadata as a HashMap, whose
        // iteration order differs between processes.
        owned.sort_by(|a, b| a.0.cmp(&b.0));
        let mut header = serde_json::Map::new();
        let sorted_meta: std::collections::BTreeMap<String, String> = meta.into_iter().collect();
        header.insert(
            "__metadata__".into(),
            serde_json::to_value(&sorted_meta).expect("strings"),
        );
        let mut offset = 0usize;
        for (name, dt, shape, data) in &owned {
            let dtype = match dt {
                Dtype::F32 => "F32",
                Dtype::F64 => "F64",
                other => return Err(bad(Path::new("<memory>"), format!("unexpected dtype {other:?}"))),
            };
            header.insert(
                name.clone(),
                serde_json::json!({ "dtype": dtype, "shape": shape, "data_offsets": [offset, offset + data.len()] }),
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

    /// Write atomically (temporary file, then rename), so an interrupted save never
    /// destroys the previous file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        let tmp = path.with_extension("tmp-write");
        std::fs::write(&tmp, &bytes).map_err(|e| RlError::Io {
            path: tmp.clone(),
            source: e,
        })?;
        std::fs::rename(&tmp, path).map_err(|e| RlError::Io {
            path: path.to_path_buf(),
            source: e,
        })
    }

    pub fn load(path: &Path) -> Result<Policy> {
        let bytes = std::fs::read(path).map_err(|e| RlError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Parse and verify a policy file's bytes (`path` only names it in errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Policy> {
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(path, format!("not a safetensors file ({e:?})")))?;
        let st =
            SafeTensors::deserialize(bytes).map_err(|e| bad(path, format!("corrupt safetensors ({e:?})")))?;
        let meta = header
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
        let ver: u32 = get("format_version")?
            .parse()
            .map_err(|_| bad(path, "bad `format_version`"))?;
        if ver != FORMAT_VERSION {
            return Err(bad(
                path,
                format!("format_version {ver} is not supported (this build reads {FORMAT_VERSION})"),
            ));
        }
        let arch: Arch =
            serde_json::from_str(get("arch")?).map_err(|e| bad(path, format!("metadata `arch`: {e}")))?;
        if arch.obs_dim == 0 || arch.act_dim == 0 || arch.act_dim > 16 || arch.hidden == 0 || arch.layers == 0
        {
            return Err(bad(path, format!("metadata `arch` is invalid: {arch:?}")));
        }
        let read_f32 = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(path, format!("tensor `{name}` missing")))?;
            if t.dtype() != Dtype::F32 || t.shape() != shape {
                return Err(bad(
                    path,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected F32 {shape:?}",
                        t.dtype(),
                        t.shape()
                    ),
                ));
            }
            Ok(t.data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        let read_f64 = |name: &str, len: usize| -> Result<Vec<f64>> {
            let t = st
                .tensor(name)
                .map_err(|_| bad(path, format!("tensor `{name}` missing")))?;
            if t.dtype() != Dtype::F64 || t.shape() != [len] {
                return Err(bad(
                    path,
                    format!(
                        "tensor `{name}` is {:?} {:?}, expected F64 [{len}]",
                        t.dtype(),
                        t.shape()
                    ),
                ));
            }
            Ok(t.data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect())
        };
        let mut params = vec![0.0f32; arch.num_params()];
        let mut hasher_items: Vec<(String, Vec<u8>)> = Vec::new();
        for (name, off, shape) in arch.tensors() {
            let v = read_f32(&name, &shape)?;
            hasher_items.push((name.clone(), f32_bytes(&v)));
            params[off..off + v.len()].copy_from_slice(&v);
        }
        let norm_meta = get("obs_norm")?;
        let obs_norm = if norm_meta == "none" {
            None
        } else {
            #[derive(Deserialize)]
            struct NormMeta {
                count: f64,
                clip: f64,
            }
            let nm: NormMeta = serde_json::from_str(norm_meta)
                .map_err(|e| bad(path, format!("metadata `obs_norm`: {e}")))?;
            let mean = read_f64("obs_norm.mean", arch.obs_dim)?;
            let var = read_f64("obs_norm.var", arch.obs_dim)?;
            hasher_items.push(("obs_norm.mean".into(), f64_bytes(&mean)));
            hasher_items.push(("obs_norm.var".into(), f64_bytes(&var)));
            if var.iter().any(|v| !(v.is_finite() && *v >= 0.0)) || mean.iter().any(|m| !m.is_finite()) {
                return Err(bad(path, "observation normalisation statistics are not finite"));
            }
            Some(ObsNorm::from_stats(mean, var, nm.count, nm.clip))
        };
        hasher_items.sort_by(|a, b| a.0.cmp(&b.0));
        let mut hasher = Sha256::new();
        for (name, data) in &hasher_items {
            hasher.update(name.as_bytes());
            hasher.update(data);
        }
        let digest: String = hasher.finalize().iter().map(|b| format!("{b:02x}")).collect();
        if get("weights_sha256")? != &digest {
            return Err(bad(
                path,
                "tensor data does not match its SHA-256 (file corrupted)",
            ));
        }
        if params.iter().any(|p| !p.is_finite()) {
            return Err(bad(path, "weights are not finite"));
        }
        let train_config: Option<TrainConfig> = serde_json::from_str(get("train_config")?)
            .map_err(|e| bad(path, format!("metadata `train_config`: {e}")))?;
        let num =
            |k: &str| -> Result<u64> { get(k)?.parse().map_err(|_| bad(path, format!("metadata `{k}`"))) };
        Ok(Policy {
            net: ActorCritic { arch, params },
            obs_norm,
            info: PolicyInfo {
                vehicle: get("vehicle")?.clone(),
                task: get("task")?.clone(),
                env_config: get("env_config")?.clone(),
                train_config,
                seed: num("seed")?,
                steps: num("steps")?,
                level: num("level")? as usize,
                code_version: get("code_version")?.clone(),
            },
        })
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
    pub mean_length: f64,
    pub episodes: usize,
}

/// Run the first episode of every env of `env` with the mean action and report
/// over those `env.num_envs()` episodes (one per env, so short failing episodes
/// are not over-counted). Stops with an error if some env has not finished after
/// `max_steps` steps.
pub fn evaluate(policy: &Policy, env: &mut dyn VecEnv, max_steps: usize) -> Result<EvalReport> {
    let n = env.num_envs();
    let (od, ad) = (env.obs_dim(), env.act_dim());
    policy.check_dims(od, ad, Path::new("<policy>"))?;
    let mut ws = policy.workspace(n);
    let mut obs = vec![0.0f32; n * od];
    let mut act = vec![0.0f32; n * ad];
    env.observe(&mut obs);
    let mut out = VecStep::default();
    let mut done = vec![false; n];
    let (mut left, mut succ, mut ret, mut len) = (n, 0usize, 0.0f64, 0.0f64);
    for _ in 0..max_steps {
        if left == 0 {
            break;
        }
        policy.act_mean(&obs, n, &mut ws, &mut act);
        out.resize(n, od);
        env.step(&act, &mut out);
        for ep in &out.finished {
            if ep.env < n && !done[ep.env] {
                done[ep.env] = true;
                left -= 1;
                succ += ep.success as usize;
                ret += ep.episode_return as f64;
                len += ep.length as f64;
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
        episodes: n,
    })
}
