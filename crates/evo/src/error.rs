//! Errors of the optimizer and the indicators. Every variant names the item (variable, candidate id,
//! objective or constraint index) and the rule that was broken; none of them leaves the optimizer
//! in a changed state (a rejected `tell` applies nothing).

/// Everything that can go wrong in `flyby-evo` on bad input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvoError {
    /// The search space has no variables.
    #[error("search space: no variables (rule: at least one decision variable)")]
    NoVariables,
    /// A bound is NaN or infinite.
    #[error("variable {index} `{name}`: {which} bound {value} is not finite (rule: finite bounds)")]
    NonFiniteBound {
        index: usize,
        name: String,
        which: &'static str,
        value: f64,
    },
    /// Lower bound above upper bound.
    #[error("variable {index} `{name}`: lower bound {lower} > upper bound {upper} (rule: lower <= upper)")]
    InvertedBounds {
        index: usize,
        name: String,
        lower: f64,
        upper: f64,
    },
    /// Bounds so far apart that their difference overflows f64.
    #[error(
        "variable {index} `{name}`: bounds [{lower}, {upper}] too wide (rule: upper - lower must be a finite f64)"
    )]
    BoundRangeTooWide {
        index: usize,
        name: String,
        lower: f64,
        upper: f64,
    },
    /// Integer bounds that f64 cannot hold exactly.
    #[error(
        "variable {index} `{name}`: integer bound {value} outside +-2^53 (rule: integers exactly representable)"
    )]
    IntegerBoundTooLarge { index: usize, name: String, value: i64 },
    /// An initial design that does not fit the search space.
    #[error("initial design {index}: variable `{variable}` value {value} (rule: {rule})")]
    BadDesign {
        index: usize,
        variable: String,
        value: f64,
        rule: &'static str,
    },
    /// No objectives were declared.
    #[error("objectives: none declared (rule: at least one objective)")]
    NoObjectives,
    /// An invalid configuration value.
    #[error("config field `{field}` = {value}: {rule}")]
    InvalidConfig {
        field: &'static str,
        value: f64,
        rule: &'static str,
    },
    /// `tell` got a result whose id is not an outstanding candidate of the current generation.
    #[error(
        "result for candidate {id}: never asked in the current generation (rule: tell only ids returned by ask and not yet told)"
    )]
    UnknownCandidate { id: u64 },
    /// A result's fidelity outside (0, 1].
    #[error("result for candidate {id}: fidelity {value} (rule: in (0, 1], 1 for a complete evaluation)")]
    Fidelity { id: u64, value: f64 },
    /// `tell` got two results for one candidate (in one call or across calls).
    #[error("result for candidate {id}: told twice (rule: one result per candidate)")]
    DuplicateResult { id: u64 },
    /// Wrong objective vector length.
    #[error(
        "result for candidate {id}: {got} objectives, expected {expected} (rule: one value per objective)"
    )]
    ObjectiveCount { id: u64, expected: usize, got: usize },
    /// NaN or infinite objective.
    #[error(
        "result for candidate {id}: objective {index} is {value} (rule: objectives finite; report a failed evaluation instead)"
    )]
    NonFiniteObjective { id: u64, index: usize, value: f64 },
    /// Wrong constraint vector length.
    #[error(
        "result for candidate {id}: {got} constraint values, expected {expected} (rule: one value per constraint)"
    )]
    ConstraintCount { id: u64, expected: usize, got: usize },
    /// NaN or infinite constraint value.
    #[error(
        "result for candidate {id}: constraint {index} is {value} (rule: constraint values finite; report a failed evaluation instead)"
    )]
    NonFiniteConstraint { id: u64, index: usize, value: f64 },
    /// A deserialized state breaks an invariant.
    #[error("optimizer state: {0}")]
    CorruptState(String),
    /// An indicator that needs points got an empty set.
    #[error("indicator input: {what} is empty (rule: at least one point)")]
    EmptySet { what: &'static str },
    /// Indicator input: points of different dimension, or a non-finite coordinate.
    #[error("indicator input: point {index} {problem} (rule: {rule})")]
    BadPoint {
        index: usize,
        problem: String,
        rule: &'static str,
    },
}
