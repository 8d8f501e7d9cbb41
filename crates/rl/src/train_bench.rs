//! `flyby bench train`'s measuring loop on the CPU: one trainer, one warm-up update, then timed
//! updates; samples per second set against the arithmetic and a measured matrix-multiply rate.

use std::time::Instant;

use crate::bench::{flops_per_sample, sgemm_gflops, threads};
use crate::config::TrainConfig;
use crate::env::VecEnv;
use crate::error::Result;
use crate::net::Arch;
use crate::ppo::chunk_rows;
use crate::trainer::Trainer;

/// The training configuration a bench of `updates` timed updates runs: `envs` x
/// `rollout_steps` samples per update, one more update for the warm-up, otherwise the default.
pub fn train_bench_config(envs: usize, rollout_steps: usize, updates: usize) -> TrainConfig {
    TrainConfig {
        num_envs: envs,
        rollout_steps,
        total_steps: (envs * rollout_steps * (updates + 1)) as u64,
        ..TrainConfig::default()
    }
}

/// What [`bench_train`] measured.
#[derive(Clone, Debug)]
pub struct TrainBenchReport {
    pub arch: Arch,
    /// Threads of the rayon pool.
    pub threads: usize,
    pub samples_per_s: f64,
    pub flop_per_sample: f64,
    pub gflop_per_s: f64,
    /// The f32 matrix-multiply rate at the trainer's hidden-layer shape.
    pub sgemm_gflop_per_s: f64,
    /// The rows of that shape ([`chunk_rows`] of the minibatch).
    pub sgemm_rows: usize,
    /// Time in rollouts and in updates over the timed updates, s.
    pub rollout_s: f64,
    pub update_s: f64,
    pub wall_s: f64,
}

/// Trains on `env` with `cfg` (seed 1): one warm-up update, then `updates` timed ones.
pub fn bench_train(env: Box<dyn VecEnv>, cfg: &TrainConfig, updates: usize) -> Result<TrainBenchReport> {
    let mut t = Trainer::new(env, cfg.clone(), 1)?;
    let arch = t.net().arch;
    t.iterate()?; // warm-up
    let (mut rollout_s, mut update_s) = (0.0, 0.0);
    let start = Instant::now();
    for _ in 0..updates {
        let m = t.iterate()?;
        rollout_s += m.rollout_s;
        update_s += m.update_s;
    }
    let wall = start.elapsed().as_secs_f64();
    let samples = (updates * cfg.batch_size()) as f64;
    let flop = flops_per_sample(&arch, cfg.epochs);
    let sps = samples / wall;
    let threads = threads();
    let rows = chunk_rows(cfg.minibatch_size());
    let sgemm = sgemm_gflops(rows, arch.hidden, threads, 1.0);
    Ok(TrainBenchReport {
        arch,
        threads,
        samples_per_s: sps,
        flop_per_sample: flop,
        gflop_per_s: sps * flop / 1e9,
        sgemm_gflop_per_s: sgemm,
        sgemm_rows: rows,
        rollout_s,
        update_s,
        wall_s: wall,
    })
}
