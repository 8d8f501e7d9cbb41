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
}

impl ObjectiveKind {
    pub const ALL: [ObjectiveKind; 7] = [
        ObjectiveKind::SuccessRate,
        ObjectiveKind::MeanReturn,
        ObjectiveKind::LapTime,
        ObjectiveKind::HoverPower,
        ObjectiveKind::HoverEndurance,
        ObjectiveKind::Mass,
        ObjectiveKind::Span,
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
        }
    }

    pub fn from_name(name: &str) -> Option<ObjectiveKind> {
        ObjectiveKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the value needs a trained policy.
    pub fn needs_training(self) -> bool {
        matches!(
            self,
            ObjectiveKind::SuccessRate | ObjectiveKind::MeanReturn | ObjectiveKind::LapTime
        )
    }

    /// The sense in which the quantity is better (used only to warn about a study that
    /// optimises it the other way round).
    pub fn natural_direction(self) -> Direction {
        match self {
            ObjectiveKind::SuccessRate | ObjectiveKind::MeanReturn | ObjectiveKind::HoverEndurance => {
                Direction::Maximize
            }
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
