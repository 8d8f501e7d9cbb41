//! `flyby bench sim`'s measuring loop: every (environments, threads) pair of a sweep measured
//! in turn; the front end passes a hook for its progress display.

use crate::bench::{BenchResult, measure};
use crate::{EnvConfig, SimError, Task, Vehicle};

/// Each of `envs` with each of `threads` (envs outer), `(envs, threads)`.
pub fn sweep_runs(envs: &[usize], threads: &[usize]) -> Vec<(usize, usize)> {
    envs.iter()
        .flat_map(|&n| threads.iter().map(move |&k| (n, k)))
        .collect()
}

/// Measures every run of `runs` in turn (see [`measure`]), calling `started(envs, threads)`
/// before each and `finished(result)` after; stops at the first error, which the caller gets
/// with the run it came from.
pub fn bench_sweep(
    vehicle: &Vehicle,
    task: &Task,
    cfg: &EnvConfig,
    runs: &[(usize, usize)],
    seconds: f64,
    started: &mut dyn FnMut(usize, usize),
    finished: &mut dyn FnMut(&BenchResult),
) -> Result<Vec<BenchResult>, ((usize, usize), SimError)> {
    let mut results = Vec::with_capacity(runs.len());
    for &(n, k) in runs {
        started(n, k);
        let r = measure(vehicle, task, cfg, n, k, seconds).map_err(|e| ((n, k), e))?;
        finished(&r);
        results.push(r);
    }
    Ok(results)
}
