//! A small ring copy of the replay around sampled slots (spec §3.3, §3.4).
//!
//! HER ([`crate::algo::her::relabel`]) and n-step ([`crate::algo::nstep::nstep_windows`]) take
//! per-slot arrays indexed by slot. Materialising them for all 3M slots per batch would defeat
//! the compact store, so each sample's neighbourhood — `back` slots before and `forward` slots
//! from it, clipped to its skill segment by [`Rings`] — is copied into a ring layout of its own
//! (one local ring per contiguous range, ordered by stream and age). Inside the copy `next`,
//! `prev`, segment ends and the chronological order agree with the full store for every window
//! of at most `back`/`forward` slots, so both functions give the same result on local indices.

use crate::replay::ring::{RingFill, Rings};
use std::collections::HashMap;

/// The local ring layout around a sampled batch.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalSegments {
    sub_size: usize,
    fills: Vec<RingFill>,
    done: Vec<bool>,
    /// Global slot of each local slot (`usize::MAX` for padding past a local ring's end).
    global: Vec<usize>,
    local: HashMap<usize, usize>,
}

impl LocalSegments {
    /// Copy the neighbourhoods of `samples` out of `rings` (global layout).
    pub fn around(rings: &Rings, samples: &[usize], back: usize, forward: usize) -> Self {
        // Ranges in (ring, first age, last age), merged when they overlap or touch.
        let mut ranges: Vec<(usize, usize, usize)> = samples
            .iter()
            .map(|&t| {
                let first = *rings.backward_window(t, back + 1).last().unwrap_or(&t);
                let last = *rings.forward_window(t, forward.max(1)).last().unwrap_or(&t);
                (t / rings.sub_size(), rings.age(first), rings.age(last))
            })
            .collect();
        ranges.sort_unstable();
        let mut merged: Vec<(usize, usize, usize)> = Vec::with_capacity(ranges.len());
        for r in ranges {
            match merged.last_mut() {
                Some(m) if m.0 == r.0 && r.1 <= m.2 + 1 => m.2 = m.2.max(r.2),
                _ => merged.push(r),
            }
        }
        let sub_size = merged.iter().map(|m| m.2 - m.1 + 1).max().unwrap_or(1);
        let mut fills = Vec::with_capacity(merged.len());
        let mut done = vec![false; merged.len() * sub_size];
        let mut global = vec![usize::MAX; merged.len() * sub_size];
        let mut local = HashMap::new();
        for (k, &(ring, a0, a1)) in merged.iter().enumerate() {
            let f = rings.fill(ring);
            let start = if f.len < rings.sub_size() {
                0
            } else {
                f.insertion_pointer
            };
            let len = a1 - a0 + 1;
            for a in a0..=a1 {
                let g = ring * rings.sub_size() + (start + a) % rings.sub_size();
                let l = k * sub_size + (a - a0);
                done[l] = rings.is_segment_end(g);
                global[l] = g;
                local.insert(g, l);
            }
            fills.push(RingFill {
                len,
                insertion_pointer: len % sub_size,
            });
        }
        LocalSegments {
            sub_size,
            fills,
            done,
            global,
            local,
        }
    }

    /// The local ring layout (done = the full store's segment ends).
    pub fn rings(&self) -> Rings<'_> {
        Rings::new(self.sub_size, self.fills.clone(), &self.done)
            .expect("local fills are built consistent")
    }

    /// Number of local slots (including padding).
    pub fn num_slots(&self) -> usize {
        self.global.len()
    }

    /// Global slot of local slot `l` (`None` for padding).
    pub fn global(&self, l: usize) -> Option<usize> {
        self.global.get(l).copied().filter(|&g| g != usize::MAX)
    }

    /// Local slot of global slot `g`, if copied.
    pub fn local(&self, g: usize) -> Option<usize> {
        self.local.get(&g).copied()
    }

    /// Gather a per-global-slot value into a local array (`pad` for padding slots).
    pub fn gather<T: Clone>(&self, pad: T, value: impl Fn(usize) -> T) -> Vec<T> {
        self.global
            .iter()
            .map(|&g| {
                if g == usize::MAX {
                    pad.clone()
                } else {
                    value(g)
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_copy_keeps_windows_and_order_of_the_full_store() {
        // Ring of 10 written 13 times (slots 0..2 newest); done at 5; second ring half full.
        let mut done = vec![false; 20];
        done[5] = true;
        let fills = vec![
            RingFill {
                len: 10,
                insertion_pointer: 3,
            },
            RingFill {
                len: 4,
                insertion_pointer: 4,
            },
        ];
        let rings = Rings::new(10, fills, &done).unwrap();
        let samples = [7, 1, 4, 12];
        let loc = LocalSegments::around(&rings, &samples, 3, 3);
        let lr = loc.rings();
        for &t in &samples {
            let l = loc.local(t).unwrap();
            let to_global = |w: Vec<usize>| {
                w.into_iter()
                    .map(|x| loc.global(x).unwrap())
                    .collect::<Vec<_>>()
            };
            assert_eq!(
                to_global(lr.forward_window(l, 3)),
                rings.forward_window(t, 3),
                "forward from {t}"
            );
            assert_eq!(
                to_global(lr.backward_window(l, 3)),
                rings.backward_window(t, 3),
                "backward from {t}"
            );
        }
        let sorted: Vec<usize> = lr
            .sort_chronologically(&samples.map(|t| loc.local(t).unwrap()))
            .into_iter()
            .map(|l| loc.global(l).unwrap())
            .collect();
        assert_eq!(sorted, rings.sort_chronologically(&samples));
        // The newest slot of ring 0 (2) is an unfinished end, also locally.
        assert!(lr.is_segment_end(loc.local(1).map(|_| loc.local(2).unwrap()).unwrap()));
    }
}
