//! The one error type of the simulator crate. Every variant names where the problem is
//! (file or origin, line when known, field) and which rule was broken.

use std::path::PathBuf;

/// Errors from loading or validating vehicles and tasks, or building an environment.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be read (the OS error is the source: error-chain printers such as
    /// anyhow's `{:#}` print it once, after this message).
    #[error("{path}: cannot read")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, unknown field, missing field or wrong type.
    #[error("{origin}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
    Parse {
        origin: String,
        line: Option<usize>,
        message: String,
    },
    /// A value parsed but breaks a physical or logical rule.
    #[error("{origin}: field `{field}`: {rule}")]
    Invalid {
        origin: String,
        field: String,
        rule: String,
    },
    /// The rotor crate could not build the blade or its table.
    #[error("{origin}: rotor: {source}")]
    Rotor {
        origin: String,
        #[source]
        source: flyby_rotor::RotorError,
    },
    /// `Task::from_name` with a name that is not built in.
    #[error("unknown task `{name}` (known: {known})")]
    UnknownTask { name: String, known: String },
    /// A simulated state stopped being finite (the step that produced it, 1-based).
    #[error("step {step}: {what} is not finite; the simulation cannot go on")]
    NonFinite { step: usize, what: String },
    /// Environment construction with arguments that cannot work.
    #[error("environment: {0}")]
    Config(String),
}

impl SimError {
    pub(crate) fn invalid(origin: &str, field: &str, rule: impl Into<String>) -> SimError {
        SimError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            rule: rule.into(),
        }
    }

    /// Turns a `toml` deserialisation error into a `Parse` error with the 1-based line.
    pub(crate) fn from_toml(origin: &str, text: &str, e: toml::de::Error) -> SimError {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        SimError::Parse {
            origin: origin.to_string(),
            line,
            message: e.message().to_string(),
        }
    }
}
