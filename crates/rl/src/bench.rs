//! Arithmetic accounting and a matrix-multiply reference rate for `flyby bench train`.

use std::time::Instant;

use rayon::prelude::*;

use crate::net::Arch;
use crate::real::Real;

/// Floating-point operations per training sample: one rollout forward pass, then
/// per epoch one forward and one backward pass (weight gradients for every layer,
/// input gradients for all but the first), 2 FLOP per multiply-add. Element-wise
/// work (tanh, loss, Adam) is not counted.
pub(crate) fn flops_per_sample(arch: &Arch, epochs: usize) -> f64 {
    let fwd = arch.forward_macs() as f64;
    let bwd = 2.0 * fwd - (arch.obs_dim * arch.hidden) as f64;
    2.0 * (fwd + epochs as f64 * (fwd + bwd))
}

/// Measured f32 matrix-multiply rate (GFLOP/s) at the trainer's hidden-layer shape
/// (`rows x hidden` times `hidden x hidden`), running `parallel` independent
/// multiplies at once on the current rayon pool, for about `seconds`.
pub(crate) fn sgemm_gflops(rows: usize, hidden: usize, parallel: usize, seconds: f64) -> f64 {
    let a: Vec<f32> = (0..rows * hidden)
        .map(|i| ((i % 13) as f32 - 6.0) * 0.01)
        .collect();
    let b: Vec<f32> = (0..hidden * hidden)
        .map(|i| ((i % 7) as f32 - 3.0) * 0.01)
        .collect();
    let mut cs: Vec<Vec<f32>> = (0..parallel).map(|_| vec![0.0; rows * hidden]).collect();
    let flop = 2.0 * (rows * hidden * hidden) as f64 * parallel as f64;
    let run = |cs: &mut Vec<Vec<f32>>, reps: usize| {
        cs.par_iter_mut().for_each(|c| {
            for _ in 0..reps {
                f32::gemm(
                    rows, hidden, hidden, 1.0, &a, hidden, 1, &b, hidden, 1, 0.0, c, hidden, 1,
                );
            }
        })
    };
    run(&mut cs, 3);
    let mut reps = 8;
    loop {
        let t = Instant::now();
        run(&mut cs, reps);
        let dt = t.elapsed().as_secs_f64();
        if dt > seconds || reps > 1 << 20 {
            return flop * reps as f64 / dt / 1e9;
        }
        reps *= 2;
    }
}

/// Threads of the current rayon pool.
pub(crate) fn threads() -> usize {
    rayon::current_num_threads()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_network_costs_about_two_mflop_per_sample() {
        let f = flops_per_sample(&Arch::paper(16, 4), 4);
        // 80,160 MACs forward; 2 * (80160 + 4 * (80160 + 157,760)) = 2,063,680
        assert_eq!(f, 2_063_680.0);
    }
}
