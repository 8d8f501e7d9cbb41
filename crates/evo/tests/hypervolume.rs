//! Exact hypervolume against the shared test vectors (computed by an independent implementation)
//! and, for 4 and more objectives, against inclusion-exclusion and a grid-cell count.

use flyby_evo::{hypervolume, non_dominated};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Deserialize)]
struct Case {
    m: usize,
    kind: String,
    #[serde(rename = "ref")]
    reference: Vec<f64>,
    points: Vec<Vec<f64>>,
    hv: f64,
}

/// The reference data: `../shared/data` beside the checkout when it is there (CI), else the
/// copy in the repo's `tests/data` (a fresh clone).
fn data_root() -> PathBuf {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if shared.is_dir() {
        shared
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data")
    }
}

fn vectors() -> Vec<Case> {
    let path = data_root().join("hv_test_vectors.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("hv_test_vectors.json parses")
}

#[test]
fn every_shared_vector_matches_to_1e_12_relative() {
    let cases = vectors();
    assert_eq!(cases.len(), 43);
    let mut worst: f64 = 0.0;
    for (i, c) in cases.iter().enumerate() {
        assert_eq!(c.reference.len(), c.m);
        let hv = hypervolume(&c.points, &c.reference).unwrap();
        let rel = (hv - c.hv).abs() / c.hv.abs().max(f64::MIN_POSITIVE);
        assert!(
            rel <= 1e-12,
            "case {i} ({}-D {}): {hv} vs {} (rel {rel:e})",
            c.m,
            c.kind,
            c.hv
        );
        worst = worst.max(rel);
        // The general slicing method must agree too (embed as 4-D with a unit extra depth).
        let lifted: Vec<Vec<f64>> = c.points.iter().map(|p| [p.as_slice(), &[0.0]].concat()).collect();
        let r4 = [c.reference.as_slice(), &[1.0]].concat();
        if c.m == 3 {
            let hv4 = hypervolume(&lifted, &r4).unwrap();
            assert!(
                (hv4 - c.hv).abs() <= 1e-12 * c.hv.abs(),
                "case {i} lifted: {hv4} vs {}",
                c.hv
            );
        }
    }
    eprintln!("worst relative error over the shared vectors: {worst:e}");
}

/// Inclusion-exclusion over all subsets: the volume of an intersection of boxes [p, r] is the box
/// [max p, r].
fn hv_inclusion_exclusion(pts: &[Vec<f64>], r: &[f64]) -> f64 {
    let n = pts.len();
    let mut total = 0.0;
    for mask in 1u32..(1 << n) {
        let mut corner = vec![f64::NEG_INFINITY; r.len()];
        for (i, p) in pts.iter().enumerate() {
            if mask & (1 << i) != 0 {
                for (c, v) in corner.iter_mut().zip(p) {
                    *c = c.max(*v);
                }
            }
        }
        let vol: f64 = corner.iter().zip(r).map(|(c, r)| (r - c).max(0.0)).product();
        total += if mask.count_ones() % 2 == 1 { vol } else { -vol };
    }
    total
}

/// Grid-cell count: split space at every coordinate, add each cell dominated by some point.
fn hv_grid(pts: &[Vec<f64>], r: &[f64]) -> f64 {
    let m = r.len();
    let axes: Vec<Vec<f64>> = (0..m)
        .map(|d| {
            let mut a: Vec<f64> = pts.iter().map(|p| p[d]).filter(|&v| v < r[d]).collect();
            a.push(r[d]);
            a.sort_by(f64::total_cmp);
            a.dedup();
            a
        })
        .collect();
    let mut idx = vec![0usize; m];
    let mut total = 0.0;
    'cells: loop {
        let lower: Vec<f64> = (0..m).map(|d| axes[d][idx[d]]).collect();
        if (0..m).all(|d| idx[d] + 1 < axes[d].len())
            && pts.iter().any(|p| p.iter().zip(&lower).all(|(a, b)| a <= b))
        {
            total += (0..m)
                .map(|d| axes[d][idx[d] + 1] - axes[d][idx[d]])
                .product::<f64>();
        }
        for d in 0..m {
            idx[d] += 1;
            if idx[d] < axes[d].len() {
                continue 'cells;
            }
            idx[d] = 0;
        }
        break;
    }
    total
}

fn random_set(rng: &mut ChaCha8Rng, n: usize, m: usize, discrete: bool) -> Vec<Vec<f64>> {
    (0..n)
        .map(|_| {
            (0..m)
                .map(|_| {
                    if discrete {
                        (rng.random::<f64>() * 4.0).floor() / 4.0
                    } else {
                        rng.random::<f64>()
                    }
                })
                .collect()
        })
        .collect()
}

#[test]
fn four_and_more_objectives_match_inclusion_exclusion() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    for trial in 0..200 {
        let m = 4 + trial % 3;
        let n = 1 + trial % 10;
        // Some sets on a coarse grid (ties, duplicates, points on the reference boundary).
        let pts = random_set(&mut rng, n, m, trial % 4 == 0);
        let r = vec![1.0; m];
        let hv = hypervolume(&pts, &r).unwrap();
        let ie = hv_inclusion_exclusion(&pts, &r);
        assert!(
            (hv - ie).abs() <= 1e-12 * ie.abs().max(1e-300),
            "trial {trial} m={m} n={n}: {hv} vs {ie}"
        );
    }
}

#[test]
fn four_objectives_match_a_grid_count_on_larger_sets() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for trial in 0..10 {
        let n = 12 + trial;
        // Points near the sphere: many mutually non-dominated.
        let pts: Vec<Vec<f64>> = random_set(&mut rng, n, 4, false)
            .into_iter()
            .map(|p| {
                let norm = p.iter().map(|v| v * v).sum::<f64>().sqrt();
                p.iter().map(|v| v / norm).collect()
            })
            .collect();
        let r = vec![1.1; 4];
        let hv = hypervolume(&pts, &r).unwrap();
        let grid = hv_grid(&pts, &r);
        assert!((hv - grid).abs() <= 1e-12 * grid, "trial {trial}: {hv} vs {grid}");
    }
}

#[test]
fn two_and_three_objectives_match_a_grid_count_on_random_sets() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for trial in 0..100 {
        let m = 2 + trial % 2;
        let pts = random_set(&mut rng, 1 + trial % 25, m, trial % 3 == 0);
        let r = vec![0.9; m];
        let hv = hypervolume(&pts, &r).unwrap();
        let grid = hv_grid(&pts, &r);
        assert!(
            (hv - grid).abs() <= 1e-12 * grid.max(1e-300),
            "trial {trial}: {hv} vs {grid}"
        );
        // Only the non-dominated points matter, in any order.
        let nd: Vec<Vec<f64>> = non_dominated(&pts).into_iter().map(|i| pts[i].clone()).collect();
        let mut rev = nd.clone();
        rev.reverse();
        assert!((hypervolume(&rev, &r).unwrap() - hv).abs() <= 1e-12 * hv.max(1e-300));
    }
}

#[test]
fn bad_indicator_input_is_an_error() {
    assert!(hypervolume(&[vec![0.1, 0.2, f64::NAN]], &[1.0, 1.0, 1.0]).is_err());
    assert!(hypervolume(&[vec![0.1, 0.2]], &[1.0, 1.0, 1.0]).is_err());
    assert!(hypervolume(&[vec![0.1, 0.2]], &[1.0, f64::INFINITY]).is_err());
}
