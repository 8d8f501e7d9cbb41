//! Errors of the rotor crate. Every variant names what was wrong and where:
//! the file and line for input files, the field and rule for parameters, the
//! operating point and radius for a solve.

use std::path::PathBuf;

/// Everything that can go wrong in `flyby-rotor`.
#[derive(Debug, thiserror::Error)]
pub enum RotorError {
    /// A file could not be read or written.
    #[error("{path}: {action}: {source}")]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A text input (geometry, polar, measurement) broke a rule at one line.
    /// `line` is 1-based; 0 means the file as a whole (and then no line is printed).
    #[error("{file}{}: {field}: {rule}", if *line == 0 { String::new() } else { format!(":{line}") })]
    Parse {
        file: String,
        line: usize,
        field: String,
        rule: String,
    },
    /// A parameter is outside its allowed range.
    #[error("invalid {field} = {value}: {rule}")]
    Invalid {
        field: &'static str,
        value: String,
        rule: String,
    },
    /// An airfoil polar does not cover the angles of attack the solve needs.
    #[error("{file}: polar covers alpha {min_deg:.2}..{max_deg:.2} deg but {rule}")]
    PolarCoverage {
        file: String,
        min_deg: f64,
        max_deg: f64,
        rule: String,
    },
    /// The BEM residual had no root at one blade element (never hidden as NaN).
    #[error("BEM did not converge at r = {r_m:.4} m (V = {v_axial} m/s, omega = {omega} rad/s): {reason}")]
    NoConvergence {
        r_m: f64,
        v_axial: f64,
        omega: f64,
        reason: String,
    },
    /// A saved lookup table has the wrong format, version or geometry hash.
    #[error("{file}: {rule}")]
    Table { file: String, rule: String },
}

impl RotorError {
    pub(crate) fn parse(file: &str, line: usize, field: impl Into<String>, rule: impl Into<String>) -> Self {
        RotorError::Parse {
            file: file.to_string(),
            line,
            field: field.into(),
            rule: rule.into(),
        }
    }
    pub(crate) fn invalid(
        field: &'static str,
        value: impl std::fmt::Display,
        rule: impl Into<String>,
    ) -> Self {
        RotorError::Invalid {
            field,
            value: value.to_string(),
            rule: rule.into(),
        }
    }
}

/// Reads a whole text file, mapping the error to [`RotorError::Io`].
pub fn read_text(path: &std::path::Path) -> Result<String, RotorError> {
    std::fs::read_to_string(path).map_err(|source| RotorError::Io {
        path: path.to_path_buf(),
        action: "reading",
        source,
    })
}
