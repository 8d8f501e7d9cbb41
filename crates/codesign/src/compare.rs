//! A study's front against a baseline vehicle flown with the same recipe.

use std::collections::BTreeMap;
use std::time::Instant;

use flyby_sim::{TableCache, VehicleSpec};
use serde::Serialize;

use crate::candidate::{CandidateHooks, train_candidate};
use crate::error::CodesignError;
use crate::objective::Direction;
use crate::study::Study;

/// The baseline's objectives and, for each front member, where it beats or loses to it.
#[derive(Clone, Debug, Serialize)]
pub struct BaselineComparison {
    pub baseline: String,
    /// The baseline's objectives (every study objective) and their standard errors.
    pub objectives: BTreeMap<String, f64>,
    pub objective_stderr: BTreeMap<String, f64>,
    /// The baseline controller's held-out success rate (mean over the training seeds), and
    /// whether that meets the study's mission constraint (`[evaluation] success_min`): a
    /// baseline that does not fly the mission is beaten by any member that does.
    pub success_rate: f64,
    pub flies_mission: bool,
    pub members: Vec<MemberVsBaseline>,
    /// Front members that dominate the baseline.
    pub dominating: usize,
    pub wall_s: f64,
}

/// One front member against the baseline.
#[derive(Clone, Debug, Serialize)]
pub struct MemberVsBaseline {
    pub candidate: i64,
    pub objectives: BTreeMap<String, f64>,
    /// Objectives where the member is better than the baseline, and where worse.
    pub better: Vec<String>,
    pub worse: Vec<String>,
    /// Better in at least one objective and worse in none.
    pub dominates: bool,
}

impl Study {
    /// Objectives where `a` is better than `b`, and where worse, in this study's senses; an
    /// objective missing from either counts as neither.
    pub fn better_worse(
        &self,
        a: &BTreeMap<String, f64>,
        b: &BTreeMap<String, f64>,
    ) -> (Vec<String>, Vec<String>) {
        let (mut better, mut worse) = (Vec::new(), Vec::new());
        for (k, dir) in &self.objectives {
            let (Some(x), Some(y)) = (a.get(k.name()), b.get(k.name())) else {
                continue;
            };
            let (x, y) = if *dir == Direction::Maximize {
                (-x, -y)
            } else {
                (*x, *y)
            };
            if x < y {
                better.push(k.name().to_string());
            } else if x > y {
                worse.push(k.name().to_string());
            }
        }
        (better, worse)
    }
}

/// Trains and scores `baseline` (a whole vehicle, `name` for the report) exactly as the study
/// trains a candidate (its recipe, training seeds, held-out episodes and constraints), and
/// compares every `front` member (candidate id and stored objectives) with it.
///
/// Errors: the baseline breaks one of the study's constraints (it would not be trained in
/// the study either), or its training fails.
pub fn compare_baseline(
    study: &Study,
    name: &str,
    baseline: VehicleSpec,
    front: &[(i64, BTreeMap<String, f64>)],
    tables: &TableCache,
    hooks: &mut dyn CandidateHooks,
) -> Result<BaselineComparison, CodesignError> {
    let started = Instant::now();
    let p = study.prepare_vehicle(baseline);
    let (Some(job), Some(vehicle)) = (p.job, p.vehicle) else {
        return Err(CodesignError::invalid(
            &study.origin,
            "baseline",
            format!(
                "`{name}` is not trained under this study's constraints: {}",
                p.reason.unwrap_or_default()
            ),
        ));
    };
    let r = train_candidate(&job, None, tables, hooks)?;
    let objectives = study
        .objective_values(&r.objectives, &vehicle)
        .map_err(|rule| CodesignError::invalid(&study.origin, "baseline", rule))?;
    let objective_stderr = objectives
        .keys()
        .map(|k| (k.clone(), r.objective_stderr.get(k).copied().unwrap_or(0.0)))
        .collect();
    let members: Vec<MemberVsBaseline> = front
        .iter()
        .map(|(candidate, o)| {
            let (better, worse) = study.better_worse(o, &objectives);
            MemberVsBaseline {
                candidate: *candidate,
                objectives: o.clone(),
                dominates: worse.is_empty() && !better.is_empty(),
                better,
                worse,
            }
        })
        .collect();
    let success_rate = r.seeds.iter().map(|s| s.eval.success_rate).sum::<f64>() / r.seeds.len() as f64;
    Ok(BaselineComparison {
        baseline: name.to_string(),
        objectives,
        objective_stderr,
        success_rate,
        flies_mission: study.flies_mission(success_rate),
        dominating: members.iter().filter(|m| m.dominates).count(),
        members,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
