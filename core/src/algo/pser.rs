//! Priority of a factor policy's replay tree after a learn step (spec §2.6): PSER decay over the
//! preceding steps of the segment plus the graph-count weight, as SkiLD's
//! `VectorHierarchicalReplayBufferManager.update_weight` for tree `policy_i`.
//!
//! With δ_t = |CE_t| of the sampled step t and the stored error buffer e:
//!   e_t ← max(δ_t, ρ_max·e_t^old),  e_{t−k} ← max(δ_t·ρ^k, e_{t−k}^old), k = 1..W (same segment),
//!   μ_i ← running mean (window 20 000, zero-initialised) of the batch mean of the new e_t,
//!   w_c(s) = C_valid(i, c^i_s)^(−1) (0 when C_valid = 0),
//!   priority(s) = s_td·e_s·w_c(s)/μ_i + s_c·w_c(s).
//! Defaults: W = 5, ρ = 0.4, ρ_max = 0.7, s_td = 2, s_c = 1, exponent −1.

use crate::replay::ring::Rings;
use crate::replay::running_window::RunningWindow;
use serde::{Deserialize, Serialize};

/// Window of the running TD-error mean (fixed in the reference).
pub const TD_MEAN_WINDOW: usize = 20_000;

/// PSER + graph-count settings (`data.prio.lower_policy`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PserConfig {
    /// Tree exponent α.
    pub alpha: f64,
    /// Steps before the sample whose error is raised (W).
    pub decay_window: usize,
    /// Decay per step back ρ.
    pub decay_rate: f64,
    /// Factor on the sample's own previous error ρ_max.
    pub max_prev_decay: f64,
    /// Scale of the TD-error term s_td.
    pub td_error_scale: f64,
    /// Scale of the graph-count term s_c.
    pub graph_count_scale: f64,
    /// Exponent of the valid count in w_c.
    pub graph_count_power: f64,
}

impl Default for PserConfig {
    fn default() -> Self {
        PserConfig {
            alpha: 0.4,
            decay_window: 5,
            decay_rate: 0.4,
            max_prev_decay: 0.7,
            td_error_scale: 2.0,
            graph_count_scale: 1.0,
            graph_count_power: -1.0,
        }
    }
}

/// Graph-count weight C_valid^power, 0 for C_valid = 0 (count reset after warm-up).
pub fn graph_count_weight(valid_count: u64, power: f64) -> f64 {
    if valid_count == 0 {
        0.0
    } else {
        (valid_count as f64).powf(power)
    }
}

/// Per-policy PSER state: the decayed TD-error per slot and the running mean μ_i.
#[derive(Debug, Clone, PartialEq)]
pub struct PserState {
    /// Stored error e per global slot (f32 as the reference buffer).
    pub td_error: Vec<f32>,
    /// Running mean of batch-mean errors.
    pub td_mean: RunningWindow,
}

impl PserState {
    /// Zero errors over `capacity` slots.
    pub fn new(capacity: usize) -> Self {
        PserState {
            td_error: vec![0.0; capacity],
            td_mean: RunningWindow::new(TD_MEAN_WINDOW, 1),
        }
    }

    /// Current μ_i.
    pub fn mean(&self) -> f64 {
        self.td_mean.mean[0]
    }

    /// A slot was overwritten by a new transition: forget its error.
    pub fn reset_slot(&mut self, slot: usize) {
        self.td_error[slot] = 0.0;
    }

    /// Apply one learn step's per-sample errors `td` at `samples`; returns the (slot, priority)
    /// pairs to write into the policy tree, in write order (later duplicates win).
    /// `count_weight(slot)` is w_c of the slot for this policy's factor.
    pub fn update(
        &mut self,
        rings: &Rings,
        samples: &[usize],
        td: &[f32],
        cfg: &PserConfig,
        count_weight: impl Fn(usize) -> f64,
    ) -> Vec<(usize, f64)> {
        assert_eq!(samples.len(), td.len(), "one TD error per sample");
        let steps = cfg.decay_window + 1;
        // Flattened [t, prev(t), prev²(t), …] per sample with the candidate new errors.
        let mut flat: Vec<(usize, f32)> = Vec::with_capacity(steps * samples.len());
        let mut sample_errors = Vec::with_capacity(samples.len());
        for (&t, &d) in samples.iter().zip(td) {
            let d = d.abs();
            let mut slot = t;
            for k in 0..steps {
                if k > 0 {
                    slot = rings.prev(slot);
                }
                let old = self.td_error[slot];
                let (old, new) = if k == 0 {
                    ((cfg.max_prev_decay as f32) * old, d)
                } else {
                    (old, (d as f64 * cfg.decay_rate.powi(k as i32)) as f32)
                };
                let e = new.max(old);
                if k == 0 {
                    sample_errors.push(e as f64);
                }
                flat.push((slot, e));
            }
        }
        // Drop consecutive repeats (prev() stays put at the segment start).
        let mut writes: Vec<(usize, f32)> = Vec::with_capacity(flat.len());
        for (i, &(slot, e)) in flat.iter().enumerate() {
            if i == 0 || flat[i - 1].0 != slot {
                writes.push((slot, e));
            }
        }
        for &(slot, e) in &writes {
            self.td_error[slot] = e;
        }
        let batch_mean = sample_errors.iter().sum::<f64>() / sample_errors.len().max(1) as f64;
        self.td_mean.add(&[batch_mean]);
        let mu = self.mean();
        writes
            .into_iter()
            .map(|(slot, e)| {
                let wc = count_weight(slot);
                (
                    slot,
                    cfg.td_error_scale * (e as f64) * wc / mu + cfg.graph_count_scale * wc,
                )
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ring::RingFill;

    #[test]
    fn decays_backwards_within_the_segment_and_weights_by_count() {
        // One ring of 8: segment [0..2] done at 2, then [3..5] (5 = last written).
        let mut done = vec![false; 8];
        done[2] = true;
        let rings = Rings::new(
            8,
            vec![RingFill {
                len: 6,
                insertion_pointer: 6,
            }],
            &done,
        )
        .unwrap();
        let mut st = PserState::new(8);
        st.td_error[3] = 5.0;
        let cfg = PserConfig::default();
        let out = st.update(&rings, &[5], &[1.0], &cfg, |_| 0.5);
        // Slots 5, 4, 3 (segment start stays put → one write each).
        let slots: Vec<usize> = out.iter().map(|(s, _)| *s).collect();
        assert_eq!(slots, vec![5, 4, 3]);
        assert_eq!(st.td_error[5], 1.0);
        assert!((st.td_error[4] - 0.4).abs() < 1e-7);
        assert_eq!(st.td_error[3], 5.0, "older larger error is kept");
        let mu = 1.0 / TD_MEAN_WINDOW as f64;
        assert!((out[0].1 - (2.0 * 1.0 * 0.5 / mu + 0.5)).abs() < 1e-6);
        assert_eq!(graph_count_weight(0, -1.0), 0.0);
        assert_eq!(graph_count_weight(4, -1.0), 0.25);
        // The sample's own old error decays by 0.7 before the max.
        let _ = st.update(&rings, &[3], &[0.1], &cfg, |_| 1.0);
        assert!((st.td_error[3] - 3.5).abs() < 1e-6);
    }
}
