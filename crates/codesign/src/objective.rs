//! What a study can optimise, and in which sense each quantity is naturally better.

use serde::{Deserialize, Serialize};

/// A quantity a study can optimise. Training-based objectives come from the trained policy's
/// evaluation episodes (averaged over the training seeds); the others from the vehicle alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectiveKind {
    /// Fraction of evaluation episodes that succeed, in [0, 1].
    SuccessRate,
    /// Mean undiscounted return of the evaluation episodes.
    MeanReturn,
    /// Mean time to complete the task over the successful evaluation episodes, s; an episode
    /// that fails counts as the task's time limit (so the value is defined for every policy).
    /// Track and reach tasks only.
    #[serde(rename = "lap_time_s")]
    LapTime,
    /// Electrical power drawn from the battery at hover, W (needs an electrical motor).
    #[serde(rename = "hover_electrical_power_w")]
    HoverPower,
    /// Hover endurance on the battery's usable energy, minutes (needs a battery).
    #[serde(rename = "hover_endurance_min")]
    HoverEndurance,
    /// All-up mass, kg.
    #[serde(rename = "mass_kg")]
    Mass,
    /// Tip-to-tip span (rotor disks included), m.
    #[serde(rename = "span_m")]
    Span,
    /// Electrical energy drawn from the battery per evaluation episode, Wh, metered step by
    /// step in the simulator (needs an electrical motor and a battery). A short, crashed
    /// episode costs less: pair it with `success_rate`, or use `energy_per_lap_wh`.
    #[serde(rename = "mission_energy_wh")]
    MissionEnergy,
    /// Energy per lap of the track, Wh: the episodes' energy over their laps, a failed
    /// episode counting the fraction of its targets it passed (at least one target). Track
    /// and reach tasks only; needs an electrical motor and a battery.
    #[serde(rename = "energy_per_lap_wh")]
    EnergyPerLap,
    /// Usable battery energy over the mean electrical power of the flown episodes, min: the
    /// endurance of this airframe flying this mission with this controller.
    #[serde(rename = "flight_endurance_min")]
    FlightEndurance,
    /// Root-mean-square distance to the reference path (hover: the hold point), m.
    #[serde(rename = "position_rmse_m")]
    PositionRmse,
    /// Largest tilt from vertical over an episode, deg (mean over episodes).
    #[serde(rename = "max_tilt_deg")]
    MaxTilt,
}

impl ObjectiveKind {
    pub const ALL: [ObjectiveKind; 12] = [
        ObjectiveKind::SuccessRate,
        ObjectiveKind::MeanReturn,
        ObjectiveKind::LapTime,
        ObjectiveKind::HoverPower,
        ObjectiveKind::HoverEndurance,
        ObjectiveKind::Mass,
        ObjectiveKind::Span,
        ObjectiveKind::MissionEnergy,
        ObjectiveKind::EnergyPerLap,
        ObjectiveKind::FlightEndurance,
        ObjectiveKind::PositionRmse,
        ObjectiveKind::MaxTilt,
    ];

    /// The name used in study files, JSON output and the database.
    pub fn name(self) -> &'static str {
        match self {
            ObjectiveKind::SuccessRate => "success_rate",
            ObjectiveKind::MeanReturn => "mean_return",
            ObjectiveKind::LapTime => "lap_time_s",
            ObjectiveKind::HoverPower => "hover_electrical_power_w",
            ObjectiveKind::HoverEndurance => "hover_endurance_min",
            ObjectiveKind::Mass => "mass_kg",
            ObjectiveKind::Span => "span_m",
            ObjectiveKind::MissionEnergy => "mission_energy_wh",
            ObjectiveKind::EnergyPerLap => "energy_per_lap_wh",
            ObjectiveKind::FlightEndurance => "flight_endurance_min",
            ObjectiveKind::PositionRmse => "position_rmse_m",
            ObjectiveKind::MaxTilt => "max_tilt_deg",
        }
    }

    /// The unit of its values as axes and tables print it (`""`: a plain number).
    pub fn unit(self) -> &'static str {
        match self {
            ObjectiveKind::SuccessRate | ObjectiveKind::MeanReturn => "",
            ObjectiveKind::LapTime => "s",
            ObjectiveKind::HoverPower => "W",
            ObjectiveKind::HoverEndurance | ObjectiveKind::FlightEndurance => "min",
            ObjectiveKind::Mass => "kg",
            ObjectiveKind::Span | ObjectiveKind::PositionRmse => "m",
            ObjectiveKind::MissionEnergy | ObjectiveKind::EnergyPerLap => "Wh",
            ObjectiveKind::MaxTilt => "deg",
        }
    }

    pub fn from_name(name: &str) -> Option<ObjectiveKind> {
        ObjectiveKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the value needs a trained policy (it comes from the evaluation episodes).
    pub fn needs_training(self) -> bool {
        !matches!(
            self,
            ObjectiveKind::HoverPower
                | ObjectiveKind::HoverEndurance
                | ObjectiveKind::Mass
                | ObjectiveKind::Span
        )
    }

    /// Whether the value needs laps (a reach, waypoint or gate task; hover has none).
    pub fn needs_lap(self) -> bool {
        matches!(self, ObjectiveKind::LapTime | ObjectiveKind::EnergyPerLap)
    }

    /// What the vehicle must have for the value: an electrical motor, and a battery.
    pub fn needs_electrical(self) -> (bool, bool) {
        match self {
            ObjectiveKind::HoverPower => (true, false),
            ObjectiveKind::HoverEndurance
            | ObjectiveKind::MissionEnergy
            | ObjectiveKind::EnergyPerLap
            | ObjectiveKind::FlightEndurance => (true, true),
            _ => (false, false),
        }
    }

    /// The value of a training objective from one evaluation, with its standard error over
    /// the episodes; `None` for a vehicle objective, or when the evaluation has no flight
    /// metrics for it (no electrical drive metered). `time_limit_s` is what a failed
    /// episode counts for `lap_time_s`.
    pub fn from_eval(self, e: &flyby_rl::EvalReport, dt: f64, time_limit_s: f64) -> Option<(f64, f64)> {
        let stat = |s: Option<flyby_rl::Stat>| s.map(|s| (s.mean, s.stderr));
        let flight = e.flight.as_ref();
        match self {
            ObjectiveKind::SuccessRate => Some((e.success_rate, e.success_rate_stderr)),
            ObjectiveKind::MeanReturn => Some((e.mean_return, e.mean_return_stderr)),
            ObjectiveKind::LapTime => {
                // the mean as the success split (bit for bit what studies stored before the
                // per-episode lap times), the standard error from those
                let lap = match e.mean_success_length {
                    Some(len) => e.success_rate * len * dt + (1.0 - e.success_rate) * time_limit_s,
                    None => time_limit_s,
                };
                let stderr = flight.and_then(|f| f.lap_time_s).map_or(0.0, |s| s.stderr);
                Some((lap, stderr))
            }
            ObjectiveKind::MissionEnergy => stat(flight?.mission_energy_wh),
            ObjectiveKind::EnergyPerLap => stat(flight?.energy_per_lap_wh),
            ObjectiveKind::FlightEndurance => stat(flight?.flight_endurance_min),
            ObjectiveKind::PositionRmse => stat(flight.map(|f| f.position_rmse_m)),
            ObjectiveKind::MaxTilt => stat(flight.map(|f| f.max_tilt_deg)),
            ObjectiveKind::HoverPower
            | ObjectiveKind::HoverEndurance
            | ObjectiveKind::Mass
            | ObjectiveKind::Span => None,
        }
    }

    /// What the value can physically be, as a closed interval: a reported value outside it is
    /// not a measurement (a server refuses it). `time_limit_s` is the episode's time limit
    /// (what a failed episode counts for `lap_time_s`). The return has no physical bound (the
    /// reward's terms are the task's), only finiteness.
    pub fn physical_range(self, time_limit_s: f64) -> (f64, f64) {
        match self {
            ObjectiveKind::SuccessRate => (0.0, 1.0),
            ObjectiveKind::MeanReturn => (f64::MIN, f64::MAX),
            ObjectiveKind::LapTime => (0.0, time_limit_s),
            ObjectiveKind::MaxTilt => (0.0, 180.0),
            ObjectiveKind::HoverPower
            | ObjectiveKind::HoverEndurance
            | ObjectiveKind::Mass
            | ObjectiveKind::Span
            | ObjectiveKind::MissionEnergy
            | ObjectiveKind::EnergyPerLap
            | ObjectiveKind::FlightEndurance
            | ObjectiveKind::PositionRmse => (0.0, f64::MAX),
        }
    }

    /// `Ok` if `value` is finite and inside [`ObjectiveKind::physical_range`], else the rule
    /// it breaks.
    pub fn check_value(self, value: f64, time_limit_s: f64) -> Result<(), String> {
        let (lo, hi) = self.physical_range(time_limit_s);
        if !value.is_finite() {
            return Err(format!("must be finite (got {value})"));
        }
        if !(lo..=hi).contains(&value) {
            // every bounded range is [0, hi] or [0, inf)
            let range = if hi == f64::MAX {
                format!(">= {lo}")
            } else {
                format!("in [{lo}, {hi}]")
            };
            return Err(format!(
                "must be {range} (got {value}): {} cannot be that",
                self.name()
            ));
        }
        Ok(())
    }

    /// The sense in which the quantity is better (used only to warn about a study that
    /// optimises it the other way round).
    pub fn natural_direction(self) -> Direction {
        match self {
            ObjectiveKind::SuccessRate
            | ObjectiveKind::MeanReturn
            | ObjectiveKind::HoverEndurance
            | ObjectiveKind::FlightEndurance => Direction::Maximize,
            _ => Direction::Minimize,
        }
    }
}

/// Optimisation sense of an objective, as a study file writes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Minimize,
    Maximize,
}

impl Direction {
    pub fn name(self) -> &'static str {
        match self {
            Direction::Minimize => "minimize",
            Direction::Maximize => "maximize",
        }
    }

    pub fn sense(self) -> flyby_evo::Sense {
        match self {
            Direction::Minimize => flyby_evo::Sense::Minimize,
            Direction::Maximize => flyby_evo::Sense::Maximize,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_outside_what_the_quantity_can_be_is_refused_with_its_rule() {
        let lap = 10.0;
        assert!(ObjectiveKind::SuccessRate.check_value(1.0, lap).is_ok());
        let e = ObjectiveKind::SuccessRate.check_value(5.0, lap).unwrap_err();
        assert!(e.contains("in [0, 1]") && e.contains("got 5"), "{e}");
        assert!(ObjectiveKind::SuccessRate.check_value(-0.01, lap).is_err());
        assert!(ObjectiveKind::LapTime.check_value(10.0, lap).is_ok());
        assert!(ObjectiveKind::LapTime.check_value(10.5, lap).is_err());
        assert!(ObjectiveKind::MaxTilt.check_value(181.0, lap).is_err());
        let e = ObjectiveKind::MissionEnergy.check_value(-1.0, lap).unwrap_err();
        assert!(e.contains(">= 0"), "{e}");
        assert!(ObjectiveKind::MeanReturn.check_value(-1e9, lap).is_ok());
        for kind in ObjectiveKind::ALL {
            assert!(kind.check_value(f64::NAN, lap).is_err(), "{kind:?}");
            assert!(kind.check_value(f64::INFINITY, lap).is_err(), "{kind:?}");
        }
    }
}
