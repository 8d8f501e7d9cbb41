//! The training backend: `cpu`, `gpu` or `auto`, resolved once per process into a
//! [`Backend`] (the rule lives here; the CLI, the local study runner and the worker ask it).

use std::fmt;
use std::sync::Arc;

use crate::context::{AdapterChoice, Gpu, list_adapters};
use crate::error::Result;

/// What the user asked for (`--backend`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackendChoice {
    /// The CPU trainer (rayon, SIMD): the reference.
    Cpu,
    /// A GPU: a hardware one, or the adapter named by `--gpu-adapter` (a software adapter such
    /// as Mesa's lavapipe only this way). An error when there is none.
    Gpu,
    /// A hardware GPU when one is present, else the CPU.
    #[default]
    Auto,
}

impl BackendChoice {
    pub fn as_str(self) -> &'static str {
        match self {
            BackendChoice::Cpu => "cpu",
            BackendChoice::Gpu => "gpu",
            BackendChoice::Auto => "auto",
        }
    }
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "cpu" => Ok(BackendChoice::Cpu),
            "gpu" => Ok(BackendChoice::Gpu),
            "auto" => Ok(BackendChoice::Auto),
            other => Err(format!("must be cpu, gpu or auto (got `{other}`)")),
        }
    }
}

/// A resolved backend.
#[derive(Clone)]
pub enum Backend {
    Cpu,
    Gpu(Arc<Gpu>),
}

impl fmt::Debug for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self}")
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Backend::Cpu => write!(f, "cpu"),
            Backend::Gpu(g) => write!(f, "gpu: {}", g.info()),
        }
    }
}

impl Backend {
    /// Resolves `choice`: `gpu` opens `adapter` (a name to match, `any`, or `hardware` when
    /// `None`) and fails when it cannot; `auto` opens the named adapter when one is given, else a
    /// hardware GPU when one is present, else picks the CPU (a GPU that is present but cannot be
    /// opened is logged and the CPU used). The choice and the adapter are logged.
    pub fn open(choice: BackendChoice, adapter: Option<&str>) -> Result<Backend> {
        let wanted = adapter
            .map(AdapterChoice::parse)
            .unwrap_or(AdapterChoice::Hardware);
        // What `auto` found, for the one log line below.
        let mut probe = None;
        let b = match choice {
            BackendChoice::Cpu => Backend::Cpu,
            BackendChoice::Gpu => Backend::Gpu(Arc::new(Gpu::new(&wanted)?)),
            BackendChoice::Auto => {
                let present = if adapter.is_none() {
                    list_adapters()
                } else {
                    Vec::new()
                };
                if adapter.is_none() && !present.iter().any(|i| !i.software) {
                    probe = Some(if present.is_empty() {
                        "no GPU adapter".to_string()
                    } else {
                        let names: Vec<String> = present.iter().map(|i| i.to_string()).collect();
                        format!("no hardware GPU (software only: {})", names.join("; "))
                    });
                    Backend::Cpu
                } else {
                    match Gpu::new(&wanted) {
                        Ok(g) => {
                            probe = Some("adapter found".to_string());
                            Backend::Gpu(Arc::new(g))
                        }
                        Err(e) => {
                            tracing::warn!("backend auto: {e}; using the CPU");
                            probe = Some("the GPU could not be opened".to_string());
                            Backend::Cpu
                        }
                    }
                }
            }
        };
        match probe {
            Some(p) => tracing::info!(backend = %b, "backend auto: {p}; training backend {}", b.kind()),
            None => tracing::info!(backend = %b, "training backend"),
        }
        Ok(b)
    }

    /// `cpu` or `gpu`.
    pub fn kind(&self) -> &'static str {
        match self {
            Backend::Cpu => "cpu",
            Backend::Gpu(_) => "gpu",
        }
    }

    pub fn gpu(&self) -> Option<&Arc<Gpu>> {
        match self {
            Backend::Gpu(g) => Some(g),
            Backend::Cpu => None,
        }
    }
}
