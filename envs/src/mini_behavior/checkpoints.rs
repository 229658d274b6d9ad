//! Sticky stage checkpoints and the sparse reward derived from them
//! (`shared/spec/envs.md` §1.7, §2.4, §3.4, §4.4).

use crate::env::{TaskOutcome, MAX_TASKS};

/// Most checkpoints of any env (thawing has 9).
pub const MAX_CHECKPOINTS: usize = 9;

/// Checkpoint flags and `stage_completion_tracker` of every task of an env.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Checkpoints {
    /// `flags[task][k]`, k in the env's walk order (`succeed` last).
    pub flags: [[bool; MAX_CHECKPOINTS]; MAX_TASKS],
    /// `stage_completion_tracker[task]`.
    pub tracker: [u8; MAX_TASKS],
}

impl Checkpoints {
    /// The reference `update_stage_checkpoint` for one task: set the first unset checkpoint
    /// (of the first `n`) whose condition holds and stop; return whether one was set.
    /// `cond(k, flags)` may read the flags (cleaning car / thawing `succeed` conditions).
    #[inline]
    pub fn update(&mut self, task: usize, n: usize, mut cond: impl FnMut(usize, &[bool]) -> bool) -> bool {
        for k in 0..n {
            if !self.flags[task][k] && cond(k, &self.flags[task][..n]) {
                self.flags[task][k] = true;
                self.tracker[task] = self.tracker[task].saturating_add(1);
                return true;
            }
        }
        false
    }

    /// Is the `succeed` checkpoint (index `n - 1`) of `task` set?
    #[inline]
    pub fn succeeded(&self, task: usize, n: usize) -> bool {
        self.flags[task][n - 1]
    }

    /// Update `task` and build its outcome. `lag`: report `success` as read before the update
    /// (the printer's one-step lag, §2.4); the other envs read it after.
    #[inline]
    pub fn outcome(&mut self, task: usize, n: usize, lag: bool, cond: impl FnMut(usize, &[bool]) -> bool) -> TaskOutcome {
        let before = self.succeeded(task, n);
        let set = self.update(task, n, cond);
        let after = self.succeeded(task, n);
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
        let all = |_: usize, _: &[bool]| true;
        let o = c.outcome(0, 3, false, all);
        assert_eq!((o.reward, o.success, o.stage_reward, o.stage_completion), (-1.0, false, 1.0, 1));
        assert_eq!(&c.flags[0][..3], &[true, false, false]);
        c.outcome(0, 3, false, all);
        let o = c.outcome(0, 3, true, all);
        // succeed set on this call: reward 0 at once, the lagging success still false
        assert_eq!((o.reward, o.success, o.stage_completion), (0.0, false, 3));
        let o = c.outcome(0, 3, true, all);
        assert_eq!((o.reward, o.success, o.stage_reward), (0.0, true, 0.0));
    }

    #[test]
    fn a_condition_on_an_earlier_flag_fires_one_call_later() {
        let mut c = Checkpoints::default();
        let cond = |k: usize, f: &[bool]| if k == 2 { f[0] } else { k == 0 };
        assert!(c.update(0, 3, cond));
        assert!(!c.succeeded(0, 3));
        assert!(c.update(0, 3, cond));
        assert!(c.succeeded(0, 3));
        assert!(!c.update(0, 3, cond));
    }
}
