//! The skill goal vector of the lower policies (spec §1.3 step 2, §2.2, §4.1):
//! desired/achieved goal = onehot_N(factor i) ++ per parent j = 0..N onehot_2(bit j) ++ onehot_K(z).
//! The first N + 2(N+1) entries are the sub-graph one-hot ("graph part") the discriminator uses.

use skild_envs::GraphRow;

/// Errors decoding a goal vector.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalError {
    #[error("goal vector has {got} entries; layout N={n}, K={k} needs {expected}")]
    BadLength {
        got: usize,
        n: usize,
        k: usize,
        expected: usize,
    },
    #[error("goal vector {part} one-hot {values:?} has no single 1")]
    NotOneHot { part: String, values: Vec<f32> },
}

/// A skill (i, p, z): the desired sub-graph row and the diversity index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SkillGoal {
    /// Target factor i and parent bits p.
    pub row: GraphRow,
    /// Diversity index z ∈ 0..K.
    pub z: usize,
}

/// Sizes of the goal layout for N factors and K diversity classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GoalLayout {
    /// Number of factors N.
    pub n: usize,
    /// Number of DIAYN classes K.
    pub k: usize,
}

impl GoalLayout {
    /// Size N + 2(N+1) of the graph part.
    pub fn graph_size(&self) -> usize {
        self.n + 2 * (self.n + 1)
    }

    /// Size of the whole goal vector.
    pub fn goal_size(&self) -> usize {
        self.graph_size() + self.k
    }

    /// Whole goal vector of a skill.
    pub fn encode(&self, goal: SkillGoal) -> Vec<f32> {
        let mut v = vec![0.0; self.goal_size()];
        self.encode_into(goal, &mut v);
        v
    }

    /// Write the graph part of `row` into `out` (length [`GoalLayout::graph_size`]).
    pub fn encode_graph_into(&self, row: GraphRow, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.graph_size());
        out.fill(0.0);
        out[row.factor as usize] = 1.0;
        for j in 0..=self.n {
            let bit = (row.parents >> j & 1) as usize;
            out[self.n + 2 * j + bit] = 1.0;
        }
    }

    /// Write the whole goal vector of a skill into `out` (length [`GoalLayout::goal_size`]),
    /// without allocating.
    pub fn encode_into(&self, goal: SkillGoal, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.goal_size());
        let (graph, z) = out.split_at_mut(self.graph_size());
        self.encode_graph_into(goal.row, graph);
        z.fill(0.0);
        z[goal.z] = 1.0;
    }

    /// Decode a goal vector (exact one-hots expected).
    pub fn decode(&self, v: &[f32]) -> Result<SkillGoal, GoalError> {
        if v.len() != self.goal_size() {
            return Err(GoalError::BadLength {
                got: v.len(),
                n: self.n,
                k: self.k,
                expected: self.goal_size(),
            });
        }
        let one = |part: &str, xs: &[f32]| -> Result<usize, GoalError> {
            let hot: Vec<usize> = xs
                .iter()
                .enumerate()
                .filter(|(_, x)| **x == 1.0)
                .map(|(i, _)| i)
                .collect();
            match hot.as_slice() {
                [i] if xs.iter().filter(|x| **x != 0.0).count() == 1 => Ok(*i),
                _ => Err(GoalError::NotOneHot {
                    part: part.to_string(),
                    values: xs.to_vec(),
                }),
            }
        };
        let factor = one("factor", &v[..self.n])?;
        let mut parents = 0u32;
        for j in 0..=self.n {
            let s = self.n + 2 * j;
            parents |= (one(&format!("parent {j}"), &v[s..s + 2])? as u32) << j;
        }
        let z = one("z", &v[self.graph_size()..])?;
        Ok(SkillGoal {
            row: GraphRow {
                factor: factor as u8,
                parents,
            },
            z,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_decode_round_trip_and_errors() {
        let l = GoalLayout { n: 3, k: 4 };
        let g = SkillGoal {
            row: GraphRow {
                factor: 1,
                parents: 0b1010,
            },
            z: 2,
        };
        let v = l.encode(g);
        assert_eq!(v.len(), 15);
        assert_eq!(&v[..11], &[0., 1., 0., 1., 0., 0., 1., 1., 0., 0., 1.]);
        assert_eq!(l.decode(&v).unwrap(), g);
        assert!(matches!(
            l.decode(&v[..10]),
            Err(GoalError::BadLength { .. })
        ));
        let mut bad = v.clone();
        bad[0] = 1.0;
        assert!(matches!(l.decode(&bad), Err(GoalError::NotOneHot { .. })));
    }
}
