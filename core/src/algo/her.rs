//! Lower HER relabelling for factor policy i (spec §3.4) with the HER priority raise of §2.6,
//! as SkiLD's `rewrite_transitions` + `relabel_weight_with_her_goal`.
//!
//! For a sampled batch:
//! 1. samples are sorted per ring, chronologically; each gets the forward window of `horizon`
//!    slots (clipped at its segment end); samples whose windows end at the same slot form a group
//!    (one skill execution);
//! 2. a group is relabelled with probability 1 − 1/future_k, and always when its skill factor ≠ i;
//! 3. the goal step t' is drawn in the window of the group's *latest* sample with
//!    P ∝ max(1e-30, w_c(t')) (w_c = C_valid(i, c^i)^(−1), 0 when C_valid = 0; repeats weigh 0);
//! 4. the new desired goal (i, graph_{t'}[i,:], z of t') covers the window of the group's
//!    *earliest* sample (obs and obs_next desired goals);
//! 5. once PER statistics exist (μ_i ≠ 0): for the steps of the segment before t' (up to
//!    horizon − 1 back) the count index of factor i is replaced by the goal's when the goal's row
//!    is rarer, their priority becomes s_td·e·w/μ_i + s_c·w with w = max(w_c, w_c(t')), and their
//!    next reached counter is recomputed for the new goal (cumulative, clipped at 1). The goal
//!    step itself keeps its counter ([QUIRK], reproduced).
//!
//! Nothing is mutated: the result lists the temporary overrides (goals, counters, count
//! indices — valid for this batch only) and the permanent priority writes for tree `policy_i`.
//! Random numbers come from `draw` (uniform [0,1)), consumed in the reference order: one per
//! sample (the unused "future offset"), one coin per group, one goal draw per relabelled group.

use super::goal::SkillGoal;
use super::pser::{graph_count_weight, PserState};
use crate::replay::ring::Rings;
use skild_envs::{Graph, GraphRow};

/// Floor of the goal-choice weights (keeps the distribution defined when all counts are 0).
pub const GOAL_WEIGHT_FLOOR: f64 = 1e-30;

/// HER settings (`data.her.lower` and the lower-policy PER scales).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HerConfig {
    /// Window length (= skill length T).
    pub horizon: usize,
    /// future_k: a same-factor group is relabelled with probability 1 − 1/future_k.
    pub future_k: f64,
    /// s_td of the priority raise.
    pub td_error_scale: f64,
    /// s_c of the priority raise.
    pub graph_count_scale: f64,
    /// Exponent of C_valid in w_c.
    pub graph_count_power: f64,
    /// Reached-step count that sets the sticky counter to 1.
    pub reached_threshold: f64,
}

impl Default for HerConfig {
    fn default() -> Self {
        HerConfig {
            horizon: 20,
            future_k: 8.0,
            td_error_scale: 2.0,
            graph_count_scale: 1.0,
            graph_count_power: -1.0,
            reached_threshold: 1.0,
        }
    }
}

/// Read-only view of the lower store's per-slot data HER needs (all indexed by global slot).
#[derive(Debug, Clone, Copy)]
pub struct HerSlots<'a> {
    /// Ring layout and segment ends.
    pub rings: &'a Rings<'a>,
    /// Current (possibly re-inferred) graph of each slot.
    pub graphs: &'a [Graph],
    /// Skill factor of each slot.
    pub option_choice: &'a [usize],
    /// Stored desired goal of each slot (its z is kept by relabelling).
    pub desired: &'a [SkillGoal],
}

/// One relabelled skill execution.
#[derive(Debug, Clone, PartialEq)]
pub struct RelabelledGroup {
    /// Forward window of the group's earliest sample: the slots that get the new goal.
    pub window: Vec<usize>,
    /// Chosen goal step t'.
    pub goal_slot: usize,
    /// New desired goal (policy factor, its row at t', original z).
    pub goal: SkillGoal,
}

/// Outcome of relabelling one sampled batch for one factor policy.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HerRelabelling {
    /// Samples in processing order (per ring, chronological).
    pub sorted_samples: Vec<usize>,
    /// Forward window of each sorted sample, (samples, horizon).
    pub sample_windows: Vec<Vec<usize>>,
    /// Relabelled groups in order.
    pub groups: Vec<RelabelledGroup>,
    /// Temporary: new count index c^i for (slot, value).
    pub count_idx_overrides: Vec<(usize, u32)>,
    /// Temporary: new obs_next reached counter for (slot, value).
    pub counter_overrides: Vec<(usize, f32)>,
    /// Permanent: un-powered priorities for tree `policy_i`, in write order.
    pub priority_updates: Vec<(usize, f64)>,
}

impl HerRelabelling {
    /// (slot, new desired goal) for every slot of every relabelled window.
    pub fn goal_overrides(&self) -> impl Iterator<Item = (usize, SkillGoal)> + '_ {
        self.groups
            .iter()
            .flat_map(|g| g.window.iter().map(move |&s| (s, g.goal)))
    }
}

/// Relabel `samples` for factor policy `policy`. `valid` is C_valid (N, 2^{N+1});
/// `pser` is the policy's PSER state when its tree is prioritised (None: no priority raise).
pub fn relabel(
    slots: &HerSlots,
    samples: &[usize],
    policy: usize,
    valid: &[Vec<u64>],
    pser: Option<&PserState>,
    cfg: &HerConfig,
    draw: &mut dyn FnMut() -> f64,
) -> HerRelabelling {
    let mut out = HerRelabelling::default();
    if samples.is_empty() {
        return out;
    }
    let rings = slots.rings;
    let sorted = rings.sort_chronologically(samples);
    let windows: Vec<Vec<usize>> = sorted
        .iter()
        .map(|&t| rings.forward_window(t, cfg.horizon))
        .collect();
    // The reference draws a uniform "future offset" per sample that the count-based choice
    // overrides; consume it to keep the random stream aligned.
    for _ in 0..sorted.len() {
        draw();
    }
    // Groups: runs of samples whose windows end at the same slot, as (first, last) positions.
    let mut groups: Vec<(usize, usize)> = Vec::new();
    for (pos, w) in windows.iter().enumerate() {
        match groups.last_mut() {
            Some((first, last)) if windows[*first].last() == w.last() => *last = pos,
            _ => groups.push((pos, pos)),
        }
    }
    let relabel_p = 1.0 - 1.0 / cfg.future_k;
    let chosen: Vec<(usize, usize)> = groups
        .iter()
        .filter(|(first, _)| {
            let coin = draw() < relabel_p;
            coin || slots.option_choice[sorted[*first]] != policy
        })
        .copied()
        .collect();

    let weight_of = |slot: usize| -> f64 {
        let c = slots.graphs[slot].row(policy) as usize;
        graph_count_weight(valid[policy][c], cfg.graph_count_power)
    };
    let mut goal_slots = Vec::with_capacity(chosen.len());
    for &(first, last) in &chosen {
        let window = &windows[last];
        let mut weights: Vec<f64> = window
            .iter()
            .map(|&s| weight_of(s).max(GOAL_WEIGHT_FLOOR))
            .collect();
        for k in 1..window.len() {
            if window[k] == window[k - 1] {
                weights[k] = 0.0;
            }
        }
        let total: f64 = weights.iter().sum();
        let u = draw();
        let mut cum = 0.0;
        let mut choice = 0;
        for (k, w) in weights.iter().enumerate() {
            cum += w / total;
            if u < cum {
                choice = k;
                break;
            }
        }
        let goal_slot = window[choice];
        goal_slots.push(goal_slot);
        let goal = SkillGoal {
            row: GraphRow {
                factor: policy as u8,
                parents: slots.graphs[goal_slot].row(policy),
            },
            z: slots.desired[goal_slot].z,
        };
        out.groups.push(RelabelledGroup {
            window: windows[first].clone(),
            goal_slot,
            goal,
        });
    }

    if let Some(pser) = pser.filter(|p| p.mean() != 0.0) {
        for &goal_slot in &goal_slots {
            raise_before_goal(slots, goal_slot, policy, pser, cfg, &weight_of, &mut out);
        }
    }
    out.sorted_samples = sorted;
    out.sample_windows = windows;
    out
}

/// Step 5 for one goal: count-index overrides, priority raise and counter recomputation for
/// the segment's steps before the goal.
fn raise_before_goal(
    slots: &HerSlots,
    goal_slot: usize,
    policy: usize,
    pser: &PserState,
    cfg: &HerConfig,
    weight_of: &dyn Fn(usize) -> f64,
    out: &mut HerRelabelling,
) {
    // back[0] = goal, back[k] = k steps earlier (repeats at the segment start).
    let back = slots.rings.backward_window(goal_slot, cfg.horizon);
    let goal_w = weight_of(goal_slot);
    let goal_c = slots.graphs[goal_slot].row(policy);
    for &s in &back {
        if weight_of(s) < goal_w {
            out.count_idx_overrides.push((s, goal_c));
        }
    }
    let distinct: Vec<usize> = (1..back.len())
        .filter(|&k| back[k] != back[k - 1])
        .collect();
    let mu = pser.mean();
    for &k in &distinct {
        let s = back[k];
        let w = weight_of(s).max(goal_w);
        let e = pser.td_error[s] as f64;
        out.priority_updates.push((
            s,
            cfg.td_error_scale * e * w / mu + cfg.graph_count_scale * w,
        ));
    }
    // Counter of step s = min(1, #reached steps from the segment start up to s) for the new goal.
    let reached: Vec<bool> = back
        .iter()
        .enumerate()
        .map(|(k, &s)| (k == 0 || back[k] != back[k - 1]) && slots.graphs[s].row(policy) == goal_c)
        .collect();
    let mut suffix = vec![0.0f64; back.len() + 1];
    for k in (0..back.len()).rev() {
        suffix[k] = suffix[k + 1] + f64::from(u8::from(reached[k]));
    }
    for &k in &distinct {
        let counter = (suffix[k] / cfg.reached_threshold).clamp(0.0, 1.0) as f32;
        out.counter_overrides.push((back[k], counter));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ring::RingFill;

    #[test]
    fn other_factor_groups_are_always_relabelled_to_the_policy_factor() {
        // One ring: segment [0..3] of factor 1 (truncated at 3).
        let mut done = vec![false; 8];
        done[3] = true;
        let rings = Rings::new(
            8,
            vec![RingFill {
                len: 4,
                insertion_pointer: 4,
            }],
            &done,
        )
        .unwrap();
        let mut g = Graph::identity(2);
        g.set_row(0, 0b101);
        let graphs = vec![g; 8];
        let desired = vec![
            SkillGoal {
                row: GraphRow {
                    factor: 1,
                    parents: 0b010
                },
                z: 3
            };
            8
        ];
        let slots = HerSlots {
            rings: &rings,
            graphs: &graphs,
            option_choice: &[1; 8],
            desired: &desired,
        };
        let valid = vec![vec![5u64; 8], vec![5u64; 8]];
        // Coin 0.99 would say "no", but the factor differs from policy 0.
        let mut draws = [0.5, 0.5, 0.99, 0.3].into_iter();
        let r = relabel(
            &slots,
            &[2, 1],
            0,
            &valid,
            None,
            &HerConfig {
                horizon: 4,
                ..Default::default()
            },
            &mut || draws.next().unwrap(),
        );
        assert_eq!(r.sorted_samples, vec![1, 2]);
        assert_eq!(r.groups.len(), 1);
        assert_eq!(r.groups[0].window, vec![1, 2, 3, 3]);
        assert_eq!(
            r.groups[0].goal,
            SkillGoal {
                row: GraphRow {
                    factor: 0,
                    parents: 0b101
                },
                z: 3
            }
        );
        assert!(
            r.priority_updates.is_empty() && r.counter_overrides.is_empty(),
            "no PER statistics yet"
        );
    }
}
