//! Throughput measurement of the full batched step, used by `flyby bench sim`.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::{ACT_DIM, BatchEnv, EnvConfig, SimError, StepOutput, Task, Vehicle};

/// One measured configuration.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub envs: usize,
    pub threads: usize,
    /// Environment steps per second (num_envs * batched steps / wall time).
    pub steps_per_s: f64,
    /// Wall time per environment step, ns.
    pub ns_per_env_step: f64,
    /// Batched steps timed.
    pub batch_steps: u64,
    /// Episodes that ended (and were reset) per second.
    pub resets_per_s: f64,
    /// CPU time (all threads, user + system) per environment step, ns; unlike the wall-clock
    /// figures it does not depend on what else the machine is running. `None` off Linux.
    pub cpu_ns_per_env_step: Option<f64>,
}

/// User + system CPU time of this process, s (Linux `/proc/self/stat`, 100 ticks/s).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Longest time `measure` may be asked to time one configuration, s.
pub const MAX_BENCH_SECONDS: f64 = 3600.0;
/// Most worker threads `measure` may be asked for.
pub const MAX_BENCH_THREADS: usize = 1024;

/// Steps `envs` environments on a private rayon pool of `threads` threads for at least
/// `seconds` (after a warm-up), with random policy-like actions (collective around hover,
/// small torques, so that episodes crash, succeed and reset as in training).
/// `seconds` must be finite in (0, [`MAX_BENCH_SECONDS`]], `threads` in
/// 1..=[`MAX_BENCH_THREADS`], `envs` in 1..=[`crate::env::MAX_ENVS`]; checked before any work.
pub fn measure(
    vehicle: &Vehicle,
    task: &Task,
    cfg: &EnvConfig,
    envs: usize,
    threads: usize,
    seconds: f64,
) -> Result<BenchResult, SimError> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= MAX_BENCH_SECONDS) {
        return Err(SimError::Config(format!(
            "benchmark seconds {seconds}: must be a finite number in (0, {MAX_BENCH_SECONDS}]"
        )));
    }
    if threads == 0 || threads > MAX_BENCH_THREADS {
        return Err(SimError::Config(format!(
            "benchmark threads {threads}: must lie in 1..={MAX_BENCH_THREADS}"
        )));
    }
    if envs == 0 || envs > crate::env::MAX_ENVS {
        return Err(SimError::Config(format!(
            "benchmark envs {envs}: must lie in 1..={} (it would need about {:.1} GB)",
            crate::env::MAX_ENVS,
            (BatchEnv::memory_estimate(envs) + envs as u128 * 8 * ACT_DIM as u128 * 4) as f64 / 1e9
        )));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| SimError::Config(format!("thread pool: {e}")))?;
    pool.install(|| {
        let mut env = BatchEnv::new(vehicle, task, cfg, envs, 1)?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12345);
        let buffers: Vec<Vec<f32>> = (0..8)
            .map(|_| {
                (0..envs * ACT_DIM)
                    .map(|k| {
                        if k % ACT_DIM == 0 {
                            rng.random_range(0.2..0.8)
                        } else {
                            rng.random_range(-0.3..0.3)
                        }
                    })
                    .collect()
            })
            .collect();
        let mut out = StepOutput::default();
        for b in buffers.iter().take(3) {
            env.step(b, &mut out);
        }
        let cpu0 = cpu_seconds();
        let start = Instant::now();
        let (mut steps, mut resets) = (0u64, 0usize);
        loop {
            env.step(&buffers[steps as usize % buffers.len()], &mut out);
            resets += out.finished.len();
            steps += 1;
            if steps >= 10 && start.elapsed().as_secs_f64() >= seconds {
                break;
            }
        }
        let dt = start.elapsed().as_secs_f64();
        let total = steps as f64 * envs as f64;
        let cpu = cpu0.zip(cpu_seconds()).map(|(a, b)| (b - a) * 1e9 / total);
        Ok(BenchResult {
            envs,
            threads,
            steps_per_s: total / dt,
            ns_per_env_step: dt * 1e9 / total,
            batch_steps: steps,
            resets_per_s: resets as f64 / dt,
            cpu_ns_per_env_step: cpu,
        })
    })
}
