//! Logs: `tracing` to stderr, filtered by `FLYBY_LOG` (EnvFilter syntax), as text or JSON
//! lines. Commands default to `warn`; `serve` and `worker` to `info`.

/// How log lines are written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    /// One JSON object per line
    Json,
}

impl From<LogFormat> for flyby_server::LogFormat {
    fn from(f: LogFormat) -> Self {
        match f {
            LogFormat::Text => flyby_server::LogFormat::Text,
            LogFormat::Json => flyby_server::LogFormat::Json,
        }
    }
}

impl From<flyby_server::LogFormat> for LogFormat {
    fn from(f: flyby_server::LogFormat) -> Self {
        match f {
            flyby_server::LogFormat::Text => LogFormat::Text,
            flyby_server::LogFormat::Json => LogFormat::Json,
        }
    }
}

/// The variable that holds the log filter.
pub const LOG_VAR: &str = "FLYBY_LOG";

/// The filter from `FLYBY_LOG` when it is set and not empty, else `default`. A filter that does
/// not parse is an error naming the variable (not a silent fall-back that hides every log).
pub fn filter(default: &str) -> anyhow::Result<tracing_subscriber::EnvFilter> {
    match std::env::var(LOG_VAR) {
        Ok(v) if !v.trim().is_empty() => tracing_subscriber::EnvFilter::try_new(&v).map_err(|e| {
            anyhow::anyhow!(
                "{LOG_VAR}={v:?} is not a log filter ({e}); write a level (error, warn, info, \
                 debug, trace) or target=level pairs separated by commas, e.g. \
                 `info,flyby_server=debug`"
            )
        }),
        Err(std::env::VarError::NotUnicode(_)) => anyhow::bail!("{LOG_VAR} is not valid UTF-8"),
        _ => Ok(tracing_subscriber::EnvFilter::new(default)),
    }
}

/// Installs the process's subscriber: the filter from `FLYBY_LOG`, else `default`.
pub fn init(default: &str, format: LogFormat) -> anyhow::Result<()> {
    let filter = filter(default)?;
    // Colours only on a terminal: a log file or journald gets plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(ansi)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
    Ok(())
}
