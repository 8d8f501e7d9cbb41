//! flyby-rl (under construction).
