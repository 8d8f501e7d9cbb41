//! Criterion bench of one batched step (BEM and ideal). The headline numbers come from
//! `flyby bench sim`; this keeps a per-commit regression view: `cargo bench -p flyby-sim`.

use criterion::{Criterion, criterion_group, criterion_main};
use flyby_sim::{ACT_DIM, BatchEnv, EnvConfig, Model, StepOutput, Task, Vehicle};
use rand::{Rng, SeedableRng};

fn bench(c: &mut Criterion) {
    let vehicle = Vehicle::default_450();
    let task = Task::from_name("figure8").unwrap();
    for model in [Model::Bem, Model::Ideal] {
        for n in [160usize, 4096] {
            let cfg = EnvConfig {
                model,
                ..EnvConfig::default()
            };
            let mut env = BatchEnv::new(&vehicle, &task, &cfg, n, 1).unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let actions: Vec<f32> = (0..n * ACT_DIM).map(|_| rng.random::<f32>()).collect();
            let mut out = StepOutput::default();
            c.bench_function(&format!("step/{model:?}/{n}"), |b| {
                b.iter(|| env.step(&actions, &mut out))
            });
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
