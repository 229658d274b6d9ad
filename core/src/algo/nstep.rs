//! n-step windows and returns over the segmented ring store (spec §3.3, §4A.2), with the
//! semantics of tianshou 0.5.1 `compute_nstep_return`:
//!
//! - the window of sample t is the chain t, next(t), next²(t), … (n slots; it stays put at a
//!   segment end, see [`Rings::next`]);
//! - rewards are summed up to and including the first slot whose segment ends there
//!   (terminated, truncated or the unfinished last written row): m ≤ n rewards;
//! - the bootstrap value is taken at the chain's last slot, discounted by γ^m and dropped only
//!   when that slot is *terminated* (truncation and the unfinished tail still bootstrap).
//!
//! G_t = Σ_{k<m} γ^k r_{t+k} + γ^m · [¬terminated(last)] · Q(last).

use crate::replay::ring::Rings;

/// One sample's n-step window.
#[derive(Debug, Clone, PartialEq)]
pub struct NstepWindow {
    /// The n slots of the chain (`chain[0]` is the sample itself).
    pub chain: Vec<usize>,
    /// Σ_{k<m} γ^k r over the rewards inside the segment.
    pub reward_sum: f64,
    /// Number m of rewards summed.
    pub rewards_used: usize,
    /// Is the bootstrap kept? (`false` iff the chain's last slot is terminated)
    pub bootstrap_mask: bool,
    /// γ^m · mask: the factor in front of the bootstrap value.
    pub bootstrap_discount: f64,
}

impl NstepWindow {
    /// Slot whose value bootstraps the return (the chain's last slot).
    pub fn last(&self) -> usize {
        *self.chain.last().expect("n ≥ 1")
    }

    /// The scalar n-step return for a bootstrap value `q_last` = Q_target(obs_next of last).
    pub fn value(&self, q_last: f64) -> f64 {
        self.reward_sum + self.bootstrap_discount * q_last
    }
}

/// Σ_{k<m} γ^k r_k of a window's m rewards, summed from the last one back; every n-step
/// return is summed here, so the same rewards give the same bits wherever they are summed.
pub fn discounted_sum(rewards: impl DoubleEndedIterator<Item = f32>, gamma: f64) -> f64 {
    rewards.rev().fold(0.0, |sum, r| r as f64 + gamma * sum)
}

/// The n-step windows of `samples` (global slots), `n ≥ 1`.
/// `rew` and `terminated` are per global slot.
pub fn nstep_windows(
    rings: &Rings,
    rew: &[f32],
    terminated: &[bool],
    samples: &[usize],
    n: usize,
    gamma: f64,
) -> Vec<NstepWindow> {
    assert!(n >= 1, "n-step needs n ≥ 1");
    // A segment ends at done slots and at each ring's last written (unfinished) slot.
    let ends_here = |g: usize| rings.is_segment_end(g);
    samples
        .iter()
        .map(|&t| {
            let chain = rings.forward_window(t, n);
            let rewards_used = chain
                .iter()
                .position(|&g| ends_here(g))
                .map_or(n, |k| k + 1);
            let reward_sum = discounted_sum(chain[..rewards_used].iter().map(|&g| rew[g]), gamma);
            let last = *chain.last().expect("n ≥ 1");
            let bootstrap_mask = !terminated[last];
            let bootstrap_discount = if bootstrap_mask {
                gamma.powi(rewards_used as i32)
            } else {
                0.0
            };
            NstepWindow {
                chain,
                reward_sum,
                rewards_used,
                bootstrap_mask,
                bootstrap_discount,
            }
        })
        .collect()
}

/// The index chains as an `(n, batch)` table (tianshou's `indices` stack).
pub fn index_chain_table(windows: &[NstepWindow]) -> Vec<Vec<usize>> {
    let n = windows.first().map_or(0, |w| w.chain.len());
    (0..n)
        .map(|k| windows.iter().map(|w| w.chain[k]).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ring::RingFill;

    #[test]
    fn stops_at_termination_and_bootstraps_through_truncation() {
        // Slots: 0 1 2(terminated) 3 4(truncated) 5(last written, unfinished)
        let terminated = [false, false, true, false, false, false];
        let truncated = [false, false, false, false, true, false];
        let mut done: Vec<bool> = terminated
            .iter()
            .zip(&truncated)
            .map(|(a, b)| *a || *b)
            .collect();
        done.resize(8, false);
        let rings = Rings::new(
            8,
            vec![RingFill {
                len: 6,
                insertion_pointer: 6,
            }],
            &done,
        )
        .unwrap();
        let mut term = terminated.to_vec();
        term.resize(8, false);
        let rew = [1.0f32, 2.0, 4.0, 8.0, 16.0, 32.0, 0.0, 0.0];
        let w = nstep_windows(&rings, &rew, &term, &[0, 1, 3, 5], 3, 0.5);
        assert_eq!(w[0].chain, vec![0, 1, 2]);
        assert_eq!(w[0].reward_sum, 1.0 + 0.5 * 2.0 + 0.25 * 4.0);
        assert_eq!(
            w[0].bootstrap_discount, 0.0,
            "terminated window end drops the bootstrap"
        );
        assert_eq!(w[1].chain, vec![1, 2, 2]);
        assert_eq!(w[1].rewards_used, 2);
        assert_eq!(w[2].chain, vec![3, 4, 4]);
        assert_eq!(
            w[2].bootstrap_discount, 0.25,
            "truncation bootstraps with γ^m"
        );
        assert_eq!(w[3].chain, vec![5, 5, 5]);
        assert_eq!(w[3].value(10.0), 32.0 + 0.5 * 10.0);
    }
}
