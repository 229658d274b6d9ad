//! What π_G chooses from, read off a skill-phase checkpoint: for every row of the history (π_G's
//! action table, spec §2.5), how often the replay holds it induced (C(i, c)), how many skill
//! executions in the replay had it as their desired row, and the mean probability the current
//! π_G gives it at the states where those executions started. A row that the visitation table
//! never shows is either missing here (never induced, so never a skill) or here but seldom
//! chosen or seldom reached; this tells which.

use crate::skill_learner::SkillLearner;
use skild_actor::{ActingError, ActingPolicies};
use skild_core::config::{Mode, SkildConfig};
use skild_core::weights::WeightsBundle;
use skild_envs::{EnvError, GraphRow};
use std::collections::HashMap;

/// States π_G is evaluated on per forward pass.
const CHUNK: usize = 4096;

/// One row of π_G's action table.
#[derive(Debug, Clone, PartialEq)]
pub struct RowSelection {
    pub row: GraphRow,
    /// Stored transitions that induced the row, C(i, c).
    pub replay_count: i64,
    /// Skill executions in the replay with the row as their desired row (every phase: the
    /// random picks of the warm-up included).
    pub executions: usize,
    /// π_G's probability of the row (summed over z where π_G also picks z), averaged over the
    /// start states of every skill execution in the replay, with the checkpoint's weights.
    pub policy_probability: f64,
}

/// Errors of reading the selection off a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum SelectionError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("graph selection: {0}")]
    Acting(#[from] ActingError),
}

/// The history rows of `learner` in π_G's order (first seen first), or nothing for a task-phase
/// run (its upper policy is π_task), a method whose skills are not graphs, or a run whose
/// history is still empty.
pub fn graph_selection(
    cfg: &SkildConfig,
    learner: &SkillLearner,
    bundle: &WeightsBundle,
) -> Result<Vec<RowSelection>, SelectionError> {
    let history = &bundle.history;
    // Flat methods have no graph goals either.
    if cfg.train.mode != Mode::SkillLearning
        || !cfg.train.method.graph_goals()
        || history.is_empty()
    {
        return Ok(Vec::new());
    }
    let spec = skild_envs::spec_of(&cfg.env.id)?;
    let replay = learner.replay();
    let index: HashMap<GraphRow, usize> =
        history.iter().enumerate().map(|(k, r)| (*r, k)).collect();
    let mut executions = vec![0usize; history.len()];
    let mut starts: Vec<usize> = Vec::new();
    for r in 0..replay.streams().len() {
        for slot in replay.ring_slots(r) {
            if !replay.flags(slot).option_resample {
                continue;
            }
            let s = replay.skill(slot);
            let row = GraphRow {
                factor: s.factor,
                parents: s.parents,
            };
            if let Some(&k) = index.get(&row) {
                executions[k] += 1;
            }
            starts.push(slot);
        }
    }
    let mut policies = ActingPolicies::new(spec, cfg, false)?;
    policies.load(bundle, 0)?;
    let mask = cfg.upper_action_mask(history.len());
    let cap = cfg.upper.action_space_n;
    let d = spec.flat_dim();
    let mut mass = vec![0f64; history.len()];
    let mut flat = Vec::new();
    for chunk in starts.chunks(CHUNK) {
        flat.resize(chunk.len() * d, 0.0);
        for (k, &slot) in chunk.iter().enumerate() {
            spec.one_hot_into(replay.obs(slot), &mut flat[k * d..(k + 1) * d]);
        }
        for p in policies.upper_probabilities(&flat, &mask)? {
            for (id, q) in p.iter().enumerate() {
                if id % cap < history.len() {
                    mass[id % cap] += q;
                }
            }
        }
    }
    let n = starts.len().max(1) as f64;
    Ok(history
        .iter()
        .enumerate()
        .map(|(k, row)| RowSelection {
            row: *row,
            replay_count: replay.counts().count(row.factor as usize, row.parents),
            executions: executions[k],
            policy_probability: mass[k] / n,
        })
        .collect())
}
