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
