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

/// Installs the process's subscriber: the filter from `FLYBY_LOG`, else `default`.
pub fn init(default: &str, format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_env("FLYBY_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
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
}
