//! Study files (`configs/studies/*.toml`): what evolves, how each candidate is trained and
//! scored, and the search budget. Parsed with unknown keys rejected and every rule checked
//! before any work starts, each error naming the key.

use std::collections::BTreeSet;

use flyby_evo::{Nsga2Config, Spec, Variable};
use flyby_rl::TrainConfig;
use flyby_sim::{EnvConfig, FeasibilityLimits, Task, VehicleSpec};
use serde::{Deserialize, Serialize};

use crate::error::CodesignError;
use crate::genome::Gene;
use crate::objective::{Direction, ObjectiveKind};
use crate::recipe::{Recipe, bundled_config};
use crate::training::PeriodicEval;

/// Smallest `search.population` a study file may ask for (NSGA-II's binary tournaments and
/// crowding need a few).
pub const MIN_SEARCH_POPULATION: usize = 4;
/// Largest `search.population` a study file may ask for (every candidate trains its own
/// controllers; far below NSGA-II's own [`flyby_evo::MAX_NSGA2_POPULATION`]).
pub const MAX_SEARCH_POPULATION: usize = 1024;
/// Largest number of generations of one study.
pub const MAX_GENERATIONS: u64 = 10_000;
/// Most training seeds per candidate.
pub const MAX_TRAINING_SEEDS: usize = 32;
/// Most evaluation episodes of one evaluation.
pub const MAX_EVAL_EPISODES: usize = 100_000;

/// `[vehicle]`: the fixed parts of the airframe, which the genome then changes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSection {
    /// A preset name (`quad450`, `crazyflie`). Exactly one of `base` and `spec`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<String>,
    /// A whole vehicle description inline (the vehicle-file format).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec: Option<VehicleSpec>,
}

/// `[training]`: how each candidate is trained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSection {
    /// A built-in task name (`hover`, `reach-5`, `figure8`, ...).
    pub task: String,
    /// A bundled training configuration; default: the task's recommended one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<String>,
    /// Sample budget per training seed; default: the configuration's `total_steps`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    /// Parallel environments per run; default: the configuration's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub envs: Option<usize>,
    /// Training seeds per candidate (objectives are averaged over them).
    #[serde(default = "one")]
    pub seeds: usize,
    /// Periodic evaluation interval in updates; default: the task's recipe.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<usize>,
    /// Success rate that ends a run early; default: the task's recipe.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_at: Option<f64>,
    /// Where a bred child's training starts (`none`, `parent`, `nearest`: `crate::Inheritance`).
    #[serde(default, skip_serializing_if = "is_default")]
    pub inherit: crate::Inheritance,
    /// Sample budget per training seed of a child that inherits a policy; default: a quarter
    /// of `steps` ([`crate::DEFAULT_INHERIT_FRACTION`]). In `1..=steps`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inherit_steps: Option<u64>,
    /// Racing within a generation ([`crate::RacingSection`]); absent: every candidate trains
    /// its whole budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub racing: Option<crate::RacingSection>,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

fn one() -> usize {
    1
}

/// `[evaluation]`: the held-out episodes that score a trained policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSection {
    pub episodes: usize,
    pub seed: u64,
    /// The mission constraint: a candidate whose trained controller succeeds on fewer than
    /// this share of the held-out episodes (averaged over its training seeds) did not fly the
    /// mission, and is infeasible whatever its objectives ([`Study::mission_margin`]).
    #[serde(default = "default_success_min")]
    pub success_min: f64,
}

/// `[evaluation] success_min` when absent: a design must fly the mission more often than not.
pub const DEFAULT_SUCCESS_MIN: f64 = 0.5;

fn default_success_min() -> f64 {
    DEFAULT_SUCCESS_MIN
}

/// `[[genome]]`: one evolving variable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneSection {
    /// One of the names of [`Gene`].
    pub name: String,
    pub lower: f64,
    pub upper: f64,
}

/// `[[objective]]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectiveSection {
    pub name: String,
    pub direction: Direction,
    /// Hypervolume reference value (raw units); default: from the first generation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<f64>,
}

/// `[search]`: NSGA-II's budget.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchSection {
    pub population: usize,
    /// Generations, the initial population counting as the first.
    pub generations: u64,
    pub seed: u64,
}

/// A study file as written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    pub search: SearchSection,
    pub vehicle: VehicleSection,
    pub training: TrainingSection,
    pub evaluation: EvaluationSection,
    pub genome: Vec<GeneSection>,
    #[serde(rename = "objective")]
    pub objectives: Vec<ObjectiveSection>,
    /// `[constraints]` (each `g <= 0` feasible; see [`crate::Margins`]); absent keys take
    /// [`FeasibilityLimits::study`]'s values.
    #[serde(default = "FeasibilityLimits::study")]
    pub constraints: FeasibilityLimits,
}

impl StudyFile {
    /// The file as TOML text (what [`Study::from_toml_str`] reads back to an equal file).
    pub fn to_toml_string(&self) -> Result<String, CodesignError> {
        toml::to_string(self).map_err(|e| CodesignError::Parse {
            origin: self.name.clone(),
            line: None,
            message: format!("cannot be written as TOML: {e}"),
        })
    }
}

/// A validated study: everything derived once from the file.
#[derive(Clone, Debug)]
pub struct Study {
    pub file: StudyFile,
    pub origin: String,
    pub base_vehicle: VehicleSpec,
    pub genes: Vec<(Gene, f64, f64)>,
    pub objectives: Vec<(ObjectiveKind, Direction)>,
    pub task: Task,
    pub train_config: TrainConfig,
    pub env_config: EnvConfig,
    pub periodic_eval: PeriodicEval,
}

impl Study {
    /// Parses and validates a study file; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Study, CodesignError> {
        let file: StudyFile = toml::from_str(text).map_err(|e| CodesignError::from_toml(origin, text, e))?;
        Study::from_file_spec(file, origin)
    }

    /// Reads a study file.
    pub fn from_path(path: &std::path::Path) -> Result<Study, CodesignError> {
        let text = std::fs::read_to_string(path).map_err(|e| CodesignError::Parse {
            origin: path.display().to_string(),
            line: None,
            message: format!("cannot read: {e}"),
        })?;
        Study::from_toml_str(&text, &path.display().to_string())
    }

    /// Validates a parsed study file.
    pub fn from_file_spec(file: StudyFile, origin: &str) -> Result<Study, CodesignError> {
        let bad = |field: &str, rule: String| CodesignError::invalid(origin, field, rule);
        if file.name.trim().is_empty() {
            return Err(bad("name", "must not be empty".into()));
        }
        // search
        let s = &file.search;
        if !(MIN_SEARCH_POPULATION..=MAX_SEARCH_POPULATION).contains(&s.population) {
            return Err(bad(
                "search.population",
                format!(
                    "must lie in {MIN_SEARCH_POPULATION}..={MAX_SEARCH_POPULATION} (got {})",
                    s.population
                ),
            ));
        }
        if !(1..=MAX_GENERATIONS).contains(&s.generations) {
            return Err(bad(
                "search.generations",
                format!("must lie in 1..={MAX_GENERATIONS} (got {})", s.generations),
            ));
        }
        // vehicle
        let base_vehicle = match (&file.vehicle.base, &file.vehicle.spec) {
            (Some(name), None) => {
                VehicleSpec::preset(name).map_err(|e| bad("vehicle.base", e.to_string()))?
            }
            // The inline vehicle obeys the vehicle rules now, not once per candidate later
            // (where every candidate would only be marked infeasible).
            (None, Some(spec)) => match spec.check(origin) {
                Ok(()) => spec.clone(),
                Err(flyby_sim::SimError::Invalid { field, rule, .. }) => {
                    return Err(bad(&format!("vehicle.spec.{field}"), rule));
                }
                Err(other) => return Err(bad("vehicle.spec", other.to_string())),
            },
            _ => {
                return Err(bad(
                    "vehicle",
                    "give exactly one of `base` (a preset name) and `spec` (an inline vehicle)".into(),
                ));
            }
        };
        // genome
        if file.genome.is_empty() {
            return Err(bad("genome", "must name at least one evolving variable".into()));
        }
        let mut seen = BTreeSet::new();
        let mut genes = Vec::new();
        for (k, g) in file.genome.iter().enumerate() {
            let field = format!("genome[{k}]");
            let gene = Gene::from_name(&g.name).ok_or_else(|| {
                bad(
                    &format!("{field}.name"),
                    format!(
                        "unknown gene `{}` (known: {})",
                        g.name,
                        Gene::ALL.iter().map(|g| g.name()).collect::<Vec<_>>().join(", ")
                    ),
                )
            })?;
            if !seen.insert(gene) {
                return Err(bad(
                    &format!("{field}.name"),
                    format!("`{}` appears twice", g.name),
                ));
            }
            gene.check_bounds(g.lower, g.upper)
                .map_err(|rule| bad(&format!("{field} ({})", g.name), rule))?;
            genes.push((gene, g.lower, g.upper));
        }
        // objectives
        if file.objectives.is_empty() {
            return Err(bad("objective", "must name at least one objective".into()));
        }
        let mut objectives = Vec::new();
        let mut seen = BTreeSet::new();
        for (k, o) in file.objectives.iter().enumerate() {
            let field = format!("objective[{k}].name");
            let kind = ObjectiveKind::from_name(&o.name).ok_or_else(|| {
                bad(
                    &field,
                    format!(
                        "unknown objective `{}` (known: {})",
                        o.name,
                        ObjectiveKind::ALL
                            .iter()
                            .map(|k| k.name())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
            if !seen.insert(kind) {
                return Err(bad(&field, format!("`{}` appears twice", o.name)));
            }
            if let Some(r) = o.reference
                && !r.is_finite()
            {
                return Err(bad(
                    &format!("objective[{k}].reference"),
                    format!("must be finite (got {r})"),
                ));
            }
            if o.direction != kind.natural_direction() {
                tracing::warn!(
                    objective = kind.name(),
                    "study {origin} asks to {} {}, which is usually {}d",
                    o.direction.name(),
                    kind.name(),
                    kind.natural_direction().name()
                );
            }
            objectives.push((kind, o.direction));
        }
        // training
        let t = &file.training;
        let task = Task::from_name(&t.task).map_err(|e| bad("training.task", e.to_string()))?;
        if t.task.ends_with(".toml") {
            return Err(bad(
                "training.task",
                "must be a built-in task name, so a study file is complete on its own".into(),
            ));
        }
        let recipe = Recipe::for_task(&task);
        let mut train_config = match &t.config {
            Some(name) => bundled_config(name).map_err(|e| bad("training.config", e.to_string()))?,
            None => recipe.config.clone(),
        };
        if let Some(steps) = t.steps {
            // the budget is also the learning-rate schedule's horizon (measured: keeping the
            // recipe's longer schedule under a smaller budget trains hover 7x longer to worse
            // policies; BENCHMARKS.md, "The figure-8 showcase")
            train_config.total_steps = steps;
        }
        if let Some(envs) = t.envs {
            train_config.num_envs = envs;
        }
        train_config
            .validate(&format!("{origin} [training]"))
            .map_err(|e| match e {
                // the study's own keys, as the user wrote them, when they set the field
                flyby_rl::RlError::Config {
                    field, value, rule, ..
                } => {
                    let key = match field {
                        "total_steps" if t.steps.is_some() => "training.steps".to_string(),
                        "num_envs" if t.envs.is_some() => "training.envs".to_string(),
                        other => match &t.config {
                            Some(name) => format!("training.config ({name}: `{other}`)"),
                            None => format!("training (the {} recipe's `{other}`)", t.task),
                        },
                    };
                    bad(&key, format!("{value}: {rule}"))
                }
                other => bad("training", other.to_string()),
            })?;
        if !(1..=MAX_TRAINING_SEEDS).contains(&t.seeds) {
            return Err(bad(
                "training.seeds",
                format!("must lie in 1..={MAX_TRAINING_SEEDS} (got {})", t.seeds),
            ));
        }
        if let Some(s) = t.inherit_steps {
            if t.inherit == crate::Inheritance::None {
                return Err(bad(
                    "training.inherit_steps",
                    "is the budget of an inheriting child: set training.inherit to \"parent\" or \"nearest\", or remove it".into(),
                ));
            }
            if !(1..=train_config.total_steps).contains(&s) {
                return Err(bad(
                    "training.inherit_steps",
                    format!(
                        "must lie in 1..=training.steps ({}) (got {s})",
                        train_config.total_steps
                    ),
                ));
            }
        }
        if let Some(race) = &t.racing {
            race.check().map_err(|(k, rule)| bad(&k, rule))?;
        }
        let periodic_eval = PeriodicEval {
            every: t.eval_every.unwrap_or(recipe.eval.every),
            episodes: recipe.eval.episodes,
            stop_at: t.stop_at.unwrap_or(recipe.eval.stop_at),
        };
        periodic_eval.validate(&format!("{origin} [training]"))?;
        if task.spec.kind == flyby_sim::TaskKind::Hover
            && let Some(k) = objectives.iter().position(|(k, _)| k.needs_lap())
        {
            return Err(bad(
                &format!("objective[{k}].name"),
                format!(
                    "{} needs a reach, waypoint or gate task (hover has no lap)",
                    objectives[k].0.name()
                ),
            ));
        }
        // evaluation
        let e = &file.evaluation;
        if !(1..=MAX_EVAL_EPISODES).contains(&e.episodes) {
            return Err(bad(
                "evaluation.episodes",
                format!("must lie in 1..={MAX_EVAL_EPISODES} (got {})", e.episodes),
            ));
        }
        if !(0.0..=1.0).contains(&e.success_min) {
            return Err(bad(
                "evaluation.success_min",
                format!("must lie in [0, 1] (got {})", e.success_min),
            ));
        }
        // constraints: the simulator's rule, naming the study key
        if let Err((key, rule)) = file.constraints.check() {
            return Err(bad(&format!("constraints.{key}"), rule));
        }
        let study = Study {
            origin: origin.to_string(),
            base_vehicle,
            genes,
            objectives,
            task,
            train_config,
            env_config: EnvConfig::default(),
            periodic_eval,
            file,
        };
        study.check_objectives_available()?;
        Ok(study)
    }

    /// Objectives that need an electrical motor or battery are refused up front when no genome can
    /// give one.
    fn check_objectives_available(&self) -> Result<(), CodesignError> {
        let electrical =
            self.base_vehicle.is_electrical() || self.genes.iter().any(|(g, _, _)| *g == Gene::Motor);
        let battery =
            self.base_vehicle.battery.is_some() || self.genes.iter().any(|(g, _, _)| *g == Gene::Battery);
        for (i, (k, _)) in self.objectives.iter().enumerate() {
            let (needs_motor, needs_battery) = k.needs_electrical();
            if (needs_motor && !electrical) || (needs_battery && !battery) {
                return Err(CodesignError::invalid(
                    &self.origin,
                    &format!("objective[{i}].name"),
                    format!(
                        "{} needs an electrical motor and a battery: give the base vehicle a [motor] with kv and a [battery], or evolve `motor` and `battery`",
                        k.name()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// NSGA-II's view of the study: the variables, the senses and the constraint count.
    pub fn evo_spec(&self) -> Spec {
        Spec {
            variables: self
                .genes
                .iter()
                .map(|(g, lo, hi)| {
                    if g.is_integer() {
                        Variable::integer(g.name(), *lo as i64, *hi as i64)
                    } else {
                        Variable::continuous(g.name(), *lo, *hi)
                    }
                })
                .collect(),
            objectives: self.objectives.iter().map(|(_, d)| d.sense()).collect(),
            // the vehicle's margins, then the mission constraint
            n_constraints: crate::Margins::NAMES.len() + 1,
        }
    }

    /// NSGA-II settings of the study.
    pub fn nsga2_config(&self) -> Nsga2Config {
        Nsga2Config {
            population: self.file.search.population,
            ..Nsga2Config::default()
        }
    }

    /// A fresh optimizer seeded by the study's seed.
    pub fn new_optimizer(&self) -> Result<flyby_evo::Nsga2, CodesignError> {
        Ok(flyby_evo::Nsga2::new(
            self.evo_spec(),
            self.nsga2_config(),
            self.file.search.seed,
        )?)
    }

    /// Training seeds of every candidate. All candidates share them (common random numbers:
    /// two genomes are compared under the same training noise).
    pub fn training_seeds(&self) -> Vec<u64> {
        (0..self.file.training.seeds as u64)
            .map(|k| splitmix(self.file.search.seed ^ splitmix(k + 1)))
            .collect()
    }

    /// The genome at the middle of every gene's bounds (integers rounded down).
    pub fn center_genome(&self) -> Vec<f64> {
        self.genes
            .iter()
            .map(|(g, lo, hi)| {
                let m = 0.5 * (lo + hi);
                if g.is_integer() { m.floor() } else { m }
            })
            .collect()
    }

    /// Names of the objectives in file order.
    pub fn objective_names(&self) -> Vec<&'static str> {
        self.objectives.iter().map(|(k, _)| k.name()).collect()
    }
}

/// SplitMix64 finaliser: decorrelates neighbouring seeds.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
