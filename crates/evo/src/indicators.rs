//! Quality indicators (minimisation): exact hypervolume, IGD, GD and the non-dominated filter.
//!
//! Hypervolume: 2-D by a sort and sweep, 3-D by the sweep of Fonseca, Paquete and Lopez-Ibanez (2006)
//! with the 2-D staircase in a balanced tree (`BTreeMap`), both O(n log n); 4 and more objectives by
//! slicing along the last objective (HSO) down to the 3-D sweep, O(n^(m-2) log n). Points that do not
//! strictly dominate the reference point contribute nothing.

use std::cmp::Ordering;
use std::collections::BTreeMap;

use crate::EvoError;
use crate::sort::{Dominance, dominance};

fn check_points<P: AsRef<[f64]>>(points: &[P], m: usize) -> Result<(), EvoError> {
    for (index, p) in points.iter().enumerate() {
        let p = p.as_ref();
        if p.len() != m {
            return Err(EvoError::BadPoint {
                index,
                problem: format!("has {} coordinates, expected {m}", p.len()),
                rule: "all points and the reference have one dimension",
            });
        }
        if let Some(v) = p.iter().find(|v| !v.is_finite()) {
            return Err(EvoError::BadPoint {
                index,
                problem: format!("has coordinate {v}"),
                rule: "coordinates finite",
            });
        }
    }
    Ok(())
}

/// Exact hypervolume dominated by `points` and bounded by `reference` (minimisation).
pub fn hypervolume<P: AsRef<[f64]>>(points: &[P], reference: &[f64]) -> Result<f64, EvoError> {
    let m = reference.len();
    if m == 0 {
        return Err(EvoError::EmptySet {
            what: "reference point",
        });
    }
    if let Some(v) = reference.iter().find(|v| !v.is_finite()) {
        return Err(EvoError::BadPoint {
            index: 0,
            problem: format!("reference point has coordinate {v}"),
            rule: "coordinates finite",
        });
    }
    check_points(points, m)?;
    let pts: Vec<&[f64]> = points
        .iter()
        .map(AsRef::as_ref)
        .filter(|p| p.iter().zip(reference).all(|(a, r)| a < r))
        .collect();
    Ok(match m {
        1 => pts.iter().map(|p| reference[0] - p[0]).fold(0.0, f64::max),
        2 => hv2d(
            pts.iter().map(|p| [p[0], p[1]]).collect(),
            [reference[0], reference[1]],
        ),
        3 => hv3d(
            pts.iter().map(|p| [p[0], p[1], p[2]]).collect(),
            [reference[0], reference[1], reference[2]],
        ),
        _ => hv_slice(pts.iter().map(|p| p.to_vec()).collect(), reference),
    })
}

/// 2-D sweep; every point strictly inside the reference box.
fn hv2d(mut pts: Vec<[f64; 2]>, r: [f64; 2]) -> f64 {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let mut hv = 0.0;
    let mut y = r[1];
    for p in pts {
        if p[1] < y {
            hv += (r[0] - p[0]) * (y - p[1]);
            y = p[1];
        }
    }
    hv
}

#[derive(Clone, Copy, PartialEq, Debug)]
struct Key(f64);
impl Eq for Key {}
impl PartialOrd for Key {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Key {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// 3-D sweep along z; the (x, y) staircase of the points seen so far lives in a BTreeMap from x to
/// y (x increasing, y strictly decreasing) with its dominated area kept up to date on insertion.
fn hv3d(mut pts: Vec<[f64; 3]>, r: [f64; 3]) -> f64 {
    pts.sort_by(|a, b| a[2].total_cmp(&b[2]));
    let mut stair: BTreeMap<Key, f64> = BTreeMap::new();
    let mut area = 0.0;
    let mut vol = 0.0;
    for (i, p) in pts.iter().enumerate() {
        let (x, y) = (p[0] + 0.0, p[1]);
        // Dominated in (x, y) by a point already in the staircase?
        let covered = stair.range(..=Key(x)).next_back().is_some_and(|(_, &qy)| qy <= y);
        if !covered {
            let mut cur_x = x;
            let mut cur_h = stair.range(..Key(x)).next_back().map_or(r[1], |(_, &qy)| qy);
            let mut gained = 0.0;
            let mut end = r[0];
            let mut removed = Vec::new();
            for (&k, &qy) in stair.range(Key(x)..) {
                if qy < y {
                    end = k.0;
                    break;
                }
                gained += (k.0 - cur_x) * (cur_h - y);
                cur_x = k.0;
                cur_h = qy;
                removed.push(k);
            }
            gained += (end - cur_x) * (cur_h - y);
            for k in removed {
                stair.remove(&k);
            }
            stair.insert(Key(x), y);
            area += gained;
        }
        let z_next = pts.get(i + 1).map_or(r[2], |q| q[2]);
        vol += area * (z_next - p[2]);
    }
    vol
}

/// Slicing along the last objective down to the 3-D sweep (HSO).
fn hv_slice(mut pts: Vec<Vec<f64>>, r: &[f64]) -> f64 {
    let m = r.len();
    if m == 3 {
        return hv3d(
            pts.iter().map(|p| [p[0], p[1], p[2]]).collect(),
            [r[0], r[1], r[2]],
        );
    }
    pts.sort_by(|a, b| a[m - 1].total_cmp(&b[m - 1]));
    let mut slice: Vec<Vec<f64>> = Vec::with_capacity(pts.len());
    let mut vol = 0.0;
    for i in 0..pts.len() {
        let proj = &pts[i][..m - 1];
        // Keep the slice's point set non-dominated (dominated points add nothing).
        let dominated = slice.iter().any(|q| q.iter().zip(proj).all(|(a, b)| a <= b));
        if !dominated {
            slice.retain(|q| !proj.iter().zip(q).all(|(a, b)| a <= b));
            slice.push(proj.to_vec());
        }
        let z_next = pts.get(i + 1).map_or(r[m - 1], |q| q[m - 1]);
        let depth = z_next - pts[i][m - 1];
        if depth > 0.0 {
            vol += hv_slice(slice.clone(), &r[..m - 1]) * depth;
        }
    }
    vol
}

/// Indices of the points not dominated by any other point (minimisation); of several identical
/// points only the first is kept. Ascending. O(n log n + n f) for a front of f points: in
/// lexicographic order a point can be dominated only by an earlier one, so each point is
/// compared with the front kept so far, never with the whole set.
pub fn non_dominated<P: AsRef<[f64]>>(points: &[P]) -> Vec<usize> {
    // -0.0 and 0.0 compare equal here, as they do in `dominance`
    let value_cmp = |x: &f64, y: &f64| x.partial_cmp(y).unwrap_or_else(|| x.total_cmp(y));
    let lex = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| value_cmp(x, y))
            .find(|o| *o != Ordering::Equal)
            .unwrap_or(Ordering::Equal)
    };
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| lex(points[a].as_ref(), points[b].as_ref()).then(a.cmp(&b)));
    let mut front: Vec<usize> = Vec::new();
    for i in order {
        let p = points[i].as_ref();
        let beaten = front.iter().any(|&j| {
            let q = points[j].as_ref();
            q == p || dominance(q, p) == Dominance::Dominates
        });
        if !beaten {
            front.push(i);
        }
    }
    front.sort_unstable();
    front
}

fn min_dist(p: &[f64], set: &[&[f64]]) -> f64 {
    set.iter()
        .map(|q| p.iter().zip(*q).map(|(a, b)| (a - b) * (a - b)).sum::<f64>())
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

fn as_refs<P: AsRef<[f64]>>(points: &[P]) -> Vec<&[f64]> {
    points.iter().map(AsRef::as_ref).collect()
}

/// Inverted generational distance: mean over the reference front of the Euclidean distance to the
/// nearest point of `approximation`.
pub fn igd<P: AsRef<[f64]>, Q: AsRef<[f64]>>(approximation: &[P], front: &[Q]) -> Result<f64, EvoError> {
    distance_mean(front, approximation, "reference front", "approximation set")
}

/// Generational distance: mean over `approximation` of the Euclidean distance to the nearest point
/// of the reference front.
pub fn gd<P: AsRef<[f64]>, Q: AsRef<[f64]>>(approximation: &[P], front: &[Q]) -> Result<f64, EvoError> {
    distance_mean(approximation, front, "approximation set", "reference front")
}

fn distance_mean<P: AsRef<[f64]>, Q: AsRef<[f64]>>(
    from: &[P],
    to: &[Q],
    from_name: &'static str,
    to_name: &'static str,
) -> Result<f64, EvoError> {
    if from.is_empty() {
        return Err(EvoError::EmptySet { what: from_name });
    }
    if to.is_empty() {
        return Err(EvoError::EmptySet { what: to_name });
    }
    let m = from[0].as_ref().len();
    check_points(from, m)?;
    check_points(to, m)?;
    let to = as_refs(to);
    Ok(from.iter().map(|p| min_dist(p.as_ref(), &to)).sum::<f64>() / from.len() as f64)
}

#[cfg(test)]
mod tests {

    /// The definition, point against every other point: the reference `non_dominated` must
    /// agree with.
    fn non_dominated_by_definition(points: &[Vec<f64>]) -> Vec<usize> {
        let n = points.len();
        (0..n)
            .filter(|&i| {
                !(0..n).any(|j| {
                    j != i
                        && (dominance(&points[j], &points[i]) == Dominance::Dominates
                            || (j < i && points[j] == points[i]))
                })
            })
            .collect()
    }

    #[test]
    fn the_front_by_lexicographic_sweep_is_the_front_by_definition() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for case in 0..300 {
            let m = 1 + case % 4;
            let n = rng.random_range(0..60);
            // few distinct values: ties, duplicates and -0.0 next to 0.0
            let points: Vec<Vec<f64>> = (0..n)
                .map(|_| {
                    (0..m)
                        .map(|_| match rng.random_range(0..6) {
                            0 => -0.0,
                            k => f64::from(k) - 2.0,
                        })
                        .collect()
                })
                .collect();
            assert_eq!(
                non_dominated(&points),
                non_dominated_by_definition(&points),
                "{points:?}"
            );
        }
    }
    use super::*;

    #[test]
    fn small_cases_by_hand() {
        let hv = hypervolume(&[[1.0, 2.0], [2.0, 1.0]], &[3.0, 3.0]).unwrap();
        assert_eq!(hv, 3.0);
        let hv = hypervolume(&[[1.0, 1.0, 1.0, 1.0]], &[2.0, 3.0, 2.0, 2.0]).unwrap();
        assert_eq!(hv, 2.0);
        assert_eq!(hypervolume::<[f64; 2]>(&[], &[1.0, 1.0]).unwrap(), 0.0);
        assert!(hypervolume(&[[f64::NAN, 0.0]], &[1.0, 1.0]).is_err());
        assert!(hypervolume(&[vec![0.0]], &[1.0, 1.0]).is_err());
    }

    #[test]
    fn filter_keeps_one_of_duplicates() {
        let pts = [[1.0, 2.0], [1.0, 2.0], [2.0, 1.0], [2.0, 2.0]];
        assert_eq!(non_dominated(&pts), vec![0, 2]);
    }

    #[test]
    fn igd_and_gd_on_a_shifted_front() {
        let front: Vec<[f64; 2]> = (0..=10)
            .map(|i| [i as f64 / 10.0, 1.0 - i as f64 / 10.0])
            .collect();
        let approx: Vec<[f64; 2]> = front.iter().map(|p| [p[0] + 0.03, p[1] + 0.04]).collect();
        // Every approximation point is 0.05 from its own front point; neighbours are farther.
        assert!((gd(&approx, &front).unwrap() - 0.05).abs() < 1e-12);
        assert!((igd(&approx, &front).unwrap() - 0.05).abs() < 1e-12);
        assert!(igd::<[f64; 2], _>(&[], &front).is_err());
    }
}
