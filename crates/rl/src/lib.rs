//! flyby-rl: the PPO learner of FlyBy, written for speed on CPU.
//!
//! - [`net`]: the paper's actor-critic (4 x 160 tanh trunk, linear mean and value
//!   heads, state-independent log std), generic over f32/f64, batched
//!   forward/backward with `matrixmultiply` into preallocated workspaces.
//! - [`ppo`]: clipped surrogate + value loss + entropy bonus and its exact gradient,
//!   GAE, gradient-norm clipping, Adam.
//! - [`trainer`]: the training loop (Algorithm 2) over any [`env::VecEnv`], with
//!   curriculum, running observation normalisation, deterministic parallelism and
//!   a multi-agent API ([`trainer::train_many`]).
//! - [`policy`]: safetensors policy files and mean-action evaluation.
//! - [`sim_env`]: the adapter to `flyby_sim::BatchEnv`.

// Index loops over several parallel arrays read better than zipped iterators here.
#![allow(clippy::needless_range_loop)]

pub mod bench;
pub mod config;
pub mod curriculum;
pub mod env;
pub mod error;
pub mod net;
pub mod norm;
pub mod policy;
pub mod ppo;
pub mod real;
pub mod sim_env;
mod train_bench;
pub mod trainer;

pub use config::TrainConfig;
pub use env::{Episode, PointMass, VecEnv, VecStep};
pub use error::{Result, RlError};
pub use net::{ActorCritic, Arch};
pub use policy::{EvalReport, Policy, PolicyInfo, evaluate};
pub use sim_env::SimVecEnv;
pub use train_bench::{TrainBenchReport, bench_train, train_bench_config};
pub use trainer::{AgentJob, AgentResult, Trainer, UpdateMetrics, initial_net, train_many};
