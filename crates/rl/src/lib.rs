//! flyby-rl: the PPO learner of FlyBy, written for speed on CPU.
//!
//! - the network: the paper's actor-critic (4 x 160 tanh trunk, linear mean and value
//!   heads, state-independent log std), generic over f32/f64, batched
//!   forward/backward with `matrixmultiply` into preallocated workspaces.
//! - PPO: clipped surrogate + value loss + entropy bonus and its exact gradient,
//!   GAE, gradient-norm clipping, Adam.
//! - the trainer: the training loop (Algorithm 2) over any `VecEnv`, with
//!   curriculum, running observation normalisation, deterministic parallelism and
//!   a multi-agent API (`train_many`).
//! - policies: safetensors policy files and mean-action evaluation.
//! - `SimVecEnv`: the adapter to `flyby_sim::BatchEnv`.
//!
//! The learner does not know the simulator, studies or GPUs: it trains against the `VecEnv`
//! trait (`num_envs`, `obs_dim`, `act_dim`, `observe`, `step` into a reused `VecStep` with
//! `terminated` / `truncated` / `final_obs` / finished episodes, `action_center`, curriculum
//! level get/set and `level_success_threshold`). `SimVecEnv` implements it for
//! `flyby_sim::BatchEnv` with buffer swaps, no copies of the step arrays; `PointMass` is an
//! analytic env whose optimum is known, for the tests. Throughput and training results are
//! in BENCHMARKS.md ("PPO training").
//!
//! # How it computes
//! - **Network** (eqs. 9-13): the two heads are one fused `hidden x (act+1)` matrix. All
//!   parameters live in one flat vector (Adam, clipping and the policy file treat them
//!   uniformly); weights are stored `in x out` so a batch is `H W + b`. Orthogonal init
//!   (Gaussian + Gram-Schmidt), gains sqrt(2) trunk, 0.01 policy, 1.0 value, zero biases.
//!   f32 uses `matrixmultiply::sgemm` (AVX-512 kernel chosen at run time) and a vectorised
//!   rational tanh (Eigen's coefficients, tested against libm); f64 uses `dgemm` and libm
//!   tanh, for the gradient check. Forward and backward run over a whole chunk of rows.
//! - **Loss**: `mean max(-A r, -A clip(r)) + c_vf mean (V-R)^2 - c_ent H` with its analytic
//!   gradient, advantages normalised per minibatch, no value clipping (the paper's
//!   Algorithm 1 has none); GAE with `terminated` (no bootstrap) vs `truncated` (bootstrap
//!   from the value of the final observation); global-norm clipping; Adam in the PyTorch /
//!   optax form (eps outside the square root).
//! - **Loop**: rollout -> GAE -> `epochs x minibatches` updates -> curriculum check.
//!   `train_many` trains a batch of agents (each its own env, config and seed) over the
//!   rayon pool.
//! - **Curriculum**: the success rate over the last `curriculum_window` episodes played at
//!   the current level; advance when the window is full and the rate exceeds the env's
//!   Table II threshold; the window restarts at each level.
//! - **Evaluation**: the mean action, the first episode of each of N envs (so short
//!   failures are not over-counted).
//! - **Configuration**: `TrainConfig`, TOML with unknown fields rejected, every field
//!   range-checked with an error naming file, field, value and rule (`configs/train/`).
//!
//! # Decisions
//! - **Determinism.** One ChaCha8 stream per run draws the initial weights, every
//!   action-noise sample (sequentially, env order) and the minibatch shuffles. Parallel work
//!   is cut into chunks whose size depends only on the configuration (4 gradient chunks per
//!   minibatch, at least 64 rows each; the rollout forward in halves of the env batch), each
//!   with its own gradient buffer, summed in chunk order. So a run is bit-identical whatever
//!   the thread count (tested with 1, 2 and 3 threads), and an agent trained inside
//!   `train_many` equals the same agent trained alone (tested).
//! - **The policy starts at the centre of the action box.** The mean head's bias is
//!   `VecEnv::action_center` (`[0.5, 0, 0, 0]` for the simulator: half thrust, zero torque)
//!   instead of zero; with zero the initial policy commands zero thrust and every early
//!   episode is a free fall. The weights keep the paper's orthogonal init.
//! - **Truncation bootstraps.** Time-limit ends bootstrap from V(final obs); crashes and
//!   successes do not. The paper's Algorithm 1 does not distinguish.
//! - **Rollout length** is not given by the paper. The default (`paper.toml`) is 128 steps;
//!   the hover configuration uses 32 (4x more gradient steps per sample), which is what
//!   makes hover train fast.
//! - **Reward normalisation** (`normalize_reward`, off by default, on in the bundled hover,
//!   reach and figure-8 configurations): rewards divided by the running std of the per-env discounted
//!   return (gym's `NormalizeReward`). The paper does not mention it; without it the
//!   figure-8 value loss (returns of several hundred) dominates the norm-clipped gradient
//!   and training stalls at level 1. Reported returns stay unscaled.
//! - **Curriculum levels are indices** 0-7 into Table I (0, 1, 1.3, 1.5, 1.7, 2, 3, 4): the
//!   paper's "level 3" is index 6 and "level 4" index 7.
//! - **Divergence.** A non-finite reward or observation from the env, or a non-finite loss,
//!   gradient norm or parameter, stops training with `RlError::NonFinite`; the parameters
//!   and Adam state are restored to the last good update, so the caller can save that
//!   policy.
//! - **Policy file** (`*.safetensors`): tensors `trunk.{l}.weight [in,out]`,
//!   `trunk.{l}.bias`, `head.weight [hidden, act+1]` (mean columns then value), `head.bias`,
//!   `log_std` (F32) and `obs_norm.mean` / `obs_norm.var` (F64); metadata
//!   `format = flyby-policy`, `format_version`, `arch` (JSON), `obs_norm`, `vehicle` (the
//!   `VehicleSpec` as JSON), `task`, `env_config`, `train_config`, `seed`, `steps`, `level`,
//!   `code_version`, and (format version 2) `content_sha256` over every metadata entry
//!   (sorted by key) and every tensor's name, dtype, shape and bytes, so a corrupted or
//!   edited file is refused. The hash only detects corruption (anyone can recompute it): a
//!   policy file is untrusted input (workers upload them, users download them), so every
//!   metadata field is then range-checked before anything sized by it is allocated (hidden
//!   <= 4096, layers <= 16, obs <= 1024, act <= 16, weights finite and |w| <= 1e4, log_std
//!   in [-20, 5], obs-norm clip in [1, 1000], file <= 2 GiB, ...) with errors naming the
//!   file, the field and the rule. Version-1 files are refused with a message to re-save.
//!   The bytes are a pure function of the policy (two saves are identical), loading gives
//!   bit-identical actions (tested), and files are written to a unique temporary name in
//!   the target's folder and renamed.
//! - **Budgets** have documented maxima checked before any work: `total_steps` <= 1e10,
//!   `num_envs` and `rollout_steps` <= 65,536, a rollout batch <= 2^22 samples, trainer
//!   memory <= 8 GiB (estimated from the sizes), evaluation episodes <= 2^20.

// Index loops over several parallel arrays read better than zipped iterators here.
#![allow(clippy::needless_range_loop)]

mod bench;
mod config;
mod curriculum;
mod env;
mod error;
mod net;
mod norm;
mod policy;
pub mod ppo;
mod real;
mod sim_env;
mod train_bench;
mod trainer;

pub use config::{MAX_TOTAL_STEPS, MAX_TRAIN_MEMORY_BYTES, TrainConfig};
pub use curriculum::Curriculum;
pub use env::{Episode, PointMass, VecEnv, VecStep};
pub use error::{Result, RlError};
pub use net::{ActorCritic, Arch, Workspace};
pub use norm::{ObsNorm, RewardNorm};
pub use policy::{
    EvalReport, FlightReport, Policy, PolicyInfo, Stat, code_version, evaluate, file_sha256, write_atomic,
};
pub use real::Real;
pub use sim_env::{ACTION_CENTER, SimVecEnv};
pub use train_bench::{TrainBenchReport, bench_train, train_bench_config};
pub use trainer::{AgentJob, AgentResult, Begin, Start, Trainer, UpdateMetrics, initial_net, train_many};
