//! CSD (Park, Lee, Lee, Abbeel, ICML 2023; baselines.md §3): DIAYN's skill space, the reward
//! (φ(s') − φ(s))ᵀ(z − 1/K) with φ trained under the controllability-aware distance
//! −log q(s' | s) ([`crate::updates::csd`]).
//!
//! choice: as DIAYN's, one Rainbow net whose goal input is one-hot z, no relabelling and a
//! uniform replay.

use super::{MethodSpec, SkillReward, SkillSpaceInputs};
use serde::{Deserialize, Serialize};
use skild_config_derive::ConfigDocs;

/// `csd`.
#[derive(Debug)]
pub struct Csd;

impl MethodSpec for Csd {
    fn name(&self) -> &'static str {
        "csd"
    }

    fn summary(&self) -> &'static str {
        "CSD (Park et al. 2023): DIAYN's skills, reward (φ(s') − φ(s))ᵀ(z − 1/K) under −log q(s' | s)"
    }

    fn config_section(&self) -> Option<&'static str> {
        Some("csd")
    }

    fn skill_nets(&self, _factors: usize) -> usize {
        1
    }

    fn skill_reward(&self) -> SkillReward {
        SkillReward::Model
    }

    fn trains_reward_model(&self) -> bool {
        true
    }

    fn skill_classes(&self, inputs: &SkillSpaceInputs) -> usize {
        inputs.num_skills
    }

    fn skill_classes_key(&self) -> &'static str {
        "option.num_skills"
    }
}

/// CSD's state representation φ, its density model q(s' | s) and the multiplier λ of φ's
/// constraint (`train.method = csd`, baselines.md §3); defaults are the CSD code's locomotion
/// settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct CsdConfig {
    /// Hidden width of φ's and of the density model's two-layer MLPs.
    pub hidden: usize,
    /// Adam learning rate of φ and of the density model.
    pub lr: f64,
    /// Transitions per CSD step (uniform from the replay).
    pub batch_size: usize,
    /// Initial λ of the constraint ‖φ(s) − φ(s')‖² ≤ −log q(s' | s).
    pub dual_lambda_init: f64,
    /// Slack ε: the penalty min(ε, d − ‖Δφ‖²) is clipped at it.
    pub dual_slack: f64,
    /// Adam learning rate of log λ (dual gradient descent).
    pub dual_lr: f64,
}

impl Default for CsdConfig {
    fn default() -> Self {
        CsdConfig {
            hidden: 512,
            lr: 1e-4,
            batch_size: 128,
            dual_lambda_init: 3000.0,
            dual_slack: 1e-6,
            dual_lr: 1e-4,
        }
    }
}
