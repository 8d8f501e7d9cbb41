//! One candidate's life after its genome has been mapped: build the vehicle (rotor tables
//! through a cache the caller owns), train a policy per training seed, score each on held-out
//! evaluation episodes at the task's hardest level, and average the training objectives.
//!
//! A [`CandidateSpec`] is self-contained and serialisable: it is the job a worker receives.

use std::collections::BTreeMap;
use std::time::Instant;

use flyby_rl::{EvalReport, Policy, TrainConfig, UpdateMetrics};
use flyby_sim::{EnvConfig, TableCache, Task, Vehicle, VehicleSpec};
use serde::{Deserialize, Serialize};

use crate::error::CodesignError;
use crate::objective::ObjectiveKind;
use flyby_gpu::Backend;

use crate::training::{PeriodicEval, RunOutcome, RunSpec, StopReason, TrainHooks, train};

/// Everything needed to train and score one candidate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateSpec {
    pub vehicle: VehicleSpec,
    /// A built-in task name.
    pub task: String,
    pub env: EnvConfig,
    pub train: TrainConfig,
    /// One training run per seed.
    pub seeds: Vec<u64>,
    pub periodic_eval: PeriodicEval,
    /// Held-out evaluation episodes per trained policy, and their seed.
    pub eval_episodes: usize,
    pub eval_seed: u64,
    /// The training-based objectives to report.
    pub objectives: Vec<ObjectiveKind>,
    /// The relative whose trained policy every training seed starts from, with its own
    /// budget; `None`: from scratch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inherit: Option<Inherit>,
    /// The job's rung in its generation's race (`[training] racing`); `None`: the whole
    /// budget in one job.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rung: Option<crate::Rung>,
}

/// A candidate's warm start: the trained policy of a relative (chosen when its generation was
/// bred: `flyby_codesign::relative`), named by the store's candidate id and the policy
/// file's SHA-256, and the sample budget each training seed gets from it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inherit {
    /// The store's id of the candidate whose policy this one starts from.
    pub candidate: i64,
    /// SHA-256 (lowercase hex) of that policy file.
    pub policy_sha256: String,
    /// Sample budget per training seed (the study's `inherit_steps`), in
    /// `1..=train.total_steps`.
    pub steps: u64,
}

/// What one training seed gave.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedOutcome {
    pub seed: u64,
    pub steps: u64,
    pub updates: usize,
    pub wall_s: f64,
    pub stop: StopReason,
    /// Curriculum level reached in training.
    pub level: usize,
    /// The held-out evaluation at the task's hardest level.
    pub eval: EvalReport,
}

/// A trained and scored candidate.
#[derive(Clone, Debug)]
pub struct CandidateResult {
    /// The training-based objectives asked for, averaged over the seeds.
    pub objectives: BTreeMap<String, f64>,
    /// Standard error of each of those over the evaluation episodes (`sqrt(sum se_i^2) / k`
    /// over the k seeds: the episode noise of the averaged value; the spread between seeds
    /// is `flyby study noise`'s).
    pub objective_stderr: BTreeMap<String, f64>,
    pub seeds: Vec<SeedOutcome>,
    /// The policy of the seed with the highest held-out mean return.
    pub policy: Policy,
    pub policy_seed: u64,
    /// Training curve: one JSON object per update of every seed (key `seed` added).
    pub metrics: Vec<String>,
    pub wall_s: f64,
}

/// Progress of a candidate's training, for a progress bar or a worker's heartbeat.
pub trait CandidateHooks {
    /// After every update of seed number `seed_index`.
    fn update(&mut self, _seed_index: usize, _m: &UpdateMetrics) {}
    /// Polled before every update: `true` abandons the candidate ([`CodesignError::Cancelled`]).
    fn cancelled(&mut self) -> bool {
        false
    }
}

struct SeedHooks<'a> {
    index: usize,
    inner: &'a mut dyn CandidateHooks,
}

impl TrainHooks for SeedHooks<'_> {
    fn update(&mut self, m: &UpdateMetrics, _line: &serde_json::Value, _eval: Option<&EvalReport>) {
        self.inner.update(self.index, m);
    }
    fn cancelled(&mut self) -> bool {
        self.inner.cancelled()
    }
}

impl CandidateSpec {
    /// Builds the candidate's vehicle, taking rotor tables from `tables` (and adding the ones
    /// it had to build).
    pub fn vehicle(&self, tables: &TableCache) -> Result<Vehicle, CodesignError> {
        Ok(Vehicle::from_spec_with(
            self.vehicle.clone(),
            "candidate",
            tables,
        )?)
    }

    /// The task.
    pub fn task(&self) -> Result<Task, CodesignError> {
        Ok(Task::from_name(&self.task)?)
    }

    /// Sample budget of each training seed: a raced job's rung, else the inherit budget of a
    /// warm start, else the training config's `total_steps` (a run uses it in whole updates).
    pub fn steps_per_seed(&self) -> u64 {
        match (&self.rung, &self.inherit) {
            (Some(r), _) => r.steps,
            (None, Some(i)) => i.steps,
            (None, None) => self.train.total_steps,
        }
    }

    /// Share of the candidate's budget its result is measured at: a raced job's rung
    /// fidelity, else 1.
    pub fn fidelity(&self) -> f64 {
        self.rung.as_ref().map_or(1.0, |r| r.fidelity)
    }

    /// The evaluation episodes' time limit, s (the task's episode length unless the job's
    /// environment sets one).
    pub fn time_limit_s(&self, task: &Task) -> f64 {
        f64::from(self.env.episode_steps.unwrap_or(task.spec.episode_steps)) * self.env.dt
    }

    /// The policy this job starts from, read from `bytes` (the file `inherit` names): its
    /// SHA-256 must be `inherit.policy_sha256`, and it must load as a policy of this job's
    /// network for the simulator. `Ok(None)` for a job trained from scratch.
    pub fn starting_policy(&self, bytes: Option<&[u8]>) -> Result<Option<Policy>, CodesignError> {
        let Some(inherit) = &self.inherit else {
            return Ok(None);
        };
        let bytes = bytes.ok_or_else(|| {
            CodesignError::invalid(
                "candidate",
                "inherit",
                format!(
                    "starts from candidate {}'s policy, which was not given",
                    inherit.candidate
                ),
            )
        })?;
        let digest = flyby_rl::file_sha256(bytes);
        if digest != inherit.policy_sha256 {
            return Err(CodesignError::invalid(
                "candidate",
                "inherit.policy_sha256",
                format!(
                    "the policy of candidate {} hashes to {digest}, not {}",
                    inherit.candidate, inherit.policy_sha256
                ),
            ));
        }
        let label = format!("policy of candidate {}", inherit.candidate);
        let p = Policy::from_bytes(bytes, std::path::Path::new(&label))?;
        p.check_dims(
            flyby_sim::OBS_DIM,
            flyby_sim::ACT_DIM,
            std::path::Path::new(&label),
        )?;
        Ok(Some(p))
    }

    /// Whether `value` can be this job's training objective `kind`
    /// ([`ObjectiveKind::check_value`] with this job's time limit): the one check of a
    /// reported objective, wherever it was trained.
    pub fn check_objective(&self, kind: ObjectiveKind, value: f64) -> Result<(), String> {
        let task = self.task().map_err(|e| e.to_string())?;
        kind.check_value(value, self.time_limit_s(&task))
    }
}

/// The scored seeds of one candidate so far.
struct Scores {
    seeds: Vec<SeedOutcome>,
    metrics: Vec<String>,
    best: Option<(f64, u64, Policy)>,
}

impl Scores {
    fn new() -> Scores {
        Scores {
            seeds: Vec::new(),
            metrics: Vec::new(),
            best: None,
        }
    }

    /// Scores one seed's trained policy on the held-out episodes at the hardest level.
    fn add(
        &mut self,
        spec: &CandidateSpec,
        vehicle: &Vehicle,
        task: &Task,
        seed: u64,
        out: RunOutcome,
    ) -> Result<(), CodesignError> {
        if out.stop == StopReason::Cancelled {
            return Err(CodesignError::Cancelled);
        }
        let eval = crate::training::evaluate_policy(
            &out.policy,
            vehicle,
            task,
            &spec.env,
            spec.eval_episodes,
            spec.eval_seed,
            task.num_levels() - 1,
        )?;
        for mut line in out.lines {
            line["seed"] = seed.into();
            self.metrics.push(line.to_string());
        }
        let last = out.metrics.last();
        self.seeds.push(SeedOutcome {
            seed,
            steps: last.map_or(0, |m| m.steps),
            updates: out.metrics.len(),
            wall_s: out.wall_s,
            stop: out.stop,
            level: out.policy.info.level,
            eval,
        });
        if self.best.as_ref().is_none_or(|(r, _, _)| eval.mean_return > *r) {
            self.best = Some((eval.mean_return, seed, out.policy));
        }
        Ok(())
    }

    /// The objectives, averaged over the seeds.
    fn finish(
        self,
        spec: &CandidateSpec,
        task: &Task,
        started: Instant,
    ) -> Result<CandidateResult, CodesignError> {
        let seeds = self.seeds;
        let dt = spec.env.dt;
        let time_limit_s = spec.time_limit_s(task);
        let n = seeds.len() as f64;
        let mut objectives = BTreeMap::new();
        let mut objective_stderr = BTreeMap::new();
        for kind in &spec.objectives {
            let (mut sum, mut var) = (0.0, 0.0);
            for s in &seeds {
                let (v, se) = kind.from_eval(&s.eval, dt, time_limit_s).ok_or_else(|| {
                    CodesignError::invalid(
                        "candidate",
                        "objectives",
                        format!(
                            "{} does not come from this candidate's evaluation episodes",
                            kind.name()
                        ),
                    )
                })?;
                sum += v;
                var += se * se;
            }
            objectives.insert(kind.name().to_string(), sum / n);
            objective_stderr.insert(kind.name().to_string(), var.sqrt() / n);
        }
        let (_, policy_seed, policy) = self.best.expect("at least one seed");
        Ok(CandidateResult {
            objectives,
            objective_stderr,
            seeds,
            policy,
            policy_seed,
            metrics: self.metrics,
            wall_s: started.elapsed().as_secs_f64(),
        })
    }
}

fn run_spec<'a>(
    spec: &'a CandidateSpec,
    start: Option<&'a Policy>,
    task: &'a Task,
    vehicle: &'a Vehicle,
    seed: u64,
) -> RunSpec<'a> {
    RunSpec {
        start: flyby_rl::Start {
            policy: start,
            steps: (start.is_some() || spec.rung.is_some()).then(|| spec.steps_per_seed()),
        },
        task_name: &spec.task,
        task,
        vehicle,
        env_cfg: &spec.env,
        cfg: spec.train.clone(),
        seed,
        checkpoint_every: 0,
        eval: Some(spec.periodic_eval),
    }
}

/// A starting policy is given exactly when the spec inherits one
/// ([`CandidateSpec::starting_policy`] reads it).
fn check_start(spec: &CandidateSpec, start: Option<&Policy>) -> Result<(), CodesignError> {
    match (&spec.inherit, start) {
        (Some(_), Some(_)) | (None, None) => Ok(()),
        (Some(i), None) => Err(CodesignError::invalid(
            "candidate",
            "inherit",
            format!(
                "starts from candidate {}'s policy, which was not given",
                i.candidate
            ),
        )),
        (None, Some(_)) => Err(CodesignError::invalid(
            "candidate",
            "inherit",
            "a starting policy was given to a job that trains from scratch",
        )),
    }
}

fn check_seeds(spec: &CandidateSpec) -> Result<(), CodesignError> {
    if spec.seeds.is_empty() {
        return Err(CodesignError::invalid("candidate", "seeds", "must not be empty"));
    }
    Ok(())
}

/// Trains and scores one candidate on the CPU: a pure function of the spec (same spec, same
/// result, any thread count).
pub fn train_candidate(
    spec: &CandidateSpec,
    start: Option<&Policy>,
    tables: &TableCache,
    hooks: &mut dyn CandidateHooks,
) -> Result<CandidateResult, CodesignError> {
    let started = Instant::now();
    check_seeds(spec)?;
    check_start(spec, start)?;
    let vehicle = spec.vehicle(tables)?;
    let task = spec.task()?;
    let mut scores = Scores::new();
    for (index, &seed) in spec.seeds.iter().enumerate() {
        let mut h = SeedHooks {
            index,
            inner: &mut *hooks,
        };
        let out = train(&run_spec(spec, start, &task, &vehicle, seed), &mut h)?;
        scores.add(spec, &vehicle, &task, seed, out)?;
    }
    scores.finish(spec, &task, started)
}

/// A trained policy scored again on other held-out episodes: its training objectives and
/// success rate there.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rescored {
    /// The job's training-based objectives, by name.
    pub objectives: BTreeMap<String, f64>,
    /// Success rate on those episodes (what the mission constraint reads).
    pub success_rate: f64,
}

/// Scores `policy` (a candidate's stored policy) as [`train_candidate`] scores a trained seed,
/// on `spec.eval_episodes` held-out episodes of `eval_seed` at the task's hardest level,
/// instead of the study's own `spec.eval_seed`: how the front holds on flights its selection
/// never saw. One policy, so a job of several training seeds is scored by its kept seed alone.
pub fn rescore(
    spec: &CandidateSpec,
    policy: &Policy,
    eval_seed: u64,
    tables: &TableCache,
) -> Result<Rescored, CodesignError> {
    let vehicle = spec.vehicle(tables)?;
    let task = spec.task()?;
    let eval = crate::training::evaluate_policy(
        policy,
        &vehicle,
        &task,
        &spec.env,
        spec.eval_episodes,
        eval_seed,
        task.num_levels() - 1,
    )?;
    let time_limit_s = spec.time_limit_s(&task);
    let mut objectives = BTreeMap::new();
    for kind in &spec.objectives {
        let (v, _) = kind.from_eval(&eval, spec.env.dt, time_limit_s).ok_or_else(|| {
            CodesignError::invalid(
                "candidate",
                "objectives",
                format!("{} does not come from evaluation episodes", kind.name()),
            )
        })?;
        objectives.insert(kind.name().to_string(), v);
    }
    Ok(Rescored {
        objectives,
        success_rate: eval.success_rate,
    })
}

/// Trains and scores several candidates on `backend`. On the CPU each is [`train_candidate`]
/// in turn; on a GPU every seed of every candidate is one agent of one cohort (candidates
/// whose task, env settings or training config differ form cohorts of their own), so a
/// generation of a study trains in the same dispatches. Each candidate's entry is what it
/// would get trained alone on that backend; the outer error concerns the device.
pub fn train_candidates(
    backend: &Backend,
    specs: &[CandidateSpec],
    starts: &[Option<&Policy>],
    tables: &TableCache,
    hooks: &mut [&mut dyn CandidateHooks],
) -> Result<Vec<Result<CandidateResult, CodesignError>>, CodesignError> {
    assert_eq!(specs.len(), hooks.len(), "one hooks object per candidate");
    assert_eq!(specs.len(), starts.len(), "one start per candidate");
    let gpu = match backend {
        Backend::Cpu => {
            return Ok(specs
                .iter()
                .zip(starts)
                .zip(hooks.iter_mut())
                .map(|((s, st), h)| train_candidate(s, *st, tables, &mut **h))
                .collect());
        }
        Backend::Gpu(g) => g,
    };
    let started = Instant::now();
    let mut results: Vec<Option<Result<CandidateResult, CodesignError>>> =
        specs.iter().map(|_| None).collect();
    // Vehicles and tasks first (a candidate whose vehicle cannot be built fails alone).
    let mut built: Vec<Option<(Vehicle, Task)>> = Vec::new();
    for (c, s) in specs.iter().enumerate() {
        match check_seeds(s)
            .and_then(|()| check_start(s, starts[c]))
            .and_then(|()| Ok((s.vehicle(tables)?, s.task()?)))
        {
            Ok(vt) => built.push(Some(vt)),
            Err(e) => {
                built.push(None);
                results[c] = Some(Err(e));
            }
        }
    }
    // Cohorts: candidates sharing task, env settings and training config.
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for c in (0..specs.len()).filter(|&c| built[c].is_some()) {
        let same = |g: &Vec<usize>| {
            let o = &specs[g[0]];
            o.task == specs[c].task && o.env == specs[c].env && o.train == specs[c].train
        };
        match groups.iter_mut().find(|g| same(g)) {
            Some(g) => g.push(c),
            None => groups.push(vec![c]),
        }
    }
    let cells: Vec<std::cell::RefCell<&mut &mut dyn CandidateHooks>> =
        hooks.iter_mut().map(std::cell::RefCell::new).collect();
    for group in groups {
        let mut runs = Vec::new();
        let mut owners = Vec::new();
        for &c in &group {
            let (vehicle, task) = built[c].as_ref().expect("built");
            for (index, &seed) in specs[c].seeds.iter().enumerate() {
                runs.push(run_spec(&specs[c], starts[c], task, vehicle, seed));
                owners.push((c, index, seed));
            }
        }
        let mut seed_hooks: Vec<SharedSeedHooks<'_, '_, '_>> = owners
            .iter()
            .map(|&(c, index, _)| SharedSeedHooks {
                index,
                inner: &cells[c],
            })
            .collect();
        let mut dyn_hooks: Vec<&mut dyn TrainHooks> =
            seed_hooks.iter_mut().map(|h| h as &mut dyn TrainHooks).collect();
        let outcomes = crate::training::train_cohort(gpu, &runs, &mut dyn_hooks)?;
        let mut scores: Vec<Option<Result<Scores, CodesignError>>> = specs.iter().map(|_| None).collect();
        for &c in &group {
            scores[c] = Some(Ok(Scores::new()));
        }
        for ((c, _, seed), out) in owners.into_iter().zip(outcomes) {
            let (vehicle, task) = built[c].as_ref().expect("built");
            let slot = scores[c].as_mut().expect("in group");
            if let Ok(sc) = slot {
                let r = out.and_then(|o| sc.add(&specs[c], vehicle, task, seed, o));
                if let Err(e) = r {
                    *slot = Err(e);
                }
            }
        }
        for &c in &group {
            let task = &built[c].as_ref().expect("built").1;
            results[c] = Some(
                scores[c]
                    .take()
                    .expect("in group")
                    .and_then(|sc| sc.finish(&specs[c], task, started)),
            );
        }
    }
    Ok(results
        .into_iter()
        .map(|r| r.expect("every candidate has a result"))
        .collect())
}

/// Seed hooks of a cohort: several seeds of one candidate share its hooks.
struct SharedSeedHooks<'a, 'b, 'h> {
    index: usize,
    inner: &'a std::cell::RefCell<&'b mut &'h mut dyn CandidateHooks>,
}

impl TrainHooks for SharedSeedHooks<'_, '_, '_> {
    fn update(&mut self, m: &UpdateMetrics, _line: &serde_json::Value, _eval: Option<&EvalReport>) {
        self.inner.borrow_mut().update(self.index, m);
    }
    fn cancelled(&mut self) -> bool {
        self.inner.borrow_mut().cancelled()
    }
}

/// Spread of each objective over training seeds for one genome.
#[derive(Clone, Debug, Serialize)]
pub struct NoiseReport {
    pub genome: serde_json::Map<String, serde_json::Value>,
    pub seeds: Vec<u64>,
    pub eval_episodes: usize,
    /// Per training objective: the spread over training seeds (each seed's policy scored on
    /// the study's evaluation episodes).
    pub objectives: BTreeMap<String, ObjectiveSpread>,
    /// Per training objective: the spread over evaluation seeds alone (the first training
    /// seed's policy scored on as many fresh sets of evaluation episodes), i.e. the part of the
    /// noise that more evaluation episodes would remove.
    pub evaluation_only: BTreeMap<String, ObjectiveSpread>,
    pub wall_s: f64,
}

/// One objective's spread.
#[derive(Clone, Debug, Serialize)]
pub struct ObjectiveSpread {
    pub values: Vec<f64>,
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
    /// std / sqrt(k) for k = 1, 2, 3, 5 (seeds per candidate, or evaluation sets).
    pub std_error_of_mean: BTreeMap<String, f64>,
}

fn spread(values: Vec<f64>) -> ObjectiveSpread {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = if values.len() > 1 {
        (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    } else {
        0.0
    };
    let std_error_of_mean = [1u32, 2, 3, 5]
        .iter()
        .map(|k| (k.to_string(), std / f64::from(*k).sqrt()))
        .collect();
    ObjectiveSpread {
        values,
        mean,
        std,
        std_error_of_mean,
    }
}

/// Trains one genome once per seed (each seed alone, as a one-seed study would) and reports
/// the spread of every training objective the task has (success rate, mean return, and lap
/// time for tasks with a goal), over training seeds and over evaluation seeds alone, so seeds
/// per candidate and evaluation episodes can be chosen from a measurement. The physical
/// objectives are deterministic (no spread).
pub fn objective_noise(
    study: &crate::Study,
    x: &[f64],
    seeds: &[u64],
    tables: &TableCache,
    hooks: &mut dyn CandidateHooks,
) -> Result<NoiseReport, CodesignError> {
    let started = Instant::now();
    let p = study.prepare(x);
    let job = p.job.ok_or_else(|| {
        CodesignError::invalid(
            &study.origin,
            "genome",
            format!("the genome is not trained: {}", p.reason.unwrap_or_default()),
        )
    })?;
    // every training objective this task and vehicle can produce
    let hover = study.task.spec.kind == flyby_sim::TaskKind::Hover;
    let vehicle = job.vehicle(tables)?;
    let electrical = vehicle.battery().is_some();
    let kinds: Vec<ObjectiveKind> = ObjectiveKind::ALL
        .into_iter()
        .filter(|k| k.needs_training() && !(hover && k.needs_lap()))
        .filter(|k| electrical || k.needs_electrical() == (false, false))
        .collect();
    let mut values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut first_policy = None;
    for &seed in seeds {
        let one = CandidateSpec {
            seeds: vec![seed],
            objectives: kinds.clone(),
            ..job.clone()
        };
        let r = train_candidate(&one, None, tables, hooks)?;
        for (k, v) in r.objectives {
            values.entry(k).or_default().push(v);
        }
        first_policy.get_or_insert(r.policy);
    }
    // The same policy on fresh evaluation episodes.
    let policy = first_policy.expect("at least one seed");
    let task = job.task()?;
    let dt = job.env.dt;
    let limit_s = f64::from(job.env.episode_steps.unwrap_or(task.spec.episode_steps)) * dt;
    let mut eval_values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for k in 0..seeds.len() as u64 {
        let e = crate::training::evaluate_policy(
            &policy,
            &vehicle,
            &task,
            &job.env,
            job.eval_episodes,
            job.eval_seed.wrapping_add(1 + k),
            task.num_levels() - 1,
        )?;
        for kind in &kinds {
            if let Some((v, _)) = kind.from_eval(&e, dt, limit_s) {
                eval_values.entry(kind.name().to_string()).or_default().push(v);
            }
        }
    }
    Ok(NoiseReport {
        genome: p.genome,
        seeds: seeds.to_vec(),
        eval_episodes: job.eval_episodes,
        objectives: values.into_iter().map(|(k, v)| (k, spread(v))).collect(),
        evaluation_only: eval_values.into_iter().map(|(k, v)| (k, spread(v))).collect(),
        wall_s: started.elapsed().as_secs_f64(),
    })
}
