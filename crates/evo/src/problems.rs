//! Standard test problems with analytically sampled true Pareto fronts: ZDT1-4 and 6 (Zitzler,
//! Deb and Thiele 2000), DTLZ1-4 (Deb, Thiele, Laumanns and Zitzler 2002) and the constrained BNH
//! (Binh and Korn 1997) and TNK (Tanaka 1995). All objectives are minimised.

use std::f64::consts::PI;

use crate::indicators::non_dominated;
use crate::nsga2::Spec;
use crate::space::Variable;

/// A benchmark problem: its search space, an evaluation and its true front.
pub trait Problem: Send + Sync {
    /// Lower-case name (`zdt1`, `dtlz2`, `bnh`, ...).
    fn name(&self) -> &'static str;
    /// Variables, objectives (all minimised) and number of constraints.
    fn spec(&self) -> Spec;
    /// Objective values and constraint values (`g <= 0` satisfied) of `x`.
    fn evaluate(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>);
    /// Points of the true Pareto front, sampled analytically (about `n` of them; exactly those
    /// that survive the non-dominated filter where the front is disconnected or clipped).
    fn pareto_front(&self, n: usize) -> Vec<Vec<f64>>;
    /// Reference point for hypervolume figures.
    fn hv_reference(&self) -> Vec<f64> {
        vec![1.1; self.spec().objectives.len()]
    }
}

/// Names accepted by [`by_name`].
pub const PROBLEM_NAMES: [&str; 11] = [
    "zdt1", "zdt2", "zdt3", "zdt4", "zdt6", "dtlz1", "dtlz2", "dtlz3", "dtlz4", "bnh", "tnk",
];

/// A problem in its standard size: ZDT1-3 with 30 variables, ZDT4 and ZDT6 with 10, DTLZ with 3
/// objectives and k = 5 (DTLZ1, 7 variables) or k = 10 (DTLZ2-4, 12 variables).
pub fn by_name(name: &str) -> Option<Box<dyn Problem>> {
    Some(match name.to_ascii_lowercase().as_str() {
        "zdt1" => Box::new(Zdt {
            kind: ZdtKind::Zdt1,
            n_var: 30,
        }),
        "zdt2" => Box::new(Zdt {
            kind: ZdtKind::Zdt2,
            n_var: 30,
        }),
        "zdt3" => Box::new(Zdt {
            kind: ZdtKind::Zdt3,
            n_var: 30,
        }),
        "zdt4" => Box::new(Zdt {
            kind: ZdtKind::Zdt4,
            n_var: 10,
        }),
        "zdt6" => Box::new(Zdt {
            kind: ZdtKind::Zdt6,
            n_var: 10,
        }),
        "dtlz1" => Box::new(Dtlz {
            kind: DtlzKind::Dtlz1,
            n_obj: 3,
            k: 5,
        }),
        "dtlz2" => Box::new(Dtlz {
            kind: DtlzKind::Dtlz2,
            n_obj: 3,
            k: 10,
        }),
        "dtlz3" => Box::new(Dtlz {
            kind: DtlzKind::Dtlz3,
            n_obj: 3,
            k: 10,
        }),
        "dtlz4" => Box::new(Dtlz {
            kind: DtlzKind::Dtlz4,
            n_obj: 3,
            k: 10,
        }),
        "bnh" => Box::new(Bnh),
        "tnk" => Box::new(Tnk),
        _ => return None,
    })
}

/// Which ZDT function.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZdtKind {
    Zdt1,
    Zdt2,
    Zdt3,
    Zdt4,
    Zdt6,
}

/// ZDT problem with `n_var` variables (`n_var >= 2`).
#[derive(Debug, Clone, Copy)]
pub struct Zdt {
    pub kind: ZdtKind,
    pub n_var: usize,
}

impl Zdt {
    fn h(&self, f1: f64, g: f64) -> f64 {
        let r = f1 / g;
        match self.kind {
            ZdtKind::Zdt1 | ZdtKind::Zdt4 => 1.0 - r.sqrt(),
            ZdtKind::Zdt2 | ZdtKind::Zdt6 => 1.0 - r * r,
            ZdtKind::Zdt3 => 1.0 - r.sqrt() - r * (10.0 * PI * f1).sin(),
        }
    }

    fn f1(&self, x1: f64) -> f64 {
        match self.kind {
            ZdtKind::Zdt6 => 1.0 - (-4.0 * x1).exp() * (6.0 * PI * x1).sin().powi(6),
            _ => x1,
        }
    }
}

impl Problem for Zdt {
    fn name(&self) -> &'static str {
        match self.kind {
            ZdtKind::Zdt1 => "zdt1",
            ZdtKind::Zdt2 => "zdt2",
            ZdtKind::Zdt3 => "zdt3",
            ZdtKind::Zdt4 => "zdt4",
            ZdtKind::Zdt6 => "zdt6",
        }
    }

    fn spec(&self) -> Spec {
        let vars = (0..self.n_var)
            .map(|i| {
                if self.kind == ZdtKind::Zdt4 && i > 0 {
                    Variable::continuous(format!("x{}", i + 1), -5.0, 5.0)
                } else {
                    Variable::continuous(format!("x{}", i + 1), 0.0, 1.0)
                }
            })
            .collect();
        Spec::minimize(vars, 2)
    }

    fn evaluate(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let n = x.len() as f64;
        let rest = &x[1..];
        let g = match self.kind {
            ZdtKind::Zdt1 | ZdtKind::Zdt2 | ZdtKind::Zdt3 => 1.0 + 9.0 * rest.iter().sum::<f64>() / (n - 1.0),
            ZdtKind::Zdt4 => {
                1.0 + 10.0 * (n - 1.0)
                    + rest
                        .iter()
                        .map(|v| v * v - 10.0 * (4.0 * PI * v).cos())
                        .sum::<f64>()
            }
            ZdtKind::Zdt6 => 1.0 + 9.0 * (rest.iter().sum::<f64>() / (n - 1.0)).powf(0.25),
        };
        let f1 = self.f1(x[0]);
        (vec![f1, g * self.h(f1, g)], Vec::new())
    }

    fn pareto_front(&self, n: usize) -> Vec<Vec<f64>> {
        let n = n.max(2);
        match self.kind {
            ZdtKind::Zdt3 => {
                // g = 1; f1 = x1 on a fine grid, then the non-dominated filter cuts out the
                // dominated parts of the sine (5 disconnected pieces remain).
                let pts: Vec<Vec<f64>> = (0..20 * n)
                    .map(|i| i as f64 / (20 * n - 1) as f64)
                    .map(|f1| vec![f1, self.h(f1, 1.0)])
                    .collect();
                thin(non_dominated_2d(pts), n)
            }
            ZdtKind::Zdt6 => {
                let lo = zdt6_min_f1();
                (0..n)
                    .map(|i| lo + (1.0 - lo) * i as f64 / (n - 1) as f64)
                    .map(|f1| vec![f1, self.h(f1, 1.0)])
                    .collect()
            }
            _ => (0..n)
                .map(|i| i as f64 / (n - 1) as f64)
                .map(|f1| vec![f1, self.h(f1, 1.0)])
                .collect(),
        }
    }
}

/// Smallest f1 of ZDT6 (about 0.2807753191): golden-section search of
/// 1 - exp(-4x) sin^6(6 pi x) around its first minimum near x = 1/12.
fn zdt6_min_f1() -> f64 {
    let f = |x: f64| 1.0 - (-4.0 * x).exp() * (6.0 * PI * x).sin().powi(6);
    let (mut a, mut b) = (0.0, 1.0 / 6.0);
    let gr = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let c = b - gr * (b - a);
        let d = a + gr * (b - a);
        if f(c) < f(d) {
            b = d;
        } else {
            a = c;
        }
    }
    f(0.5 * (a + b))
}

/// 2-D non-dominated filter by sorting (for dense front samples).
fn non_dominated_2d(mut pts: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let mut out: Vec<Vec<f64>> = Vec::new();
    let mut best = f64::INFINITY;
    for p in pts {
        if p[1] < best {
            best = p[1];
            out.push(p);
        }
    }
    out
}

/// Every k-th point so that about `n` remain.
fn thin(pts: Vec<Vec<f64>>, n: usize) -> Vec<Vec<f64>> {
    let step = pts.len().div_ceil(n).max(1);
    pts.into_iter().step_by(step).collect()
}

/// Which DTLZ function.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DtlzKind {
    Dtlz1,
    Dtlz2,
    Dtlz3,
    Dtlz4,
}

/// DTLZ problem with `n_obj` objectives and `k` distance variables (`n_obj + k - 1` variables).
#[derive(Debug, Clone, Copy)]
pub struct Dtlz {
    pub kind: DtlzKind,
    pub n_obj: usize,
    pub k: usize,
}

impl Problem for Dtlz {
    fn name(&self) -> &'static str {
        match self.kind {
            DtlzKind::Dtlz1 => "dtlz1",
            DtlzKind::Dtlz2 => "dtlz2",
            DtlzKind::Dtlz3 => "dtlz3",
            DtlzKind::Dtlz4 => "dtlz4",
        }
    }

    fn spec(&self) -> Spec {
        let n = self.n_obj + self.k - 1;
        Spec::minimize(
            (0..n)
                .map(|i| Variable::continuous(format!("x{}", i + 1), 0.0, 1.0))
                .collect(),
            self.n_obj,
        )
    }

    fn evaluate(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let m = self.n_obj;
        let (pos, dist) = x.split_at(m - 1);
        let rastrigin = || {
            100.0
                * (dist.len() as f64
                    + dist
                        .iter()
                        .map(|v| (v - 0.5).powi(2) - (20.0 * PI * (v - 0.5)).cos())
                        .sum::<f64>())
        };
        let sphere = || dist.iter().map(|v| (v - 0.5).powi(2)).sum::<f64>();
        let mut f = vec![0.0; m];
        match self.kind {
            DtlzKind::Dtlz1 => {
                let g = rastrigin();
                for (i, fi) in f.iter_mut().enumerate() {
                    let mut v = 0.5 * (1.0 + g);
                    v *= pos[..m - 1 - i].iter().product::<f64>();
                    if i > 0 {
                        v *= 1.0 - pos[m - 1 - i];
                    }
                    *fi = v;
                }
            }
            DtlzKind::Dtlz2 | DtlzKind::Dtlz3 | DtlzKind::Dtlz4 => {
                let g = if self.kind == DtlzKind::Dtlz3 {
                    rastrigin()
                } else {
                    sphere()
                };
                let alpha = if self.kind == DtlzKind::Dtlz4 { 100.0 } else { 1.0 };
                let theta: Vec<f64> = pos.iter().map(|v| v.powf(alpha) * PI / 2.0).collect();
                for (i, fi) in f.iter_mut().enumerate() {
                    let mut v = 1.0 + g;
                    v *= theta[..m - 1 - i].iter().map(|t| t.cos()).product::<f64>();
                    if i > 0 {
                        v *= theta[m - 1 - i].sin();
                    }
                    *fi = v;
                }
            }
        }
        (f, Vec::new())
    }

    fn pareto_front(&self, n: usize) -> Vec<Vec<f64>> {
        let w = das_dennis(self.n_obj, n);
        match self.kind {
            DtlzKind::Dtlz1 => w
                .into_iter()
                .map(|p| p.iter().map(|v| 0.5 * v).collect())
                .collect(),
            _ => w
                .into_iter()
                .map(|p| {
                    let norm = p.iter().map(|v| v * v).sum::<f64>().sqrt();
                    p.iter().map(|v| v / norm).collect()
                })
                .collect(),
        }
    }
}

/// Das-Dennis points on the unit simplex in `m` dimensions, with the smallest number of divisions
/// that gives at least `n` points.
pub fn das_dennis(m: usize, n: usize) -> Vec<Vec<f64>> {
    if m == 0 {
        return Vec::new();
    }
    let count = |h: usize| -> usize {
        // C(h + m - 1, m - 1)
        let mut c = 1usize;
        for i in 0..m - 1 {
            c = c * (h + m - 1 - i) / (i + 1);
        }
        c
    };
    let mut h = 1;
    while count(h) < n {
        h += 1;
    }
    let mut out = Vec::with_capacity(count(h));
    let mut cur = vec![0usize; m];
    fn rec(dim: usize, left: usize, h: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<f64>>) {
        let m = cur.len();
        if dim == m - 1 {
            cur[dim] = left;
            out.push(cur.iter().map(|&c| c as f64 / h as f64).collect());
            return;
        }
        for c in 0..=left {
            cur[dim] = c;
            rec(dim + 1, left - c, h, cur, out);
        }
    }
    rec(0, h, h, &mut cur, &mut out);
    out
}

/// BNH (Binh and Korn): 2 variables, 2 constraints. Pareto set: x1 = x2 in [0, 3], then x2 = 3 with
/// x1 in [3, 5] (neither constraint is active on it).
#[derive(Debug, Clone, Copy)]
pub struct Bnh;

impl Problem for Bnh {
    fn name(&self) -> &'static str {
        "bnh"
    }

    fn spec(&self) -> Spec {
        Spec {
            n_constraints: 2,
            ..Spec::minimize(
                vec![
                    Variable::continuous("x1", 0.0, 5.0),
                    Variable::continuous("x2", 0.0, 3.0),
                ],
                2,
            )
        }
    }

    fn evaluate(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (a, b) = (x[0], x[1]);
        let f = vec![4.0 * a * a + 4.0 * b * b, (a - 5.0).powi(2) + (b - 5.0).powi(2)];
        let g = vec![
            (a - 5.0).powi(2) + b * b - 25.0,
            7.7 - (a - 8.0).powi(2) - (b + 3.0).powi(2),
        ];
        (f, g)
    }

    fn pareto_front(&self, n: usize) -> Vec<Vec<f64>> {
        let n = n.max(2);
        (0..n)
            .map(|i| 5.0 * i as f64 / (n - 1) as f64)
            .map(|t| self.evaluate(&[t, t.min(3.0)]).0)
            .collect()
    }

    fn hv_reference(&self) -> Vec<f64> {
        // The front spans f1 in [0, 136], f2 in [4, 50].
        vec![140.0, 55.0]
    }
}

/// TNK (Tanaka): 2 variables in [0, pi], f = x, 2 constraints. The front is the part of the
/// curve g1 = 0, i.e. x = r(t) (sin t, cos t) with r(t)^2 = 1 + 0.1 cos(16 t), that satisfies g2
/// and is non-dominated: several disconnected pieces.
#[derive(Debug, Clone, Copy)]
pub struct Tnk;

impl Problem for Tnk {
    fn name(&self) -> &'static str {
        "tnk"
    }

    fn spec(&self) -> Spec {
        Spec {
            n_constraints: 2,
            ..Spec::minimize(
                vec![
                    Variable::continuous("x1", 0.0, PI),
                    Variable::continuous("x2", 0.0, PI),
                ],
                2,
            )
        }
    }

    fn evaluate(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (a, b) = (x[0], x[1]);
        let g1 = -a * a - b * b + 1.0 + 0.1 * (16.0 * a.atan2(b)).cos();
        let g2 = (a - 0.5).powi(2) + (b - 0.5).powi(2) - 0.5;
        (vec![a, b], vec![g1, g2])
    }

    fn pareto_front(&self, n: usize) -> Vec<Vec<f64>> {
        let dense = 50 * n.max(2);
        let pts: Vec<Vec<f64>> = (0..dense)
            .map(|i| PI / 2.0 * i as f64 / (dense - 1) as f64)
            .map(|t| {
                let r = (1.0 + 0.1 * (16.0 * t).cos()).sqrt();
                vec![r * t.sin(), r * t.cos()]
            })
            .filter(|p| (p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) <= 0.5)
            .collect();
        thin(non_dominated_2d(pts), n)
    }

    fn hv_reference(&self) -> Vec<f64> {
        vec![1.2, 1.2]
    }
}

/// Non-dominated filter re-exported for front samples of any dimension.
pub fn filter_front(points: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    let keep = non_dominated(&points);
    keep.into_iter().map(|i| points[i].clone()).collect()
}
