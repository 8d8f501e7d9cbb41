//! The GPU trainer against the CPU trainer (on whatever adapter the machine has; CI: Mesa
//! lavapipe). No adapter fails these tests: they never pass by being skipped.

use std::sync::Arc;

use flyby_gpu::{AdapterChoice, AgentSpec, Gpu, GpuTrainer};
use flyby_rl::{SimVecEnv, TrainConfig, Trainer, UpdateMetrics};
use flyby_sim::{EnvConfig, Task, Vehicle};

fn gpu() -> Arc<Gpu> {
    Arc::new(Gpu::new(&AdapterChoice::for_tests()).unwrap_or_else(|e| {
        panic!("the GPU tests need a Vulkan adapter (CI installs mesa-vulkan-drivers): {e}")
    }))
}

/// The hover recipe (configs/train/hover.toml) on a smaller network and batch, so that a
/// software adapter trains it in seconds.
fn small(updates: usize) -> TrainConfig {
    let mut c = flyby_codesign::bundled_config("hover").unwrap();
    c.num_envs = 64;
    c.hidden = 64;
    c.layers = 2;
    c.total_steps = (c.batch_size() * updates) as u64;
    c
}

fn eval(p: &flyby_rl::Policy, v: &Vehicle, task: &Task) -> flyby_rl::EvalReport {
    flyby_codesign::evaluate_policy(p, v, task, &EnvConfig::default(), 64, 99, 0).unwrap()
}

fn mean_return(ms: &[UpdateMetrics]) -> f64 {
    let v: Vec<f64> = ms.iter().filter_map(|m| m.mean_return).collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

#[test]
fn hover_training_improves_on_the_gpu_as_on_the_cpu() {
    let g = gpu();
    let task = Task::from_name("hover").unwrap();
    let v = Vehicle::default_450();
    let cfg = small(50);
    let mut t = GpuTrainer::new(g, &[AgentSpec { vehicle: &v, seed: 3 }], &task, &EnvConfig::default(), cfg.clone())
        .unwrap();
    let p0 = t.policy(0, "quad450", "hover").unwrap();
    let mut gpu_ms = Vec::new();
    while !t.is_done() {
        let u = t.iterate().unwrap();
        gpu_ms.push(u.into_iter().next().unwrap().unwrap().unwrap());
    }
    let p_gpu = t.policy(0, "quad450", "hover").unwrap();
    let env = SimVecEnv::new(&v, &task, &EnvConfig::default(), cfg.num_envs, 3).unwrap();
    let mut c = Trainer::new(env, cfg, 3).unwrap();
    let cpu_ms = c.run(|_| {}).unwrap();
    let p_cpu = flyby_rl::Policy::from_trainer(&c, "quad450", "hover");
    assert_eq!(p0.net.params, flyby_rl::initial_net(c.config(), 16, &[0.5, 0.0, 0.0, 0.0], 3).unwrap().0.params, "both start from the seed's network");
    let (e0, eg, ec) = (eval(&p0, &v, &task), eval(&p_gpu, &v, &task), eval(&p_cpu, &v, &task));
    let (g0, g1) = (mean_return(&gpu_ms[..4]), mean_return(&gpu_ms[gpu_ms.len() - 4..]));
    let (c0, c1) = (mean_return(&cpu_ms[..4]), mean_return(&cpu_ms[cpu_ms.len() - 4..]));
    eprintln!("training return, first 4 -> last 4 updates: gpu {g0:.2} -> {g1:.2}, cpu {c0:.2} -> {c1:.2}");
    eprintln!(
        "held-out (mean action, 64 episodes): initial {:.2} (success {:.2}), gpu {:.2} ({:.2}), cpu {:.2} ({:.2})",
        e0.mean_return, e0.success_rate, eg.mean_return, eg.success_rate, ec.mean_return, ec.success_rate
    );
    for m in gpu_ms.iter().step_by(5) {
        eprintln!("gpu update {}: return {:?} len {:?} kl {:.4} rollout {:.2}s update {:.2}s", m.update, m.mean_return, m.mean_length, m.approx_kl, m.rollout_s, m.update_s);
    }
    assert!(c1 > c0 && ec.mean_return > e0.mean_return, "the CPU run improves");
    assert!(g1 > g0, "the GPU run's training return improves: {g0} -> {g1}");
    // As much as the CPU run gains, within noise: at least half of its held-out improvement.
    let (gain_gpu, gain_cpu) = (eg.mean_return - e0.mean_return, ec.mean_return - e0.mean_return);
    assert!(gain_gpu > 0.5 * gain_cpu, "GPU held-out gain {gain_gpu:.2} vs the CPU's {gain_cpu:.2}");
}
