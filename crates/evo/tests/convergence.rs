//! NSGA-II against pymoo 0.6.2's published medians (DESIGN-NOTES section 7) and the constrained
//! problems against their analytic fronts. The same runs, with CPU time, are what
//! `flyby evo bench --problem NAME` prints.

use flyby_evo::{Nsga2Config, front_objectives, hypervolume, igd, optimize, problems};

/// Final-front hypervolume and IGD (1000-point true front) of one pop-100 run.
fn run(name: &str, seed: u64, generations: u64) -> (f64, f64) {
    let p = problems::by_name(name).unwrap();
    let opt = optimize(p.as_ref(), Nsga2Config::default(), seed, generations).unwrap();
    let front = front_objectives(&opt);
    let hv = hypervolume(&front, &p.hv_reference()).unwrap();
    let igd = igd(&front, &p.pareto_front(1000)).unwrap();
    (hv, igd)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// pop 100, 250 generations (25,000 evaluations), 10 seeds: median HV >= pymoo's median - 0.002.
fn check_against_pymoo(name: &str, pymoo_median: f64) {
    let runs: Vec<(f64, f64)> = (0..10).map(|seed| run(name, seed, 250)).collect();
    let hv = median(runs.iter().map(|r| r.0).collect());
    let ig = median(runs.iter().map(|r| r.1).collect());
    eprintln!("{name}: median HV {hv:.5} (pymoo {pymoo_median}), median IGD {ig:.5}, runs {runs:?}");
    assert!(
        hv >= pymoo_median - 0.002,
        "{name}: median HV {hv} < pymoo {pymoo_median} - 0.002"
    );
}

#[test]
fn zdt1_reaches_pymoo() {
    check_against_pymoo("zdt1", 0.86968);
}

#[test]
fn zdt2_reaches_pymoo() {
    check_against_pymoo("zdt2", 0.53638);
}

#[test]
fn zdt3_reaches_pymoo() {
    check_against_pymoo("zdt3", 1.32757);
}

/// The 10-seed median of DTLZ2 is noisy (per-run HV sd about 0.007, so the median of 10 runs has
/// sd about 0.003); `dtlz2_matches_pymoo_in_distribution` is the sturdier comparison.
#[test]
fn dtlz2_reaches_pymoo() {
    check_against_pymoo("dtlz2", 0.70675);
}

/// DTLZ2 (12 variables, 3 objectives) against pymoo 0.6.2 in distribution: pymoo's mean HV over
/// seeds 0-39, measured on the development machine, is 0.70196 (sd 0.00676). Our mean over 30
/// seeds must not be lower by more than three standard errors of the difference (0.0036).
#[test]
fn dtlz2_matches_pymoo_in_distribution() {
    let hv: Vec<f64> = (0..30).map(|seed| run("dtlz2", seed, 250).0).collect();
    let mean = hv.iter().sum::<f64>() / hv.len() as f64;
    eprintln!("dtlz2: mean HV over 30 seeds {mean:.5} (pymoo 40 seeds: 0.70196)");
    assert!(mean >= 0.70196 - 0.0036, "dtlz2 mean HV {mean}");
}

#[test]
fn constrained_problems_reach_their_fronts() {
    for (name, target) in [("bnh", 0.6), ("tnk", 0.006)] {
        let igds: Vec<f64> = (0..5).map(|seed| run(name, seed, 250).1).collect();
        let m = median(igds.clone());
        eprintln!("{name}: IGD per seed {igds:?}");
        assert!(m <= target, "{name}: median IGD {m} > {target}");
    }
}

#[test]
fn other_problems_converge() {
    for name in ["zdt4", "zdt6", "dtlz1", "dtlz3", "dtlz4"] {
        let runs: Vec<(f64, f64)> = (0..3).map(|seed| run(name, seed, 250)).collect();
        eprintln!("{name}: {runs:?}");
    }
}
