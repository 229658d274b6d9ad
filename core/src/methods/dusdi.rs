//! DUSDi (Hu, Wang, Stone, Martín-Martín, NeurIPS 2024; docs/methods.md "DUSDi"): a skill is
//! one component z_i ∈ 0..K per env factor, all drawn together; component i is rewarded for
//! being predictable from factor i's next value and not from the other factors'
//! (r = Σ_i [log q_i(z_i ∣ s'^i) + log K] − λ·[log q̃_i(z_i ∣ s'^¬i) + log K]); π_task picks the
//! whole z every T steps. The discriminators train beside the skill nets
//! (`skild_learner::method_parts`).
//!
//! choice: the joint z travels packed as Σ_i z_i·K^i in the skill's `parents` column (u32), with
//! factor 0 and z 0, so the transition layout, transports and replay carry it unchanged.
//! choice: one Rainbow net (the factor dimension of the skill network is 1) whose goal input is
//! the N one-hots of z_i, trained on the summed reward. **Not built as in the paper**: its Q is
//! Σ_i Q_i with one critic per component on r_i (the Q decomposition); here the one net learns
//! Σ_i r_i. No relabelling, a uniform replay (the paper's code has neither HER nor PER).
//! choice: π_task is the shared PPO with one categorical over the K^N joint skills (64 on
//! installing_printer, 4096 on thawing and cleaning_car), not the paper's multi-discrete head.
//! choice: λ is `dusdi.penalty_scale` from the first step, and every step of an execution is
//! rewarded (the code switches λ on after a quarter of pre-training and masks each execution's
//! first steps).

use super::SkillStep;
use super::{Conflict, MethodSections, MethodSpec, SkillDraw, SkillReward, SkillSpaceInputs};
use crate::algo::goal::{GoalLayout, SkillGoal};
use rand::{Rng, RngCore};
use serde::{Deserialize, Serialize};
use skild_config_derive::ConfigDocs;
use skild_envs::GraphRow;

/// π_task's head over the K^N joint skills is at most this wide.
pub const MAX_JOINT_SKILLS: usize = 4096;

/// `dusdi`.
#[derive(Debug)]
pub struct Dusdi;

/// Component i of the packed joint skill `packed` with K = `classes`.
pub fn component(packed: u32, i: usize, classes: usize) -> usize {
    (packed as usize / classes.pow(i as u32)) % classes
}

/// The joint skill of components `z` packed as Σ_i z_i·K^i.
pub fn pack(z: &[usize], classes: usize) -> u32 {
    z.iter().rev().fold(0, |acc, &zi| acc * classes + zi) as u32
}

impl MethodSpec for Dusdi {
    fn name(&self) -> &'static str {
        "dusdi"
    }

    fn summary(&self) -> &'static str {
        "DUSDi (Hu et al. 2024): one z_i per factor, rewarded for moving factor i only"
    }

    fn config_section(&self) -> Option<&'static str> {
        Some("dusdi")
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
        inputs.num_diversity_classes
    }

    fn check(&self, sections: &MethodSections<'_>) -> Result<(), Conflict> {
        let (k, n) = (sections.classes, sections.factors);
        if k < 2
            || k.checked_pow(n as u32)
                .is_none_or(|joint| joint > MAX_JOINT_SKILLS)
        {
            return Err(Conflict {
                key: "option.num_diversity_classes",
                why: "DUSDi's K^N joint skills (N = the env's factors) must be 2 or more and at most 4096",
            });
        }
        if !sections.dusdi.penalty_scale.is_finite() || sections.dusdi.penalty_scale < 0.0 {
            return Err(Conflict {
                key: "dusdi.penalty_scale",
                why: "λ is a finite weight ≥ 0",
            });
        }
        Ok(())
    }

    /// N one-hots of K, one per component.
    fn goal_width(&self, layout: GoalLayout) -> usize {
        layout.n * layout.k
    }

    fn encode_goal(&self, layout: GoalLayout, goal: SkillGoal, out: &mut [f32]) {
        out.fill(0.0);
        for i in 0..layout.n {
            out[i * layout.k + component(goal.row.parents, i, layout.k)] = 1.0;
        }
    }

    /// No desired graph: every step counts as reached.
    fn skill_reached(&self, _step: &SkillStep<'_>) -> bool {
        true
    }

    fn random_skill(&self, draw: &SkillDraw<'_>, rng: &mut dyn RngCore) -> Option<(u8, u32, u8)> {
        let z: Vec<usize> = (0..draw.spec.num_factors())
            .map(|_| rng.random_range(0..draw.classes))
            .collect();
        Some((0, pack(&z, draw.classes), 0))
    }

    fn task_skill_count(&self, _nets: usize, classes: usize, factors: usize) -> usize {
        classes.pow(factors as u32)
    }

    fn task_skill(
        &self,
        id: usize,
        _classes: usize,
        _history: &[GraphRow],
        _factors: usize,
    ) -> (u8, u32, u8) {
        (0, id as u32, 0)
    }

    fn task_skill_id(&self, row: GraphRow, _z: u8, _classes: usize) -> usize {
        row.parents as usize
    }

    fn check_skill_parents(
        &self,
        parents: u32,
        factors: usize,
        classes: usize,
    ) -> Result<(), &'static str> {
        if (parents as usize) < classes.pow(factors as u32) {
            Ok(())
        } else {
            Err("a dusdi skill's parents are its packed z, below K^N (is the actor's train.method the same?)")
        }
    }

    fn random_skills_text(&self, classes: usize, _rows: usize) -> String {
        format!("random dusdi skills (each factor's component uniform over {classes})")
    }
}

/// DUSDi's penalty (`train.method = dusdi`, docs/methods.md "DUSDi"); the discriminators have
/// the `[diayn]` widths, learning rate and batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct DusdiConfig {
    /// λ: the weight of the penalty log q̃_i(z_i ∣ s'^¬i) + log K (the paper's code: 0.1).
    pub penalty_scale: f64,
}

impl Default for DusdiConfig {
    fn default() -> Self {
        DusdiConfig { penalty_scale: 0.1 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Method, SkildConfig};
    use rand::SeedableRng;

    #[test]
    fn components_pack_and_unpack() {
        let z = [3, 0, 2];
        let packed = pack(&z, 4);
        assert_eq!(packed, 3 + 2 * 16);
        for (i, &zi) in z.iter().enumerate() {
            assert_eq!(component(packed, i, 4), zi);
        }
    }

    #[test]
    fn the_goal_is_one_one_hot_per_factor() {
        let layout = GoalLayout { n: 3, k: 4 };
        let goal = SkillGoal {
            row: GraphRow {
                factor: 0,
                parents: pack(&[1, 3, 0], 4),
            },
            z: 0,
        };
        let mut out = vec![9.0; Dusdi.goal_width(layout)];
        Dusdi.encode_goal(layout, goal, &mut out);
        let hot: Vec<usize> = (0..12).filter(|&j| out[j] == 1.0).collect();
        assert_eq!(hot, vec![1, 4 + 3, 8]);
        assert_eq!(out.iter().sum::<f32>(), 3.0);
    }

    #[test]
    fn random_skills_cover_the_joint_space_and_the_task_policy_indexes_it() {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let draw = SkillDraw {
            spec,
            nets: 1,
            classes: 4,
            history: &[],
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut seen = [0usize; 64];
        for _ in 0..6400 {
            let (f, parents, z) = Dusdi.random_skill(&draw, &mut rng).unwrap();
            assert_eq!((f, z), (0, 0));
            assert!(Dusdi.check_skill_parents(parents, 3, 4).is_ok());
            seen[parents as usize] += 1;
        }
        assert!(seen.iter().all(|&c| (50..150).contains(&c)), "{seen:?}");
        assert!(Dusdi.check_skill_parents(64, 3, 4).is_err());
        let mut cfg = SkildConfig::default();
        cfg.train.method = Method::Dusdi;
        assert_eq!(cfg.graph_free_skill_count(3), 64);
        assert_eq!(cfg.graph_free_skill_of(37, &[], 3), (0, 37, 0));
        let row = GraphRow {
            factor: 0,
            parents: 37,
        };
        assert_eq!(cfg.graph_free_skill_id(row, 0), 37);
    }

    #[test]
    fn too_many_joint_skills_name_the_key() {
        let mut cfg = SkildConfig::default();
        cfg.train.method = Method::Dusdi;
        cfg.env.id = "cleaning_car".into();
        assert!(cfg.validate().is_ok(), "4^6 = 4096");
        cfg.option.num_diversity_classes = 5;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("option.num_diversity_classes"), "{err}");
        cfg.option.num_diversity_classes = 4;
        cfg.dusdi.penalty_scale = -1.0;
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("dusdi.penalty_scale"), "{err}");
    }
}
