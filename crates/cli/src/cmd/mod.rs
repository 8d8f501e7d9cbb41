//! One module per subcommand family. Each owns its argument types and a `run`.

pub mod dashboard;
pub mod db;
pub mod evo;
pub mod gpu;
pub mod remote;
pub mod rl;
pub mod rotor;
pub mod service;
pub mod sim;
pub mod study;
pub mod vehicle;
