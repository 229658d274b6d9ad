//! Sticky stage checkpoints and the sparse reward derived from them
//! (`shared/spec/envs.md` §1.7, §2.4, §3.4, §4.4).
//!
//! Flags are bit sets (bit k = checkpoint k in the env's walk order, `succeed` last), so one
//! `update_stage_checkpoint` call is a few bit operations: the first unset checkpoint whose
//! condition holds is the lowest set bit of `!flags & conds`.

use crate::env::{TaskOutcome, MAX_TASKS};

/// Checkpoint flags and `stage_completion_tracker` of every task of an env.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Checkpoints {
    /// `flags[task]`: bit k set = checkpoint k reached.
    pub flags: [u16; MAX_TASKS],
    /// `stage_completion_tracker[task]`.
    pub tracker: [u8; MAX_TASKS],
}

impl Checkpoints {
    /// Is checkpoint `k` of `task` set?
    #[inline]
    pub fn get(&self, task: usize, k: usize) -> bool {
        self.flags[task] >> k & 1 == 1
    }

    /// Set or clear checkpoint `k` of `task` (state loading).
    pub fn put(&mut self, task: usize, k: usize, value: bool) {
        self.flags[task] = (self.flags[task] & !(1 << k)) | (value as u16) << k;
    }

    /// The reference `update_stage_checkpoint` for one task with `n` checkpoints: set the first
    /// unset checkpoint whose condition holds (bit k of `conds`) and stop; return whether one
    /// was set. Conditions that read earlier flags (`succeed` of some tasks) must be computed
    /// from the flags *before* this call, as the reference returns right after setting one.
    #[inline]
    pub fn update(&mut self, task: usize, n: usize, conds: u16) -> bool {
        let pick = !self.flags[task] & conds & ((1u16 << n) - 1);
        if pick == 0 {
            return false;
        }
        self.flags[task] |= pick & pick.wrapping_neg();
        self.tracker[task] = self.tracker[task].saturating_add(1);
        true
    }

    /// Update `task` and build its outcome. `lag`: report `success` as read before the update
    /// (the printer's one-step lag, §2.4); the other envs read it after.
    #[inline]
    pub fn outcome(&mut self, task: usize, n: usize, lag: bool, conds: u16) -> TaskOutcome {
        let before = self.get(task, n - 1);
        let set = self.update(task, n, conds);
        let after = self.get(task, n - 1);
        TaskOutcome {
            reward: if after { 0.0 } else { -1.0 },
            success: if lag { before } else { after },
            stage_reward: set as u8 as f32,
            stage_completion: self.tracker[task],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_most_one_checkpoint_per_call_in_walk_order() {
        let mut c = Checkpoints::default();
        let o = c.outcome(0, 3, false, 0b111);
        assert_eq!(
            (o.reward, o.success, o.stage_reward, o.stage_completion),
            (-1.0, false, 1.0, 1)
        );
        assert_eq!(c.flags[0], 0b001);
        c.outcome(0, 3, false, 0b111);
        let o = c.outcome(0, 3, true, 0b111);
        // succeed set on this call: reward 0 at once, the lagging success still false
        assert_eq!((o.reward, o.success, o.stage_completion), (0.0, false, 3));
        let o = c.outcome(0, 3, true, 0b111);
        assert_eq!((o.reward, o.success, o.stage_reward), (0.0, true, 0.0));
    }

    #[test]
    fn later_checkpoints_can_fire_first_and_flags_stay_set() {
        let mut c = Checkpoints::default();
        assert!(c.update(1, 3, 0b010));
        assert!(!c.update(1, 3, 0b010));
        assert!(c.update(1, 3, 0b011));
        assert_eq!((c.flags[1], c.tracker[1]), (0b011, 2));
        assert!(
            !c.update(1, 3, 0),
            "sticky: nothing is cleared when conditions fail"
        );
        assert!(!c.update(1, 3, 0b1000), "bits beyond n are ignored");
        c.put(1, 0, false);
        assert!(!c.get(1, 0) && c.get(1, 1));
    }
}
