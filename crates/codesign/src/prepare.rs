//! From genome to job: map the genes onto the base vehicle, compute every constraint's margin
//! without building rotor tables, and decide whether the candidate is trained.

use std::collections::BTreeMap;

use flyby_evo::EvalResult;
pub use flyby_sim::Margins;
use flyby_sim::{Feasibility, feasibility};
use serde::{Deserialize, Serialize};

use crate::candidate::CandidateSpec;
use crate::genome;
use crate::objective::ObjectiveKind;
use crate::study::Study;

/// Why a genome is infeasible, for a message: the violated constraints and their margins.
pub fn describe_violations(m: &Margins) -> String {
    Margins::NAMES
        .iter()
        .zip(m.to_array())
        .filter(|(_, g)| *g > 0.0)
        .map(|(n, g)| format!("{n} (g = {g:.4})"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The derived vehicle, as stored and exported.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VehicleSummary {
    pub mass_kg: f64,
    pub span_m: f64,
    pub arm_length_m: f64,
    pub rotor_radius_m: f64,
    pub blades: u32,
    pub thrust_to_weight: f64,
    pub loaded_max_speed_rad_s: f64,
    pub tip_mach: f64,
    /// Shaft power at hover (all rotors), W.
    pub hover_power_w: f64,
    pub hover_electrical_power_w: Option<f64>,
    pub hover_endurance_min: Option<f64>,
    pub full_throttle_current_a: Option<f64>,
    pub motor: Option<String>,
    pub battery: Option<String>,
}

impl VehicleSummary {
    fn from_feasibility(spec: &flyby_sim::VehicleSpec, f: &Feasibility) -> VehicleSummary {
        VehicleSummary {
            mass_kg: f.mass_kg,
            span_m: f.span_m,
            arm_length_m: spec.arm_length_m,
            rotor_radius_m: f.rotor_radius_m,
            blades: f.blades,
            thrust_to_weight: f.thrust_to_weight,
            loaded_max_speed_rad_s: f.loaded_max_speed_rad_s,
            tip_mach: f.tip_mach,
            hover_power_w: f.hover_shaft_power_w,
            hover_electrical_power_w: f.hover_electrical_power_w,
            hover_endurance_min: f.hover_endurance_min,
            full_throttle_current_a: f.full_throttle_current_a,
            motor: spec.motor_name(),
            battery: spec.battery_name(),
        }
    }

    /// A physical objective's value, if this vehicle has it.
    pub fn objective(&self, kind: ObjectiveKind) -> Option<f64> {
        match kind {
            ObjectiveKind::HoverPower => self.hover_electrical_power_w,
            ObjectiveKind::HoverEndurance => self.hover_endurance_min,
            ObjectiveKind::Mass => Some(self.mass_kg),
            ObjectiveKind::Span => Some(self.span_m),
            _ => None,
        }
    }
}

/// A genome, mapped and checked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prepared {
    /// Gene values by name.
    pub genome: serde_json::Map<String, serde_json::Value>,
    /// `None` when the genome does not give a valid vehicle description at all.
    pub vehicle: Option<VehicleSummary>,
    pub margins: Option<Margins>,
    /// The training job; `None` for a genome that is not trained.
    pub job: Option<CandidateSpec>,
    /// Why it is not trained.
    pub reason: Option<String>,
}

impl Study {
    /// Maps a genome and decides whether it is trained. A genome that violates any constraint
    /// (geometry, thrust-to-weight floor, motor current) is not trained; its margins are
    /// recorded all the same, so NSGA-II's constraint domination pulls the search toward
    /// feasibility.
    pub fn prepare(&self, x: &[f64]) -> Prepared {
        let genome = genome::genome_map(&self.genes, x);
        match genome::apply(&self.genes, x, &self.base_vehicle) {
            Ok(spec) => self.prepare_spec(genome, spec),
            Err(e) => Prepared {
                genome,
                vehicle: None,
                margins: None,
                job: None,
                reason: Some(e.to_string()),
            },
        }
    }

    /// A whole vehicle (no genome: a baseline such as the stock base vehicle) under this
    /// study's constraints, training recipe, seeds and evaluation episodes.
    pub fn prepare_vehicle(&self, spec: flyby_sim::VehicleSpec) -> Prepared {
        self.prepare_spec(serde_json::Map::new(), spec)
    }

    fn prepare_spec(
        &self,
        genome: serde_json::Map<String, serde_json::Value>,
        spec: flyby_sim::VehicleSpec,
    ) -> Prepared {
        let fail = |reason: String| Prepared {
            genome: genome.clone(),
            vehicle: None,
            margins: None,
            job: None,
            reason: Some(reason),
        };
        let f = match feasibility(&spec, &self.file.constraints) {
            Ok(f) => f,
            Err(e) => return fail(e.to_string()),
        };
        let margins = f.margins;
        let vehicle = VehicleSummary::from_feasibility(&spec, &f);
        // Deb's rules never compare an infeasible candidate's objectives (it is ranked by its
        // violation alone), so training it would buy nothing: only feasible genomes are trained.
        let not_trained =
            (!margins.feasible()).then(|| format!("infeasible: {}", describe_violations(&margins)));
        let job = not_trained.is_none().then(|| CandidateSpec {
            vehicle: spec.clone(),
            task: self.file.training.task.clone(),
            env: self.env_config.clone(),
            train: self.train_config.clone(),
            seeds: self.training_seeds(),
            periodic_eval: self.periodic_eval,
            eval_episodes: self.file.evaluation.episodes,
            eval_seed: self.file.evaluation.seed,
            objectives: self
                .objectives
                .iter()
                .map(|(k, _)| *k)
                .filter(|k| k.needs_training())
                .collect(),
            inherit: None,
            rung: None,
        });
        Prepared {
            genome,
            vehicle: Some(vehicle),
            margins: Some(margins),
            job,
            reason: not_trained,
        }
    }

    /// Every objective of a trained candidate by name: the training ones it reported and the
    /// physical ones of its vehicle.
    pub fn objective_values(
        &self,
        trained: &BTreeMap<String, f64>,
        vehicle: &VehicleSummary,
    ) -> Result<BTreeMap<String, f64>, String> {
        let mut out = BTreeMap::new();
        for (k, _) in &self.objectives {
            let v = if k.needs_training() {
                trained.get(k.name()).copied()
            } else {
                vehicle.objective(*k)
            };
            let v = v.ok_or_else(|| format!("objective {} has no value", k.name()))?;
            if !v.is_finite() {
                return Err(format!("objective {} is not finite ({v})", k.name()));
            }
            out.insert(k.name().to_string(), v);
        }
        Ok(out)
    }

    /// The mission constraint's `g` (`<= 0` feasible) for a trained candidate whose controller
    /// succeeded on `success_rate` of the held-out episodes: `[evaluation] success_min` less
    /// it. The one home of the rule "a design on the front flies the mission": a controller
    /// that never finishes the track may still hold the lowest tracking error or mass, and
    /// without this it would sit on the front.
    pub fn mission_margin(&self, success_rate: f64) -> f64 {
        self.file.evaluation.success_min - success_rate
    }

    /// Whether a trained candidate with this held-out success rate flies the mission.
    pub fn flies_mission(&self, success_rate: f64) -> bool {
        self.mission_margin(success_rate) <= 0.0
    }

    /// What NSGA-II is told about a candidate. `objectives` (by name, every study objective)
    /// and `success_rate` (held-out, [`mission_success_rate`]) for a trained one; `None` for
    /// one that was not trained (its objective slots are then placeholders that never matter:
    /// Deb's rules rank an infeasible candidate by its violation alone, and it counts as never
    /// flying the mission); `failure` for one whose training failed for good. The constraint
    /// vector is the vehicle's margins, then [`Study::mission_margin`].
    pub fn eval_result(
        &self,
        id: u64,
        objectives: Option<&BTreeMap<String, f64>>,
        success_rate: Option<f64>,
        margins: Option<&Margins>,
        failure: Option<&str>,
    ) -> EvalResult {
        if let Some(reason) = failure {
            return EvalResult::failed(id, reason);
        }
        let Some(m) = margins else {
            return EvalResult::failed(id, "genome gives no valid vehicle");
        };
        let values = match objectives {
            Some(o) => {
                let v: Option<Vec<f64>> = self
                    .objectives
                    .iter()
                    .map(|(k, _)| o.get(k.name()).copied())
                    .collect();
                match v {
                    Some(v) => v,
                    None => return EvalResult::failed(id, "objectives missing from the stored result"),
                }
            }
            None => {
                if m.feasible() {
                    // Feasible genomes are always trained: only a corrupt record gets here.
                    return EvalResult::failed(id, "feasible but has no trained result");
                }
                vec![0.0; self.objectives.len()]
            }
        };
        let mut g = m.to_array().to_vec();
        g.push(self.mission_margin(match (objectives, success_rate) {
            (Some(_), Some(s)) => s,
            (Some(_), None) => return EvalResult::failed(id, "success rate missing from the stored result"),
            (None, _) => 0.0,
        }));
        EvalResult::constrained(id, values, g)
    }
}

/// The held-out success rate the mission constraint judges, from a result summary as the
/// store keeps it (`{"seeds": [{"eval": {"success_rate": ..}, ..}, ..]}`, one outcome per
/// training seed): the mean over the seeds; `None` when an outcome has no rate in [0, 1].
pub fn mission_success_rate(summary: &serde_json::Value) -> Option<f64> {
    let seeds = summary.get("seeds")?.as_array()?;
    if seeds.is_empty() {
        return None;
    }
    let mut sum = 0.0;
    for o in seeds {
        let r = o.get("eval")?.get("success_rate")?.as_f64()?;
        if !(0.0..=1.0).contains(&r) {
            return None;
        }
        sum += r;
    }
    Some(sum / seeds.len() as f64)
}
