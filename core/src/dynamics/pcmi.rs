//! Point-wise CMI graph inference (`shared/spec/skild.md` §2.1 "Graph inference").
//!
//! For a transition (s, a, s') and every variable v:
//!   NLL_full[v] = −log p(s'_v | s, a),  NLL_j[v] = −log p(s'_v | s∖s^j, a)  (j = 0..N, N = action)
//!   pCMI[v, j]  = max(NLL_j[v] − NLL_full[v], 0)
//!   cmi[i, j]   = max over the variables v of factor i of pCMI[v, j]
//!   graph[i, j] = cmi[i, j] > ε
//! Post-rules: factor i unchanged (s'^i = s^i) → row i = self only; else factor i mispredicted
//! (some variable with NLL_full ≥ 0.05) → row i = all zeros ("unreliable").
//!
//! The N+2 forwards run as one batched forward of (N+2)·B rows over encoder features computed
//! once (see [`DynamicsModel`]).

use candle_core::Tensor;
use skild_envs::Graph;

use super::mask::TokenMask;
use super::model::DynamicsModel;
use super::{DynamicsBatch, DynamicsError};

/// Everything graph inference computes for a batch (row-major host arrays).
#[derive(Debug, Clone, PartialEq)]
pub struct GraphInference {
    /// N, the factors of each graph.
    pub num_factors: usize,
    /// Inferred graph per transition.
    pub graphs: Vec<Graph>,
    /// `(batch, V)`: unmasked per-variable NLL (also the dynamics PER error e_v, §2.6).
    pub nll_full: Vec<f32>,
    /// `(batch, V, N+1)`: NLL with input j masked.
    pub nll_masked: Vec<f32>,
    /// `(batch, N, N+1)`: factor-level pCMI.
    pub cmi: Vec<f32>,
    /// `(batch, N)`: every variable of the factor has NLL_full < the correctness threshold.
    pub pred_correct: Vec<bool>,
    /// `(batch, N)`: the largest NLL_full over the factor's variables (NaN if any is NaN), so
    /// [`GraphInference::graph_at`] can apply another correctness threshold.
    pub nll_factor_max: Vec<f32>,
    /// `(batch, N)`: some variable of the factor changed.
    pub changed: Vec<bool>,
}

/// Thresholds of the graph rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraphThresholds {
    /// ε: edge iff cmi > ε.
    pub cmi: f32,
    /// A variable is predicted correctly iff NLL_full < this.
    pub correct: f32,
}

/// Infer the local-dependency graphs of a batch with one batched forward of N+2 passes.
pub fn infer_graphs(
    model: &DynamicsModel,
    batch: &DynamicsBatch<'_>,
    thresholds: GraphThresholds,
) -> Result<GraphInference, DynamicsError> {
    model.layout().check(batch)?;
    infer_checked_graphs(model, batch, thresholds)
}

/// [`infer_graphs`] on a batch the caller has already checked against the model's layout.
pub(super) fn infer_checked_graphs(
    model: &DynamicsModel,
    batch: &DynamicsBatch<'_>,
    thresholds: GraphThresholds,
) -> Result<GraphInference, DynamicsError> {
    let layout = model.layout();
    let (n, t, v, b) = (
        layout.num_factors,
        layout.num_tokens(),
        layout.num_vars(),
        batch.len(),
    );
    let dev = model.device();
    let (mut tok, mut tgt) = (Vec::new(), Vec::new());
    layout.encode_tokens(batch.obs, batch.actions, &mut tok);
    layout.encode_targets(batch.next_obs, &mut tgt);
    let tokens = Tensor::from_vec(tok, (b, t, layout.token_dim), dev)?;
    let targets = Tensor::from_vec(tgt, (b, v, layout.var_longest), dev)?;
    let mask = TokenMask::cmi_passes(n, t, dev)?;
    let logits = model.forward(&tokens, &mask)?;
    // (passes = N+2, batch, V)
    let nll: Vec<f32> = model
        .cross_entropy(&model.log_probs(&logits)?, &targets)?
        .flatten_all()?
        .to_vec1()?;
    Ok(graphs_from_nll(layout, batch, &nll, thresholds))
}

/// Apply the pCMI rule and the post-rules to pass-major NLLs `(N+2, batch, V)`
/// (pass 0 unmasked, pass 1+j with input j masked).
pub fn graphs_from_nll(
    layout: &super::TokenLayout,
    batch: &DynamicsBatch<'_>,
    nll: &[f32],
    thresholds: GraphThresholds,
) -> GraphInference {
    let (n, t, v, b) = (
        layout.num_factors,
        layout.num_tokens(),
        layout.num_vars(),
        batch.len(),
    );
    let mut out = GraphInference {
        num_factors: n,
        graphs: Vec::new(),
        nll_full: nll[..b * v].to_vec(),
        nll_masked: vec![0.0; b * v * t],
        cmi: vec![0.0; b * n * t],
        pred_correct: Vec::new(),
        nll_factor_max: vec![0.0; b * n],
        changed: vec![false; b * n],
    };
    for s in 0..b {
        for k in 0..v {
            let full = nll[s * v + k];
            let i = layout.var_factor[k];
            let worst = &mut out.nll_factor_max[s * n + i];
            // f32::max drops a NaN, so keep it sticky: a NaN NLL means mispredicted.
            *worst = if full.is_nan() || worst.is_nan() {
                f32::NAN
            } else {
                worst.max(full)
            };
            if batch.obs[s * v + k] != batch.next_obs[s * v + k] {
                out.changed[s * n + i] = true;
            }
            for j in 0..t {
                let masked = nll[((1 + j) * b + s) * v + k];
                out.nll_masked[(s * v + k) * t + j] = masked;
                let pcmi = (masked - full).max(0.0);
                let cell = &mut out.cmi[(s * n + i) * t + j];
                *cell = cell.max(pcmi);
            }
        }
    }
    // `<` is false for NaN: a NaN NLL counts as mispredicted.
    out.pred_correct = out
        .nll_factor_max
        .iter()
        .map(|&worst| worst < thresholds.correct)
        .collect();
    out.graphs = (0..b).map(|s| out.graph_at(s, thresholds)).collect();
    out
}

impl GraphInference {
    /// The graph of transition `s` under `thresholds` (edge iff cmi > ε; a changed factor is
    /// mispredicted iff some variable has NLL_full ≥ the correctness threshold), with the
    /// post-rules. `graphs` holds these at the configured thresholds; other values re-threshold
    /// the same NLLs without another forward (`skild dynamics eval --cmi-thresholds`).
    pub fn graph_at(&self, s: usize, thresholds: GraphThresholds) -> Graph {
        let (n, t) = (self.num_factors, self.num_factors + 1);
        let mut g = Graph::empty(n);
        for i in 0..n {
            // Written so that a NaN NLL counts as mispredicted.
            let correct = self.nll_factor_max[s * n + i] < thresholds.correct;
            let row = if !self.changed[s * n + i] {
                1u32 << i
            } else if !correct {
                0
            } else {
                (0..t)
                    .filter(|&j| self.cmi[(s * n + i) * t + j] > thresholds.cmi)
                    .fold(0, |r, j| r | 1 << j)
            };
            g.set_row(i, row);
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::TokenLayout;

    #[test]
    fn a_nan_nll_marks_its_factor_mispredicted_at_every_threshold() {
        // Two factors of two variables each; every variable changes.
        let layout = TokenLayout::from_nvecs(&[vec![3, 3], vec![3, 3]], 2);
        let (obs, next) = ([0u8, 0, 0, 0], [1u8, 1, 1, 1]);
        let batch = DynamicsBatch {
            obs: &obs,
            actions: &[0],
            next_obs: &next,
        };
        // Pass-major (N+2 = 4 passes, batch 1, V = 4): factor 0's first variable is NaN, its
        // second finite; masking the action raises every NLL by 1.
        let mut nll = vec![0.01f32; 4 * 4];
        nll[0] = f32::NAN;
        for k in 0..4 {
            nll[3 * 4 + k] += 1.0;
        }
        let th = GraphThresholds {
            cmi: 0.02,
            correct: 0.05,
        };
        let inf = graphs_from_nll(&layout, &batch, &nll, th);
        assert!(inf.nll_factor_max[0].is_nan());
        assert_eq!(inf.graphs[0].row(0), 0, "NaN → unreliable row");
        assert_eq!(
            inf.graphs[0].row(1),
            1 << 2,
            "factor 1 depends on the action"
        );
        for correct in [0.05, 10.0, f32::INFINITY] {
            let g = inf.graph_at(0, GraphThresholds { correct, ..th });
            assert_eq!(g.row(0), 0, "correct {correct}");
        }
    }
}
