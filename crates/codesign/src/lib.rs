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
//! - [`rescore`]: a stored policy scored again on held-out episodes of another seed (how a
//!   front selected on its own episodes holds on fresh ones: `flyby bench study`'s fresh
//!   hypervolume).
//! - [`train`]: one PPO run with periodic evaluation, stop rule, divergence stop and checkpoint
//!   hooks: what `flyby train` runs.
//! - [`Recipe::for_task`]: each task's recommended training configuration and stop rule.
//!
//! Study results and the objective-noise measurements are in BENCHMARKS.md ("Co-design
//! studies").
//!
//! # Study files
//! `configs/studies/*.toml`, unknown keys rejected, every rule checked before any work,
//! errors naming the key: `name`, `[search]` (population, generations, seed), `[vehicle]`
//! (a `base` preset or an inline `spec`: the fixed parts), `[training]` (a built-in task, an
//! optional bundled `config`, `steps` per seed, `envs`, `seeds` per candidate, `eval_every`,
//! `stop_at`, the warm-start rule `inherit` = `none` | `parent` | `nearest` and its budget
//! `inherit_steps`: [`Inheritance`], and racing within a generation `racing = { rungs, keep }`:
//! [`RacingSection`]), `[evaluation]` (held-out episodes and seed, `success_min`), `[[genome]]` (name, lower,
//! upper), `[[objective]]` (name, direction, optional hypervolume `reference`),
//! `[constraints]` (`thrust_to_weight_min` 1.5, `rotor_clearance_min` 0.05 diameters,
//! `tip_mach_max` 0.7 by default). The limits (population, generations, seeds, evaluation
//! episodes) are this crate's constants.
//!
//! # Genes, objectives, constraints
//! - **Genes**: `arm_length_m`, `rotor_radius_m`, `pitch_delta_deg`, `chord_scale`, `blades`
//!   (integer), `motor`, `battery` (integer catalogue indices). Bounds must lie inside the
//!   rule's one home (the rotor crate's limits, the catalogues' sizes). Any rotor gene turns
//!   the measured APC blade into the parametric blade on the same base shape.
//! - **Objectives** from the flights the trained policy flies on the held-out episodes
//!   ([`ObjectiveKind::from_eval`], each with its standard error over the episodes, stored
//!   beside it): `mission_energy_wh`, `energy_per_lap_wh` (tracks), `flight_endurance_min`
//!   (usable pack energy over the flown mean power), `position_rmse_m`, `max_tilt_deg`,
//!   `lap_time_s` (failures count as the time limit, so it is defined for every policy),
//!   `success_rate` and `mean_return` (a reward-shaping sum: available, used by no bundled
//!   study); from the vehicle (direct BEM solves, deterministic, standard error 0):
//!   `hover_electrical_power_w`, `hover_endurance_min`, `mass_kg`, `span_m`. A study file is
//!   refused, naming `objective[k].name`, when its task cannot give an objective (a lap on
//!   hover) or its vehicle cannot meter it (energy without an electrical motor and battery).
//! - **Stop rule**: a periodic evaluation at or above `stop_at` stops training only when a
//!   second, independent episode set agrees (the first is looked at every few updates, so
//!   its maximum is optimistic).
//! - **Constraints** are the simulator's margins (`flyby_sim::feasibility`), told to NSGA-II
//!   as `g` values, then the **mission constraint** ([`Study::mission_margin`]): a trained
//!   candidate whose controller succeeds on fewer than `[evaluation] success_min` (default
//!   [`DEFAULT_SUCCESS_MIN`]) of the held-out episodes did not fly the mission and is
//!   infeasible, so a controller that never finishes the track cannot hold the front with the
//!   lowest tracking error or mass. **An infeasible genome is not trained** (geometry or otherwise): Deb's
//!   rules rank an infeasible candidate by its violation alone and never compare its
//!   objectives, so training it would buy nothing; its margins are stored and pull the search
//!   toward feasibility.
//!
//! # A candidate's life
//! genome -> [`Study::prepare`] (vehicle spec, summary, margins, and the job: a
//! self-contained, serialisable [`CandidateSpec`]) -> [`train_candidate`] (the vehicle from a
//! `TableCache`, one PPO run per training seed through [`train`], a held-out evaluation of
//! each at the task's hardest level, training objectives averaged over seeds, the best
//! seed's policy and every seed's curve kept). The result is a pure function of the spec on
//! a given backend, whatever the thread count.
//!
//! **Common random numbers.** Every candidate of a study uses the same training seeds
//! (derived from the study seed) and the same evaluation episodes, so two genomes are
//! compared under the same noise. One training seed per candidate is the default: the
//! objective-noise study (`objective_noise`, `flyby study noise`) splits the spread of an
//! objective into its training-seed and evaluation-episode parts, and a second seed costs a
//! whole training run for a modest cut in noise that NSGA-II's elitism (which re-tests good
//! regions) mostly buys anyway. Studies whose decisions hang on small return differences
//! set `seeds` higher. The success rate saturates for good genomes, so the bundled studies
//! optimise flight metrics (tracking error, energy) and keep success as the mission
//! constraint.
//!
//! # Training
//! - [`train`] is the loop `flyby train`, the local runner and the worker share: periodic
//!   evaluation with the stop rule (applied at the last curriculum level), the divergence
//!   stop returning the last good policy ([`DivergedRun`]), checkpoints, progress and
//!   cancellation as [`TrainHooks`]. One per-update rule (evaluation due, stop rule, hooks,
//!   checkpoints) serves both backends.
//! - **Backends**: [`train_on`] runs one run on the CPU, or on the GPU as a cohort of one;
//!   `train_cohort` runs several runs (same task, env settings and training config) as
//!   one GPU cohort, its periodic evaluations that fall due together running in parallel on
//!   the CPU (they would outlast the GPU's updates otherwise); [`train_candidates`] trains
//!   several candidates, on a GPU every seed of every candidate as one agent of one cohort.
//! - **Recipes**: each task kind names its bundled training configuration and stop rule
//!   (hover: `hover.toml`, evaluate every 10 updates, stop at 0.95; reach: `reach.toml`;
//!   waypoint and gate tracks: `figure8.toml`, stop at 0.8 / 0.7), so `flyby train --task T`
//!   without `--config`, and every study, train as well as the tuned commands.

mod candidate;
mod compare;
mod error;
mod experiment;
mod genome;
mod inherit;
mod objective;
mod prepare;
mod race;
mod recipe;
mod study;
mod training;

pub use candidate::{
    CandidateHooks, CandidateResult, CandidateSpec, Inherit, NoiseReport, ObjectiveSpread, Rescored,
    SeedOutcome, objective_noise, rescore, train_candidate, train_candidates,
};
pub use compare::{BaselineComparison, MemberVsBaseline, compare_baseline};
pub use error::{CodesignError, DivergedRun};
pub use experiment::{
    EXPERIMENTS, ExperimentHooks, Variant, VariantRuns, experiment_variants, mean_band, run_experiment,
};
pub use genome::{ARM_LENGTH_M, Gene};
pub use inherit::{DEFAULT_INHERIT_FRACTION, Inheritance, Relative};
pub use objective::{Direction, ObjectiveKind};
pub use prepare::{Margins, Prepared, VehicleSummary, describe_violations, mission_success_rate};
pub use race::{MAX_RUNGS, RacingSection, Rung};
pub use recipe::{BUNDLED_CONFIGS, Recipe, bundled_config};
pub use study::{
    DEFAULT_SUCCESS_MIN, EvaluationSection, GeneSection, MAX_EVAL_EPISODES, MAX_GENERATIONS,
    MAX_SEARCH_POPULATION, MAX_TRAINING_SEEDS, MIN_SEARCH_POPULATION, ObjectiveSection, SearchSection, Study,
    StudyFile, TrainingSection, VehicleSection,
};
pub use training::{
    NoHooks, PeriodicEval, RunOutcome, RunSpec, StopReason, TrainHooks, evaluate_policy, train, train_cohort,
    train_on,
};
