//! flyby-evo (under construction).
