//! The test problems' true fronts: sampled front points are attained by the known Pareto-optimal
//! decision vectors, and no random feasible design dominates any of them.

use flyby_evo::problems::{PROBLEM_NAMES, Problem, by_name};
use flyby_evo::{gd, igd, non_dominated};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Decision vector on the Pareto set with position parameters `t` (distance variables at their
/// optimum: 0 for ZDT, 0.5 for DTLZ).
fn optimal_x(p: &dyn Problem, t: &[f64]) -> Vec<f64> {
    let n = p.spec().variables.len();
    let dist = if p.name().starts_with("dtlz") { 0.5 } else { 0.0 };
    (0..n).map(|i| t.get(i).copied().unwrap_or(dist)).collect()
}

fn random_x(p: &dyn Problem, rng: &mut ChaCha8Rng) -> Vec<f64> {
    p.spec()
        .variables
        .iter()
        .map(|v| {
            let (lo, hi) = v.bounds();
            lo + rng.random::<f64>() * (hi - lo)
        })
        .collect()
}

#[test]
fn zdt_fronts_are_attained_by_the_pareto_set() {
    for name in ["zdt1", "zdt2", "zdt3", "zdt4", "zdt6"] {
        let p = by_name(name).unwrap();
        let front = p.pareto_front(500);
        assert!(front.len() >= 100, "{name}: {} points", front.len());
        let attained: Vec<Vec<f64>> = (0..=4000)
            .map(|i| p.evaluate(&optimal_x(p.as_ref(), &[i as f64 / 4000.0])).0)
            .collect();
        let nd: Vec<Vec<f64>> = non_dominated(&attained)
            .into_iter()
            .map(|i| attained[i].clone())
            .collect();
        // Both directions: the sampled front is covered, and nothing attained lies off it.
        let (a, b) = (igd(&nd, &front).unwrap(), gd(&nd, &front).unwrap());
        assert!(a < 2e-3 && b < 2e-3, "{name}: igd {a} gd {b}");
    }
    // ZDT6's front starts at the literature value f1 = 0.2807753191.
    let f = by_name("zdt6").unwrap().pareto_front(10);
    assert!((f[0][0] - 0.2807753191).abs() < 1e-9, "{}", f[0][0]);
}

#[test]
fn dtlz_fronts_are_the_simplex_and_the_sphere() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for name in ["dtlz1", "dtlz2", "dtlz3", "dtlz4"] {
        let p = by_name(name).unwrap();
        let shape = |f: &[f64]| {
            if name == "dtlz1" {
                f.iter().sum::<f64>() - 0.5
            } else {
                f.iter().map(|v| v * v).sum::<f64>() - 1.0
            }
        };
        let front = p.pareto_front(1000);
        assert!(front.len() >= 1000);
        assert!(
            front
                .iter()
                .all(|f| shape(f).abs() < 1e-12 && f.iter().all(|&v| v >= 0.0))
        );
        for _ in 0..1000 {
            let t = [rng.random::<f64>(), rng.random::<f64>()];
            let f = p.evaluate(&optimal_x(p.as_ref(), &t)).0;
            assert!(shape(&f).abs() < 1e-12, "{name}: {f:?}");
            // Off the optimal distance values the point lies beyond the front.
            let f_off = p.evaluate(&random_x(p.as_ref(), &mut rng)).0;
            assert!(shape(&f_off) > 0.0, "{name}: {f_off:?}");
        }
    }
}

#[test]
fn constrained_fronts_are_feasible_and_undominated_by_random_designs() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for name in ["bnh", "tnk"] {
        let p = by_name(name).unwrap();
        let front = p.pareto_front(400);
        assert!(front.len() >= 100, "{name}: {}", front.len());
        if name == "tnk" {
            // f = x: each front point is a feasible design on the g1 = 0 boundary.
            for f in &front {
                let g = p.evaluate(f).1;
                assert!(g[0].abs() < 1e-12 && g[1] <= 0.0, "{f:?}: {g:?}");
            }
        }
        let mut feasible = 0;
        let scale: Vec<f64> = (0..2)
            .map(|d| front.iter().map(|f| f[d]).fold(0.0, f64::max))
            .collect();
        for _ in 0..50_000 {
            let (f, g) = p.evaluate(&random_x(p.as_ref(), &mut rng));
            if g.iter().any(|&v| v > 0.0) {
                continue;
            }
            feasible += 1;
            for q in &front {
                let tol: Vec<f64> = scale.iter().map(|s| 1e-9 * s).collect();
                let dominates = (0..2).all(|d| f[d] < q[d] - tol[d]);
                assert!(
                    !dominates,
                    "{name}: random feasible {f:?} dominates front point {q:?}"
                );
            }
        }
        assert!(feasible > 1000);
    }
}

#[test]
fn every_named_problem_exists_and_evaluates_finitely() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for name in PROBLEM_NAMES {
        let p = by_name(name).unwrap();
        assert_eq!(p.name(), name);
        let spec = p.spec();
        assert_eq!(p.hv_reference().len(), spec.objectives.len());
        for _ in 0..100 {
            let (f, g) = p.evaluate(&random_x(p.as_ref(), &mut rng));
            assert_eq!(f.len(), spec.objectives.len());
            assert_eq!(g.len(), spec.n_constraints);
            assert!(f.iter().chain(&g).all(|v| v.is_finite()));
        }
    }
    assert!(by_name("nope").is_none());
}
