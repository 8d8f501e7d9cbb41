//! Pareto dominance, fast non-dominated sorting (Deb et al. 2002) and crowding distance.
//! Everything here is in minimisation form.

use std::cmp::Ordering;

/// Dominance relation of `a` to `b` (minimisation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dominance {
    /// `a` is no worse in every objective and better in one.
    Dominates,
    /// `b` dominates `a`.
    Dominated,
    /// Neither (including equal vectors).
    Neither,
}

/// Dominance of `a` over `b`.
pub fn dominance(a: &[f64], b: &[f64]) -> Dominance {
    let mut a_better = false;
    let mut b_better = false;
    for (x, y) in a.iter().zip(b) {
        if x < y {
            a_better = true;
        } else if y < x {
            b_better = true;
        }
        if a_better && b_better {
            return Dominance::Neither;
        }
    }
    match (a_better, b_better) {
        (true, false) => Dominance::Dominates,
        (false, true) => Dominance::Dominated,
        _ => Dominance::Neither,
    }
}

/// Non-dominated sort of `points` (each a slice of one length): the fronts as index lists (each
/// ascending), best first; ranking may stop once at least `stop_after` points are ranked (use
/// `usize::MAX` for all). The fronts are those of Deb's fast non-dominated sort; the method is the
/// efficient non-dominated sort of Zhang et al. (2015): points in lexicographic order can only be
/// dominated by earlier ones, so each joins the first front none of whose members dominates it
/// (found by binary search over the fronts for two objectives, by a sequential scan otherwise).
pub fn non_dominated_sort(points: &[&[f64]], stop_after: usize) -> Vec<Vec<usize>> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let m = points[0].len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| lex_cmp(points[a], points[b]).then(a.cmp(&b)));
    // Points copied contiguously in lexicographic order; fronts hold positions in `order`.
    let mut sorted = Vec::with_capacity(n * m);
    for &i in &order {
        sorted.extend_from_slice(points[i]);
    }
    let row = |r: usize| &sorted[r * m..(r + 1) * m];
    let mut fronts: Vec<Vec<usize>> = Vec::new();
    for r in 0..n {
        let pp = row(r);
        let k = if m == 2 {
            // Members of a front in lexicographic order have decreasing f2, so front k
            // dominates p iff its last member q has q.f2 <= p.f2 (and q != p); the last
            // members' f2 increase with k.
            let dominated_by = |front: &Vec<usize>| {
                let q = row(*front.last().expect("fronts are non-empty"));
                q[1] <= pp[1] && q != pp
            };
            fronts.partition_point(dominated_by)
        } else {
            // An earlier point q has q[0] <= p[0]; it dominates p iff it is no worse in the
            // remaining objectives and not identical.
            let dominates_p = |q: usize| {
                let qq = row(q);
                qq[1..].iter().zip(&pp[1..]).all(|(a, b)| a <= b) && qq != pp
            };
            fronts
                .iter()
                .position(|front| !front.iter().rev().any(|&q| dominates_p(q)))
                .unwrap_or(fronts.len())
        };
        if k == fronts.len() {
            fronts.push(Vec::new());
        }
        fronts[k].push(r);
    }
    for front in &mut fronts {
        for r in front.iter_mut() {
            *r = order[*r];
        }
    }
    let mut ranked = 0;
    let mut keep = fronts.len();
    for (k, front) in fronts.iter_mut().enumerate() {
        front.sort_unstable();
        ranked += front.len();
        if ranked >= stop_after {
            keep = k + 1;
            break;
        }
    }
    fronts.truncate(keep);
    fronts
}

/// Crowding distance of each point of one front, in pymoo's convention: points that repeat an
/// earlier point's objective vector get 0; on the remaining unique points, the sum over objectives
/// of the normalised gap between the two neighbours, divided by the number of objectives; the
/// extremes of each objective get `+inf`; an objective with zero range contributes nothing; a front
/// of at most two points is all `+inf`.
pub fn crowding_distance(front: &[&[f64]]) -> Vec<f64> {
    let n = front.len();
    if n <= 2 {
        return vec![f64::INFINITY; n];
    }
    let m = front[0].len();
    // Unique points (first occurrence kept), found by sorting.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| lex_cmp(front[a], front[b]).then(a.cmp(&b)));
    let mut unique = vec![true; n];
    for w in order.windows(2) {
        if front[w[0]] == front[w[1]] {
            unique[w[1]] = false;
        }
    }
    let idx: Vec<usize> = (0..n).filter(|&i| unique[i]).collect();
    let k = idx.len();
    let mut cd = vec![0.0; k];
    let mut sorted: Vec<usize> = (0..k).collect();
    // `obj` indexes a column across many rows, not one slice.
    #[allow(clippy::needless_range_loop)]
    for obj in 0..m {
        // Ties in index order, as pymoo's stable mergesort.
        sorted.sort_unstable_by(|&a, &b| front[idx[a]][obj].total_cmp(&front[idx[b]][obj]).then(a.cmp(&b)));
        let lo = front[idx[sorted[0]]][obj];
        let hi = front[idx[sorted[k - 1]]][obj];
        let norm = hi - lo;
        if norm == 0.0 {
            continue;
        }
        for r in 0..k {
            let prev = if r == 0 {
                f64::NEG_INFINITY
            } else {
                front[idx[sorted[r - 1]]][obj]
            };
            let next = if r + 1 == k {
                f64::INFINITY
            } else {
                front[idx[sorted[r + 1]]][obj]
            };
            let cur = front[idx[sorted[r]]][obj];
            cd[sorted[r]] += (cur - prev) / norm + (next - cur) / norm;
        }
    }
    let mut out = vec![0.0; n];
    for (j, &i) in idx.iter().enumerate() {
        out[i] = cd[j] / m as f64;
    }
    out
}

fn lex_cmp(a: &[f64], b: &[f64]) -> Ordering {
    for (x, y) in a.iter().zip(b) {
        match x.total_cmp(y) {
            Ordering::Equal => continue,
            o => return o,
        }
    }
    Ordering::Equal
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sort_matches_a_brute_force_ranking() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for trial in 0..200 {
            // Coarse values: many ties and duplicates. Two, three and four objectives.
            let m = 2 + trial % 3;
            let levels = if trial % 2 == 0 { 5.0 } else { 1000.0 };
            let pts: Vec<Vec<f64>> = (0..40)
                .map(|_| (0..m).map(|_| (rng.random::<f64>() * levels).floor()).collect())
                .collect();
            let refs: Vec<&[f64]> = pts.iter().map(|p| p.as_slice()).collect();
            let fronts = non_dominated_sort(&refs, usize::MAX);
            // Brute force: peel off non-dominated points repeatedly.
            let mut left: Vec<usize> = (0..pts.len()).collect();
            for front in &fronts {
                let mut nd: Vec<usize> = left
                    .iter()
                    .copied()
                    .filter(|&i| {
                        !left
                            .iter()
                            .any(|&j| dominance(&pts[j], &pts[i]) == Dominance::Dominates)
                    })
                    .collect();
                nd.sort_unstable();
                let mut f = front.clone();
                f.sort_unstable();
                assert_eq!(f, nd);
                left.retain(|i| !nd.contains(i));
            }
            assert!(left.is_empty());
        }
    }

    #[test]
    fn crowding_of_a_uniform_line() {
        let pts: Vec<Vec<f64>> = (0..5).map(|i| vec![i as f64, 4.0 - i as f64]).collect();
        let refs: Vec<&[f64]> = pts.iter().map(|p| p.as_slice()).collect();
        let cd = crowding_distance(&refs);
        assert!(cd[0].is_infinite() && cd[4].is_infinite());
        for c in &cd[1..4] {
            // Each objective: gap 2 over range 4 -> 0.5; two objectives averaged -> 0.5.
            assert!((c - 0.5).abs() < 1e-15);
        }
        let dup: Vec<&[f64]> = vec![&pts[0], &pts[1], &pts[1], &pts[2]];
        let cd = crowding_distance(&dup);
        assert_eq!(cd[2], 0.0);
        assert!(cd[1] > 0.0);
    }
}
