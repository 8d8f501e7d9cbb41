use flyby_rl::*;
fn main() {
    let which = std::env::args().nth(1).unwrap_or("hover".into());
    let cfg = TrainConfig {
        total_steps: 160 * 128 * 6,
        ..TrainConfig::default()
    };
    let env: Box<dyn VecEnv> = if which == "pm" {
        Box::new(PointMass::new(160, 1))
    } else {
        let v = flyby_sim::Vehicle::default_450();
        let t = flyby_sim::Task::from_name(&which).unwrap();
        Box::new(SimVecEnv::new(&v, &t, &flyby_sim::EnvConfig::default(), 160, 1).unwrap())
    };
    let mut tr = Trainer::new(env, cfg, 1).unwrap();
    let arch = tr.net().arch;
    let m = tr.iterate().unwrap();
    println!("warm {:.3} {:.3}", m.rollout_s, m.update_s);
    let (mut r, mut u) = (0.0, 0.0);
    for _ in 0..5 {
        let m = tr.iterate().unwrap();
        r += m.rollout_s;
        u += m.update_s;
    }
    let samples = 5.0 * 160.0 * 128.0;
    println!(
        "rollout {:.3}s update {:.3}s -> {:.0} samples/s; GFLOP/s {:.1}",
        r,
        u,
        samples / (r + u),
        samples * bench::flops_per_sample(&arch, 4) / (r + u) / 1e9
    );
    println!(
        "sgemm 1x: {:.1} GFLOP/s, 2x: {:.1}",
        bench::sgemm_gflops(512, 160, 1, 0.5),
        bench::sgemm_gflops(512, 160, 2, 0.5)
    );
}
