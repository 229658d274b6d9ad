//! ELDEN (Wang, Hu, Stone, Martín-Martín, NeurIPS 2023; baselines.md §4,
//! docs/methods-flat.md): flat PPO on the task reward plus β times the disagreement of a
//! dependency ensemble ([`crate::elden`]), trained on the run's own transitions.

use super::{MethodSpec, SkillReward, SkillSpaceInputs};

/// `elden`.
#[derive(Debug)]
pub struct Elden;

impl MethodSpec for Elden {
    fn name(&self) -> &'static str {
        "elden"
    }

    fn summary(&self) -> &'static str {
        "ELDEN (Wang et al. 2023): flat PPO plus the dependency-uncertainty bonus"
    }

    fn config_section(&self) -> Option<&'static str> {
        Some("elden")
    }

    fn is_flat(&self) -> bool {
        true
    }

    /// A flat method builds no skill nets; its reward is the task's and ELDEN's bonus.
    fn skill_reward(&self) -> SkillReward {
        SkillReward::Skild
    }

    /// No skills: z is always 0.
    fn skill_classes(&self, _inputs: &SkillSpaceInputs) -> usize {
        1
    }
}
