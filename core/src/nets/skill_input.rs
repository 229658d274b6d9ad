//! The input of every lower skill net (spec §2.4, §4B):
//! x = flat one-hot observation (obs_size) ++ desired goal one-hot (N + 2(N+1) + K) ++ reached
//! counter (1). Actors (acting) and the lower learner (training) encode through this one type,
//! so both always agree on the layout.

use crate::algo::goal::{GoalLayout, SkillGoal};
use skild_envs::EnvSpec;

/// Layout of the lower-net input for one env and K diversity classes.
#[derive(Debug, Clone, Copy)]
pub struct SkillInputLayout {
    spec: &'static EnvSpec,
    goal: GoalLayout,
}

impl SkillInputLayout {
    /// Layout for `spec` with `num_classes` = K.
    pub fn new(spec: &'static EnvSpec, num_classes: usize) -> Self {
        SkillInputLayout {
            spec,
            goal: GoalLayout {
                n: spec.num_factors(),
                k: num_classes,
            },
        }
    }

    /// The env.
    pub fn spec(&self) -> &'static EnvSpec {
        self.spec
    }

    /// The goal part's layout.
    pub fn goal(&self) -> GoalLayout {
        self.goal
    }

    /// Width obs_size + N + 2(N+1) + K + 1 (167 for cleaning_car with K = 4).
    pub fn width(&self) -> usize {
        self.spec.flat_dim() + self.goal.goal_size() + 1
    }

    /// Encode one input into `out` (length [`SkillInputLayout::width`]) from the compact
    /// observation values `obs` (length V), the desired goal and the reached counter.
    pub fn encode_into(&self, obs: &[u8], goal: SkillGoal, counter: f32, out: &mut [f32]) {
        assert_eq!(out.len(), self.width(), "skill input buffer length");
        assert_eq!(
            obs.len(),
            self.spec.num_vars(),
            "compact observation length"
        );
        let d = self.spec.flat_dim();
        let (flat, rest) = out.split_at_mut(d);
        self.spec.one_hot_into(obs, flat);
        let (goal_part, counter_part) = rest.split_at_mut(self.goal.goal_size());
        self.goal.encode_into(goal, goal_part);
        counter_part[0] = counter;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skild_envs::GraphRow;

    #[test]
    fn cleaning_car_layout_matches_the_worked_dimensions() {
        let spec = skild_envs::spec_of("cleaning_car").unwrap();
        let l = SkillInputLayout::new(spec, 4);
        assert_eq!(l.width(), 167, "spec §4B: 142 + 24 + 1");
        let obs = vec![0u8; spec.num_vars()];
        let goal = SkillGoal {
            row: GraphRow {
                factor: 2,
                parents: 0b100_0100,
            },
            z: 3,
        };
        let mut x = vec![9.0; l.width()];
        l.encode_into(&obs, goal, 1.0, &mut x);
        let mut flat = vec![0.0; spec.flat_dim()];
        spec.one_hot_into(&obs, &mut flat);
        assert_eq!(&x[..142], &flat[..]);
        assert_eq!(&x[142..166], &l.goal().encode(goal)[..]);
        assert_eq!(x[166], 1.0);
    }
}
