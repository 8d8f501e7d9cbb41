//! The search space: bounded continuous variables and bounded integers.
//!
//! Integers (blade count, number of arms) are handled by a continuous relaxation: variation
//! operators work on the interval `[lower - 0.5, upper + 0.5]`, the result is rounded to the nearest
//! integer and clamped to `[lower, upper]`, so every integer in range is reached with equal
//! probability at the edges. Mutation is integer-aware: when polynomial mutation picks an integer
//! variable and the rounded value does not change, the value moves one step in the direction of the
//! perturbation (or the other way at a bound), so a chosen mutation is never a silent no-op. Genes of
//! integer variables always hold exact integral `f64` values.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::EvoError;

/// One decision variable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Variable {
    /// A real value in `[lower, upper]` (`lower == upper` fixes it).
    Continuous { name: String, lower: f64, upper: f64 },
    /// An integer in `[lower, upper]`, both inclusive.
    Integer { name: String, lower: i64, upper: i64 },
}

impl Variable {
    /// A continuous variable.
    pub fn continuous(name: impl Into<String>, lower: f64, upper: f64) -> Self {
        Variable::Continuous {
            name: name.into(),
            lower,
            upper,
        }
    }

    /// An integer variable.
    pub fn integer(name: impl Into<String>, lower: i64, upper: i64) -> Self {
        Variable::Integer {
            name: name.into(),
            lower,
            upper,
        }
    }

    /// The variable's name.
    pub fn name(&self) -> &str {
        match self {
            Variable::Continuous { name, .. } | Variable::Integer { name, .. } => name,
        }
    }

    /// Bounds as `f64` (exact for integers within +-2^53).
    pub fn bounds(&self) -> (f64, f64) {
        match *self {
            Variable::Continuous { lower, upper, .. } => (lower, upper),
            Variable::Integer { lower, upper, .. } => (lower as f64, upper as f64),
        }
    }

    /// Whether the variable is an integer.
    pub fn is_integer(&self) -> bool {
        matches!(self, Variable::Integer { .. })
    }

    /// Bounds the variation operators work in: the variable's own bounds for continuous
    /// variables, the relaxation `[lower - 0.5, upper + 0.5]` for integers.
    pub(crate) fn operator_bounds(&self) -> (f64, f64) {
        match *self {
            Variable::Continuous { lower, upper, .. } => (lower, upper),
            Variable::Integer { lower, upper, .. } => (lower as f64 - 0.5, upper as f64 + 0.5),
        }
    }

    /// Maps an operator value back into the variable's domain (round and clamp for integers,
    /// clamp for continuous).
    pub(crate) fn repair(&self, v: f64) -> f64 {
        let (lo, hi) = self.bounds();
        let v = if self.is_integer() { v.round() } else { v };
        v.clamp(lo, hi)
    }

    /// Uniform sample from the domain.
    pub(crate) fn sample<R: Rng>(&self, rng: &mut R) -> f64 {
        match *self {
            Variable::Continuous { lower, upper, .. } => {
                let u: f64 = rng.random();
                (lower + u * (upper - lower)).clamp(lower, upper)
            }
            Variable::Integer { lower, upper, .. } => rng.random_range(lower..=upper) as f64,
        }
    }

    /// Whether `v` lies in the domain (integral for integers).
    pub fn contains(&self, v: f64) -> bool {
        let (lo, hi) = self.bounds();
        v.is_finite() && v >= lo && v <= hi && (!self.is_integer() || v.fract() == 0.0)
    }
}

const MAX_EXACT_INT: i64 = 1 << 53;

/// Checks a list of variables: at least one, finite bounds, `lower <= upper`, integers exactly
/// representable.
pub fn validate_space(vars: &[Variable]) -> Result<(), EvoError> {
    if vars.is_empty() {
        return Err(EvoError::NoVariables);
    }
    for (index, v) in vars.iter().enumerate() {
        let name = v.name().to_string();
        match *v {
            Variable::Continuous { lower, upper, .. } => {
                for (which, value) in [("lower", lower), ("upper", upper)] {
                    if !value.is_finite() {
                        return Err(EvoError::NonFiniteBound {
                            index,
                            name,
                            which,
                            value,
                        });
                    }
                }
                if lower > upper {
                    return Err(EvoError::InvertedBounds {
                        index,
                        name,
                        lower,
                        upper,
                    });
                }
                // Sampling and mutation scale by upper - lower: it must not overflow.
                if !(upper - lower).is_finite() {
                    return Err(EvoError::BoundRangeTooWide {
                        index,
                        name,
                        lower,
                        upper,
                    });
                }
            }
            Variable::Integer { lower, upper, .. } => {
                for value in [lower, upper] {
                    if !(-MAX_EXACT_INT..=MAX_EXACT_INT).contains(&value) {
                        return Err(EvoError::IntegerBoundTooLarge { index, name, value });
                    }
                }
                if lower > upper {
                    return Err(EvoError::InvertedBounds {
                        index,
                        name,
                        lower: lower as f64,
                        upper: upper as f64,
                    });
                }
            }
        }
    }
    Ok(())
}
