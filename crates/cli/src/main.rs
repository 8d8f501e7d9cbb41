//! `flyby`: the one user-facing binary. Each subcommand lives in `cmd/`; this
//! file only parses arguments, sets up logging and dispatches.

mod args;
mod cmd;
mod logging;
mod output;
mod plot;
mod signals;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "flyby",
    version,
    about = "Co-design of multirotor drones: rotor aerodynamics, simulation, RL and evolution"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Rotor aerodynamics: BEM solve, lookup tables, validation against measured data
    #[command(subcommand)]
    Rotor(cmd::rotor::RotorCommand),
    /// Multi-objective evolution (NSGA-II) and its benchmarks
    #[command(subcommand)]
    Evo(cmd::evo::EvoCommand),
    /// Vehicle morphology: derived quantities
    #[command(subcommand)]
    Vehicle(cmd::vehicle::VehicleCommand),
    /// Simulator utilities (single-env rollouts for independent checks)
    #[command(subcommand)]
    Sim(cmd::sim::SimCommand),
    /// Train a PPO policy for a task
    Train(cmd::rl::TrainArgs),
    /// Evaluate a trained policy
    Eval(cmd::rl::EvalArgs),
    /// Reproduce one of the paper's training studies, with plots
    Experiment(cmd::rl::ExperimentArgs),
    /// Co-design studies: run, resume on the embedded SQLite store; submit, list, show, watch,
    /// cancel locally or on a server
    #[command(subcommand)]
    Study(cmd::study::StudyCommand),
    /// A study's Pareto front: export (JSON or CSV) or plot
    #[command(subcommand)]
    Pareto(cmd::study::ParetoCommand),
    /// Trained policies stored in a study
    #[command(subcommand)]
    Policy(cmd::study::PolicyCommand),
    /// Database operations: a consistent backup of a live file, an integrity check
    #[command(subcommand)]
    Db(cmd::db::DbCommand),
    /// Throughput benchmarks
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Serve the HTTP API over a SQLite database, for workers and remote study commands
    #[command(long_about = cmd::service::SERVE_LONG_ABOUT)]
    Serve(cmd::service::ServeArgs),
    /// Serve the web dashboard of a local database, read-only (prints the URL and a login token)
    #[command(long_about = cmd::dashboard::LONG_ABOUT)]
    Dashboard(cmd::dashboard::DashboardArgs),
    /// Train candidates for a FlyBy server (claims jobs over HTTP)
    #[command(long_about = cmd::service::WORKER_LONG_ABOUT)]
    Worker(cmd::service::WorkerArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Environment steps per second of the batched simulator
    Sim(cmd::sim::BenchSimArgs),
    /// PPO training samples per second (rollout and update)
    Train(cmd::rl::BenchTrainArgs),
    /// Job cycles per second of a server under many simulated workers, latency per endpoint
    Service(cmd::service::BenchServiceArgs),
    /// Both backends in one run: env steps/s and PPO training samples/s, CPU beside GPU
    Gpu(cmd::gpu::BenchGpuArgs),
    /// A study under several training settings (warm starts) and seeds, side by side:
    /// environment steps, wall time and hypervolume against one common reference point
    Study(cmd::study::bench::BenchStudyArgs),
    /// The dashboard's server time on a generated study (10,000 candidates by default)
    Dashboard(cmd::dashboard::BenchDashboardArgs),
}

/// A refused value that came from an environment variable (its flag not given) rendered so
/// that it names the variable: clap's own message names only the flag. `None` for any other
/// error.
fn blame_environment(e: &clap::Error) -> Option<String> {
    use clap::error::{ContextKind, ContextValue, ErrorKind};
    if !matches!(e.kind(), ErrorKind::InvalidValue | ErrorKind::ValueValidation) {
        return None;
    }
    let Some(ContextValue::String(arg)) = e.get(ContextKind::InvalidArg) else {
        return None;
    };
    let long = arg.split_whitespace().next()?.strip_prefix("--")?;
    fn env_of(cmd: &clap::Command, long: &str) -> Option<String> {
        cmd.get_arguments()
            .find(|a| a.get_long() == Some(long))
            .and_then(|a| a.get_env())
            .map(|v| v.to_string_lossy().into_owned())
            .or_else(|| cmd.get_subcommands().find_map(|c| env_of(c, long)))
    }
    let var = env_of(&<Cli as clap::CommandFactory>::command(), long)?;
    let given = std::env::args().any(|a| a == format!("--{long}") || a.starts_with(&format!("--{long}=")));
    if given || std::env::var_os(&var).is_none() {
        return None;
    }
    let text = e.render().to_string();
    let quoted = format!("'{arg}'");
    Some(text.replacen(
        &quoted,
        &format!("{quoted} (from the environment variable {var}; --{long} was not given)"),
        1,
    ))
}

fn main() -> std::process::ExitCode {
    // `flyby ... | head` must end quietly when the reader goes away, as other command-line
    // tools do, instead of panicking on a broken pipe (Rust ignores SIGPIPE by default).
    #[cfg(unix)]
    // SAFETY: restoring a signal's default disposition at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            if let Some(text) = blame_environment(&e) {
                eprint!("{text}");
                return std::process::ExitCode::from(2);
            }
            e.exit()
        }
    };
    // `serve` and `worker` set up their own logging (default `info`, a chosen format).
    if !matches!(cli.command, Command::Serve(_) | Command::Worker(_))
        && let Err(e) = logging::init("warn", logging::LogFormat::Text)
    {
        eprintln!("error: {}", chain(&e));
        return std::process::ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Rotor(c) => cmd::rotor::run(c),
        Command::Evo(c) => cmd::evo::run(c),
        Command::Vehicle(c) => cmd::vehicle::run(c),
        Command::Sim(c) => cmd::sim::run(c),
        Command::Train(a) => cmd::rl::train(a),
        Command::Eval(a) => cmd::rl::eval(a),
        Command::Experiment(a) => cmd::rl::experiment(a),
        Command::Study(c) => cmd::study::run(c),
        Command::Pareto(c) => cmd::study::pareto(c),
        Command::Policy(c) => cmd::study::policy(c),
        Command::Db(c) => cmd::db::run(c),
        Command::Bench(BenchCommand::Sim(a)) => cmd::sim::bench(a),
        Command::Bench(BenchCommand::Train(a)) => cmd::rl::bench(a),
        Command::Bench(BenchCommand::Service(a)) => cmd::service::bench(a),
        Command::Bench(BenchCommand::Gpu(a)) => cmd::gpu::bench(a),
        Command::Bench(BenchCommand::Study(a)) => cmd::study::bench::bench(a),
        Command::Bench(BenchCommand::Dashboard(a)) => cmd::dashboard::bench(a),
        Command::Serve(a) => cmd::service::serve(a),
        Command::Worker(a) => cmd::service::worker(a),
        Command::Dashboard(a) => cmd::dashboard::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", chain(&e));
            match e.downcast_ref::<output::Failure>() {
                Some(f) => std::process::ExitCode::from(f.code),
                None => std::process::ExitCode::FAILURE,
            }
        }
    }
}

/// The error and its causes, `: `-separated, skipping a cause whose text its parent already
/// printed (library errors that quote their source), so an OS error appears once.
fn chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}
