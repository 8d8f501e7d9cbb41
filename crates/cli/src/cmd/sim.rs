//! `flyby sim ...`

use clap::Subcommand;

#[derive(Subcommand)]
pub enum SimCommand {}

pub fn run(command: SimCommand) -> anyhow::Result<()> {
    match command {}
}

/// Arguments of `flyby bench sim`.
#[derive(clap::Args)]
pub struct BenchSimArgs {}

pub fn bench(_args: BenchSimArgs) -> anyhow::Result<()> {
    anyhow::bail!("flyby bench sim is not built yet")
}
