//! One table lookup vs one full BEM solve (APC 10x4.7 SF, default settings).
//! Inputs come from a seeded RNG and are prepared outside the timed closure.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use flyby_rotor::{Rotor, RotorTable, TableSpec};
use rand::{Rng, SeedableRng};

fn points(n: usize, rotor: &Rotor) -> Vec<(f64, f64)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    (0..n)
        .map(|_| {
            (
                rng.random_range(-10.0..30.0),
                rng.random_range(0.05..1.0) * rotor.omega_max(),
            )
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let rotor = Rotor::apc_10x4_7();
    let table = RotorTable::build(&rotor, &TableSpec::for_rotor(&rotor)).unwrap();
    let pts = points(1024, &rotor);
    let pts32: Vec<(f32, f32)> = pts.iter().map(|&(v, w)| (v as f32, w as f32)).collect();
    let mut g = c.benchmark_group("rotor");
    let mut i = 0usize;
    g.bench_function("solve", |b| {
        b.iter(|| {
            let (v, w) = pts[i & 1023];
            i += 1;
            black_box(rotor.solve(black_box(v), black_box(w), 1.225).unwrap().thrust_n)
        })
    });
    let mut k = 0usize;
    g.bench_function("lookup", |b| {
        b.iter(|| {
            let (v, w) = pts32[k & 1023];
            k += 1;
            black_box(table.lookup(black_box(v), black_box(w)))
        })
    });
    g.bench_function("table_build_default", |b| {
        b.iter(|| black_box(RotorTable::build(&rotor, &TableSpec::for_rotor(&rotor)).unwrap()))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
