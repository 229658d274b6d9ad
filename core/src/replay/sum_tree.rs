//! Sum tree over per-slot priorities for P ∝ p^α sampling (spec §2.6), with tianshou 0.5.1
//! `SegmentTree` semantics: leaves padded to a power of two; prefix search goes right while the
//! left subtree's sum is strictly below the remaining value.

/// A complete binary tree of sums over `capacity` non-negative leaf values.
#[derive(Debug, Clone, PartialEq)]
pub struct SumTree {
    capacity: usize,
    bound: usize,
    /// Node sums; node 1 is the root, leaves are `bound..bound + capacity`.
    nodes: Vec<f64>,
}

impl SumTree {
    /// All-zero tree over `capacity` leaves.
    pub fn new(capacity: usize) -> Self {
        let bound = capacity.max(1).next_power_of_two();
        SumTree {
            capacity,
            bound,
            nodes: vec![0.0; 2 * bound],
        }
    }

    /// Number of leaves.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Leaf value at `index`.
    pub fn get(&self, index: usize) -> f64 {
        self.nodes[self.bound + index]
    }

    /// Set leaf `index` to `value` (≥ 0) and refresh the sums above it.
    pub fn set(&mut self, index: usize, value: f64) {
        assert!(
            index < self.capacity,
            "sum-tree index {index} ≥ capacity {}",
            self.capacity
        );
        debug_assert!(value >= 0.0, "negative priority {value}");
        let mut node = self.bound + index;
        self.nodes[node] = value;
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }

    /// Sum of all leaves.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Leaf where the running prefix sum first reaches `value` (0 ≤ value ≤ total).
    pub fn find_prefix(&self, value: f64) -> usize {
        let mut node = 1;
        let mut rest = value;
        while node < self.bound {
            let left = self.nodes[2 * node];
            if left < rest {
                rest -= left;
                node = 2 * node + 1;
            } else {
                node *= 2;
            }
        }
        // Float round-off can walk into the padding on the right; clamp to a real leaf.
        (node - self.bound).min(self.capacity.saturating_sub(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_and_prefix_search() {
        let mut t = SumTree::new(5);
        for (i, v) in [1.0, 2.0, 0.0, 3.0, 4.0].iter().enumerate() {
            t.set(i, *v);
        }
        assert_eq!(t.total(), 10.0);
        assert_eq!(t.find_prefix(0.5), 0);
        assert_eq!(t.find_prefix(1.0), 0, "boundary value stays left");
        assert_eq!(t.find_prefix(1.5), 1);
        assert_eq!(t.find_prefix(3.5), 3, "zero-priority leaf is skipped");
        assert_eq!(t.find_prefix(9.99), 4);
        t.set(4, 0.0);
        assert_eq!(t.total(), 6.0);
    }
}
