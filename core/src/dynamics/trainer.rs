//! One dynamics learner step (`shared/spec/skild.md` §2.1 "Dynamics update", §4A.1): infer the
//! batch's graphs with the current weights (no mixup, no grad: they overwrite the stored graphs
//! and give the PER errors) while the masked + mixup loss and its gradients are computed from the
//! same weights, then one Adam step (lr 3e-4) with the global gradient norm clipped to 5; a step
//! whose loss or gradient norm is not finite is skipped.

use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skild_envs::{EnvSpec, MAX_FACTORS};

use super::init::{sorted_vars, SeededInit};
use super::loss::{draw_mixup, mixup_in_place, prediction_loss};
use super::mask::TokenMask;
use super::model::DynamicsModel;
use super::pcmi::{infer_checked_graphs, infer_graphs, GraphInference, GraphThresholds};
use super::{DynamicsBatch, DynamicsConfig, DynamicsError, TokenLayout};
use crate::nets::adam::Adam;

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

    /// The variables (published to actors, checkpointed).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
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
    ///
    /// The re-inference and the training pass both read the pre-step weights and nothing else
    /// the other writes, so they run side by side on two rayon threads (in turn on one); each
    /// computes what it would alone, so the step's results do not depend on the thread count.
    pub fn update(&mut self, batch: &DynamicsBatch<'_>) -> Result<UpdateStats, DynamicsError> {
        // Checked once, before either side runs, so a bad batch is an error, not a panic
        // mid-pass.
        self.model.layout().check(batch)?;
        let thresholds = self.thresholds();
        let (model, cfg, rng) = (&self.model, &self.cfg, &mut self.rng);
        let (inference, trained) = rayon::join(
            || infer_checked_graphs(model, batch, thresholds),
            || loss_and_grads(model, cfg, batch, rng),
        );
        let (inference, (loss, grads)) = (inference?, trained?);
        let mut sq = 0f64;
        for (_, var) in self.adam.vars() {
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

    /// Save everything a resumed run needs — weights (`model.*`), Adam moments (`adam.*`), the
    /// mask/mixup RNG and the update count — as one safetensors file.
    pub fn save_state(&self, path: &Path) -> Result<(), DynamicsError> {
        let mut tensors: std::collections::HashMap<String, Tensor> =
            std::collections::HashMap::new();
        for (name, var) in sorted_vars(&self.varmap) {
            tensors.insert(format!("model.{name}"), var.as_tensor().clone());
        }
        for (name, t) in self.adam.state()? {
            tensors.insert(format!("adam.{name}"), t);
        }
        let mut words: Vec<i64> = crate::rng_state::rng_words(&self.rng)
            .into_iter()
            .map(|w| w as i64)
            .collect();
        words.push(self.updates as i64);
        tensors.insert(
            "trainer.rng_and_updates".into(),
            Tensor::new(words, &Device::Cpu)?,
        );
        Ok(candle_core::safetensors::save(&tensors, path)?)
    }

    /// Restore [`DynamicsTrainer::save_state`]; errors name the file and the tensor at fault.
    pub fn load_state(&mut self, path: &Path) -> Result<(), DynamicsError> {
        let bad = |msg: String| DynamicsError::State {
            path: path.display().to_string(),
            msg,
        };
        let all =
            candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| bad(e.to_string()))?;
        let vars = sorted_vars(&self.varmap);
        for (name, var) in &vars {
            let key = format!("model.{name}");
            let t = all
                .get(&key)
                .ok_or_else(|| bad(format!("tensor `{key}` missing")))?;
            if t.dims() != var.dims() {
                return Err(bad(format!(
                    "tensor `{key}` has shape {:?}; the model has {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
        }
        let adam: std::collections::HashMap<String, Tensor> = all
            .iter()
            .filter_map(|(k, v)| k.strip_prefix("adam.").map(|n| (n.to_string(), v.clone())))
            .collect();
        self.adam
            .load_state(&adam)
            .map_err(|e| bad(e.to_string()))?;
        let words = all
            .get("trainer.rng_and_updates")
            .ok_or_else(|| bad("tensor `trainer.rng_and_updates` missing".into()))?
            .to_vec1::<i64>()
            .map_err(|e| bad(e.to_string()))?;
        let Some((&updates, rng)) = words.split_last() else {
            return Err(bad("tensor `trainer.rng_and_updates` is empty".into()));
        };
        let rng: Vec<u64> = rng.iter().map(|&w| w as u64).collect();
        self.rng = crate::rng_state::rng_from_words(&rng).map_err(|e| bad(e.to_string()))?;
        self.updates = updates as u64;
        for (name, var) in &vars {
            var.set(&all[&format!("model.{name}")])?;
        }
        Ok(())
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

/// The training pass of an update: mixup (when on) and random input masks from `rng`, the
/// masked prediction loss, and its gradients.
fn loss_and_grads(
    model: &DynamicsModel,
    cfg: &DynamicsConfig,
    batch: &DynamicsBatch<'_>,
    rng: &mut ChaCha8Rng,
) -> Result<(Tensor, GradStore), DynamicsError> {
    let layout = model.layout();
    let (b, t, v) = (batch.len(), layout.num_tokens(), layout.num_vars());
    let (mut tok, mut tgt) = (Vec::new(), Vec::new());
    layout.encode_tokens(batch.obs, batch.actions, &mut tok);
    layout.encode_targets(batch.next_obs, &mut tgt);
    if cfg.mixup_alpha > 0.0 {
        let (lambdas, perm) = draw_mixup(b, cfg.mixup_alpha, rng);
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
    let mask = TokenMask::random_training(layout.num_factors, t, b, rng, &dev)?;
    let loss = prediction_loss(model, &tokens, &targets, &mask)?;
    let grads = loss.backward()?;
    Ok((loss, grads))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::synthetic::random_transitions;

    /// What two updates of a fresh tiny trainer give: per update the loss, the gradient norm and
    /// the inference, then every weight.
    type Outcome = (Vec<(f32, f32, GraphInference)>, Vec<Vec<f32>>);

    fn two_updates(threads: usize) -> Outcome {
        let spec = skild_envs::spec_of("thawing").unwrap();
        let (obs, actions, next_obs) = random_transitions(spec, 32, 9);
        let cfg = DynamicsConfig::tiny_for_tests();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut trainer = DynamicsTrainer::from_spec(spec, cfg, 5).unwrap();
            let batch = DynamicsBatch {
                obs: &obs,
                actions: &actions,
                next_obs: &next_obs,
            };
            let stats = (0..2)
                .map(|_| {
                    let s = trainer.update(&batch).unwrap();
                    (s.loss, s.grad_norm, s.inference)
                })
                .collect();
            let weights = sorted_vars(trainer.varmap())
                .iter()
                .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
                .collect();
            (stats, weights)
        })
    }

    /// The re-inference runs beside the training pass; a 1-thread and a 2-thread pool give the
    /// same bits.
    #[test]
    fn updates_give_the_same_bits_for_any_thread_count() {
        let one = two_updates(1);
        assert_eq!(one, two_updates(2));
        let (first, second) = (&one.0[0], &one.0[1]);
        assert!(!first.2.graphs.is_empty());
        assert_ne!(
            first.2.nll_full, second.2.nll_full,
            "the second update re-infers with the stepped weights"
        );
    }
}
