//! SIGINT / SIGTERM as a flag that long commands poll: the first signal asks the command to
//! stop cleanly (keep what is stored, leave output files as they were); a second one ends the
//! process at once.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;

/// A flag set by the first SIGINT or SIGTERM. A second signal exits with status 130.
pub fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first, so it sees the flag as it was before this signal: exits on the second.
        signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())
            .context("installing the signal handler")?;
        signal_hook::flag::register(sig, flag.clone()).context("installing the signal handler")?;
    }
    Ok(flag)
}
