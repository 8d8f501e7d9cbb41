//! flyby-sim (under construction).
