//! DUSDi's discriminators (`train.method = dusdi`, `skild_core::methods::dusdi`): for each env
//! factor i, q_i(z_i ∣ s'^i) on factor i's next value and q̃_i(z_i ∣ s'^¬i) on every other
//! factor's. They train at the discriminator's ratio in its place, by cross-entropy on uniform
//! replay rows, and reward the skill net with
//! r = Σ_i [log q_i(z_i ∣ s'^i) + log K] − λ·[log q̃_i(z_i ∣ s'^¬i) + log K].
//!
//! choice: every one of the 2N classifiers is SkiLD's discriminator MLP (`[diayn]` hidden width,
//! spectral norm, learning rate and batch); q_i's input is factor i's one-hot block zero-padded
//! to the widest block, q̃_i's the flat one-hot s' with factor i's block zeroed. One Adam over
//! all of them, on the sum of the 2N mean cross-entropies.

use super::{mlp_flops, LearnerParts, MethodParts, RewardModelCost, TRAIN_PASSES};
use crate::error::LearnerError;
use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::VarMap;
use skild_core::config::SkildConfig;
use skild_core::methods::dusdi::component;
use skild_core::nets::adam::Adam;
use skild_core::nets::discriminator::{Discriminator, DiscriminatorConfig};
use skild_core::nets::{sorted_vars, SeededInit};
use skild_core::replay::PolicyStep;
use skild_core::updates::tensor_file::{self, TensorFile, TensorWriter};
use skild_core::updates::{SkillRewards, StepRewardModel, UpdateError};
use skild_envs::EnvSpec;
use std::path::Path;

/// The 2N discriminators (weights, power iterations, optimiser, step count).
pub const DUSDI_FILE: &str = "dusdi.safetensors";

pub struct DusdiParts {
    spec: &'static EnvSpec,
    classes: usize,
    /// λ.
    penalty_scale: f64,
    batch_size: usize,
    /// The widest factor block (q_i's input width).
    block_width: usize,
    varmap: VarMap,
    /// q_i, then q̃_i, for i in 0..N.
    own: Vec<Discriminator>,
    others: Vec<Discriminator>,
    adam: Adam,
    updates: u64,
    cost: RewardModelCost,
}

impl DusdiParts {
    pub fn new(spec: &'static EnvSpec, cfg: &SkildConfig, seed: u64) -> Result<Self, LearnerError> {
        let classes = cfg.skill_classes();
        let block_width = spec.factors.iter().map(|f| f.flat_dim()).max().unwrap_or(0);
        let varmap = VarMap::new();
        let vb = SeededInit::var_builder(&varmap, seed.wrapping_add(71));
        let net = |width: usize, name: String| {
            let c = DiscriminatorConfig {
                graph_size: 0,
                factor_width: width,
                hidden: cfg.diayn.hidden,
                num_classes: classes,
            };
            Discriminator::new(vb.pp(name), &c).map_err(UpdateError::from)
        };
        let n = spec.num_factors();
        let own = (0..n)
            .map(|i| net(block_width, format!("own{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        let others = (0..n)
            .map(|i| net(spec.flat_dim(), format!("others{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        let adam = Adam::new(trainable(&varmap), cfg.diayn.lr).map_err(UpdateError::from)?;
        let h = cfg.diayn.hidden;
        let forward = n as f64
            * (mlp_flops(&[block_width, h, h, classes])
                + mlp_flops(&[spec.flat_dim(), h, h, classes]));
        let cost = RewardModelCost {
            label: "DUSDi discriminators q_i and q̃_i",
            reward_flops: forward,
            step_flops: TRAIN_PASSES * forward * cfg.diayn.batch_size as f64,
            batch: cfg.diayn.batch_size,
        };
        Ok(DusdiParts {
            spec,
            classes,
            penalty_scale: cfg.dusdi.penalty_scale,
            batch_size: cfg.diayn.batch_size,
            block_width,
            varmap,
            own,
            others,
            adam,
            updates: 0,
            cost,
        })
    }

    /// q_i's and q̃_i's inputs of rows `next_obs` (compact s'), (rows, width) each.
    fn inputs(&self, i: usize, next_obs: &[&[u8]]) -> Result<(Tensor, Tensor), UpdateError> {
        let (d, w, rows) = (self.spec.flat_dim(), self.block_width, next_obs.len());
        let block = self.spec.flat_range(i);
        let (mut own, mut others) = (vec![0f32; rows * w], vec![0f32; rows * d]);
        let mut flat = vec![0f32; d];
        for (r, s) in next_obs.iter().enumerate() {
            self.spec.one_hot_into(s, &mut flat);
            own[r * w..r * w + block.len()].copy_from_slice(&flat[block.clone()]);
            flat[block.clone()].fill(0.0);
            others[r * d..(r + 1) * d].copy_from_slice(&flat);
        }
        Ok((
            Tensor::from_vec(own, (rows, w), &Device::Cpu)?,
            Tensor::from_vec(others, (rows, d), &Device::Cpu)?,
        ))
    }

    /// Component i of every row's packed z, (rows, 1).
    fn targets(&self, i: usize, packed: &[u32]) -> Result<Tensor, UpdateError> {
        let z: Vec<u32> = packed
            .iter()
            .map(|&p| component(p, i, self.classes) as u32)
            .collect();
        Ok(Tensor::from_vec(z, (packed.len(), 1), &Device::Cpu)?)
    }

    /// One cross-entropy step of all 2N classifiers on a uniform replay batch: (loss, q_i's
    /// accuracy), `None` on an empty replay.
    fn train_step(
        &mut self,
        replay: &skild_core::replay::LowerReplay,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Option<(f64, f64)>, UpdateError> {
        let batch = replay.sample_uniform(self.batch_size, false, rng)?;
        let rows = batch.desired.len();
        if rows == 0 {
            return Ok(None);
        }
        let v = replay.num_vars();
        let next_obs: Vec<&[u8]> = batch.next_obs.chunks_exact(v).collect();
        let packed: Vec<u32> = batch.desired.iter().map(|g| g.row.parents).collect();
        let (mut loss, mut correct) = (Tensor::zeros((), DType::F32, &Device::Cpu)?, 0usize);
        for i in 0..self.own.len() {
            let (x_own, x_others) = self.inputs(i, &next_obs)?;
            let z = self.targets(i, &packed)?;
            let logits = self.own[i].forward(&x_own, true)?;
            let pred: Vec<u32> = logits.argmax(D::Minus1)?.to_vec1()?;
            let want: Vec<u32> = z.flatten_all()?.to_vec1()?;
            correct += pred.iter().zip(&want).filter(|(p, z)| p == z).count();
            let own_ce = candle_nn::ops::log_softmax(&logits, D::Minus1)?
                .gather(&z, 1)?
                .mean_all()?
                .neg()?;
            let others_ce = self.others[i]
                .log_probs(&x_others, true)?
                .gather(&z, 1)?
                .mean_all()?
                .neg()?;
            loss = ((loss + own_ce)? + others_ce)?;
        }
        let grads = loss.backward()?;
        self.adam.step(&grads, 1.0)?;
        self.updates += 1;
        let accuracy = correct as f64 / (rows * self.own.len()) as f64;
        Ok(Some((loss.to_scalar::<f32>()? as f64, accuracy)))
    }

    /// Write the weights, power iterations, optimiser and step count to `path`.
    fn save_file(&self, path: &Path) -> Result<(), UpdateError> {
        let mut t = TensorWriter::default();
        t.vars("weights.", &sorted_vars(&self.varmap));
        for (k, net) in self.own.iter().chain(&self.others).enumerate() {
            let power = net.power_state()?.into_iter();
            t.tensors(power.map(|(name, u)| (format!("power.{k}.{name}"), u)));
        }
        t.adam("adam.", &self.adam)?
            .counter("meta.updates", self.updates)?
            .write(path)
    }

    /// Restore a file written by [`Self::save_file`]; on error nothing changes.
    fn load_file(&mut self, path: &Path) -> Result<(), UpdateError> {
        let f = TensorFile::read(path)?;
        let vars = sorted_vars(&self.varmap);
        let weights = f.vars("weights.", &vars)?;
        let mut us = Vec::new();
        for (k, net) in self.own.iter().chain(&self.others).enumerate() {
            let mut layer = Vec::new();
            for (name, u) in net.power_state()? {
                layer.push(f.get(&format!("power.{k}.{name}"), u.dims(), DType::F32)?);
            }
            us.push(layer);
        }
        let updates = f.counters("meta.updates", 1)?[0];
        f.load_adam("adam.", &mut self.adam)?;
        tensor_file::set_vars(&vars, &weights)?;
        for (net, layer) in self.own.iter().chain(&self.others).zip(us) {
            net.set_power_state(layer)?;
        }
        self.updates = updates;
        Ok(())
    }
}

impl MethodParts for DusdiParts {
    fn reward_model_step(&mut self, at: LearnerParts<'_>) -> Result<bool, LearnerError> {
        if let Some((loss, accuracy)) = self.train_step(at.replay, at.rng)? {
            at.losses.discriminator = Some(loss);
            at.losses.discriminator_accuracy = Some(accuracy);
        }
        Ok(true)
    }

    fn reward_model_cost(&self) -> Option<RewardModelCost> {
        Some(self.cost)
    }

    fn skill_rewards<'a>(&'a self, shared: SkillRewards<'a>) -> SkillRewards<'a> {
        SkillRewards {
            model: Some(self),
            ..shared
        }
    }

    fn save(&self, dir: &Path) -> Result<(), LearnerError> {
        Ok(self.save_file(&dir.join(DUSDI_FILE))?)
    }

    fn load(&mut self, dir: &Path) -> Result<(), LearnerError> {
        Ok(self.load_file(&dir.join(DUSDI_FILE))?)
    }
}

impl StepRewardModel for DusdiParts {
    fn step_rewards(&self, steps: &[&PolicyStep]) -> Result<Vec<f32>, UpdateError> {
        if steps.is_empty() {
            return Ok(Vec::new());
        }
        let next_obs: Vec<&[u8]> = steps.iter().map(|s| s.next_obs.as_slice()).collect();
        let packed: Vec<u32> = steps.iter().map(|s| s.desired.row.parents).collect();
        let log_k = (self.classes as f64).ln();
        let mut r = vec![0f64; steps.len()];
        for i in 0..self.own.len() {
            let (x_own, x_others) = self.inputs(i, &next_obs)?;
            let z = self.targets(i, &packed)?;
            let own: Vec<f32> = self.own[i]
                .log_probs(&x_own, false)?
                .gather(&z, 1)?
                .flatten_all()?
                .to_vec1()?;
            let others: Vec<f32> = self.others[i]
                .log_probs(&x_others, false)?
                .gather(&z, 1)?
                .flatten_all()?
                .to_vec1()?;
            for (r, (o, x)) in r.iter_mut().zip(own.iter().zip(&others)) {
                *r += (*o as f64 + log_k) - self.penalty_scale * (*x as f64 + log_k);
            }
        }
        Ok(r.into_iter().map(|x| x as f32).collect())
    }
}

/// Trained variables: everything except the power-iteration vectors (no gradient).
fn trainable(map: &VarMap) -> Vec<(String, Var)> {
    sorted_vars(map)
        .into_iter()
        .filter(|(n, _)| !n.ends_with("weight_u"))
        .collect()
}
