//! Value parsers shared by every subcommand's flags (clap `value_parser`s): clap's error names
//! the flag, these name the rule and the value given. Flags that take numbers also set
//! `allow_negative_numbers`, so `--envs -4` is a wrong value, not an unknown flag.

/// A finite number.
pub fn finite_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("must be a finite number (got {v})")),
        Err(_) => Err(format!("must be a finite number (got `{s}`)")),
    }
}

/// A finite number > 0.
pub fn positive_f64(s: &str) -> Result<f64, String> {
    match finite_f64(s) {
        Ok(v) if v > 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a finite number > 0 (got {v})")),
        Err(_) => Err(format!("must be a finite number > 0 (got `{s}`)")),
    }
}

/// A finite number >= 0.
pub fn non_negative_f64(s: &str) -> Result<f64, String> {
    match finite_f64(s) {
        Ok(v) if v >= 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a finite number >= 0 (got {v})")),
        Err(_) => Err(format!("must be a finite number >= 0 (got `{s}`)")),
    }
}

/// A number in [0, 1] (a rate or a probability).
pub fn unit_f64(s: &str) -> Result<f64, String> {
    match finite_f64(s) {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(v) => Err(format!("must be a number in [0, 1] (got {v})")),
        Err(_) => Err(format!("must be a number in [0, 1] (got `{s}`)")),
    }
}

/// An integer in `lo..=hi`.
pub fn int_in(s: &str, lo: u64, hi: u64) -> Result<u64, String> {
    let rule = if hi == u64::MAX {
        format!("must be an integer >= {lo}")
    } else {
        format!("must be an integer in {lo}..={hi}")
    };
    match s.trim().parse::<i128>() {
        Ok(v) if v >= i128::from(lo) && v <= i128::from(hi) => Ok(v as u64),
        Ok(v) => Err(format!("{rule} (got {v})")),
        Err(_) => Err(format!("{rule} (got `{s}`)")),
    }
}

/// An integer >= 1.
pub fn positive_usize(s: &str) -> Result<usize, String> {
    match s.trim().parse::<i128>() {
        Ok(v) if v >= 1 => usize::try_from(v)
            .map_err(|_| format!("must be a positive integer up to {} (got {v})", usize::MAX)),
        Ok(v) => Err(format!("must be a positive integer (got {v})")),
        Err(_) => Err(format!("must be a positive integer (got `{s}`)")),
    }
}

/// Any seed (0..=u64::MAX).
pub fn seed(s: &str) -> Result<u64, String> {
    int_in(s, 0, u64::MAX)
}

/// `--backend` and `--gpu-adapter`: where training runs. The rule (what `auto` picks, which
/// adapters count as hardware) is `flyby_gpu::Backend::open`'s.
#[derive(clap::Args, Clone, Debug)]
pub struct BackendArgs {
    /// Training backend: the CPU, a GPU (error when none), or auto (a hardware GPU when
    /// present, else the CPU)
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendArg,
    /// GPU adapter to use, by name (case-insensitive substring; `lavapipe` selects Mesa's
    /// software Vulkan, used only when named), `hardware` or `any` [default: hardware]
    #[arg(long, value_name = "NAME", env = "FLYBY_GPU_ADAPTER")]
    pub gpu_adapter: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendArg {
    Cpu,
    Gpu,
    Auto,
}

impl From<BackendArg> for flyby_gpu::BackendChoice {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Cpu => flyby_gpu::BackendChoice::Cpu,
            BackendArg::Gpu => flyby_gpu::BackendChoice::Gpu,
            BackendArg::Auto => flyby_gpu::BackendChoice::Auto,
        }
    }
}

impl BackendArgs {
    /// Opens the backend (and logs the adapter and driver).
    pub fn open(&self) -> anyhow::Result<flyby_gpu::Backend> {
        use anyhow::Context;
        flyby_gpu::Backend::open(self.backend.into(), self.gpu_adapter.as_deref()).context("--backend")
    }
}
