//! NSGA-II (Deb, Pratap, Agarwal and Meyarivan 2002) behind an ask/tell interface.
//!
//! The optimizer is generational. Each generation has one *batch* of candidates (the random initial
//! population first, then `offspring` children per generation). [`Nsga2::ask`] hands out candidates
//! of the current batch; [`Nsga2::tell`] takes their results in any order and in any grouping. When
//! the last result of a batch arrives, environmental selection runs and the next batch is bred at
//! once, so the whole sequence depends only on the seed and the results, never on how the caller
//! split its asks and tells. The complete state, including the random stream's position, is
//! serde-serializable; a deserialized optimizer continues exactly where the original would have.

use std::collections::HashSet;
use std::hash::{BuildHasherDefault, Hasher};

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::EvoError;
use crate::operators::{polynomial_mutation, sbx};
use crate::rng::StudyRng;
use crate::sort::{Dominance, crowding_distance, dominance, non_dominated_sort};
use crate::space::{Variable, validate_space};

/// Version of the serialized state layout.
pub const STATE_FORMAT_VERSION: u32 = 1;

/// Crowding distance stored for boundary points (mathematically `+inf`; kept finite so that every
/// serde format, JSON included, can carry it).
pub const BOUNDARY_CROWDING: f64 = f64::MAX;

/// Maximum rounds of re-breeding to replace duplicate children (pymoo's `n_max_iterations`).
const MAX_MATING_ROUNDS: usize = 100;

/// Multiply-rotate hasher (the Firefox/rustc "Fx" scheme) for design keys: the duplicate check
/// hashes every child, and SipHash's flood resistance buys nothing for our own numbers.
#[derive(Default, Clone, Copy)]
struct FxHasher(u64);

impl Hasher for FxHasher {
    fn write(&mut self, bytes: &[u8]) {
        let mut chunks = bytes.chunks_exact(8);
        for c in &mut chunks {
            self.write_u64(u64::from_le_bytes(c.try_into().expect("8 bytes")));
        }
        for &b in chunks.remainder() {
            self.write_u64(b as u64);
        }
    }

    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }

    fn write_usize(&mut self, x: usize) {
        self.write_u64(x as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

type FxSet<T> = HashSet<T, BuildHasherDefault<FxHasher>>;

/// Whether an objective is minimised or maximised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sense {
    Minimize,
    Maximize,
}

/// What is optimised: the decision variables, the objectives and the number of constraints
/// (each told as a value `g` with `g <= 0` satisfied).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spec {
    pub variables: Vec<Variable>,
    pub objectives: Vec<Sense>,
    pub n_constraints: usize,
}

impl Spec {
    /// All objectives minimised, no constraints.
    pub fn minimize(variables: Vec<Variable>, n_objectives: usize) -> Self {
        Self {
            variables,
            objectives: vec![Sense::Minimize; n_objectives],
            n_constraints: 0,
        }
    }

    /// Checks the variables and that there is at least one objective.
    pub fn validate(&self) -> Result<(), EvoError> {
        validate_space(&self.variables)?;
        if self.objectives.is_empty() {
            return Err(EvoError::NoObjectives);
        }
        Ok(())
    }
}

/// Largest `population` (and `offspring`) of [`Nsga2Config`]: non-dominated sorting is
/// quadratic in the number of candidates, and each FlyBy candidate trains its own controller,
/// so 10^5 is far beyond any study; requests above it are refused before anything is allocated.
pub const MAX_NSGA2_POPULATION: usize = 100_000;

/// NSGA-II settings. The defaults are Deb et al.'s and pymoo 0.6's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Nsga2Config {
    /// Population size kept by environmental selection.
    pub population: usize,
    /// Children bred per generation; `None` means `population`.
    pub offspring: Option<usize>,
    /// Probability that a mating applies SBX at all (else the children copy the parents).
    pub crossover_prob: f64,
    /// SBX distribution index.
    pub crossover_eta: f64,
    /// Probability that SBX crosses a given variable.
    pub crossover_var_prob: f64,
    /// Probability that a child goes through polynomial mutation at all (pymoo 0.6's `PM` default
    /// is 0.9).
    pub mutation_prob: f64,
    /// Polynomial mutation distribution index.
    pub mutation_eta: f64,
    /// Probability that a variable mutates; `None` means `min(0.5, 1 / n_variables)`.
    pub mutation_var_prob: Option<f64>,
    /// Re-breed children that repeat a population member or another child (exact equality).
    pub eliminate_duplicates: bool,
    /// Compare the non-dominated rank in a tournament between two feasible candidates neither
    /// of which dominates the other (Deb et al. 2002's crowded comparison, the default); `false`
    /// goes straight to crowding distance, as pymoo 0.6's NSGA-II does. On DTLZ4 the rank step
    /// lets the population collapse onto a corner more often (BENCHMARKS.md).
    pub tournament_rank: bool,
}

impl Default for Nsga2Config {
    fn default() -> Self {
        Self {
            population: 100,
            offspring: None,
            crossover_prob: 0.9,
            crossover_eta: 15.0,
            crossover_var_prob: 0.5,
            mutation_prob: 0.9,
            mutation_eta: 20.0,
            mutation_var_prob: None,
            eliminate_duplicates: true,
            tournament_rank: true,
        }
    }
}

impl Nsga2Config {
    /// Checks ranges: population in 2..=[`MAX_NSGA2_POPULATION`], offspring in 1..=[`MAX_NSGA2_POPULATION`],
    /// probabilities in [0, 1], etas finite >= 0 (NaN is refused everywhere).
    pub fn validate(&self) -> Result<(), EvoError> {
        let bad = |field, value: f64, rule| Err(EvoError::InvalidConfig { field, value, rule });
        if self.population < 2 {
            return bad("population", self.population as f64, "must be at least 2");
        }
        if self.population > MAX_NSGA2_POPULATION {
            return bad("population", self.population as f64, "must be at most 100000");
        }
        if self.offspring == Some(0) {
            return bad("offspring", 0.0, "must be at least 1");
        }
        if let Some(n) = self.offspring
            && n > MAX_NSGA2_POPULATION
        {
            return bad("offspring", n as f64, "must be at most 100000");
        }
        let probs = [
            ("crossover_prob", self.crossover_prob),
            ("crossover_var_prob", self.crossover_var_prob),
            ("mutation_prob", self.mutation_prob),
            ("mutation_var_prob", self.mutation_var_prob.unwrap_or(0.0)),
        ];
        for (field, p) in probs {
            if !(0.0..=1.0).contains(&p) {
                // NaN is not contained either
                return bad(field, p, "must be a probability in [0, 1]");
            }
        }
        for (field, eta) in [
            ("crossover_eta", self.crossover_eta),
            ("mutation_eta", self.mutation_eta),
        ] {
            if !eta.is_finite() || eta < 0.0 {
                return bad(field, eta, "must be finite and >= 0");
            }
        }
        Ok(())
    }

    fn n_offspring(&self) -> usize {
        self.offspring.unwrap_or(self.population)
    }
}

/// A design to evaluate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Unique within the study, increasing.
    pub id: u64,
    /// Generation whose batch it belongs to (0 = initial population).
    pub generation: u64,
    /// One value per variable; integers hold integral values.
    pub x: Vec<f64>,
    /// Ids of the two population members it was bred from (the mating's first parent first);
    /// empty for the initial population. A caller may start the candidate's evaluation from
    /// a relative's (a warm start): which parent is its business.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parents: Vec<u64>,
}

/// What an evaluation produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum Outcome {
    /// Objective values (raw, in each objective's own sense) and constraint values (`g <= 0` is
    /// satisfied; one per declared constraint).
    Evaluated {
        objectives: Vec<f64>,
        constraints: Vec<f64>,
    },
    /// The evaluation could not produce a result (training diverged, worker lost for good). The
    /// candidate is kept as infeasible, worse than every candidate with a finite violation.
    Failed { reason: String },
}

/// The result for one candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    pub id: u64,
    pub outcome: Outcome,
    /// How fully the candidate was evaluated, in (0, 1]: 1 for a complete evaluation, less for
    /// one stopped early (a candidate raced out at a lower rung, [`Nsga2::race`]). Selection
    /// compares candidates at equal fidelity by Pareto dominance and ranks a feasible one of
    /// higher fidelity before every feasible one of lower fidelity.
    #[serde(default = "full_fidelity", skip_serializing_if = "is_full_fidelity")]
    pub fidelity: f64,
}

fn full_fidelity() -> f64 {
    1.0
}

fn is_full_fidelity(f: &f64) -> bool {
    *f == 1.0
}

impl EvalResult {
    /// Objectives of an unconstrained problem.
    pub fn objectives(id: u64, objectives: Vec<f64>) -> Self {
        Self {
            id,
            outcome: Outcome::Evaluated {
                objectives,
                constraints: Vec::new(),
            },
            fidelity: 1.0,
        }
    }

    /// Objectives and constraint values.
    pub fn constrained(id: u64, objectives: Vec<f64>, constraints: Vec<f64>) -> Self {
        Self {
            id,
            outcome: Outcome::Evaluated {
                objectives,
                constraints,
            },
            fidelity: 1.0,
        }
    }

    /// A failed evaluation.
    pub fn failed(id: u64, reason: impl Into<String>) -> Self {
        Self {
            id,
            outcome: Outcome::Failed {
                reason: reason.into(),
            },
            fidelity: 1.0,
        }
    }

    /// The same result at evaluation fidelity `fidelity` (in (0, 1]; see [`EvalResult::fidelity`]).
    pub fn with_fidelity(mut self, fidelity: f64) -> Self {
        self.fidelity = fidelity;
        self
    }
}

/// An evaluated candidate in the population.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Individual {
    pub id: u64,
    pub generation: u64,
    pub x: Vec<f64>,
    /// Raw objective values as told; `None` for a failed evaluation.
    pub objectives: Option<Vec<f64>>,
    /// Constraint values as told (empty for a failure).
    pub constraints: Vec<f64>,
    /// Total constraint violation `sum(max(0, g))`; 0 for a failure (see `failure`).
    pub violation: f64,
    /// Why the evaluation failed, if it did.
    pub failure: Option<String>,
    /// Constrained-domination rank after the last selection (0 = best front).
    pub rank: usize,
    /// Crowding distance within its front ([`BOUNDARY_CROWDING`] at the extremes, 0 if infeasible).
    pub crowding: f64,
    /// Evaluation fidelity as told ([`EvalResult::fidelity`]; 1 for a complete evaluation).
    #[serde(default = "full_fidelity", skip_serializing_if = "is_full_fidelity")]
    pub fidelity: f64,
}

impl Individual {
    /// Candidate `cand` as told `outcome` at `fidelity` (rank and crowding unset).
    fn told(cand: &Candidate, outcome: Outcome, fidelity: f64) -> Individual {
        let (objectives, constraints, failure) = match outcome {
            Outcome::Evaluated {
                objectives,
                constraints,
            } => (Some(objectives), constraints, None),
            Outcome::Failed { reason } => (None, Vec::new(), Some(reason)),
        };
        Individual {
            id: cand.id,
            generation: cand.generation,
            x: cand.x.clone(),
            violation: constraints.iter().map(|g| g.max(0.0)).sum(),
            objectives,
            constraints,
            failure,
            rank: 0,
            crowding: 0.0,
            fidelity,
        }
    }

    /// Evaluated with zero total violation.
    pub fn is_feasible(&self) -> bool {
        self.failure.is_none() && self.violation == 0.0
    }

    /// Deb's feasibility key: feasible < infeasible by violation < failed.
    fn infeasibility(&self) -> (bool, f64) {
        (self.failure.is_some(), self.violation)
    }
}

/// Summary of one accepted `tell`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Told {
    /// Results accepted in this call.
    pub accepted: usize,
    /// Whether this call completed the batch (selection ran, a new batch is ready).
    pub generation_completed: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct State {
    format_version: u32,
    spec: Spec,
    config: Nsga2Config,
    seed: u64,
    rng: StudyRng,
    next_id: u64,
    /// Completed generations (selections run).
    generation: u64,
    evaluations: u64,
    failures: u64,
    population: Vec<Individual>,
    batch: Vec<Candidate>,
    /// Candidates of `batch` handed out by `ask` (a prefix of it).
    handed_out: usize,
    /// Results received, aligned with `batch`.
    results: Vec<Option<Individual>>,
}

/// The NSGA-II optimizer (ask/tell). Serialize it to save a study; deserializing validates the
/// state's invariants.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(transparent)]
pub struct Nsga2 {
    s: State,
}

impl<'de> Deserialize<'de> for Nsga2 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = State::deserialize(d)?;
        let opt = Nsga2 { s };
        opt.check_state().map_err(serde::de::Error::custom)?;
        Ok(opt)
    }
}

impl Nsga2 {
    /// A new study. The initial batch (uniform random, duplicates removed) is ready for `ask`.
    pub fn new(spec: Spec, config: Nsga2Config, seed: u64) -> Result<Self, EvoError> {
        Self::with_initial_designs(spec, config, seed, Vec::new())
    }

    /// A new study whose initial population starts with `designs` (a baseline airframe, the best
    /// of an earlier study), filled up with uniform random designs. Each design must have one value
    /// per variable, inside its bounds (integral for integers); at most `population` designs;
    /// repeated designs are kept once.
    pub fn with_initial_designs(
        spec: Spec,
        config: Nsga2Config,
        seed: u64,
        designs: Vec<Vec<f64>>,
    ) -> Result<Self, EvoError> {
        spec.validate()?;
        config.validate()?;
        if designs.len() > config.population {
            return Err(EvoError::InvalidConfig {
                field: "initial designs",
                value: designs.len() as f64,
                rule: "at most `population` initial designs",
            });
        }
        for (index, x) in designs.iter().enumerate() {
            if x.len() != spec.variables.len() {
                return Err(EvoError::BadDesign {
                    index,
                    variable: String::new(),
                    value: x.len() as f64,
                    rule: "one value per variable",
                });
            }
            if let Some((v, &value)) = spec.variables.iter().zip(x).find(|(v, xi)| !v.contains(**xi)) {
                return Err(EvoError::BadDesign {
                    index,
                    variable: v.name().to_string(),
                    value,
                    rule: "inside the variable's bounds, integral for integers",
                });
            }
        }
        let mut opt = Nsga2 {
            s: State {
                format_version: STATE_FORMAT_VERSION,
                spec,
                config,
                seed,
                rng: StudyRng::seed_from_u64(seed),
                next_id: 0,
                generation: 0,
                evaluations: 0,
                failures: 0,
                population: Vec::new(),
                batch: Vec::new(),
                handed_out: 0,
                results: Vec::new(),
            },
        };
        let xs = opt.initial_designs(designs);
        opt.install_batch(xs.into_iter().map(|x| (x, Vec::new())).collect());
        Ok(opt)
    }

    /// The problem description.
    pub fn spec(&self) -> &Spec {
        &self.s.spec
    }

    /// The settings.
    pub fn config(&self) -> &Nsga2Config {
        &self.s.config
    }

    /// The seed the study started from.
    pub fn seed(&self) -> u64 {
        self.s.seed
    }

    /// Completed generations: 1 once the initial population is evaluated, `g` after `g - 1` rounds
    /// of breeding and selection (pymoo's `n_gen` counts the same way).
    pub fn generation(&self) -> u64 {
        self.s.generation
    }

    /// Results received (successes and failures).
    pub fn evaluations(&self) -> u64 {
        self.s.evaluations
    }

    /// Failed evaluations received.
    pub fn failures(&self) -> u64 {
        self.s.failures
    }

    /// The current population (after the last selection), best front first.
    pub fn population(&self) -> &[Individual] {
        &self.s.population
    }

    /// Feasible, non-dominated members of the population (the current Pareto front estimate).
    pub fn front(&self) -> Vec<&Individual> {
        self.s
            .population
            .iter()
            .filter(|i| i.is_feasible() && i.rank == 0)
            .collect()
    }

    /// Candidates of the current batch not yet handed out.
    pub fn available(&self) -> usize {
        self.s.batch.len() - self.s.handed_out
    }

    /// Candidates handed out but without a result yet (re-dispatch these after a restart).
    pub fn pending(&self) -> Vec<Candidate> {
        (0..self.s.handed_out)
            .filter(|&i| self.s.results[i].is_none())
            .map(|i| self.s.batch[i].clone())
            .collect()
    }

    /// Up to `n` candidates of the current batch. Returns fewer (possibly none) when the batch is
    /// exhausted; the next batch exists only once every handed-out candidate has a result.
    pub fn ask(&mut self, n: usize) -> Vec<Candidate> {
        let k = n.min(self.available());
        let out = self.s.batch[self.s.handed_out..self.s.handed_out + k].to_vec();
        self.s.handed_out += k;
        out
    }

    /// Takes results in any order. The call is atomic: if any result is invalid (unknown or
    /// already-told id, wrong number of objectives or constraints, NaN or infinite value), nothing
    /// is applied and the error names the first offending result.
    pub fn tell(&mut self, results: Vec<EvalResult>) -> Result<Told, EvoError> {
        let first_id = self.s.batch.first().map_or(self.s.next_id, |c| c.id);
        let mut seen = FxSet::default();
        for r in &results {
            let slot =
                r.id.checked_sub(first_id)
                    .map(|d| d as usize)
                    .filter(|&d| d < self.s.handed_out);
            let Some(slot) = slot else {
                return Err(EvoError::UnknownCandidate { id: r.id });
            };
            if self.s.results[slot].is_some() || !seen.insert(r.id) {
                return Err(EvoError::DuplicateResult { id: r.id });
            }
            self.check_outcome(r)?;
        }
        let accepted = results.len();
        for r in results {
            let slot = (r.id - first_id) as usize;
            let cand = &self.s.batch[slot];
            if let Outcome::Failed { reason } = &r.outcome {
                tracing::debug!(id = cand.id, %reason, "evaluation failed; kept as infeasible");
                self.s.failures += 1;
            }
            let ind = Individual::told(cand, r.outcome, r.fidelity);
            self.s.results[slot] = Some(ind);
            self.s.evaluations += 1;
        }
        let complete = self.s.handed_out == self.s.batch.len() && self.s.results.iter().all(Option::is_some);
        if complete {
            self.advance();
        }
        Ok(Told {
            accepted,
            generation_completed: complete,
        })
    }

    fn check_outcome(&self, r: &EvalResult) -> Result<(), EvoError> {
        let id = r.id;
        if !(r.fidelity > 0.0 && r.fidelity <= 1.0) {
            return Err(EvoError::Fidelity {
                id,
                value: r.fidelity,
            });
        }
        if let Outcome::Evaluated {
            objectives,
            constraints,
        } = &r.outcome
        {
            let expected = self.s.spec.objectives.len();
            if objectives.len() != expected {
                return Err(EvoError::ObjectiveCount {
                    id,
                    expected,
                    got: objectives.len(),
                });
            }
            if let Some((index, &value)) = objectives.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(EvoError::NonFiniteObjective { id, index, value });
            }
            let expected = self.s.spec.n_constraints;
            if constraints.len() != expected {
                return Err(EvoError::ConstraintCount {
                    id,
                    expected,
                    got: constraints.len(),
                });
            }
            if let Some((index, &value)) = constraints.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(EvoError::NonFiniteConstraint { id, index, value });
            }
        }
        Ok(())
    }

    fn min_forms(&self, inds: &[Individual]) -> Vec<f64> {
        min_forms(&self.s.spec.objectives, inds)
    }

    /// Selection over population + batch, then breed the next batch.
    fn advance(&mut self) {
        let mut merged = std::mem::take(&mut self.s.population);
        merged.extend(self.s.results.drain(..).map(|r| r.expect("batch complete")));
        let n_survive = self.s.config.population.min(merged.len());
        self.s.population = self.survive(merged, n_survive);
        self.s.generation += 1;
        let xs = self.offspring_designs();
        self.install_batch(xs);
        tracing::trace!(generation = self.s.generation, "nsga2 generation complete");
    }

    /// Elitist environmental selection with Deb's feasibility rules: feasible candidates by
    /// non-dominated rank, the split front by crowding distance (ties broken at random); remaining
    /// places go to infeasible candidates by increasing total violation, failures last.
    fn survive(&mut self, merged: Vec<Individual>, n_survive: usize) -> Vec<Individual> {
        survive(&self.s.spec.objectives, merged, n_survive, &mut self.s.rng.0)
    }

    /// Multi-objective racing within the current batch: of `results` (handed-out candidates of
    /// this batch, each told at the same rung), the ids of the `keep` best by the selection
    /// NSGA-II itself uses ([`Nsga2::tell`]'s environmental selection: feasible first by
    /// non-dominated rank and crowding, then infeasible by violation, failures last), best
    /// first. Ties in crowding are broken by a random stream drawn from the study's seed, the
    /// generation and `salt` (the rung), not the optimizer's own, so racing changes nothing
    /// NSGA-II draws later and the same inputs give the same answer after a restart. Nothing
    /// is told: the results are told later, once, at the fidelity each candidate reached.
    pub fn race(&self, results: &[EvalResult], keep: usize, salt: u64) -> Result<Vec<u64>, EvoError> {
        let first_id = self.s.batch.first().map_or(self.s.next_id, |c| c.id);
        let mut seen = FxSet::default();
        let mut inds = Vec::with_capacity(results.len());
        for r in results {
            let slot =
                r.id.checked_sub(first_id)
                    .map(|d| d as usize)
                    .filter(|&d| d < self.s.handed_out)
                    .ok_or(EvoError::UnknownCandidate { id: r.id })?;
            if !seen.insert(r.id) {
                return Err(EvoError::DuplicateResult { id: r.id });
            }
            self.check_outcome(r)?;
            let cand = &self.s.batch[slot];
            // one rung: every result compares at the same fidelity
            let ind = Individual::told(cand, r.outcome.clone(), 1.0);
            inds.push(ind);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            self.s.seed ^ self.s.generation.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.rotate_left(32),
        );
        let keep = keep.min(inds.len());
        Ok(survive(&self.s.spec.objectives, inds, keep, &mut rng)
            .into_iter()
            .map(|i| i.id)
            .collect())
    }

    fn install_batch(&mut self, xs: Vec<(Vec<f64>, Vec<u64>)>) {
        let generation = self.s.generation;
        self.s.batch = xs
            .into_iter()
            .map(|(x, parents)| {
                let id = self.s.next_id;
                self.s.next_id += 1;
                Candidate {
                    id,
                    generation,
                    x,
                    parents,
                }
            })
            .collect();
        self.s.handed_out = 0;
        self.s.results = vec![None; self.s.batch.len()];
    }

    fn key(x: &[f64]) -> Vec<u64> {
        // +0.0 and -0.0 are the same design.
        x.iter()
            .map(|v| if *v == 0.0 { 0 } else { v.to_bits() })
            .collect()
    }

    fn initial_designs(&mut self, given: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
        let n = self.s.config.population;
        let mut seen = FxSet::default();
        let mut out = Vec::with_capacity(n);
        for x in given {
            if seen.insert(Self::key(&x)) {
                out.push(x);
            }
        }
        let mut spare = Vec::new();
        let mut attempts = 0;
        while out.len() < n && attempts < n * MAX_MATING_ROUNDS {
            attempts += 1;
            let x: Vec<f64> = self
                .s
                .spec
                .variables
                .iter()
                .map(|v| v.sample(&mut self.s.rng.0))
                .collect();
            if !self.s.config.eliminate_duplicates || seen.insert(Self::key(&x)) {
                out.push(x);
            } else if spare.len() < n {
                spare.push(x);
            }
        }
        if out.len() < n {
            tracing::warn!(
                unique = out.len(),
                wanted = n,
                "search space too small for distinct designs"
            );
        }
        // A space too small for n distinct designs: fill with repeats.
        out.extend(spare.into_iter().take(n - out.len()));
        out
    }

    /// Binary tournament by Deb's feasibility rules, then Pareto dominance, then rank (unless
    /// `tournament_rank` is off), then crowding distance, then a fair coin.
    fn tournament_winner(&mut self, f: &[&[f64]], a: usize, b: usize) -> usize {
        let pop = &self.s.population;
        let (ia, ib) = (&pop[a], &pop[b]);
        let coin = |rng: &mut StudyRng| if rng.0.random::<bool>() { a } else { b };
        if !ia.is_feasible() || !ib.is_feasible() {
            let (ka, kb) = (ia.infeasibility(), ib.infeasibility());
            return if ka < kb {
                a
            } else if kb < ka {
                b
            } else {
                coin(&mut self.s.rng)
            };
        }
        if ia.fidelity != ib.fidelity {
            return if ia.fidelity > ib.fidelity { a } else { b };
        }
        match dominance(f[a], f[b]) {
            Dominance::Dominates => return a,
            Dominance::Dominated => return b,
            Dominance::Neither => {}
        }
        if self.s.config.tournament_rank && ia.rank != ib.rank {
            return if ia.rank < ib.rank { a } else { b };
        }
        if ia.crowding != ib.crowding {
            return if ia.crowding > ib.crowding { a } else { b };
        }
        coin(&mut self.s.rng)
    }

    /// `2 * n_matings` parents chosen by binary tournaments over random permutations of the
    /// population (every member enters tournaments equally often, as in pymoo).
    fn select_parents(&mut self, f: &[&[f64]], n_matings: usize) -> Vec<usize> {
        let n = self.s.population.len();
        let needed = 4 * n_matings;
        let mut entrants = Vec::with_capacity(needed + n);
        while entrants.len() < needed {
            let mut perm: Vec<usize> = (0..n).collect();
            perm.shuffle(&mut self.s.rng.0);
            entrants.extend(perm);
        }
        (0..2 * n_matings)
            .map(|t| self.tournament_winner(f, entrants[2 * t], entrants[2 * t + 1]))
            .collect()
    }

    /// The next batch's designs, each with the ids of its two parents.
    fn offspring_designs(&mut self) -> Vec<(Vec<f64>, Vec<u64>)> {
        let n = self.s.config.n_offspring();
        let cfg = self.s.config.clone();
        let n_var = self.s.spec.variables.len();
        let pm_prob = cfg
            .mutation_var_prob
            .unwrap_or_else(|| (1.0 / n_var as f64).min(0.5));
        let flat = self.min_forms(&self.s.population);
        let f: Vec<&[f64]> = flat.chunks_exact(self.s.spec.objectives.len()).collect();
        let mut seen: FxSet<Vec<u64>> = FxSet::with_capacity_and_hasher(4 * n + 16, Default::default());
        seen.extend(self.s.population.iter().map(|i| Self::key(&i.x)));
        let mut out: Vec<(Vec<f64>, Vec<u64>)> = Vec::with_capacity(n);
        let mut spare: Vec<(Vec<f64>, Vec<u64>)> = Vec::new();
        for _ in 0..MAX_MATING_ROUNDS {
            let remaining = n - out.len();
            let n_matings = remaining.div_ceil(2);
            let parents = self.select_parents(&f, n_matings);
            let vars = &self.s.spec.variables;
            let rng = &mut self.s.rng.0;
            for m in 0..n_matings {
                let (i1, i2) = (
                    &self.s.population[parents[2 * m]],
                    &self.s.population[parents[2 * m + 1]],
                );
                let ids = vec![i1.id, i2.id];
                let (p1, p2) = (&i1.x, &i2.x);
                let (mut c1, mut c2) = if rng.random::<f64>() < cfg.crossover_prob {
                    sbx(vars, p1, p2, cfg.crossover_eta, cfg.crossover_var_prob, rng)
                } else {
                    (p1.clone(), p2.clone())
                };
                for c in [&mut c1, &mut c2] {
                    if rng.random::<f64>() < cfg.mutation_prob {
                        polynomial_mutation(vars, c, cfg.mutation_eta, pm_prob, rng);
                    }
                }
                for c in [c1, c2] {
                    if out.len() < n && (!cfg.eliminate_duplicates || seen.insert(Self::key(&c))) {
                        out.push((c, ids.clone()));
                    } else if spare.len() < n {
                        spare.push((c, ids.clone()));
                    }
                }
            }
            if out.len() == n {
                return out;
            }
        }
        tracing::warn!(
            unique = out.len(),
            wanted = n,
            "could not breed enough distinct children; accepting duplicates"
        );
        out.extend(spare.into_iter().take(n - out.len()));
        out
    }

    /// Validates a (deserialized) state.
    fn check_state(&self) -> Result<(), EvoError> {
        let s = &self.s;
        let bad = |msg: String| Err(EvoError::CorruptState(msg));
        if s.format_version != STATE_FORMAT_VERSION {
            return bad(format!(
                "format_version {} not supported (rule: format_version = {STATE_FORMAT_VERSION})",
                s.format_version
            ));
        }
        s.spec.validate()?;
        s.config.validate()?;
        let n_obj = s.spec.objectives.len();
        let check_x = |what: &str, id: u64, x: &[f64]| -> Result<(), EvoError> {
            if x.len() != s.spec.variables.len() {
                return Err(EvoError::CorruptState(format!(
                    "{what} {id}: {} genes for {} variables (rule: one gene per variable)",
                    x.len(),
                    s.spec.variables.len()
                )));
            }
            for (v, &xi) in s.spec.variables.iter().zip(x) {
                if !v.contains(xi) {
                    return Err(EvoError::CorruptState(format!(
                        "{what} {id}: gene `{}` = {xi} outside its domain (rule: genes within bounds)",
                        v.name()
                    )));
                }
            }
            Ok(())
        };
        let check_ind = |ind: &Individual| -> Result<(), EvoError> {
            check_x("individual", ind.id, &ind.x)?;
            let ok_obj = match (&ind.objectives, &ind.failure) {
                (Some(f), None) => f.len() == n_obj && f.iter().all(|v| v.is_finite()),
                (None, Some(_)) => ind.constraints.is_empty(),
                _ => false,
            };
            let ok_g = ind.failure.is_some()
                || (ind.constraints.len() == s.spec.n_constraints
                    && ind.constraints.iter().all(|g| g.is_finite()));
            if !(ok_obj && ok_g && ind.violation.is_finite() && ind.violation >= 0.0) {
                return Err(EvoError::CorruptState(format!(
                    "individual {}: objectives, constraints, violation or failure inconsistent \
                     (rule: finite values of the declared lengths, or a failure without values)",
                    ind.id
                )));
            }
            if !(ind.fidelity > 0.0 && ind.fidelity <= 1.0) {
                return Err(EvoError::CorruptState(format!(
                    "individual {}: fidelity {} (rule: in (0, 1])",
                    ind.id, ind.fidelity
                )));
            }
            if ind.crowding.is_nan() || ind.crowding < 0.0 || ind.id >= s.next_id {
                return Err(EvoError::CorruptState(format!(
                    "individual {}: crowding {} or id out of range (rule: crowding >= 0, id < next_id)",
                    ind.id, ind.crowding
                )));
            }
            Ok(())
        };
        for ind in &s.population {
            check_ind(ind)?;
        }
        if s.results.len() != s.batch.len() || s.handed_out > s.batch.len() {
            return bad(
                "batch, results and handed_out disagree (rule: one result slot per batch member)".into(),
            );
        }
        let first = s.batch.first().map_or(s.next_id, |c| c.id);
        for (i, c) in s.batch.iter().enumerate() {
            if c.id != first + i as u64 || c.id >= s.next_id {
                return bad(format!(
                    "batch candidate {}: ids not consecutive (rule: batch ids consecutive)",
                    c.id
                ));
            }
            check_x("candidate", c.id, &c.x)?;
            if let Some(r) = &s.results[i] {
                if i >= s.handed_out || r.id != c.id {
                    return bad(format!(
                        "result {}: for a candidate not handed out (rule: results follow asks)",
                        r.id
                    ));
                }
                check_ind(r)?;
            }
        }
        if s.batch.is_empty() {
            return bad("empty batch (rule: a batch is always ready)".into());
        }
        Ok(())
    }
}

/// Elitist environmental selection with Deb's feasibility rules: feasible candidates by
/// fidelity (a higher one first, [`EvalResult::fidelity`]), then by non-dominated rank within
/// their fidelity, the split front by crowding distance (ties broken at random from `rng`);
/// remaining places go to infeasible candidates by increasing total violation, failures last.
/// Ranks count on across fidelities: a feasible candidate of lower fidelity ranks after every
/// feasible one of higher fidelity.
fn survive(
    senses: &[Sense],
    merged: Vec<Individual>,
    n_survive: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<Individual> {
    let (feasible, mut infeasible): (Vec<Individual>, Vec<Individual>) =
        merged.into_iter().partition(Individual::is_feasible);
    let mut survivors = Vec::with_capacity(n_survive);
    // fidelity tiers, highest first (a stable sort keeps the given order within a tier)
    let mut feasible = feasible;
    feasible.sort_by(|a, b| b.fidelity.total_cmp(&a.fidelity));
    let mut rank_base = 0;
    let mut start = 0;
    while start < feasible.len() && survivors.len() < n_survive {
        let tier_fid = feasible[start].fidelity;
        let end = start
            + feasible[start..]
                .iter()
                .take_while(|i| i.fidelity == tier_fid)
                .count();
        let tier: Vec<Individual> = feasible[start..end].to_vec();
        start = end;
        let flat = min_forms(senses, &tier);
        let refs: Vec<&[f64]> = flat.chunks_exact(senses.len()).collect();
        let room_total = n_survive - survivors.len();
        let fronts = non_dominated_sort(&refs, room_total);
        let mut take: Vec<(usize, usize, f64)> = Vec::with_capacity(room_total); // (index, rank, crowding)
        for (k, front) in fronts.iter().enumerate() {
            if take.len() >= room_total {
                break;
            }
            let pts: Vec<&[f64]> = front.iter().map(|&i| refs[i]).collect();
            let cd = crowding_distance(&pts);
            let room = room_total - take.len();
            if front.len() <= room {
                take.extend(front.iter().zip(&cd).map(|(&i, &c)| (i, rank_base + k, c)));
            } else {
                let mut order: Vec<usize> = (0..front.len()).collect();
                order.shuffle(rng);
                order.sort_by(|&a, &b| cd[b].total_cmp(&cd[a]));
                take.extend(order[..room].iter().map(|&j| (front[j], rank_base + k, cd[j])));
            }
        }
        rank_base += fronts.len();
        let mut slots: Vec<Option<Individual>> = tier.into_iter().map(Some).collect();
        for (i, rank, cd) in take {
            let mut ind = slots[i].take().expect("each index once");
            ind.rank = rank;
            ind.crowding = if cd.is_finite() { cd } else { BOUNDARY_CROWDING };
            survivors.push(ind);
        }
    }
    if survivors.len() < n_survive {
        infeasible.sort_by(|a, b| {
            let (fa, va) = a.infeasibility();
            let (fb, vb) = b.infeasibility();
            fa.cmp(&fb).then(va.total_cmp(&vb))
        });
        let mut rank = rank_base;
        let mut last: Option<(bool, f64)> = None;
        for mut ind in infeasible.into_iter().take(n_survive - survivors.len()) {
            let key = ind.infeasibility();
            if last.is_some_and(|l| l != key) {
                rank += 1;
            }
            last = Some(key);
            ind.rank = rank;
            ind.crowding = 0.0;
            survivors.push(ind);
        }
    }
    survivors
}

/// Objective vectors of `inds` in minimisation form (maximised objectives negated), flat,
/// one row of `senses.len()` per individual (zeros for a failure).
fn min_forms(senses: &[Sense], inds: &[Individual]) -> Vec<f64> {
    let mut out = Vec::with_capacity(inds.len() * senses.len());
    for ind in inds {
        match &ind.objectives {
            Some(f) => out.extend(
                f.iter()
                    .zip(senses)
                    .map(|(&v, s)| if *s == Sense::Maximize { -v } else { v }),
            ),
            None => out.extend(std::iter::repeat_n(0.0, senses.len())),
        }
    }
    out
}
