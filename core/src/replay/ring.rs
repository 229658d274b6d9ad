//! Index arithmetic of a circular, segmented replay store (spec §2.6, §3.3, §3.4).
//!
//! The store is E sub-buffers ("rings") of `sub_size` slots each; global slot g lives in ring
//! g / sub_size. An episode segment ends at a slot whose `done` (= terminated ∨ truncated) flag is
//! set, or at the ring's last written slot (the unfinished tail). [`Rings::next`] and
//! [`Rings::prev`] stay put at a segment boundary, exactly as tianshou 0.5.1's
//! `ReplayBufferManager.next/prev`, so n-step windows and HER windows clip at segment ends.

/// Fill state of one ring: how many slots hold data and where the next write goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RingFill {
    /// Number of valid slots (≤ sub_size).
    pub len: usize,
    /// Slot (ring-local) the next transition will be written to.
    pub insertion_pointer: usize,
}

impl RingFill {
    /// Ring-local index of the last written slot, or `None` for an empty ring.
    pub fn last(&self, sub_size: usize) -> Option<usize> {
        (self.len > 0).then(|| (self.insertion_pointer + sub_size - 1) % sub_size)
    }
}

/// Errors of the ring layout.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RingError {
    #[error("ring {ring}: len {len} / insertion_pointer {ptr} invalid for sub_size {sub_size}")]
    BadFill {
        ring: usize,
        len: usize,
        ptr: usize,
        sub_size: usize,
    },
    #[error("done flags cover {got} slots; the layout has {expected}")]
    BadDoneLen { got: usize, expected: usize },
    #[error("slot {slot} is outside the filled part of its ring")]
    EmptySlot { slot: usize },
}

/// The layout of all rings plus the per-slot `done` flags that cut them into segments.
#[derive(Debug, Clone)]
pub struct Rings<'a> {
    sub_size: usize,
    fills: Vec<RingFill>,
    done: &'a [bool],
}

impl<'a> Rings<'a> {
    /// Build a layout; `done.len()` must be `fills.len() * sub_size` (global slot order).
    pub fn new(sub_size: usize, fills: Vec<RingFill>, done: &'a [bool]) -> Result<Self, RingError> {
        for (ring, f) in fills.iter().enumerate() {
            let bad = f.len > sub_size || f.insertion_pointer >= sub_size.max(1) || sub_size == 0;
            // A partially filled ring is written from slot 0 upwards.
            if bad || (f.len < sub_size && f.insertion_pointer != f.len % sub_size) {
                return Err(RingError::BadFill {
                    ring,
                    len: f.len,
                    ptr: f.insertion_pointer,
                    sub_size,
                });
            }
        }
        if done.len() != fills.len() * sub_size {
            return Err(RingError::BadDoneLen {
                got: done.len(),
                expected: fills.len() * sub_size,
            });
        }
        Ok(Rings {
            sub_size,
            fills,
            done,
        })
    }

    /// Slots per ring.
    pub fn sub_size(&self) -> usize {
        self.sub_size
    }

    /// Number of rings (envs).
    pub fn num_rings(&self) -> usize {
        self.fills.len()
    }

    /// Fill state of ring r.
    pub fn fill(&self, r: usize) -> RingFill {
        self.fills[r]
    }

    /// Global slot index of the last written slot of ring r.
    pub fn last_written(&self, r: usize) -> Option<usize> {
        self.fills[r]
            .last(self.sub_size)
            .map(|l| l + r * self.sub_size)
    }

    /// Is global slot `g` inside the filled part of its ring?
    pub fn is_filled(&self, g: usize) -> bool {
        let r = g / self.sub_size;
        r < self.fills.len() && g % self.sub_size < self.fills[r].len
    }

    /// Does a segment end at `g` (done flag, or the ring's last written slot)?
    pub fn is_segment_end(&self, g: usize) -> bool {
        self.done[g] || Some(g) == self.last_written(g / self.sub_size)
    }

    /// The following slot of the same segment, or `g` itself at a segment end.
    pub fn next(&self, g: usize) -> usize {
        let r = g / self.sub_size;
        let start = r * self.sub_size;
        let len = self.fills[r].len.max(1);
        let step = usize::from(!self.is_segment_end(g));
        (g - start + step) % len + start
    }

    /// The preceding slot of the same segment, or `g` itself at a segment start.
    pub fn prev(&self, g: usize) -> usize {
        let r = g / self.sub_size;
        let start = r * self.sub_size;
        let len = self.fills[r].len.max(1);
        let before = (g - start + len - 1) % len + start;
        if self.is_segment_end(before) {
            g
        } else {
            before
        }
    }

    /// Last written slots of rings whose last segment is unfinished (not done).
    pub fn unfinished(&self) -> Vec<usize> {
        (0..self.fills.len())
            .filter_map(|r| self.last_written(r))
            .filter(|&g| !self.done[g])
            .collect()
    }

    /// Chronological age key inside a ring: 0 = oldest filled slot.
    pub fn age(&self, g: usize) -> usize {
        let f = self.fills[g / self.sub_size];
        let local = g % self.sub_size;
        if f.len < self.sub_size {
            local
        } else {
            (local + self.sub_size - f.insertion_pointer) % self.sub_size
        }
    }

    /// Sort slots by ring, then chronologically inside each ring (tianshou HER's sort order).
    pub fn sort_chronologically(&self, slots: &[usize]) -> Vec<usize> {
        let mut sorted = slots.to_vec();
        sorted.sort_by_key(|&g| (g / self.sub_size, self.age(g)));
        sorted
    }

    /// `horizon` slots starting at `g`, following [`Rings::next`] (repeats at the segment end).
    pub fn forward_window(&self, g: usize, horizon: usize) -> Vec<usize> {
        let mut w = Vec::with_capacity(horizon);
        let mut cur = g;
        for k in 0..horizon {
            if k > 0 {
                cur = self.next(cur);
            }
            w.push(cur);
        }
        w
    }

    /// `horizon` slots ending at `g` in reverse order (g, g−1, …), following [`Rings::prev`].
    pub fn backward_window(&self, g: usize, horizon: usize) -> Vec<usize> {
        let mut w = Vec::with_capacity(horizon);
        let mut cur = g;
        for k in 0..horizon {
            if k > 0 {
                cur = self.prev(cur);
            }
            w.push(cur);
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn next_and_prev_stop_at_segment_ends_and_wrap() {
        // 6-slot ring written 8 times: slots 0,1 are the newest; done at slot 3.
        let done = [false, false, false, true, false, false];
        let rings = Rings::new(
            6,
            vec![RingFill {
                len: 6,
                insertion_pointer: 2,
            }],
            &done,
        )
        .unwrap();
        assert_eq!(rings.next(5), 0, "wraps round the ring end");
        assert_eq!(rings.next(1), 1, "last written slot is a segment end");
        assert_eq!(rings.next(3), 3, "done slot is a segment end");
        assert_eq!(
            rings.prev(2),
            2,
            "oldest slot after the newest has no predecessor"
        );
        assert_eq!(rings.prev(4), 4, "slot after a done slot starts a segment");
        assert_eq!(rings.prev(0), 5);
        assert_eq!(rings.unfinished(), vec![1]);
        assert_eq!(rings.sort_chronologically(&[1, 4, 0, 2]), vec![2, 4, 0, 1]);
        assert_eq!(rings.backward_window(1, 4), vec![1, 0, 5, 4]);
    }

    #[test]
    fn rejects_inconsistent_fill() {
        let done = [false; 4];
        assert!(Rings::new(
            4,
            vec![RingFill {
                len: 2,
                insertion_pointer: 3
            }],
            &done
        )
        .is_err());
        assert!(Rings::new(
            4,
            vec![RingFill {
                len: 4,
                insertion_pointer: 0
            }],
            &done[..3]
        )
        .is_err());
    }
}
