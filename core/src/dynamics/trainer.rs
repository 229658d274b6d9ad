//! One dynamics learner step (`shared/spec/skild.md` §2.1 "Dynamics update", §4A.1): infer the
//! batch's graphs with the current weights (no mixup, no grad: they overwrite the stored graphs
//! and give the PER errors), then one Adam step (lr 3e-4) on the masked + mixup loss with the
//! global gradient norm clipped to 5; a step whose loss or gradient norm is not finite is skipped.

use std::path::Path;

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skild_envs::{EnvSpec, MAX_FACTORS};

use super::init::{sorted_vars, SeededInit};
use super::loss::{draw_mixup, mixup_in_place, prediction_loss};
use super::mask::TokenMask;
use super::model::DynamicsModel;
use super::pcmi::{infer_graphs, GraphInference, GraphThresholds};
use super::{DynamicsBatch, DynamicsConfig, DynamicsError, TokenLayout};

/// What one update reports.
#[derive(Debug, Clone)]
pub struct UpdateStats {
    /// Training loss (masked + mixup forward) before the step.
    pub loss: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// The step was skipped (non-finite loss or gradient norm).
    pub skipped: bool,
    /// Graphs, NLLs and flags of the batch inferred with the pre-step weights.
    pub inference: GraphInference,
}

/// Adam (β = 0.9, 0.999, ε = 1e-8, no weight decay) over a fixed, name-sorted list of variables.
struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: i32,
    lr: f64,
}

impl Adam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    fn new(vars: Vec<(String, Var)>, lr: f64) -> candle_core::Result<Self> {
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        Ok(Adam {
            vars,
            m,
            v,
            step: 0,
            lr,
        })
    }

    /// Apply `scale · grad` (the clip factor) to every variable that has a gradient.
    fn step(
        &mut self,
        grads: &candle_core::backprop::GradStore,
        scale: f64,
    ) -> candle_core::Result<()> {
        self.step += 1;
        let bias1 = 1.0 - Self::BETA1.powi(self.step);
        let bias2 = 1.0 - Self::BETA2.powi(self.step);
        for (k, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = (g * scale)?;
            self.m[k] = ((&self.m[k] * Self::BETA1)? + (&g * (1.0 - Self::BETA1))?)?;
            self.v[k] = ((&self.v[k] * Self::BETA2)? + (g.sqr()? * (1.0 - Self::BETA2))?)?;
            let m_hat = (&self.m[k] / bias1)?;
            let v_hat = (&self.v[k] / bias2)?;
            let adjusted = (m_hat / (v_hat.sqrt()? + Self::EPS)?)?;
            var.set(&(var.as_tensor() - (adjusted * self.lr)?)?)?;
        }
        Ok(())
    }
}

/// The dynamics model with its optimiser and RNG streams (training masks, mixup).
pub struct DynamicsTrainer {
    cfg: DynamicsConfig,
    varmap: VarMap,
    model: DynamicsModel,
    adam: Adam,
    rng: ChaCha8Rng,
    updates: u64,
}

impl DynamicsTrainer {
    /// Fresh weights for an env, seeded.
    pub fn from_spec(
        spec: &EnvSpec,
        cfg: DynamicsConfig,
        seed: u64,
    ) -> Result<Self, DynamicsError> {
        Self::new(TokenLayout::from_spec(spec), cfg, seed)
    }

    /// Fresh weights for a token layout, seeded (weights from `seed`, masks/mixup from `seed + 1`).
    pub fn new(layout: TokenLayout, cfg: DynamicsConfig, seed: u64) -> Result<Self, DynamicsError> {
        cfg.validate()?;
        if layout.num_factors == 0 || layout.num_factors > MAX_FACTORS {
            return Err(DynamicsError::FactorCount {
                factors: layout.num_factors,
                max: MAX_FACTORS,
            });
        }
        let varmap = VarMap::new();
        let model = DynamicsModel::new(SeededInit::var_builder(&varmap, seed), &cfg, &layout)?;
        let adam = Adam::new(sorted_vars(&varmap), cfg.lr)?;
        Ok(DynamicsTrainer {
            cfg,
            varmap,
            model,
            adam,
            rng: ChaCha8Rng::seed_from_u64(seed.wrapping_add(1)),
            updates: 0,
        })
    }

    /// The current model (for inference).
    pub fn model(&self) -> &DynamicsModel {
        &self.model
    }

    /// The config.
    pub fn config(&self) -> &DynamicsConfig {
        &self.cfg
    }

    /// Number of updates applied (skipped steps included).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Graph thresholds of the config.
    pub fn thresholds(&self) -> GraphThresholds {
        GraphThresholds {
            cmi: self.cfg.cmi_threshold,
            correct: self.cfg.classification_correct_threshold,
        }
    }

    /// Infer graphs of a batch with the current weights.
    pub fn infer(&self, batch: &DynamicsBatch<'_>) -> Result<GraphInference, DynamicsError> {
        infer_graphs(&self.model, batch, self.thresholds())
    }

    /// One dynamics learner step on `batch` (see the module doc).
    pub fn update(&mut self, batch: &DynamicsBatch<'_>) -> Result<UpdateStats, DynamicsError> {
        let inference = self.infer(batch)?;
        let layout = self.model.layout();
        let (b, t, v) = (batch.len(), layout.num_tokens(), layout.num_vars());
        let (mut tok, mut tgt) = (Vec::new(), Vec::new());
        layout.encode_tokens(batch.obs, batch.actions, &mut tok);
        layout.encode_targets(batch.next_obs, &mut tgt);
        if self.cfg.mixup_alpha > 0.0 {
            let (lambdas, perm) = draw_mixup(b, self.cfg.mixup_alpha, &mut self.rng);
            mixup_in_place(
                &mut tok,
                &mut tgt,
                t * layout.token_dim,
                v * layout.var_longest,
                &lambdas,
                &perm,
            );
        }
        let dev = Device::Cpu;
        let tokens = Tensor::from_vec(tok, (b, t, layout.token_dim), &dev)?;
        let targets = Tensor::from_vec(tgt, (b, v, layout.var_longest), &dev)?;
        let mask = TokenMask::random_training(layout.num_factors, t, b, &mut self.rng, &dev)?;
        let loss = prediction_loss(&self.model, &tokens, &targets, &mask)?;
        let grads = loss.backward()?;
        let mut sq = 0f64;
        for (_, var) in &self.adam.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let grad_norm = sq.sqrt();
        let loss_value = loss.to_scalar::<f32>()?;
        let skipped = !(loss_value.is_finite() && grad_norm.is_finite());
        if !skipped {
            // torch clip_grad_norm_: scale by max_norm / (norm + 1e-6) when that is < 1.
            let scale = (self.cfg.grad_clip_norm / (grad_norm + 1e-6)).min(1.0);
            self.adam.step(&grads, scale)?;
        }
        self.updates += 1;
        Ok(UpdateStats {
            loss: loss_value,
            grad_norm: grad_norm as f32,
            skipped,
            inference,
        })
    }

    /// Save the weights (reference parameter names) as safetensors.
    pub fn save_weights(&self, path: &Path) -> Result<(), DynamicsError> {
        Ok(self.varmap.save(path)?)
    }

    /// Load weights saved by [`DynamicsTrainer::save_weights`] (or the reference's, same names).
    pub fn load_weights(&mut self, path: &Path) -> Result<(), DynamicsError> {
        Ok(self.varmap.load(path)?)
    }
}
