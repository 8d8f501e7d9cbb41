//! `flyby vehicle ...`

use clap::Subcommand;

#[derive(Subcommand)]
pub enum VehicleCommand {}

pub fn run(command: VehicleCommand) -> anyhow::Result<()> {
    match command {}
}
