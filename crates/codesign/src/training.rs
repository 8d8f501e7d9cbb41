//! One PPO training run with periodic evaluation, the stop rule, curriculum, divergence stop,
//! checkpoints and metrics: the loop that `flyby train`, the local study runner and the worker
//! all call. Progress, checkpoints and cancellation reach the caller through [`TrainHooks`];
//! nothing here prints or writes files.

use std::time::Instant;

use std::sync::Arc;

use flyby_gpu::{AgentSpec, Backend, Gpu, GpuTrainer};
use flyby_rl::{
    EvalReport, Policy, RlError, SimVecEnv, TrainConfig, Trainer, UpdateMetrics, VecEnv, evaluate,
};
use flyby_sim::{EnvConfig, Task, Vehicle};
use rayon::prelude::*;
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
    /// Where the run begins: from scratch, or a trained policy with its own budget.
    pub start: flyby_rl::Start<'a>,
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

/// Whether update `upd` of `spec` is followed by a periodic evaluation.
fn eval_due(spec: &RunSpec<'_>, upd: usize) -> bool {
    spec.eval.as_ref().is_some_and(|pe| upd.is_multiple_of(pe.every))
}

/// Seed of the periodic evaluations' episodes (the same set every time).
const PERIODIC_EVAL_SEED: u64 = 0xE7A1;
/// Seed of the stop rule's confirming episodes: a second set, independent of the first.
const CONFIRM_EVAL_SEED: u64 = 0xC0F1_5EED;

/// The periodic evaluation of `policy` at `level` (seed `seed ^ 0xE7A1`), or the stop rule's
/// confirmation on independent episodes (`confirm`).
fn periodic_eval(
    spec: &RunSpec<'_>,
    policy: &Policy,
    level: usize,
    confirm: bool,
) -> Result<EvalReport, CodesignError> {
    let pe = spec.eval.as_ref().expect("an evaluation is configured");
    let salt = if confirm {
        CONFIRM_EVAL_SEED
    } else {
        PERIODIC_EVAL_SEED
    };
    evaluate_policy(
        policy,
        spec.vehicle,
        spec.task,
        spec.env_cfg,
        pe.episodes,
        spec.seed ^ salt,
        level,
    )
}

/// The bookkeeping of one run between updates: metrics lines, periodic evaluation and the
/// stop rule. One copy of the rule for both backends (the CPU loop in [`train`], the GPU
/// cohort loop in [`train_cohort`]).
struct RunState {
    started: Instant,
    metrics: Vec<UpdateMetrics>,
    lines: Vec<serde_json::Value>,
    eval: Option<EvalReport>,
    stop: Option<StopReason>,
}

impl RunState {
    fn new() -> RunState {
        RunState {
            started: Instant::now(),
            metrics: Vec::new(),
            lines: Vec::new(),
            eval: None,
            stop: None,
        }
    }

    /// Handles update `m`: evaluation when due (`done_eval` when the caller ran it, else on
    /// `snapshot()` at `level` of `levels`), hooks, checkpoints. Sets `stop` when the stop rule
    /// fires.
    fn after_update(
        &mut self,
        spec: &RunSpec<'_>,
        m: UpdateMetrics,
        (level, levels): (usize, usize),
        snapshot: &dyn Fn() -> Result<Policy, CodesignError>,
        done_eval: Option<Result<EvalReport, CodesignError>>,
        hooks: &mut dyn TrainHooks,
    ) -> Result<(), CodesignError> {
        let upd = m.update;
        let mut line = serde_json::to_value(&m).map_err(CodesignError::json)?;
        let mut this_eval = None;
        if let Some(pe) = &spec.eval
            && eval_due(spec, upd)
        {
            let r = match done_eval {
                Some(r) => r?,
                None => periodic_eval(spec, &snapshot()?, level, false)?,
            };
            line["eval_success_rate"] = r.success_rate.into();
            line["eval_mean_return"] = r.mean_return.into();
            line["eval_mean_length"] = r.mean_length.into();
            line["eval_wall_s"] = self.started.elapsed().as_secs_f64().into();
            // Stop only once the curriculum (if any) is at its last level.
            let top = level + 1 >= levels || !spec.cfg.curriculum;
            // The evaluation that fires the rule is a maximum over many looks at one episode
            // set, so it is optimistic: the stop holds only if a second, independent set of
            // episodes agrees (BENCHMARKS.md, "Stop rule").
            if top && r.success_rate >= pe.stop_at {
                let c = periodic_eval(spec, &snapshot()?, level, true)?;
                line["eval_confirm_success_rate"] = c.success_rate.into();
                if c.success_rate >= pe.stop_at {
                    self.stop = Some(StopReason::Target);
                }
            }
            this_eval = Some(r);
            self.eval = Some(r);
        }
        hooks.update(&m, &line, this_eval.as_ref());
        self.lines.push(line);
        self.metrics.push(m);
        if spec.checkpoint_every > 0 && upd.is_multiple_of(spec.checkpoint_every) {
            hooks.checkpoint(&snapshot()?)?;
        }
        Ok(())
    }

    fn diverged(self, source: RlError, last_good: Option<Policy>) -> CodesignError {
        CodesignError::Diverged(Box::new(DivergedRun {
            source,
            last_good,
            metrics: self.metrics,
        }))
    }

    fn outcome(self, policy: Policy) -> RunOutcome {
        RunOutcome {
            policy,
            wall_s: self.started.elapsed().as_secs_f64(),
            metrics: self.metrics,
            lines: self.lines,
            eval: self.eval,
            stop: self.stop.unwrap_or(StopReason::Budget),
        }
    }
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
    let mut st = RunState::new();
    let env = SimVecEnv::new(
        spec.vehicle,
        spec.task,
        spec.env_cfg,
        spec.cfg.num_envs,
        spec.seed,
    )?;
    let mut t = Trainer::starting(env, spec.cfg.clone(), spec.seed, spec.start)?;
    while !t.is_done() {
        if hooks.cancelled() {
            st.stop = Some(StopReason::Cancelled);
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
                return Err(st.diverged(source, last_good));
            }
            Err(e) => return Err(e.into()),
        };
        let levels = t.env().num_levels();
        st.after_update(spec, m, (t.level(), levels), &|| snapshot(&t, spec), None, hooks)?;
        if st.stop == Some(StopReason::Target) {
            break;
        }
    }
    let policy = snapshot(&t, spec)?;
    Ok(st.outcome(policy))
}

/// Trains `spec` on `backend`: the CPU trainer, or a cohort of one on the GPU.
pub fn train_on(
    backend: &Backend,
    spec: &RunSpec<'_>,
    hooks: &mut dyn TrainHooks,
) -> Result<RunOutcome, CodesignError> {
    match backend {
        Backend::Cpu => train(spec, hooks),
        Backend::Gpu(gpu) => train_cohort(gpu, std::slice::from_ref(spec), &mut [hooks])
            .and_then(|mut v| v.pop().expect("one run in, one out")),
    }
}

/// Trains several runs at once as one GPU cohort (one co-design generation, or the seeds
/// of one candidate). The runs must share the task, the environment settings and the training
/// configuration; each has its own vehicle, seed, evaluation, stop rule and hooks, and its
/// outcome is what it would be trained alone on the GPU. An error that concerns the whole
/// cohort (bad settings, the device) is the outer error; a run's own divergence or
/// failure is its entry.
pub fn train_cohort(
    gpu: &Arc<Gpu>,
    specs: &[RunSpec<'_>],
    hooks: &mut [&mut dyn TrainHooks],
) -> Result<Vec<Result<RunOutcome, CodesignError>>, CodesignError> {
    assert_eq!(specs.len(), hooks.len(), "one hooks object per run");
    let Some(first) = specs.first() else {
        return Ok(Vec::new());
    };
    for (i, s) in specs.iter().enumerate() {
        if let Some(e) = &s.eval {
            e.validate("training run")?;
        }
        if s.task.spec != first.task.spec || s.env_cfg != first.env_cfg || s.cfg != first.cfg {
            return Err(CodesignError::invalid(
                "GPU cohort",
                &format!("runs[{i}]"),
                "every run of one cohort must share the task, env settings and training config",
            ));
        }
    }
    let agents: Vec<AgentSpec<'_>> = specs
        .iter()
        .map(|s| AgentSpec {
            vehicle: s.vehicle,
            seed: s.seed,
            start: s.start,
        })
        .collect();
    let mut t = GpuTrainer::new(gpu.clone(), &agents, first.task, first.env_cfg, first.cfg.clone())?;
    let k = specs.len();
    let mut states: Vec<Option<RunState>> = (0..k).map(|_| Some(RunState::new())).collect();
    let mut results: Vec<Option<Result<RunOutcome, CodesignError>>> = (0..k).map(|_| None).collect();
    let snap = |t: &GpuTrainer, a: usize| -> Result<Policy, CodesignError> {
        let s = &specs[a];
        let vehicle = serde_json::to_string(&s.vehicle.spec).map_err(CodesignError::json)?;
        let mut p = t.policy(a, &vehicle, s.task_name)?;
        p.info.env_config = serde_json::to_string(s.env_cfg).map_err(CodesignError::json)?;
        Ok(p)
    };
    loop {
        for a in 0..k {
            if t.is_active(a) && hooks[a].cancelled() {
                t.set_active(a, false);
                if let Some(mut st) = states[a].take() {
                    st.stop = Some(StopReason::Cancelled);
                    results[a] = Some(snap(&t, a).map(|p| st.outcome(p)));
                }
            }
        }
        if t.is_done() {
            break;
        }
        let updates = t.iterate()?;
        // The evaluations due now run in parallel on the CPU (the policies read back first):
        // with many agents they would otherwise take longer than the GPU's updates.
        let due: Vec<(usize, Result<Policy, CodesignError>)> = (0..k)
            .filter(|&a| {
                states[a].is_some() && matches!(&updates[a], Some(Ok(m)) if eval_due(&specs[a], m.update))
            })
            .map(|a| (a, snap(&t, a)))
            .collect();
        let levels_now: Vec<usize> = (0..k).map(|a| t.level(a)).collect();
        let mut evals: Vec<Option<Result<EvalReport, CodesignError>>> = (0..k).map(|_| None).collect();
        let done: Vec<(usize, Result<EvalReport, CodesignError>)> = due
            .into_par_iter()
            .map(|(a, p)| {
                (
                    a,
                    p.and_then(|p| periodic_eval(&specs[a], &p, levels_now[a], false)),
                )
            })
            .collect();
        for (a, r) in done {
            evals[a] = Some(r);
        }
        for (a, u) in updates.into_iter().enumerate() {
            let Some(u) = u else { continue };
            let Some(st) = states[a].as_mut() else { continue };
            match u {
                Ok(m) => {
                    let level = t.level(a);
                    let r = st.after_update(
                        &specs[a],
                        m,
                        (level, t.num_levels()),
                        &|| snap(&t, a),
                        evals[a].take(),
                        &mut *hooks[a],
                    );
                    if let Err(e) = r {
                        t.set_active(a, false);
                        states[a] = None;
                        results[a] = Some(Err(e));
                    } else if st.stop == Some(StopReason::Target) {
                        // The outcome now: the policy as it stopped.
                        t.set_active(a, false);
                        let st = states[a].take().expect("state present");
                        results[a] = Some(snap(&t, a).map(|p| st.outcome(p)));
                    }
                }
                Err(source) => {
                    let last_good = if t.updates_done(a) > 0 {
                        snap(&t, a).ok()
                    } else {
                        None
                    };
                    let st = states[a].take().expect("state present");
                    results[a] = Some(Err(match source {
                        e @ RlError::NonFinite { .. } => st.diverged(e, last_good),
                        e => e.into(),
                    }));
                    t.set_active(a, false);
                }
            }
        }
    }
    for a in 0..k {
        if results[a].is_none()
            && let Some(st) = states[a].take()
        {
            results[a] = Some(snap(&t, a).map(|p| st.outcome(p)));
        }
    }
    Ok(results
        .into_iter()
        .map(|r| r.expect("every run has an outcome"))
        .collect())
}
