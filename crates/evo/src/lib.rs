//! # flyby-evo: multi-objective evolution
//!
//! NSGA-II (Deb et al. 2002) behind an ask/tell interface, for studies whose evaluations are slow,
//! remote and fallible (each FlyBy candidate trains its own controller):
//!
//! - [`Nsga2`]: fast non-dominated sorting, crowding distance, binary tournaments by Deb's
//!   feasibility rules, dominance, rank and crowding; SBX and polynomial mutation in pymoo 0.6's
//!   variants; elitist selection; duplicate elimination. Continuous and integer
//!   [`Variable`]s; constraints as `g <= 0`; failed evaluations kept as the worst infeasible
//!   candidates with their reason. The whole state is serde-serializable and resumes exactly.
//! - [`indicators`]: exact hypervolume (2-D and 3-D sweeps in O(n log n), slicing for more
//!   objectives), IGD, GD and the non-dominated filter.
//! - [`problems`]: ZDT1-4/6, DTLZ1-4, BNH and TNK with analytic true fronts.
//!
//! ```
//! use flyby_evo::{EvalResult, Nsga2, Nsga2Config, Spec, Variable};
//! let spec = Spec::minimize(vec![Variable::continuous("x", -2.0, 2.0), Variable::integer("n", 1, 4)], 2);
//! let mut opt = Nsga2::new(spec, Nsga2Config { population: 20, ..Default::default() }, 7).unwrap();
//! while opt.generation() < 10 {
//!     let results = opt
//!         .ask(usize::MAX)
//!         .into_iter()
//!         .map(|c| EvalResult::objectives(c.id, vec![c.x[0] * c.x[0] + c.x[1], (c.x[0] - 1.0).powi(2)]))
//!         .collect();
//!     opt.tell(results).unwrap();
//! }
//! assert!(opt.front().iter().all(|i| i.x[1] == 1.0));
//! ```
//!
//! The crate depends on serde, thiserror, rand / rand_chacha and tracing only: no I/O, no
//! threads (evaluating a batch, in parallel or remotely, is the caller's business). Quality
//! and speed against pymoo are in BENCHMARKS.md ("Evolution").
//!
//! # Algorithm
//! NSGA-II in pymoo 0.6.2's conventions. Uniform initial sampling (integers uniform over
//! their range). **Mating:** binary tournaments over concatenated random permutations of the
//! population, decided by Deb's feasibility rules (feasible beats infeasible, lower total
//! violation beats higher, failures last), then Pareto dominance, then rank, then crowding
//! distance, then a fair coin. pymoo skips the rank step; the issue asks for it, so it is the
//! default, and `Nsga2Config::tournament_rank = false` gives pymoo's rule (the rank step is as
//! good or better on most test problems but lets DTLZ4 collapse onto a corner in some runs).
//! **SBX** (eta 15): applied to a mating with probability 0.9, to each variable with
//! probability 0.5, the bounded form with separate spread factors towards each bound,
//! children exchanged per variable with probability 0.5, variables closer than 1e-14 not
//! crossed, results clamped. **Polynomial mutation** (eta 20): pymoo's bounded variant,
//! applied to a child with probability 0.9 (pymoo's `PM` default) and to each variable with
//! probability min(0.5, 1/n). **Survival:** feasible candidates by non-dominated fronts (the
//! efficient non-dominated sort of Zhang et al. 2015: binary search over fronts for two
//! objectives, sequential scan otherwise; the fronts are Deb's), the split front truncated
//! by crowding distance with random tie-breaking; remaining places go to infeasible
//! candidates by increasing violation, failures last.
//!
//! **Crowding** follows pymoo's `calc_crowding_distance` with duplicate filtering (pymoo
//! 0.6.2's NSGA-II default does not filter, so a duplicate of a boundary point gets infinity
//! there, 0 here): repeated objective vectors get 0, a front of at most two points is all
//! boundary, an objective with zero range adds nothing, and ties in an objective are ordered
//! by index (pymoo's stable argsort on the unsorted front) when choosing the extremes; this
//! tie rule matters on DTLZ2, where many points share f = 0 at the bounds. **Duplicate
//! elimination:** a child whose genes equal (bitwise, +0 = -0) a population member or an
//! earlier child is re-bred, up to 100 rounds, after which duplicates are accepted with a
//! `warn`. Generations count like pymoo's `n_gen`: the evaluated initial population is
//! generation 1, so pop x generations evaluations.
//!
//! **Integers** (e.g. blade count): operators act on the relaxation
//! `[lower - 0.5, upper + 0.5]`, the result is rounded to the nearest integer and clamped, so
//! the end values are as likely as inner ones. Mutation is integer-aware: a mutated integer
//! that rounds back to its old value moves one step in the direction of the perturbation
//! (the other way at a bound), so a chosen mutation always changes it. Integer genes are
//! exact integral `f64`s; bounds beyond +-2^53, or whose difference overflows, are refused.
//!
//! # Constraints and failures
//! A result carries objective values (raw, in each objective's declared `Sense`; maximised
//! ones are negated internally) and constraint values `g` with `g <= 0` satisfied; the total
//! violation is `sum(max(0, g))`. A failed evaluation (`Outcome::Failed { reason }`: training
//! diverged, worker lost for good) is kept as an infeasible candidate worse than every finite
//! violation, with its reason stored on the `Individual`; it is ranked and can survive when
//! nothing better exists, is never dropped before selection, and is never in `front()`. NaN
//! or infinite objectives or constraints are refused (report a failure instead), so no NaN
//! or infinity enters the state.
//!
//! # Ask / tell
//! Each generation has one batch (the initial population, then `offspring` children).
//! `ask(n)` hands out up to `n` candidates of the batch (ids unique and increasing) and
//! returns fewer, or none, once the batch is handed out; `tell(results)` takes results in any
//! order and grouping. The last result of a batch triggers selection and breeds the next
//! batch at once, so a study depends only on the seed and the results, never on how asks
//! and tells were split (tested). `tell` is atomic: an unknown, not-yet-asked, stale or
//! repeated id, a wrong number of objectives or constraints, or a non-finite value returns
//! an `EvoError` naming the candidate, index and rule, and applies nothing. `pending()` lists
//! candidates handed out without a result, for re-dispatch after a restart.
//! `Nsga2::with_initial_designs` seeds the initial population with given designs (a baseline
//! airframe, the best of an earlier study), each checked against the space, the rest random.
//!
//! # State format
//! `Nsga2` serializes (serde) to one object: `format_version` (1), `spec` (variables with
//! name, kind and bounds; objective senses; constraint count), `config`, `seed`, `rng`
//! (ChaCha8 key as 64 hex digits, stream, word position as two u64 halves), `next_id`,
//! `generation`, `evaluations`, `failures`, `population` (individuals: id, generation, genes,
//! raw objectives or null, constraint values, violation, failure reason, rank, crowding),
//! `batch`, `handed_out`, `results` (one slot per batch member). Boundary crowding is stored
//! as `f64::MAX`, not infinity, so JSON can carry it. Deserializing validates every invariant
//! (genes in their domains, lengths, finiteness, id ranges, batch consistency) and fails with
//! `EvoError::CorruptState` naming the rule. A resumed study continues bit for bit (tested
//! through JSON mid-batch). Exactness needs every f64 to round-trip: serde_json's default
//! float parser may be one ulp off, so whoever stores the state as JSON must enable
//! serde_json's `float_roundtrip` feature (the crate's tests do) or use a binary format.
//!
//! # Indicators
//! Exact hypervolume (minimisation; points not strictly better than the reference in every
//! objective contribute nothing): 2-D sort and sweep; 3-D sweep along the third objective
//! with the 2-D staircase in a `BTreeMap` and its area updated on insertion (Fonseca,
//! Paquete and Lopez-Ibanez 2006), both O(n log n); 4 and more objectives by slicing along
//! the last objective down to the 3-D sweep (HSO), O(n^(m-2) log n), checked against
//! inclusion-exclusion and a grid-cell count. IGD and GD are mean Euclidean distances
//! (reference front to set, set to front). The non-dominated filter keeps the first of
//! identical points.
//!
//! # Test problems
//! `problems::by_name`: ZDT1-3 (30 variables), ZDT4 and ZDT6 (10), DTLZ1 (7 variables,
//! k = 5), DTLZ2-4 (12 variables, k = 10), all 3-objective; BNH and TNK with two constraints
//! each. Fronts are sampled analytically: ZDT with g = 1 (ZDT3 cut to its five pieces by the
//! non-dominated filter; ZDT6 from f1 = 0.2807753191, found by golden-section search), DTLZ on
//! Das-Dennis points of the simplex (DTLZ1, scaled by 0.5) or the unit sphere, BNH on
//! x1 = x2 in [0, 3] then x2 = 3, x1 in [3, 5], TNK on the curve g1 = 0
//! (`x = r(t) (sin t, cos t)`, `r^2 = 1 + 0.1 cos 16t`) inside g2 and non-dominated.
//! Hypervolume references: 1.1 per objective, except BNH (140, 55) and TNK (1.2, 1.2), chosen
//! just outside their fronts.

mod error;
pub mod indicators;
mod nsga2;
mod operators;
pub mod problems;
mod rng;
pub mod sort;
mod space;

pub use error::EvoError;
pub use indicators::{gd, hypervolume, igd, non_dominated};
pub use nsga2::{
    BOUNDARY_CROWDING, Candidate, EvalResult, Individual, MAX_NSGA2_POPULATION, Nsga2, Nsga2Config, Outcome,
    STATE_FORMAT_VERSION, Sense, Spec, Told,
};
pub use problems::Problem;
pub use space::{Variable, validate_space};

/// Runs a test problem for `generations` generations (the initial population counts as the first,
/// as in pymoo, so `population * generations` evaluations with the default offspring count).
pub fn optimize(
    problem: &dyn Problem,
    config: Nsga2Config,
    seed: u64,
    generations: u64,
) -> Result<Nsga2, EvoError> {
    let mut opt = Nsga2::new(problem.spec(), config, seed)?;
    while opt.generation() < generations {
        let results = opt
            .ask(usize::MAX)
            .into_iter()
            .map(|c| {
                let (f, g) = problem.evaluate(&c.x);
                EvalResult::constrained(c.id, f, g)
            })
            .collect();
        opt.tell(results)?;
    }
    Ok(opt)
}

/// Objective vectors (raw) of the optimizer's current front.
pub fn front_objectives(opt: &Nsga2) -> Vec<Vec<f64>> {
    opt.front()
        .into_iter()
        .filter_map(|i| i.objectives.clone())
        .collect()
}
