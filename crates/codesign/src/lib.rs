//! flyby-codesign: the co-design problem. A study file names what evolves (arm length, rotor
//! radius, pitch, chord, blade count, motor and battery from the bundled catalogues), how each
//! candidate is trained and scored, the objectives and the constraints. This crate turns a
//! genome into a vehicle, computes its constraint margins without building rotor tables,
//! trains and evaluates the candidate's policy, and tells NSGA-II what it found. It does no
//! SQL, no networking and no printing: the store, the study runner, the CLI and the worker call
//! it.
//!
//! - [`Study`]: a validated study file ([`StudyFile`]) with its NSGA-II spec.
//! - [`Study::prepare`]: genome -> [`Prepared`] (vehicle summary, [`Margins`], the training job).
//! - [`train_candidate`]: a [`CandidateSpec`] (the job, self-contained and serialisable) ->
//!   [`CandidateResult`] (training objectives, the best seed's policy, the training curve).
//! - [`train`]: one PPO run with periodic evaluation, stop rule, divergence stop and checkpoint
//!   hooks: what `flyby train` runs.
//! - [`Recipe::for_task`]: each task's recommended training configuration and stop rule.

mod candidate;
mod error;
mod experiment;
mod genome;
mod objective;
mod prepare;
mod recipe;
mod study;
mod training;

pub use candidate::{
    CandidateHooks, CandidateResult, CandidateSpec, NoiseReport, ObjectiveSpread, SeedOutcome,
    objective_noise, train_candidate, train_candidates,
};
pub use error::{CodesignError, DivergedRun};
pub use experiment::{
    EXPERIMENTS, ExperimentHooks, Variant, VariantRuns, experiment_variants, mean_band, run_experiment,
};
pub use genome::{ARM_LENGTH_M, Gene};
pub use objective::{Direction, ObjectiveKind};
pub use prepare::{Margins, Prepared, VehicleSummary, describe_violations};
pub use recipe::{BUNDLED_CONFIGS, Recipe, bundled_config};
pub use study::{
    ConstraintSection, EvaluationSection, GeneSection, MAX_EVAL_EPISODES, MAX_GENERATIONS, MAX_POPULATION,
    MAX_TRAINING_SEEDS, MIN_POPULATION, ObjectiveSection, SearchSection, Study, StudyFile, TrainingSection,
    VehicleSection,
};
pub use training::{
    NoHooks, PeriodicEval, RunOutcome, RunSpec, StopReason, TrainHooks, evaluate_policy, train, train_on,
    train_population,
};
