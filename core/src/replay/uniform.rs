//! Uniform batches for the DIAYN discriminator (spec §4A.3, §2.3): slots drawn uniformly over
//! every stored transition, optionally keeping only those whose collection-time achieved row
//! matched the desired one (the reference filter, which uses the stored achieved goal).

use super::error::ReplayError;
use super::store::{LowerReplay, SampledSlots, REACHED_AT_COLLECTION};
use crate::algo::goal::SkillGoal;
use rand::Rng;

/// A discriminator batch.
#[derive(Debug, Clone, PartialEq)]
pub struct UniformBatch {
    /// Sampled slots (after the filter).
    pub sampled: SampledSlots,
    /// Desired goal (i, p, z) of each row, (batch,).
    pub desired: Vec<SkillGoal>,
    /// Compact s', (batch, V); s'^i is `spec.var_range(i)` of each row.
    pub next_obs: Vec<u8>,
    /// Did the collection-time graph row of factor i match p? (batch,)
    pub reached: Vec<bool>,
}

impl LowerReplay {
    /// Draw `batch` stored transitions uniformly (with replacement); with `only_reached` keep
    /// just the rows whose skill row was reached at collection time (may leave fewer, or none).
    pub fn sample_uniform<R: Rng + ?Sized>(
        &self,
        batch: usize,
        only_reached: bool,
        rng: &mut R,
    ) -> Result<UniformBatch, ReplayError> {
        let total = self.len();
        if total == 0 {
            return Err(ReplayError::Empty {
                what: "a uniform batch",
            });
        }
        // Cumulative fills map a draw in [0, total) to (ring, age).
        let mut cum = Vec::with_capacity(self.fills.len());
        let mut acc = 0;
        for f in &self.fills {
            acc += f.len;
            cum.push(acc);
        }
        let mut slots = Vec::with_capacity(batch);
        for _ in 0..batch {
            let u = rng.random_range(0..total);
            let r = cum.partition_point(|&c| c <= u);
            let before = if r == 0 { 0 } else { cum[r - 1] };
            // Any slot of a ring is equally likely, so the local index is the age offset itself.
            slots.push(r * self.sub_size + (u - before));
        }
        if only_reached {
            slots.retain(|&s| self.cols.flags[s] & REACHED_AT_COLLECTION != 0);
        }
        let v = self.num_vars();
        let mut next_obs = Vec::with_capacity(slots.len() * v);
        for &s in &slots {
            next_obs.extend_from_slice(self.next_obs(s));
        }
        let desired = slots.iter().map(|&s| self.stored_goal(s)).collect();
        let reached = slots
            .iter()
            .map(|&s| self.cols.flags[s] & REACHED_AT_COLLECTION != 0)
            .collect();
        Ok(UniformBatch {
            sampled: self.stamp(slots),
            desired,
            next_obs,
            reached,
        })
    }

    /// Was the skill row of `slot` reached at collection time?
    pub fn reached_at_collection(&self, slot: usize) -> bool {
        self.cols.flags[slot] & REACHED_AT_COLLECTION != 0
    }
}
