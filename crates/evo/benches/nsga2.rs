//! Criterion benches: one full 25,000-evaluation NSGA-II run on ZDT1 (pop 100, 250 generations),
//! and the exact hypervolume of random 2-D, 3-D and 4-D non-dominated sets.

use criterion::{Criterion, criterion_group, criterion_main};
use flyby_evo::{Nsga2Config, hypervolume, optimize, problems};
use rand::{Rng, SeedableRng};

fn nsga2_run(c: &mut Criterion) {
    let zdt1 = problems::by_name("zdt1").expect("zdt1");
    let mut g = c.benchmark_group("nsga2");
    g.sample_size(20);
    g.bench_function("zdt1_pop100_gen250", |b| {
        b.iter(|| optimize(zdt1.as_ref(), Nsga2Config::default(), 1, 250).expect("run"))
    });
    g.finish();
}

fn random_front(m: usize, n: usize, seed: u64) -> Vec<Vec<f64>> {
    // Points on the positive unit sphere: mutually non-dominated.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let v: Vec<f64> = (0..m).map(|_| rng.random::<f64>() + 1e-3).collect();
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter().map(|x| x / norm).collect()
        })
        .collect()
}

fn hv(c: &mut Criterion) {
    let mut g = c.benchmark_group("hypervolume");
    for (m, n) in [(2, 1000), (3, 1000), (4, 200)] {
        let pts = random_front(m, n, 11);
        let r = vec![1.1; m];
        g.bench_function(format!("{m}d_n{n}"), |b| {
            b.iter(|| hypervolume(&pts, &r).expect("hv"))
        });
    }
    g.finish();
}

criterion_group!(benches, nsga2_run, hv);
criterion_main!(benches);
