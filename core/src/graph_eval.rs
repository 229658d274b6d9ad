//! Inferred graphs measured against the env's ground truth (our addition; the paper cannot do
//! this): edge precision and recall per child factor and overall, the fraction of transitions
//! whose whole graph is exact, and the per-row confusion (rows seen in ground truth vs inferred).
//!
//! Edges counted are the off-diagonal entries (a parent j ≠ i, or the action): the diagonal is
//! always set in ground truth and carries no information. Rows the inference marks unreliable
//! (all zero: mispredicted factor, `skild.md` §2.1) count as predicting no edge.

use skild_envs::{Graph, GraphRow};
use std::collections::BTreeMap;

/// True/false positive and false negative edge counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EdgeCounts {
    pub true_pos: u64,
    pub false_pos: u64,
    pub false_neg: u64,
}

impl EdgeCounts {
    /// TP / (TP + FP); 1 when nothing was predicted.
    pub fn precision(&self) -> f64 {
        ratio(self.true_pos, self.true_pos + self.false_pos)
    }

    /// TP / (TP + FN); 1 when there was nothing to find.
    pub fn recall(&self) -> f64 {
        ratio(self.true_pos, self.true_pos + self.false_neg)
    }
}

fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        1.0
    } else {
        num as f64 / den as f64
    }
}

/// Running comparison of inferred graphs with ground truth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GraphAccuracy {
    /// Per child factor i, per parent column j (N+1 columns): counts.
    pub per_edge: Vec<Vec<EdgeCounts>>,
    /// Transitions compared.
    pub transitions: u64,
    /// Transitions whose inferred graph equals the ground truth off the diagonal.
    pub exact: u64,
    /// (ground-truth row, inferred row) → count, for non-trivial ground-truth or inferred rows.
    pub confusion: BTreeMap<(GraphRow, GraphRow), u64>,
    /// Per child i, parent column j: ground-truth edges on rows whose factor did not change.
    /// The post-rule "unchanged factor → self-only row" can never infer them, so they bound the
    /// recall any model reaches (counted only by [`GraphAccuracy::add_with_change`]).
    pub unreachable: Vec<Vec<u64>>,
}

impl GraphAccuracy {
    /// Empty accumulator for N factors.
    pub fn new(num_factors: usize) -> Self {
        GraphAccuracy {
            per_edge: vec![vec![EdgeCounts::default(); num_factors + 1]; num_factors],
            unreachable: vec![vec![0; num_factors + 1]; num_factors],
            ..Default::default()
        }
    }

    /// Add one transition's inferred and true graph.
    pub fn add(&mut self, inferred: &Graph, truth: &Graph) {
        let n = truth.num_factors();
        let mut exact = true;
        for i in 0..n {
            let off_diag = !(1u32 << i);
            let (pred, gt) = (inferred.row(i) & off_diag, truth.row(i) & off_diag);
            exact &= pred == gt;
            for j in 0..=n {
                let (p, t) = (pred >> j & 1 == 1, gt >> j & 1 == 1);
                let c = &mut self.per_edge[i][j];
                match (p, t) {
                    (true, true) => c.true_pos += 1,
                    (true, false) => c.false_pos += 1,
                    (false, true) => c.false_neg += 1,
                    (false, false) => {}
                }
            }
            let (pred_row, gt_row) = (inferred.graph_row(i), truth.graph_row(i));
            if pred_row.is_nontrivial() || gt_row.is_nontrivial() {
                *self.confusion.entry((gt_row, pred_row)).or_default() += 1;
            }
        }
        self.transitions += 1;
        self.exact += exact as u64;
    }

    /// [`GraphAccuracy::add`], also counting the ground-truth edges of rows whose factor did not
    /// change (`changed(i)` false) as unreachable by the post-rule.
    pub fn add_with_change(
        &mut self,
        inferred: &Graph,
        truth: &Graph,
        changed: impl Fn(usize) -> bool,
    ) {
        self.add(inferred, truth);
        for i in 0..truth.num_factors() {
            if changed(i) {
                continue;
            }
            let gt = truth.row(i) & !(1u32 << i);
            for (j, count) in self.unreachable[i].iter_mut().enumerate() {
                *count += u64::from(gt >> j & 1);
            }
        }
    }

    /// Recall over the edges the post-rules leave reachable: TP / (TP + FN − unreachable).
    pub fn reachable_recall(&self, i: usize, j: usize) -> f64 {
        let c = &self.per_edge[i][j];
        let unreachable = self.unreachable.get(i).and_then(|r| r.get(j)).copied();
        ratio(
            c.true_pos,
            c.true_pos + c.false_neg - unreachable.unwrap_or(0).min(c.false_neg),
        )
    }

    /// Counts summed over the parent columns of child factor i.
    pub fn factor(&self, i: usize) -> EdgeCounts {
        sum(self.per_edge[i].iter())
    }

    /// Counts summed over every edge.
    pub fn overall(&self) -> EdgeCounts {
        sum(self.per_edge.iter().flatten())
    }

    /// Fraction of transitions whose whole graph is exact.
    pub fn exact_fraction(&self) -> f64 {
        ratio(self.exact, self.transitions)
    }

    /// Edge types (child i, parent j) that occur in ground truth, with their counts, for the
    /// "every non-trivial edge type" goal.
    pub fn occurring_edges(&self) -> Vec<(usize, usize, EdgeCounts)> {
        let mut out = Vec::new();
        for (i, row) in self.per_edge.iter().enumerate() {
            for (j, c) in row.iter().enumerate() {
                if c.true_pos + c.false_neg > 0 {
                    out.push((i, j, *c));
                }
            }
        }
        out
    }

    /// A printable report: overall, per factor, per occurring edge type, and the confusion rows.
    pub fn report(&self, names: &[&str]) -> String {
        let mut s = String::new();
        let all = self.overall();
        s += &format!(
            "transitions {}  exact graphs {:.4}  edge precision {:.4}  recall {:.4}\n",
            self.transitions,
            self.exact_fraction(),
            all.precision(),
            all.recall()
        );
        s += "per child factor:   precision  recall   (TP/FP/FN)\n";
        for (i, name) in names.iter().enumerate() {
            let c = self.factor(i);
            s += &format!(
                "  {name:<20} {:>8.4} {:>8.4}   ({}/{}/{})\n",
                c.precision(),
                c.recall(),
                c.true_pos,
                c.false_pos,
                c.false_neg
            );
        }
        s += "edge types seen in ground truth (parent -> child): precision  recall   (TP/FP/FN)  \
              GT edges on unchanged rows (unreachable), recall over the reachable ones\n";
        for (i, j, c) in self.occurring_edges() {
            let parent = names.get(j).copied().unwrap_or("action");
            let unreachable = self.unreachable.get(i).and_then(|r| r.get(j)).copied();
            s += &format!(
                "  {:<32} {:>8.4} {:>8.4}   ({}/{}/{})  unreachable {}  reachable recall {:.4}\n",
                format!("{parent} -> {}", names[i]),
                c.precision(),
                c.recall(),
                c.true_pos,
                c.false_pos,
                c.false_neg,
                unreachable.unwrap_or(0),
                self.reachable_recall(i, j)
            );
        }
        s += "row confusion (ground truth => inferred: count):\n";
        for ((gt, pred), count) in &self.confusion {
            let pred_text = if pred.parents == 0 {
                "(unreliable)".to_string()
            } else {
                pred.to_text(names)
            };
            s += &format!("  {} => {}: {count}\n", gt.to_text(names), pred_text);
        }
        s
    }
}

fn sum<'a>(it: impl Iterator<Item = &'a EdgeCounts>) -> EdgeCounts {
    it.fold(EdgeCounts::default(), |a, c| EdgeCounts {
        true_pos: a.true_pos + c.true_pos,
        false_pos: a.false_pos + c.false_pos,
        false_neg: a.false_neg + c.false_neg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_precision_recall_and_exactness() {
        let mut truth = Graph::identity(2);
        truth.set(0, 2); // agent <- action
        let mut inferred = Graph::identity(2);
        inferred.set(0, 2);
        inferred.set(1, 0); // spurious printer <- agent
        let mut acc = GraphAccuracy::new(2);
        acc.add(&inferred, &truth);
        acc.add(&truth, &truth);
        assert_eq!(
            acc.overall(),
            EdgeCounts {
                true_pos: 2,
                false_pos: 1,
                false_neg: 0
            }
        );
        assert!((acc.overall().precision() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(acc.overall().recall(), 1.0);
        assert_eq!(acc.exact, 1);
        assert_eq!(
            acc.factor(1),
            EdgeCounts {
                true_pos: 0,
                false_pos: 1,
                false_neg: 0
            }
        );
        // An unreliable (all-zero) row predicts no edge: a false negative for a true action edge.
        let mut acc = GraphAccuracy::new(2);
        let mut unreliable = Graph::identity(2);
        unreliable.set_row(0, 0);
        acc.add(&unreliable, &truth);
        assert_eq!(
            acc.overall(),
            EdgeCounts {
                true_pos: 0,
                false_pos: 0,
                false_neg: 1
            }
        );
        assert_eq!(acc.occurring_edges().len(), 1);
        // The same miss on a row whose factor did not change is unreachable by the post-rule.
        let mut acc = GraphAccuracy::new(2);
        acc.add_with_change(&Graph::identity(2), &truth, |_| false);
        assert_eq!(acc.unreachable[0][2], 1);
        assert_eq!(acc.overall().recall(), 0.0);
        assert_eq!(acc.reachable_recall(0, 2), 1.0);
        acc.add_with_change(&Graph::identity(2), &truth, |i| i == 0);
        assert_eq!(acc.unreachable[0][2], 1);
        assert_eq!(acc.reachable_recall(0, 2), 0.0);
        let mut acc = GraphAccuracy::new(2);
        acc.add(&unreliable, &truth);
        assert!(acc
            .report(&["agent", "printer"])
            .contains("agent, action -> agent => (unreliable): 1"));
    }
}
