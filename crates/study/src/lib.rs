//! flyby-study: co-design studies over the store. The orchestrator turns NSGA-II's generations
//! into candidate rows and queued jobs and finishes each generation in one transaction; the
//! local runner trains the jobs in this process (`flyby study run`) through `flyby-worker`'s
//! lifecycle over [`StoreQueue`]; the reports are built here as `flyby-api`'s wire types, for
//! the CLI to print and the server to serve. Numeric work is `flyby-codesign`'s, SQL the store's.

pub mod bench;
mod error;
mod orchestrator;
pub mod report;
mod result;
mod runner;

pub use error::StudyError;
pub use orchestrator::{
    Advance, GenerationDone, MAX_ATTEMPTS, RaceStep, best_values, create_study, feasible_points,
    finish_generation, is_feasible, load_study, minimization_vector, now_ms, reference_point,
    running_generation, start_first_generation, stored_margins, stored_objectives, stored_success_rate,
    stored_vehicle,
};
pub use result::{Accepted, Delivery, TrainedResult, accept_result};
pub use runner::{MAX_LOCAL_WORKERS, NoProgress, Progress, RunOptions, StoreQueue, run_study};
