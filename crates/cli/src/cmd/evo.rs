//! `flyby evo ...`

use clap::Subcommand;

#[derive(Subcommand)]
pub enum EvoCommand {}

pub fn run(command: EvoCommand) -> anyhow::Result<()> {
    match command {}
}
