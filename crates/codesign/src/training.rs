//! One PPO training run with periodic evaluation, the stop rule, curriculum, divergence stop,
//! checkpoints and metrics: the loop that `flyby train`, the local study runner and the worker
//! all call. Progress, checkpoints and cancellation reach the caller through [`TrainHooks`];
//! nothing here prints or writes files.

use std::time::Instant;

use flyby_rl::{
    EvalReport, Policy, RlError, SimVecEnv, TrainConfig, Trainer, UpdateMetrics, VecEnv, evaluate,
};
use flyby_sim::{EnvConfig, Task, Vehicle};
use serde::{Deserialize, Serialize};

use crate::error::{CodesignError, DivergedRun};

/// Periodic evaluation with the mean action at the current curriculum level, and the stop rule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PeriodicEval {
    /// Evaluate every this many updates (>= 1).
    pub every: usize,
    /// Episodes of each evaluation (>= 1).
    pub episodes: usize,
    /// Stop once an evaluation's success rate reaches this (in (0, 1]; with a curriculum only at
    /// its last level).
    pub stop_at: f64,
}

impl PeriodicEval {
    /// Checks the settings; `origin` names them in errors.
    pub fn validate(&self, origin: &str) -> Result<(), CodesignError> {
        let bad = |field: &str, rule: String| CodesignError::invalid(origin, field, rule);
        if self.every == 0 {
            return Err(bad("eval_every", "must be at least 1".into()));
        }
        if self.episodes == 0 || self.episodes > crate::MAX_EVAL_EPISODES {
            return Err(bad(
                "eval_episodes",
                format!(
                    "must lie in 1..={} (got {})",
                    crate::MAX_EVAL_EPISODES,
                    self.episodes
                ),
            ));
        }
        if !(self.stop_at.is_finite() && self.stop_at > 0.0 && self.stop_at <= 1.0) {
            return Err(bad(
                "stop_at",
                format!("must be a success rate in (0, 1] (got {})", self.stop_at),
            ));
        }
        Ok(())
    }
}

/// Everything one training run needs.
#[derive(Clone, Debug)]
pub struct RunSpec<'a> {
    /// Task name as the policy file records it.
    pub task_name: &'a str,
    pub task: &'a Task,
    pub vehicle: &'a Vehicle,
    pub env_cfg: &'a EnvConfig,
    pub cfg: TrainConfig,
    pub seed: u64,
    /// Hand a checkpoint to [`TrainHooks::checkpoint`] every this many updates (0: never).
    pub checkpoint_every: usize,
    pub eval: Option<PeriodicEval>,
}

/// Why a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The whole sample budget was used.
    Budget,
    /// A periodic evaluation reached `stop_at`.
    Target,
    /// [`TrainHooks::cancelled`] said so.
    Cancelled,
}

/// What a finished run gives back.
#[derive(Clone, Debug)]
pub struct RunOutcome {
    /// The policy at the end of the run.
    pub policy: Policy,
    pub metrics: Vec<UpdateMetrics>,
    /// One JSON object per update (the metrics plus `eval_*` keys where an evaluation ran).
    pub lines: Vec<serde_json::Value>,
    pub wall_s: f64,
    /// The last periodic evaluation.
    pub eval: Option<EvalReport>,
    pub stop: StopReason,
}

/// Callbacks of a training run. Every method has a default that does nothing.
pub trait TrainHooks {
    /// After every update; `line` is the metrics line (with `eval_*` keys when an evaluation ran).
    fn update(&mut self, _m: &UpdateMetrics, _line: &serde_json::Value, _eval: Option<&EvalReport>) {}
    /// A periodic checkpoint (see [`RunSpec::checkpoint_every`]).
    fn checkpoint(&mut self, _policy: &Policy) -> Result<(), CodesignError> {
        Ok(())
    }
    /// Polled before every update: `true` ends the run with [`StopReason::Cancelled`].
    fn cancelled(&mut self) -> bool {
        false
    }
}

/// Hooks that do nothing.
pub struct NoHooks;
impl TrainHooks for NoHooks {}

fn snapshot(t: &Trainer<SimVecEnv>, spec: &RunSpec<'_>) -> Result<Policy, CodesignError> {
    let vehicle = serde_json::to_string(&spec.vehicle.spec).map_err(CodesignError::json)?;
    let mut p = Policy::from_trainer(t, &vehicle, spec.task_name);
    p.info.env_config = serde_json::to_string(spec.env_cfg).map_err(CodesignError::json)?;
    Ok(p)
}

/// Evaluates `policy` with the mean action on `episodes` fresh episodes (one per env) at `level`.
pub fn evaluate_policy(
    policy: &Policy,
    vehicle: &Vehicle,
    task: &Task,
    env_cfg: &EnvConfig,
    episodes: usize,
    seed: u64,
    level: usize,
) -> Result<EvalReport, CodesignError> {
    let mut env = SimVecEnv::new(vehicle, task, env_cfg, episodes, seed)?;
    if level >= env.num_levels() {
        return Err(CodesignError::Level {
            level,
            levels: env.num_levels(),
        });
    }
    if level > 0 {
        env.set_level(level);
        env.inner_mut().reset_all();
    }
    let max = env.inner().episode_steps() as usize + 10;
    Ok(evaluate(policy, &mut env, max)?)
}

/// Trains one policy. Periodic evaluations use the seed `seed ^ 0xE7A1` (independent of the
/// training stream); the run is a pure function of the spec.
///
/// Divergence (a non-finite reward, observation, loss or parameter) ends the run with
/// [`CodesignError::Diverged`], which carries the policy of the last good update (when one
/// exists) so the caller can keep it.
pub fn train(spec: &RunSpec<'_>, hooks: &mut dyn TrainHooks) -> Result<RunOutcome, CodesignError> {
    if let Some(e) = &spec.eval {
        e.validate("training run")?;
    }
    let started = Instant::now();
    let env = SimVecEnv::new(
        spec.vehicle,
        spec.task,
        spec.env_cfg,
        spec.cfg.num_envs,
        spec.seed,
    )?;
    let mut t = Trainer::new(env, spec.cfg.clone(), spec.seed)?;
    let mut metrics = Vec::new();
    let mut lines = Vec::new();
    let mut eval = None;
    let mut stop = StopReason::Budget;
    while !t.is_done() {
        if hooks.cancelled() {
            stop = StopReason::Cancelled;
            break;
        }
        let m = match t.iterate() {
            Ok(m) => m,
            Err(source @ RlError::NonFinite { .. }) => {
                // The trainer restored the last good parameters.
                let last_good = if t.updates_done() > 0 {
                    Some(snapshot(&t, spec)?)
                } else {
                    None
                };
                return Err(CodesignError::Diverged(Box::new(DivergedRun {
                    source,
                    last_good,
                    metrics,
                })));
            }
            Err(e) => return Err(e.into()),
        };
        let upd = m.update;
        let mut line = serde_json::to_value(&m).map_err(CodesignError::json)?;
        let mut this_eval = None;
        if let Some(pe) = &spec.eval
            && upd % pe.every == 0
        {
            let p = snapshot(&t, spec)?;
            let r = evaluate_policy(
                &p,
                spec.vehicle,
                spec.task,
                spec.env_cfg,
                pe.episodes,
                spec.seed ^ 0xE7A1,
                t.level(),
            )?;
            line["eval_success_rate"] = r.success_rate.into();
            line["eval_mean_return"] = r.mean_return.into();
            line["eval_mean_length"] = r.mean_length.into();
            line["eval_wall_s"] = started.elapsed().as_secs_f64().into();
            // Stop only once the curriculum (if any) is at its last level.
            let top = t.level() + 1 >= t.env().num_levels() || !t.config().curriculum;
            if top && r.success_rate >= pe.stop_at {
                stop = StopReason::Target;
            }
            this_eval = Some(r);
            eval = Some(r);
        }
        hooks.update(&m, &line, this_eval.as_ref());
        lines.push(line);
        metrics.push(m);
        if spec.checkpoint_every > 0 && upd % spec.checkpoint_every == 0 {
            hooks.checkpoint(&snapshot(&t, spec)?)?;
        }
        if stop == StopReason::Target {
            break;
        }
    }
    Ok(RunOutcome {
        policy: snapshot(&t, spec)?,
        metrics,
        lines,
        wall_s: started.elapsed().as_secs_f64(),
        eval,
        stop,
    })
}
