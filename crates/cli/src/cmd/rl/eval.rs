//! `flyby eval`: a policy's success rate and return on a task.

use anyhow::Context;
use flyby_codesign::{self as codesign};
use flyby_rl::Policy;
use flyby_sim::Task;

use super::{EvalArgs, env_config_from, vehicle_from};

pub fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let policy = Policy::load(&args.policy)?;
    let task = Task::from_name(&args.task).with_context(|| format!("task `{}`", args.task))?;
    let vehicle = vehicle_from(&args.env, Some(&policy.info.vehicle))?;
    let env_cfg = env_config_from(&args.env, Some(&policy.info.env_config))?;
    policy.check_dims(flyby_sim::OBS_DIM, flyby_sim::ACT_DIM, &args.policy)?;
    let level = policy.eval_level(
        args.level.map(|l| (l, "--level")),
        task.num_levels(),
        &args.task,
        &args.policy,
    )?;
    let r = codesign::evaluate_policy(
        &policy,
        &vehicle,
        &task,
        &env_cfg,
        args.episodes,
        args.seed,
        level,
    )?;
    // every objective the evaluation episodes give, by its study name, with its standard
    // error; null where this task or vehicle cannot produce it
    let dt = env_cfg.dt;
    let limit_s = f64::from(env_cfg.episode_steps.unwrap_or(task.spec.episode_steps)) * dt;
    let metrics: Vec<(&str, Option<(f64, f64)>)> = codesign::ObjectiveKind::ALL
        .into_iter()
        .filter(|k| k.needs_training())
        .filter(|k| !(task.spec.kind == flyby_sim::TaskKind::Hover && k.needs_lap()))
        .map(|k| (k.name(), k.from_eval(&r, dt, limit_s)))
        .collect();
    if args.json {
        let mut j = serde_json::json!({
            "success_rate": r.success_rate,
            "mean_return": r.mean_return,
            "mean_length": r.mean_length,
            "episodes": r.episodes,
        });
        let o = j.as_object_mut().expect("an object");
        for kind in codesign::ObjectiveKind::ALL
            .into_iter()
            .filter(|k| k.needs_training())
        {
            let v = metrics
                .iter()
                .find(|(n, _)| *n == kind.name())
                .and_then(|(_, v)| *v);
            o.insert(kind.name().into(), v.map(|v| v.0).into());
            o.insert(format!("{}_stderr", kind.name()), v.map(|v| v.1).into());
        }
        println!("{j}");
    } else {
        println!(
            "{} on {} (level {level}): success rate {:.3}, mean return {:.2}, mean length {:.1} steps over {} episodes",
            args.policy.display(),
            args.task,
            r.success_rate,
            r.mean_return,
            r.mean_length,
            r.episodes
        );
        for (name, v) in &metrics {
            if let Some((mean, se)) = v {
                println!("  {name:<22} {mean:>12.4} +- {se:.4}");
            }
        }
    }
    Ok(())
}
