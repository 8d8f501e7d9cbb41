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
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "success_rate": r.success_rate,
                "mean_return": r.mean_return,
                "mean_length": r.mean_length,
                "episodes": r.episodes,
            })
        );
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
    }
    Ok(())
}
