//! The ELDEN ensemble: E members × N per-factor networks, stacked into G = E·N groups so one
//! batched matmul per layer runs them all. Group g = e·N + j predicts next factor j for member
//! e; its input is the flat one-hot of (s, a) and its output one categorical per variable of
//! s' (logits for every variable are produced and the factor's own are kept by a mask, which
//! keeps the stack rectangular).
//!
//! The input derivatives of [`DependencyEnsemble::dependencies`] come from one backward pass:
//! every group gets its own copy of the input rows as one `Var`, so the gradient of the summed
//! log-likelihoods at group g, row b is exactly ∂ log p_e(s'_j | s_b, a_b) / ∂ x_b.

use std::ops::Range;
use std::path::Path;

use candle_core::{Device, Tensor, Var, D};
use candle_nn::{Init, VarMap};
use skild_envs::EnvSpec;

use super::uncertainty::{dependency_graph, dependency_scores, graph_disagreement};
use super::EldenConfig;
use crate::nets::adam::Adam;
use crate::nets::{sorted_vars, SeededInit};
use crate::updates::tensor_file::{self, TensorFile, TensorWriter};
use crate::updates::UpdateError;

/// Most rows per forward pass when deriving graphs (bounds the (G, rows, D + A) tensors).
const ROWS_PER_PASS: usize = 256;

/// Where each factor, variable and the action sit in the flat one-hot input.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnsembleLayout {
    /// One-hot width D of s (and of s').
    pub obs_dim: usize,
    /// Primitive actions A.
    pub num_actions: usize,
    /// Flat range of each factor.
    pub factor_ranges: Vec<Range<usize>>,
    /// Flat range of each variable, compact-observation order.
    pub var_ranges: Vec<Range<usize>>,
}

impl EnsembleLayout {
    /// Layout of an env.
    pub fn from_spec(spec: &EnvSpec) -> Self {
        Self::from_nvecs(&spec.factor_nvecs(), spec.num_actions())
    }

    /// Layout from factor cardinality vectors and an action count (tests).
    pub fn from_nvecs(nvecs: &[Vec<usize>], num_actions: usize) -> Self {
        let (mut factor_ranges, mut var_ranges, mut at) = (vec![], vec![], 0);
        for nvec in nvecs {
            let start = at;
            for &n in nvec {
                var_ranges.push(at..at + n);
                at += n;
            }
            factor_ranges.push(start..at);
        }
        EnsembleLayout {
            obs_dim: at,
            num_actions,
            factor_ranges,
            var_ranges,
        }
    }

    /// Factors N.
    pub fn num_factors(&self) -> usize {
        self.factor_ranges.len()
    }

    /// Input width D + A.
    pub fn input_dim(&self) -> usize {
        self.obs_dim + self.num_actions
    }

    /// The N + 1 input blocks of a graph row: the factors, then the action.
    pub fn input_blocks(&self) -> Vec<Range<usize>> {
        let mut b = self.factor_ranges.clone();
        b.push(self.obs_dim..self.input_dim());
        b
    }

    /// Write the one-hot of compact `obs` (and of `action`, when given) into `out`.
    fn encode(&self, obs: &[u8], action: Option<u16>, out: &mut [f32]) {
        out.fill(0.0);
        for (r, &v) in self.var_ranges.iter().zip(obs) {
            out[r.start + (v as usize).min(r.len() - 1)] = 1.0;
        }
        if let Some(a) = action {
            out[self.obs_dim + (a as usize).min(self.num_actions - 1)] = 1.0;
        }
    }
}

/// Transitions in compact form: V bytes of s and of s' per row, one action per row.
#[derive(Debug, Clone, Copy)]
pub struct Transitions<'a> {
    /// (rows × V) compact s.
    pub obs: &'a [u8],
    /// (rows,) primitive actions.
    pub actions: &'a [u16],
    /// (rows × V) compact s'.
    pub next_obs: &'a [u8],
}

impl Transitions<'_> {
    fn rows(&self) -> usize {
        self.actions.len()
    }
}

/// The ensemble, its optimiser and its training schedule (see the module doc).
pub struct DependencyEnsemble {
    layout: EnsembleLayout,
    members: usize,
    threshold: f64,
    updates_per_env_step: f64,
    varmap: VarMap,
    weights: [Tensor; 6],
    /// (G, 1, D): 1 on the coordinates of the factor group g predicts.
    factor_mask: Tensor,
    adam: Adam,
    updates: u64,
    debt: f64,
}

impl DependencyEnsemble {
    /// A fresh, seeded ensemble for `layout` with `cfg`'s sizes.
    pub fn new(layout: EnsembleLayout, cfg: &EldenConfig, seed: u64) -> Result<Self, UpdateError> {
        cfg.validate().map_err(|why| UpdateError::Config {
            key: "elden",
            value: format!("{cfg:?}"),
            why,
        })?;
        let (n, e, h) = (layout.num_factors(), cfg.ensemble_size, cfg.hidden);
        let (g, inp, d) = (e * n, layout.input_dim(), layout.obs_dim);
        let varmap = VarMap::new();
        let vb = SeededInit::var_builder(&varmap, seed);
        // torch's Linear init: U(±1/√fan_in) for weights and biases.
        let u = |fan_in: usize| {
            let k = 1.0 / (fan_in as f64).sqrt();
            Init::Uniform { lo: -k, up: k }
        };
        let weights = [
            vb.get_with_hints((g, inp, h), "w1", u(inp))?,
            vb.get_with_hints((g, 1, h), "b1", u(inp))?,
            vb.get_with_hints((g, h, h), "w2", u(h))?,
            vb.get_with_hints((g, 1, h), "b2", u(h))?,
            vb.get_with_hints((g, h, d), "w3", u(h))?,
            vb.get_with_hints((g, 1, d), "b3", u(h))?,
        ];
        let mut mask = vec![0f32; g * d];
        for m in 0..e {
            for (j, r) in layout.factor_ranges.iter().enumerate() {
                let row = (m * n + j) * d;
                mask[row + r.start..row + r.end].fill(1.0);
            }
        }
        let factor_mask = Tensor::from_vec(mask, (g, 1, d), &Device::Cpu)?;
        let adam = Adam::new(sorted_vars(&varmap), cfg.lr)?;
        Ok(DependencyEnsemble {
            layout,
            members: e,
            threshold: cfg.dependency_threshold,
            updates_per_env_step: cfg.updates_per_env_step,
            varmap,
            weights,
            factor_mask,
            adam,
            updates: 0,
            debt: 0.0,
        })
    }

    /// The layout.
    pub fn layout(&self) -> &EnsembleLayout {
        &self.layout
    }

    /// Members E.
    pub fn members(&self) -> usize {
        self.members
    }

    /// Its variables (`w1`, `b1`, … stacked over the G groups).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// Gradient steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Owe the gradient steps of `env_steps` more env steps.
    pub fn accrue(&mut self, env_steps: u64) {
        self.debt += self.updates_per_env_step * env_steps as f64;
    }

    /// Gradient steps owed (fractions included).
    pub fn owed(&self) -> f64 {
        self.debt
    }

    /// Take the whole steps owed out of the debt.
    pub fn take_due(&mut self) -> u64 {
        let whole = self.debt.floor().max(0.0);
        self.debt -= whole;
        whole as u64
    }

    fn groups(&self) -> usize {
        self.members * self.layout.num_factors()
    }

    /// Logits (G, B, D) of inputs (G, B, D + A); `detached` weights when only the input
    /// derivatives are wanted.
    fn forward(&self, x: &Tensor, detached: bool) -> candle_core::Result<Tensor> {
        let w = |k: usize| {
            if detached {
                self.weights[k].detach()
            } else {
                self.weights[k].clone()
            }
        };
        let h = x.matmul(&w(0))?.broadcast_add(&w(1))?.relu()?;
        let h = h.matmul(&w(2))?.broadcast_add(&w(3))?.relu()?;
        h.matmul(&w(4))?.broadcast_add(&w(5))
    }

    /// log p(s'_j | s, a) of every group and row, (G, B), for one-hot targets (G, B, D).
    fn log_likelihood(&self, logits: &Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
        let parts = self
            .layout
            .var_ranges
            .iter()
            .map(|r| candle_nn::ops::log_softmax(&logits.narrow(2, r.start, r.len())?, D::Minus1))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let log_probs = Tensor::cat(&parts, 2)?;
        (log_probs * targets)?
            .broadcast_mul(&self.factor_mask)?
            .sum(2)
    }

    /// Inputs (G, B, D + A) and targets (G, B, D) where group g = e·N + j reads the rows
    /// `rows_of(e)` of `t`.
    fn encode(
        &self,
        t: &Transitions<'_>,
        b: usize,
        rows_of: impl Fn(usize) -> Range<usize>,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let l = &self.layout;
        let (n, inp, d, v) = (
            l.num_factors(),
            l.input_dim(),
            l.obs_dim,
            l.var_ranges.len(),
        );
        let g = self.groups();
        let (mut x, mut y) = (vec![0f32; g * b * inp], vec![0f32; g * b * d]);
        for e in 0..self.members {
            for (k, row) in rows_of(e).enumerate() {
                let xi = &mut x[(e * n * b + k) * inp..(e * n * b + k + 1) * inp];
                l.encode(&t.obs[row * v..(row + 1) * v], Some(t.actions[row]), xi);
                let yi = &mut y[(e * n * b + k) * d..(e * n * b + k + 1) * d];
                l.encode(&t.next_obs[row * v..(row + 1) * v], None, yi);
            }
            // The member's other factor groups read the same rows.
            for j in 1..n {
                let (src, dst) = (e * n * b, (e * n + j) * b);
                x.copy_within(src * inp..(src + b) * inp, dst * inp);
                y.copy_within(src * d..(src + b) * d, dst * d);
            }
        }
        let dev = Device::Cpu;
        Ok((
            Tensor::from_vec(x, (g, b, inp), &dev)?,
            Tensor::from_vec(y, (g, b, d), &dev)?,
        ))
    }

    /// One Adam step of every member on its own rows: member e trains on rows
    /// `e·B .. (e + 1)·B` of `t` (E·B rows). Returns the mean NLL of s' per member.
    pub fn train_step(&mut self, t: &Transitions<'_>) -> Result<f64, UpdateError> {
        let b = t.rows() / self.members;
        if b == 0 || t.rows() != b * self.members {
            return Err(UpdateError::Length {
                what: "elden training rows",
                got: t.rows(),
                expected: self.members * b.max(1),
            });
        }
        self.check(t)?;
        let (x, y) = self.encode(t, b, |e| e * b..(e + 1) * b)?;
        let ll = self.log_likelihood(&self.forward(&x, false)?, &y)?;
        let loss = (ll.sum_all()? * (-1.0 / b as f64))?;
        let grads = loss.backward()?;
        self.adam.step(&grads, 1.0)?;
        self.updates += 1;
        Ok(loss.to_scalar::<f32>()? as f64 / self.members as f64)
    }

    fn check(&self, t: &Transitions<'_>) -> Result<(), UpdateError> {
        let v = self.layout.var_ranges.len();
        for (what, got) in [
            ("elden obs", t.obs.len()),
            ("elden next_obs", t.next_obs.len()),
        ] {
            if got != t.rows() * v {
                return Err(UpdateError::Length {
                    what,
                    got,
                    expected: t.rows() * v,
                });
            }
        }
        Ok(())
    }

    /// The input derivatives ∂ log p_e(s'_j | s, a) / ∂ x of every row, member and factor:
    /// `[row][e][j]` → the D + A derivatives.
    pub fn input_gradients(
        &self,
        t: &Transitions<'_>,
    ) -> Result<Vec<Vec<Vec<Vec<f32>>>>, UpdateError> {
        self.check(t)?;
        let (n, inp) = (self.layout.num_factors(), self.layout.input_dim());
        let mut out = Vec::with_capacity(t.rows());
        let mut start = 0;
        while start < t.rows() {
            let b = (t.rows() - start).min(ROWS_PER_PASS);
            let (x, y) = self.encode(t, b, |_| start..start + b)?;
            let x = Var::from_tensor(&x)?;
            let ll = self.log_likelihood(&self.forward(x.as_tensor(), true)?, &y)?;
            let grads = ll.sum_all()?.backward()?;
            let g: Vec<f32> = grads
                .get(x.as_tensor())
                .ok_or(UpdateError::Length {
                    what: "elden input gradient",
                    got: 0,
                    expected: b,
                })?
                .flatten_all()?
                .to_vec1()?;
            for k in 0..b {
                out.push(
                    (0..self.members)
                        .map(|e| {
                            (0..n)
                                .map(|j| {
                                    let at = ((e * n + j) * b + k) * inp;
                                    g[at..at + inp].to_vec()
                                })
                                .collect()
                        })
                        .collect(),
                );
            }
            start += b;
        }
        Ok(out)
    }

    /// Every member's local dependency graph of every row: `[row][e][j]` = parent bits of next
    /// factor j (bit i < N = factor i, bit N = the action).
    pub fn dependencies(&self, t: &Transitions<'_>) -> Result<Vec<Vec<Vec<u32>>>, UpdateError> {
        let blocks = self.layout.input_blocks();
        Ok(self
            .input_gradients(t)?
            .into_iter()
            .map(|members| {
                members
                    .into_iter()
                    .map(|factors| {
                        factors
                            .iter()
                            .map(|g| {
                                dependency_graph(&dependency_scores(g, &blocks), self.threshold)
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect())
    }

    /// r_int of every row: the ensemble's disagreement about its graph.
    pub fn intrinsic_rewards(&self, t: &Transitions<'_>) -> Result<Vec<f64>, UpdateError> {
        let inputs = self.layout.num_factors() + 1;
        Ok(self
            .dependencies(t)?
            .iter()
            .map(|rows| graph_disagreement(rows, inputs))
            .collect())
    }

    /// Save weights, Adam state, the update counter and the schedule's debt to one file.
    pub fn save(&self, path: &Path) -> Result<(), UpdateError> {
        TensorWriter::default()
            .vars("weights.", &sorted_vars(&self.varmap))
            .adam("adam.", &self.adam)?
            .counter("meta.updates", self.updates)?
            .tensor("meta.debt", tensor_file::f64s(&[self.debt])?)
            .write(path)
    }

    /// Restore a file written by [`DependencyEnsemble::save`]; on error nothing changes.
    pub fn load(&mut self, path: &Path) -> Result<(), UpdateError> {
        let f = TensorFile::read(path)?;
        let vars = sorted_vars(&self.varmap);
        let weights = f.vars("weights.", &vars)?;
        let updates = f.counters("meta.updates", 1)?[0];
        let debt = f.f64s("meta.debt", 1)?[0];
        f.load_adam("adam.", &mut self.adam)?;
        tensor_file::set_vars(&vars, &weights)?;
        self.updates = updates;
        self.debt = debt;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One factor of one binary variable, one action, hidden width 1, two members whose first
    /// layers differ: small enough to derive every number by hand.
    fn tiny(threshold: f64) -> DependencyEnsemble {
        let layout = EnsembleLayout::from_nvecs(&[vec![2]], 1);
        let cfg = EldenConfig {
            ensemble_size: 2,
            hidden: 1,
            dependency_threshold: threshold,
            ..EldenConfig::default()
        };
        let ens = DependencyEnsemble::new(layout, &cfg, 0).unwrap();
        let set = |name: &str, values: Vec<f32>| {
            let data = ens.varmap().data().lock().unwrap();
            let var = &data[name];
            let t = Tensor::from_vec(values, var.dims(), &Device::Cpu).unwrap();
            var.set(&t).unwrap();
        };
        // Member 0: pre-activation 0.5·x0 + 2·x1 + 1·a0; member 1: 0.5·x0 + 0.05·x1 + 0.5·a0.
        set("w1", vec![0.5, 2.0, 1.0, 0.5, 0.05, 0.5]);
        set("b1", vec![0.0, 0.0]);
        set("w2", vec![1.0, 1.0]);
        set("b2", vec![0.0, 0.0]);
        // Logits (h, −h) over the variable's two values.
        set("w3", vec![1.0, -1.0, 1.0, -1.0]);
        set("b3", vec![0.0; 4]);
        ens
    }

    #[test]
    fn input_derivatives_and_graph_disagreement_match_the_hand_computed_values() {
        // s = value 0 (x = (1, 0)), a = 0 (one-hot (1)), s' = value 0.
        let t = Transitions {
            obs: &[0],
            actions: &[0],
            next_obs: &[0],
        };
        // log p(0) = h − log(e^h + e^−h), so ∂/∂h = 1 − tanh h = 2σ(−2h), and ∂/∂x = that · w1
        // (both ReLUs active, w2 = 1). Member 0: h = 1.5; member 1: h = 1.0.
        let sig = |z: f64| 1.0 / (1.0 + (-z).exp());
        let (g0, g1) = (2.0 * sig(-3.0), 2.0 * sig(-2.0));
        let expect = [
            [0.5 * g0, 2.0 * g0, 1.0 * g0],
            [0.5 * g1, 0.05 * g1, 0.5 * g1],
        ];
        let ens = tiny(0.1);
        let grads = ens.input_gradients(&t).unwrap();
        for (e, want) in expect.iter().enumerate() {
            for (k, w) in want.iter().enumerate() {
                let got = f64::from(grads[0][e][0][k]);
                assert!((got - w).abs() < 1e-6, "member {e} input {k}: {got} vs {w}");
            }
        }
        // g0 ≈ 0.0949, g1 ≈ 0.2384. Member 0 scores (factor max(0.047, 0.190), action 0.095):
        // the factor edge only; member 1 (max(0.119, 0.012), 0.119): both edges.
        let graphs = ens.dependencies(&t).unwrap();
        assert_eq!(graphs[0], vec![vec![0b01], vec![0b11]]);
        // Edges: factor (2/2 see it → variance 0), action (1/2 → 0.25); mean over 2 edges.
        let r = ens.intrinsic_rewards(&t).unwrap();
        assert!((r[0] - 0.125).abs() < 1e-12, "{r:?}");
        // ε = 0.15: the members now disagree on the factor edge (0.190 vs 0.119) and agree
        // that there is no action edge: again 0.25 / 2.
        assert_eq!(
            tiny(0.15).dependencies(&t).unwrap()[0],
            vec![vec![0b01], vec![0b00]]
        );
        // A threshold above every score: no edges anywhere, no disagreement.
        assert_eq!(tiny(2.0).intrinsic_rewards(&t).unwrap(), vec![0.0]);
    }

    #[test]
    fn training_lowers_the_nll_of_a_deterministic_transition_and_checkpoints_round_trip() {
        let layout = EnsembleLayout::from_nvecs(&[vec![2], vec![3]], 2);
        let cfg = EldenConfig {
            ensemble_size: 2,
            hidden: 8,
            lr: 1e-2,
            ..EldenConfig::default()
        };
        let mut ens = DependencyEnsemble::new(layout.clone(), &cfg, 5).unwrap();
        // 2 members × 2 rows: s' = (a, s1) for s = (0, s1).
        let (obs, actions, next) = (
            [0, 1, 0, 2, 0, 1, 0, 2],
            [0, 1, 0, 1],
            [0, 1, 1, 2, 0, 1, 1, 2],
        );
        let t = Transitions {
            obs: &obs,
            actions: &actions,
            next_obs: &next,
        };
        let first = ens.train_step(&t).unwrap();
        let mut last = first;
        for _ in 0..200 {
            last = ens.train_step(&t).unwrap();
        }
        assert!(last < 0.1 * first, "NLL {first} → {last}");
        let dir = std::env::temp_dir().join(format!("skild-elden-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("elden.safetensors");
        ens.accrue(7);
        ens.save(&path).unwrap();
        let mut back = DependencyEnsemble::new(layout, &cfg, 99).unwrap();
        back.load(&path).unwrap();
        assert_eq!(back.updates(), ens.updates());
        assert_eq!(back.owed(), ens.owed());
        assert_eq!(
            back.input_gradients(&t).unwrap(),
            ens.input_gradients(&t).unwrap()
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
