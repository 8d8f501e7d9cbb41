//! flyby-rotor (under construction).
