//! `flyby train`, `flyby eval`, `flyby experiment`, `flyby bench train`

/// Arguments of `flyby train`.
#[derive(clap::Args)]
pub struct TrainArgs {}

/// Arguments of `flyby eval`.
#[derive(clap::Args)]
pub struct EvalArgs {}

/// Arguments of `flyby experiment`.
#[derive(clap::Args)]
pub struct ExperimentArgs {}

/// Arguments of `flyby bench train`.
#[derive(clap::Args)]
pub struct BenchTrainArgs {}

pub fn train(_args: TrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("flyby train is not built yet")
}

pub fn eval(_args: EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("flyby eval is not built yet")
}

pub fn experiment(_args: ExperimentArgs) -> anyhow::Result<()> {
    anyhow::bail!("flyby experiment is not built yet")
}

pub fn bench(_args: BenchTrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("flyby bench train is not built yet")
}
