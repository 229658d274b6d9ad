//! COInS (Chuck, Black, Arjun, Zhu, Niekum, TMLR 2024; baselines.md §5): a chain of factors
//! found by interaction tests (graph edges), one goal-conditioned skill per level, reward =
//! goal reached with an interaction from the level below, goal hindsight relabelling. The
//! chain's maths and its choices are in [`crate::coins`]; its replay is uniform as the other
//! methods without graphs.

use super::{Conflict, MethodSections, MethodSpec, Relabel, SkillDraw, SkillReward};
use super::{SkillSpaceInputs, SkillStep};
use crate::coins;
use rand::RngCore;
use serde::{Deserialize, Serialize};
use skild_config_derive::ConfigDocs;
use skild_envs::{EnvSpec, GraphRow};

/// `coins`.
#[derive(Debug)]
pub struct Coins;

impl MethodSpec for Coins {
    fn name(&self) -> &'static str {
        "coins"
    }

    fn summary(&self) -> &'static str {
        "COInS (Chuck et al. 2024): a chain of factors by interaction tests, one goal skill per level"
    }

    fn config_section(&self) -> Option<&'static str> {
        Some("coins")
    }

    fn relabel(&self) -> Relabel {
        Relabel::Goal
    }

    fn skill_reward(&self) -> SkillReward {
        SkillReward::Coins
    }

    /// z names a value of one of the factor's variables.
    fn skill_classes(&self, inputs: &SkillSpaceInputs) -> usize {
        inputs.env.map_or(1, coins::goal_classes)
    }

    fn skill_classes_key(&self) -> &'static str {
        "env.id"
    }

    fn check(&self, sections: &MethodSections<'_>) -> Result<(), Conflict> {
        let c = sections.coins;
        if !(0.0..=1.0).contains(&c.success_threshold) {
            return Err(Conflict {
                key: "coins.success_threshold",
                why: "a success rate is in [0, 1]",
            });
        }
        if c.success_window == 0 {
            return Err(Conflict {
                key: "coins.success_window",
                why: "the success rate needs at least 1 execution",
            });
        }
        Ok(())
    }

    /// The nets do not see the reached counter.
    fn counter_in_goal(&self) -> bool {
        false
    }

    /// Goal reached with the interaction from the level below.
    fn skill_reached(&self, step: &SkillStep<'_>) -> bool {
        coins::reward(
            step.spec,
            step.factor,
            step.z,
            step.next_obs,
            step.achieved_parents,
            step.desired_parents,
        ) > 0.0
    }

    /// A level of the published chain.
    fn random_skill(&self, draw: &SkillDraw<'_>, rng: &mut dyn RngCore) -> Option<(u8, u32, u8)> {
        Some(coins::random_skill(draw.spec, draw.history, rng))
    }

    /// The goals of the chain's top level.
    fn task_skill_mask(
        &self,
        spec: &EnvSpec,
        history: &[GraphRow],
        classes: usize,
        _count: usize,
    ) -> Vec<bool> {
        coins::task_mask(spec, history, classes)
    }

    /// The goal's factor with its level's gate.
    fn task_skill(
        &self,
        id: usize,
        classes: usize,
        history: &[GraphRow],
        factors: usize,
    ) -> (u8, u32, u8) {
        let factor = (id / classes) as u8;
        let gate = coins::gate_of(history, factor, factors);
        (factor, gate, (id % classes) as u8)
    }

    /// A skill carries its level's gate: one bit of the N factors + the action.
    fn check_skill_parents(
        &self,
        parents: u32,
        factors: usize,
        _classes: usize,
    ) -> Result<(), &'static str> {
        if parents.count_ones() <= 1 && u64::from(parents) >> (factors + 1) == 0 {
            Ok(())
        } else {
            Err("a coins skill's parents are its level's one gate bit (is the actor's train.method the same?)")
        }
    }

    fn gated_nets(&self) -> bool {
        true
    }

    fn random_skills_text(&self, _classes: usize, rows: usize) -> String {
        format!(
            "random coins skills of the chain's {rows} levels (goals uniform over each factor's values)"
        )
    }
}

/// When a factor joins COInS's chain (`train.method = coins`, baselines.md §5,
/// [`crate::coins`]): the paper sets its thresholds per domain, these are round figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct CoinsConfig {
    /// Success rate (goal reached with the gate) of the top level's executions a new level
    /// needs.
    pub success_threshold: f64,
    /// Executions of the top level, in the skill phase, the success rate is measured over.
    pub success_window: usize,
    /// Interactions (graph edges into the factor from the chain's last factor, counted over
    /// the replay) a factor needs to join.
    pub min_interactions: u64,
}

impl Default for CoinsConfig {
    fn default() -> Self {
        CoinsConfig {
            success_threshold: 0.5,
            success_window: 100,
            min_interactions: 100,
        }
    }
}

impl CoinsConfig {
    /// The chain rule of these settings.
    pub fn rule(&self) -> crate::coins::ChainRule {
        crate::coins::ChainRule {
            success_threshold: self.success_threshold,
            success_window: self.success_window,
            min_interactions: i64::try_from(self.min_interactions).unwrap_or(i64::MAX),
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::{Method, SkildConfig};
    use crate::methods::{MethodSpec, Relabel, SkillReward};

    #[test]
    fn coins_is_n_goal_nets_with_goal_hindsight_and_no_reward_model() {
        let m = Method::Coins;
        assert!(!m.graph_goals() && !m.is_flat() && !m.upper_picks_skills());
        assert_eq!(m.skill_nets(3), 3);
        assert_eq!(m.relabel(), Relabel::Goal);
        assert_eq!(m.skill_reward(), SkillReward::Coins);
        assert!(!m.prioritised() && !m.trains_discriminator() && !m.trains_reward_model());
        assert!(m.spec().gated_nets() && !m.spec().counter_in_goal());
        let mut cfg = SkildConfig::default();
        cfg.train.method = m;
        // installing_printer: the largest factor block has 20 values.
        assert_eq!(cfg.skill_classes(), 20);
        assert_eq!(cfg.graph_free_skill_count(3), 60);
        assert_eq!(
            cfg.graph_free_skill_of(41, &[], 3),
            (2, 1 << 3, 1),
            "gated by the action"
        );
        assert_eq!("coins".parse::<Method>(), Ok(Method::Coins));
    }

    #[test]
    fn a_skill_carries_one_gate_bit_at_most() {
        let coins = super::Coins;
        assert!(coins.check_skill_parents(0, 3, 20).is_ok());
        assert!(
            coins.check_skill_parents(1 << 3, 3, 20).is_ok(),
            "the action's bit"
        );
        assert!(coins.check_skill_parents(0b11, 3, 20).is_err(), "two bits");
        assert!(
            coins.check_skill_parents(1 << 4, 3, 20).is_err(),
            "beyond the action"
        );
    }
}
