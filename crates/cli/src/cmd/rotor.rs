//! `flyby rotor ...`

use clap::Subcommand;

#[derive(Subcommand)]
pub enum RotorCommand {}

pub fn run(command: RotorCommand) -> anyhow::Result<()> {
    match command {}
}
