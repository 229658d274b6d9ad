//! How an actor picks the next skill's sub-graph when π_G does not (spec §2.5 "random graph
//! rule"): with a non-empty history, an entry with probability ∝ 1/√(success[g] + 1); with an
//! empty history, a uniform factor and every parent bit ~ Bernoulli(½). The per-graph success
//! tracker counts skills that reached their desired row at least once.

use rand::Rng;
use serde::{Deserialize, Serialize};
use skild_envs::GraphRow;
use std::collections::BTreeMap;

/// success[g]: skill executions with desired row g that reached it at least once.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SuccessTracker {
    #[serde(with = "skild_core::serde_pairs")]
    success: BTreeMap<GraphRow, u64>,
}

impl SuccessTracker {
    /// Record a finished skill execution.
    pub fn record(&mut self, row: GraphRow, reached_once: bool) {
        if reached_once {
            *self.success.entry(row).or_default() += 1;
        }
    }

    /// success[g].
    pub fn get(&self, row: &GraphRow) -> u64 {
        self.success.get(row).copied().unwrap_or(0)
    }
}

/// Draw a sub-graph by the random graph rule; returns (history id if drawn from it, row).
pub fn random_graph<R: Rng + ?Sized>(
    history: &[GraphRow],
    tracker: &SuccessTracker,
    num_factors: usize,
    rng: &mut R,
) -> (Option<usize>, GraphRow) {
    if history.is_empty() {
        let factor = rng.random_range(0..num_factors) as u8;
        let mut parents = 0u32;
        for j in 0..=num_factors {
            if rng.random::<bool>() {
                parents |= 1 << j;
            }
        }
        return (None, GraphRow { factor, parents });
    }
    let weights: Vec<f64> = history
        .iter()
        .map(|g| 1.0 / ((tracker.get(g) + 1) as f64).sqrt())
        .collect();
    let mut u = rng.random::<f64>() * weights.iter().sum::<f64>();
    for (id, w) in weights.iter().enumerate() {
        if u < *w {
            return (Some(id), history[id]);
        }
        u -= w;
    }
    let id = history.len() - 1;
    (Some(id), history[id])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn empty_history_draws_any_factor_and_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let t = SuccessTracker::default();
        let mut factors = [0usize; 3];
        let mut bit3 = 0usize;
        for _ in 0..3000 {
            let (id, row) = random_graph(&[], &t, 3, &mut rng);
            assert!(id.is_none());
            assert!(row.parents < 16);
            factors[row.factor as usize] += 1;
            bit3 += (row.parents >> 3 & 1) as usize;
        }
        assert!(factors.iter().all(|&c| c > 900), "{factors:?}");
        assert!((1350..1650).contains(&bit3), "{bit3}");
    }

    #[test]
    fn successful_rows_are_drawn_less_often() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let a = GraphRow {
            factor: 0,
            parents: 0b11,
        };
        let b = GraphRow {
            factor: 1,
            parents: 0b11,
        };
        let mut t = SuccessTracker::default();
        for _ in 0..3 {
            t.record(a, true);
        }
        t.record(b, false);
        let mut hits_a = 0;
        for _ in 0..6000 {
            let (id, row) = random_graph(&[a, b], &t, 2, &mut rng);
            assert_eq!(Some(if row == a { 0 } else { 1 }), id);
            hits_a += usize::from(row == a);
        }
        // weights 1/√4 = 0.5 vs 1 → p(a) = 1/3.
        let p = hits_a as f64 / 6000.0;
        assert!((p - 1.0 / 3.0).abs() < 0.03, "{p}");
    }
}
