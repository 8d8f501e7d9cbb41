//! Variation operators in pymoo 0.6's variants (the ones its published NSGA-II figures use):
//! simulated binary crossover with per-variable probability and random child exchange, and
//! polynomial mutation in the bounded form of Deb and Deb (2014). Both respect bounds (results are
//! clamped); integer variables go through the relaxation described in [`crate::space`].

use rand::Rng;

use crate::space::Variable;

/// `x^e`, by repeated multiplication when `e` is a small integer (the default distribution indices
/// make `eta + 1` integral) and by `powf` otherwise.
#[inline]
fn pow(x: f64, e: f64) -> f64 {
    if e.fract() == 0.0 && e.abs() <= 64.0 {
        x.powi(e as i32)
    } else {
        x.powf(e)
    }
}

/// `x^(1/e)`: by repeated square roots when `e` is a power of two up to 64 (SBX's default
/// `eta + 1 = 16`), by `powf` otherwise.
#[inline]
fn root(x: f64, e: f64) -> f64 {
    if e.fract() == 0.0 && (1.0..=64.0).contains(&e) && (e as u32).is_power_of_two() {
        let mut r = x;
        for _ in 0..(e as u32).trailing_zeros() {
            r = r.sqrt();
        }
        r
    } else {
        x.powf(1.0 / e)
    }
}

/// Parents closer than this in one variable are not crossed in it (pymoo's `eps`).
const SBX_EPS: f64 = 1.0e-14;

/// Simulated binary crossover (Deb and Agrawal 1995) of `p1`, `p2` into two children, each variable
/// crossed with probability `prob_var`, children exchanged per variable with probability 0.5.
pub(crate) fn sbx<R: Rng>(
    vars: &[Variable],
    p1: &[f64],
    p2: &[f64],
    eta: f64,
    prob_var: f64,
    rng: &mut R,
) -> (Vec<f64>, Vec<f64>) {
    let mut c1 = p1.to_vec();
    let mut c2 = p2.to_vec();
    for (i, var) in vars.iter().enumerate() {
        let cross = rng.random::<f64>() < prob_var;
        let (xl, xu) = var.operator_bounds();
        if !cross || (p1[i] - p2[i]).abs() <= SBX_EPS || xl == xu {
            continue;
        }
        let (y1, y2) = if p1[i] < p2[i] {
            (p1[i], p2[i])
        } else {
            (p2[i], p1[i])
        };
        let delta = y2 - y1;
        let u: f64 = rng.random();
        let betaq = |beta: f64| {
            let alpha = 2.0 - pow(beta, -(eta + 1.0));
            if u <= 1.0 / alpha {
                root(u * alpha, eta + 1.0)
            } else {
                root(1.0 / (2.0 - u * alpha), eta + 1.0)
            }
        };
        let mut a = 0.5 * ((y1 + y2) - betaq(1.0 + 2.0 * (y1 - xl) / delta) * delta);
        let mut b = 0.5 * ((y1 + y2) + betaq(1.0 + 2.0 * (xu - y2) / delta) * delta);
        if rng.random::<f64>() < 0.5 {
            std::mem::swap(&mut a, &mut b);
        }
        c1[i] = var.repair(a.clamp(xl, xu));
        c2[i] = var.repair(b.clamp(xl, xu));
    }
    (c1, c2)
}

/// Polynomial mutation (bounded variant), each variable mutated with probability `prob_var`.
pub(crate) fn polynomial_mutation<R: Rng>(
    vars: &[Variable],
    x: &mut [f64],
    eta: f64,
    prob_var: f64,
    rng: &mut R,
) {
    for (i, var) in vars.iter().enumerate() {
        if rng.random::<f64>() >= prob_var {
            continue;
        }
        let (xl, xu) = var.operator_bounds();
        if xl == xu {
            continue;
        }
        let xi = x[i];
        let width = xu - xl;
        let delta1 = (xi - xl) / width;
        let delta2 = (xu - xi) / width;
        let u: f64 = rng.random();
        let deltaq = if u <= 0.5 {
            let xy = 1.0 - delta1;
            let val = 2.0 * u + (1.0 - 2.0 * u) * pow(xy, eta + 1.0);
            root(val, eta + 1.0) - 1.0
        } else {
            let xy = 1.0 - delta2;
            let val = 2.0 * (1.0 - u) + 2.0 * (u - 0.5) * pow(xy, eta + 1.0);
            1.0 - root(val, eta + 1.0)
        };
        let y = var.repair((xi + deltaq * width).clamp(xl, xu));
        x[i] = if var.is_integer() && y == xi {
            integer_step(var, xi, deltaq, rng)
        } else {
            y
        };
    }
}

/// Integer-aware mutation: a mutated integer that rounded back to itself moves one step in the
/// direction of the perturbation (random when it was exactly zero), or the other way at a bound.
fn integer_step<R: Rng>(var: &Variable, x: f64, deltaq: f64, rng: &mut R) -> f64 {
    let (lo, hi) = var.bounds();
    if lo == hi {
        return x;
    }
    let mut step = if deltaq > 0.0 {
        1.0
    } else if deltaq < 0.0 {
        -1.0
    } else if rng.random::<bool>() {
        1.0
    } else {
        -1.0
    };
    if x + step < lo || x + step > hi {
        step = -step;
    }
    x + step
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn fast_powers_match_powf() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..10000 {
            let x = rng.random::<f64>() * 3.0 + 1e-6;
            for e in [1.0, 2.0, 15.0, 16.0, 21.0, 32.0, 2.5] {
                assert!((pow(x, e) / x.powf(e) - 1.0).abs() < 1e-13, "{x}^{e}");
                assert!((pow(x, -e) / x.powf(-e) - 1.0).abs() < 1e-13, "{x}^-{e}");
                assert!((root(x, e) / x.powf(1.0 / e) - 1.0).abs() < 1e-14, "{x}^(1/{e})");
            }
        }
    }

    #[test]
    fn sbx_children_stay_in_bounds() {
        let vars: Vec<Variable> = (0..5)
            .map(|i| Variable::continuous(format!("x{i}"), -1.0, 2.0))
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..2000 {
            let p1: Vec<f64> = vars.iter().map(|v| v.sample(&mut rng)).collect();
            let p2: Vec<f64> = vars.iter().map(|v| v.sample(&mut rng)).collect();
            let (c1, c2) = sbx(&vars, &p1, &p2, 15.0, 0.5, &mut rng);
            assert!(c1.iter().chain(&c2).all(|v| (-1.0..=2.0).contains(v)));
        }
    }

    #[test]
    fn sbx_far_from_bounds_keeps_the_mean_and_spreads_like_eta() {
        // Far from the bounds the bounded SBX reduces to the original: children symmetric about
        // the parents' mean, spread factor beta with density 0.5 (eta + 1) beta^eta on [0, 1].
        let vars = vec![Variable::continuous("x", -1e6, 1e6)];
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let eta = 2.0;
        let mut inside = 0usize;
        let n = 20000;
        for _ in 0..n {
            let (c1, c2) = sbx(&vars, &[0.0], &[1.0], eta, 1.0, &mut rng);
            assert!((c1[0] + c2[0] - 1.0).abs() < 1e-9);
            let beta = (c1[0] - c2[0]).abs();
            if beta <= 1.0 {
                inside += 1;
            }
        }
        // P(beta <= 1) = 0.5 exactly; binomial sd = 0.0035 at n = 20000.
        let frac = inside as f64 / n as f64;
        assert!((frac - 0.5).abs() < 0.015, "{frac}");
    }

    #[test]
    fn mutation_stays_in_bounds_and_integers_stay_integral_and_move() {
        let vars = vec![Variable::continuous("a", 0.0, 1.0), Variable::integer("n", 2, 6)];
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut seen = [0usize; 7];
        for _ in 0..5000 {
            let mut x = vec![rng.random::<f64>(), rng.random_range(2..=6) as f64];
            let before = x[1];
            polynomial_mutation(&vars, &mut x, 20.0, 1.0, &mut rng);
            assert!((0.0..=1.0).contains(&x[0]));
            assert!(vars[1].contains(x[1]), "{}", x[1]);
            assert_ne!(x[1], before, "a chosen integer mutation must change the value");
            seen[x[1] as usize] += 1;
        }
        assert!(seen[2..=6].iter().all(|&c| c > 0));
    }
}
