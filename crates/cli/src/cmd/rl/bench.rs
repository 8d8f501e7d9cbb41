//! `flyby bench train`: the arguments in, flyby-rl's measuring loop (one CPU trainer) or
//! flyby-gpu's cohort bench, the numbers out.

use anyhow::{Context, bail};
use flyby_rl::{PointMass, SimVecEnv, TrainConfig, VecEnv};
use flyby_sim::{EnvConfig, Task, Vehicle};

use super::BenchTrainArgs;

pub fn bench(args: BenchTrainArgs) -> anyhow::Result<()> {
    if args.updates == 0 {
        bail!("--updates must be at least 1");
    }
    let cfg = flyby_rl::train_bench_config(args.envs, args.rollout_steps, args.updates);
    cfg.validate("bench flags")?;
    let backend = args.backend.open()?;
    if backend.gpu().is_some() || args.agents > 1 {
        return bench_cohort(&args, &cfg, &backend);
    }
    let env: Box<dyn VecEnv> = if args.env == "point-mass" {
        Box::new(PointMass::new(args.envs, 1))
    } else {
        let task = Task::from_name(&args.env).with_context(|| format!("task `{}`", args.env))?;
        Box::new(SimVecEnv::new(
            &Vehicle::default_450(),
            &task,
            &EnvConfig::default(),
            args.envs,
            1,
        )?)
    };
    let r = flyby_rl::bench_train(env, &cfg, args.updates)?;
    let arch = r.arch;
    let (sps, flop, gflops, sgemm, threads) = (
        r.samples_per_s,
        r.flop_per_sample,
        r.gflop_per_s,
        r.sgemm_gflop_per_s,
        r.threads,
    );
    let (rollout_s, update_s, wall) = (r.rollout_s, r.update_s, r.wall_s);
    let j = serde_json::json!({
        "backend": "cpu",
        "agents": 1,
        "env": args.env,
        "envs": args.envs,
        "rollout_steps": args.rollout_steps,
        "epochs": cfg.epochs,
        "minibatches": cfg.minibatches,
        "network": format!("{} x {} tanh", arch.layers, arch.hidden),
        "threads": threads,
        "samples_per_s": sps,
        "flop_per_sample": flop,
        "gflop_per_s": gflops,
        "sgemm_gflop_per_s": sgemm,
        "fraction_of_sgemm": gflops / sgemm,
        "rollout_s": rollout_s,
        "update_s": update_s,
        "wall_s": wall,
    });
    if args.json {
        println!("{j}");
    } else {
        println!(
            "PPO training on `{}`: {:.0} samples/s ({} envs x {} steps, {} epochs x {} minibatches, {} threads)\n  \
             {:.2} MFLOP/sample -> {:.1} GFLOP/s = {:.0}% of the measured sgemm rate ({:.1} GFLOP/s at {}x{}x{})\n  \
             time: rollout {:.2} s, update {:.2} s",
            args.env,
            sps,
            args.envs,
            args.rollout_steps,
            cfg.epochs,
            cfg.minibatches,
            threads,
            flop / 1e6,
            gflops,
            100.0 * gflops / sgemm,
            sgemm,
            r.sgemm_rows,
            arch.hidden,
            arch.hidden,
            rollout_s,
            update_s
        );
    }
    Ok(())
}

/// `flyby bench train` with a GPU backend or several agents: the cohort trainer (GPU) or
/// trainers over the thread pool (CPU), samples of all agents per second.
fn bench_cohort(
    args: &BenchTrainArgs,
    cfg: &TrainConfig,
    backend: &flyby_gpu::Backend,
) -> anyhow::Result<()> {
    if args.env == "point-mass" {
        bail!("--env point-mass runs on the CPU with one agent only (the GPU backend trains the simulator)");
    }
    let task = Task::from_name(&args.env).with_context(|| format!("task `{}`", args.env))?;
    let r = match backend.gpu() {
        Some(g) => flyby_gpu::bench::train_gpu(g, &task, cfg, args.agents, args.updates)?,
        None => flyby_gpu::bench::train_cpu(&task, cfg, args.agents, args.updates)?,
    };
    let mut j = serde_json::to_value(&r)?;
    j["env"] = args.env.clone().into();
    j["adapter"] = backend.gpu().map(|g| g.info().to_string()).into();
    if args.json {
        println!("{j}");
    } else {
        println!(
            "PPO training on `{}` ({backend}): {:.0} samples/s ({} agent(s) x {} envs x {} steps, {} timed updates)\n  \
             time: rollout {:.2} s, update {:.2} s, wall {:.2} s",
            args.env,
            r.samples_per_s,
            r.agents,
            r.envs_per_agent,
            r.rollout_steps,
            r.updates,
            r.rollout_s,
            r.update_s,
            r.wall_s
        );
    }
    Ok(())
}
