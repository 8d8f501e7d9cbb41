//! Warm starts: which evaluated relative a bred child's training starts from, and with what
//! budget. A child's controller need not be learned from a random network when a nearly
//! identical airframe was trained a generation earlier: it starts from that relative's
//! policy (weights, action noise, value head, observation statistics and curriculum level;
//! not the optimiser state) and trains with its own budget, `[training] inherit_steps`,
//! under the same stop rule.
//!
//! The choice is made once, when the generation is bred, from the stored results, and is
//! written into the job ([`crate::Inherit`]), so a local and a distributed run, and a
//! resumed study, train the same child from the same policy. Generation 0, and a child with
//! no usable relative (its parent failed, was infeasible or did not fly the mission), train
//! from scratch. Relatives are compared in normalised gene space: each gene scaled by its
//! bounds to [0, 1], squared Euclidean distance, ties to the lower candidate id.

use serde::{Deserialize, Serialize};

use crate::candidate::{CandidateSpec, Inherit};
use crate::study::Study;

/// `[training] inherit`: where a bred child's training starts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Inheritance {
    /// Every candidate from a fresh network.
    #[default]
    None,
    /// From the nearer (in gene space) of the two parents NSGA-II bred it from that has a
    /// usable policy.
    Parent,
    /// From the evaluated candidate nearest in gene space, of any earlier generation.
    Nearest,
}

impl Inheritance {
    pub fn name(self) -> &'static str {
        match self {
            Inheritance::None => "none",
            Inheritance::Parent => "parent",
            Inheritance::Nearest => "nearest",
        }
    }
}

/// An evaluated candidate a child may start from: feasible, flying the mission, with a
/// stored policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Relative {
    /// The store's candidate id.
    pub candidate: i64,
    /// NSGA-II's id of it (what a child's `parents` name).
    pub evo_id: u64,
    /// Its gene values in the study's gene order.
    pub genome: Vec<f64>,
    /// SHA-256 of its stored policy file.
    pub policy_sha256: String,
}

impl Study {
    /// The study's warm-start rule.
    pub fn inheritance(&self) -> Inheritance {
        self.file.training.inherit
    }

    /// Sample budget per training seed of an inheriting candidate: `inherit_steps`, by
    /// default [`DEFAULT_INHERIT_FRACTION`] of the training budget.
    pub fn inherit_steps(&self) -> u64 {
        self.file.training.inherit_steps.unwrap_or_else(|| {
            ((self.train_config.total_steps as f64 * DEFAULT_INHERIT_FRACTION).ceil() as u64).max(1)
        })
    }

    /// A stored genome (gene name -> value) as a vector in the study's gene order; `None`
    /// when a gene is missing or not a number.
    pub fn genome_vector(&self, genome: &serde_json::Map<String, serde_json::Value>) -> Option<Vec<f64>> {
        self.genes
            .iter()
            .map(|(g, _, _)| genome.get(g.name()).and_then(|v| v.as_f64()))
            .collect()
    }

    /// Squared distance of two genomes with every gene scaled by its bounds to [0, 1].
    pub fn gene_distance(&self, a: &[f64], b: &[f64]) -> f64 {
        self.genes
            .iter()
            .zip(a.iter().zip(b))
            .map(|((_, lo, hi), (x, y))| {
                let span = hi - lo;
                let d = if span > 0.0 { (x - y) / span } else { 0.0 };
                d * d
            })
            .sum()
    }

    /// The relative a child with genome `x`, bred from `parents` (NSGA-II ids; empty in
    /// generation 0), starts from under the study's rule, among `pool`; `None`: from scratch.
    pub fn choose_relative<'r>(
        &self,
        x: &[f64],
        parents: &[u64],
        pool: &'r [Relative],
    ) -> Option<&'r Relative> {
        let eligible = |r: &&Relative| match self.inheritance() {
            Inheritance::None => false,
            Inheritance::Parent => parents.contains(&r.evo_id),
            Inheritance::Nearest => true,
        };
        pool.iter()
            .filter(eligible)
            .map(|r| (self.gene_distance(x, &r.genome), r))
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.candidate.cmp(&b.1.candidate)))
            .map(|(_, r)| r)
    }

    /// Makes `job` start from `relative`'s policy with the study's inherit budget.
    pub fn inherit_into(&self, job: &mut CandidateSpec, relative: &Relative) {
        job.inherit = Some(Inherit {
            candidate: relative.candidate,
            policy_sha256: relative.policy_sha256.clone(),
            steps: self.inherit_steps().min(job.train.total_steps),
        });
    }
}

/// `inherit_steps` when the study file does not set it, as a share of `steps`.
pub const DEFAULT_INHERIT_FRACTION: f64 = 0.25;
