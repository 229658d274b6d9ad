//! DIAYN discriminator learner (spec §2.3, §4A.3): q(z | g, s'^i) on input
//! graph one-hot of the desired row (N + 2(N+1)) ++ one-hot of factor i's next value, zero-padded
//! to L = the widest factor block. One step: `diayn.batch_size` uniform rows, keep those whose
//! collection-time achieved row equalled the desired one, cross-entropy vs z, Adam(`diayn.lr`).
//!
//! The `diayn` method's discriminator is DIAYN's own, q(z | s') on the whole flat next
//! observation (baselines.md §2): the same MLP widths and spectral norm with the flat one-hot
//! s' as its input, and no reached filter (its skills have no desired row).

use std::path::Path;

use crate::algo::goal::{GoalLayout, SkillGoal};
use crate::config::SkildConfig;
use crate::methods::DiscriminatorInput;
use crate::nets::adam::Adam;
use crate::nets::discriminator::{Discriminator, DiscriminatorConfig};
use crate::nets::{sorted_vars, SeededInit};
use crate::replay::LowerReplay;
use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::VarMap;
use rand::Rng;
use skild_envs::EnvSpec;

use super::tensor_file::{self, TensorFile, TensorWriter};
use super::UpdateError;

/// What one discriminator step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscriminatorStats {
    /// Cross-entropy before the step.
    pub loss: f64,
    /// Fraction of kept rows whose argmax class was z (before the step).
    pub accuracy: f64,
    /// Rows kept by the reached filter.
    pub rows: usize,
}

/// Encodes (desired goal, compact s') pairs into discriminator inputs.
#[derive(Debug, Clone)]
struct InputEncoder {
    spec: &'static EnvSpec,
    goal: GoalLayout,
    factor_width: usize,
    input: DiscriminatorInput,
}

impl InputEncoder {
    fn width(&self) -> usize {
        match self.input {
            DiscriminatorInput::FactorSlice => self.goal.graph_size() + self.factor_width,
            DiscriminatorInput::FlatObservation => self.spec.flat_dim(),
        }
    }

    /// Append the input of one pair to `out`.
    fn push(
        &self,
        goal: SkillGoal,
        next_obs: &[u8],
        out: &mut Vec<f32>,
    ) -> Result<(), UpdateError> {
        let (n, k) = (self.goal.n, self.goal.k);
        if goal.row.factor as usize >= n {
            return Err(UpdateError::BadValue {
                what: "goal factor",
                index: 0,
                value: goal.row.factor as u64,
                why: "factor index beyond the env's factors",
            });
        }
        if goal.z >= k {
            return Err(UpdateError::BadValue {
                what: "goal z",
                index: 0,
                value: goal.z as u64,
                why: "z must be below K",
            });
        }
        if next_obs.len() != self.spec.num_vars() {
            return Err(UpdateError::Length {
                what: "next_obs row",
                got: next_obs.len(),
                expected: self.spec.num_vars(),
            });
        }
        let start = out.len();
        out.resize(start + self.width(), 0.0);
        if self.input == DiscriminatorInput::FlatObservation {
            let cards = self.spec.factors.iter().flat_map(|f| f.nvec);
            for (v, (&x, &card)) in next_obs.iter().zip(cards).enumerate() {
                if x >= card {
                    return Err(UpdateError::BadValue {
                        what: "next_obs value",
                        index: v,
                        value: x as u64,
                        why: "beyond the variable's cardinality",
                    });
                }
            }
            self.spec.one_hot_into(next_obs, &mut out[start..]);
            return Ok(());
        }
        let (graph, factor) = out[start..].split_at_mut(self.goal.graph_size());
        self.goal.encode_graph_into(goal.row, graph);
        let i = goal.row.factor as usize;
        let vals = &next_obs[self.spec.var_range(i)];
        let mut offset = 0;
        for (v, (&x, &card)) in vals.iter().zip(self.spec.factors[i].nvec).enumerate() {
            if x >= card {
                return Err(UpdateError::BadValue {
                    what: "next_obs value",
                    index: self.spec.var_range(i).start + v,
                    value: x as u64,
                    why: "beyond the variable's cardinality",
                });
            }
            factor[offset + x as usize] = 1.0;
            offset += card as usize;
        }
        Ok(())
    }
}

/// The discriminator with its optimiser (see the module doc).
pub struct DiscriminatorLearner {
    enc: InputEncoder,
    batch_size: usize,
    varmap: VarMap,
    net: Discriminator,
    net_cfg: DiscriminatorConfig,
    adam: Adam,
    updates: u64,
}

impl DiscriminatorLearner {
    /// Fresh, seeded discriminator for `spec` with the `diayn` settings of `cfg`.
    pub fn new(spec: &'static EnvSpec, cfg: &SkildConfig, seed: u64) -> Result<Self, UpdateError> {
        if !cfg.diayn.spectral_norm {
            return Err(UpdateError::Config {
                key: "diayn.spectral_norm",
                value: "false".into(),
                why: "only the spectral-norm discriminator of the reference is implemented",
            });
        }
        if cfg.diayn.hidden == 0 || cfg.diayn.batch_size == 0 {
            return Err(UpdateError::Config {
                key: "diayn.hidden / diayn.batch_size",
                value: format!("{} / {}", cfg.diayn.hidden, cfg.diayn.batch_size),
                why: "must be at least 1",
            });
        }
        let goal = GoalLayout {
            n: spec.num_factors(),
            k: cfg.skill_classes(),
        };
        let input = cfg.train.method.discriminator_input();
        let factor_width = spec.factors.iter().map(|f| f.flat_dim()).max().unwrap_or(0);
        let net_cfg = match input {
            DiscriminatorInput::FactorSlice => DiscriminatorConfig {
                graph_size: goal.graph_size(),
                factor_width,
                hidden: cfg.diayn.hidden,
                num_classes: goal.k,
            },
            DiscriminatorInput::FlatObservation => DiscriminatorConfig {
                graph_size: 0,
                factor_width: spec.flat_dim(),
                hidden: cfg.diayn.hidden,
                num_classes: goal.k,
            },
        };
        let varmap = VarMap::new();
        let net = Discriminator::new(SeededInit::var_builder(&varmap, seed), &net_cfg)?;
        let adam = Adam::new(trainable(&varmap), cfg.diayn.lr)?;
        Ok(DiscriminatorLearner {
            enc: InputEncoder {
                spec,
                goal,
                factor_width,
                input,
            },
            batch_size: cfg.diayn.batch_size,
            varmap,
            net,
            net_cfg,
            adam,
            updates: 0,
        })
    }

    /// One step (§4A.3); `None` (and no step) when no sampled row was reached.
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        replay: &LowerReplay,
        rng: &mut R,
    ) -> Result<Option<DiscriminatorStats>, UpdateError> {
        let only_reached = self.enc.input == DiscriminatorInput::FactorSlice;
        let batch = replay.sample_uniform(self.batch_size, only_reached, rng)?;
        let rows = batch.desired.len();
        if rows == 0 {
            return Ok(None);
        }
        let v = replay.num_vars();
        let mut x = Vec::with_capacity(rows * self.enc.width());
        for (k, goal) in batch.desired.iter().enumerate() {
            self.enc
                .push(*goal, &batch.next_obs[k * v..(k + 1) * v], &mut x)?;
        }
        let z: Vec<u32> = batch.desired.iter().map(|g| g.z as u32).collect();
        let x = Tensor::from_vec(x, (rows, self.enc.width()), &Device::Cpu)?;
        let z_t = Tensor::from_slice(&z, (rows, 1), &Device::Cpu)?;
        let logits = self.net.forward(&x, true)?;
        let log_p = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
        let loss = log_p.gather(&z_t, 1)?.mean_all()?.neg()?;
        let pred: Vec<u32> = logits.argmax(D::Minus1)?.to_vec1()?;
        let correct = pred.iter().zip(&z).filter(|(p, z)| p == z).count();
        let grads = loss.backward()?;
        self.adam.step(&grads, 1.0)?;
        self.updates += 1;
        Ok(Some(DiscriminatorStats {
            loss: loss.to_scalar::<f32>()? as f64,
            accuracy: correct as f64 / rows as f64,
            rows,
        }))
    }

    /// log q(z | g, s'^i) + log K of many (desired goal, compact s') pairs, evaluation mode (no
    /// power iteration), one batched forward.
    pub fn log_q_plus_log_k(
        &self,
        goals: &[SkillGoal],
        next_obs: &[&[u8]],
    ) -> Result<Vec<f64>, UpdateError> {
        if goals.len() != next_obs.len() {
            return Err(UpdateError::Length {
                what: "next_obs (one per goal)",
                got: next_obs.len(),
                expected: goals.len(),
            });
        }
        if goals.is_empty() {
            return Ok(Vec::new());
        }
        let rows = goals.len();
        let mut x = Vec::with_capacity(rows * self.enc.width());
        for (g, s) in goals.iter().zip(next_obs) {
            self.enc.push(*g, s, &mut x)?;
        }
        let x = Tensor::from_vec(x, (rows, self.enc.width()), &Device::Cpu)?;
        let log_p = self.net.log_probs(&x, false)?;
        let k = self.enc.goal.k;
        let flat: Vec<f32> = log_p.flatten_all()?.to_vec1()?;
        let log_k = (k as f64).ln();
        Ok(goals
            .iter()
            .enumerate()
            .map(|(r, g)| flat[r * k + g.z] as f64 + log_k)
            .collect())
    }

    /// Steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The weights (keys `fc<k>.weight_orig`, `fc<k>.bias`, `fc<k>.weight_u`).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// Its sizes.
    pub fn net_config(&self) -> DiscriminatorConfig {
        self.net_cfg
    }

    /// The network.
    pub fn net(&self) -> &Discriminator {
        &self.net
    }

    /// Save weights, power-iteration vectors, Adam state and the step counter to one file.
    pub fn save(&self, path: &Path) -> Result<(), UpdateError> {
        let power = self.net.power_state()?.into_iter();
        TensorWriter::default()
            .vars("weights.", &sorted_vars(&self.varmap))
            .tensors(power.map(|(name, u)| (format!("power.{name}"), u)))
            .adam("adam.", &self.adam)?
            .counter("meta.updates", self.updates)?
            .write(path)
    }

    /// Restore a file written by [`DiscriminatorLearner::save`]; on error nothing changes.
    pub fn load(&mut self, path: &Path) -> Result<(), UpdateError> {
        let f = TensorFile::read(path)?;
        let vars = sorted_vars(&self.varmap);
        let weights = f.vars("weights.", &vars)?;
        let us = self
            .net
            .power_state()?
            .into_iter()
            .map(|(name, u)| f.get(&format!("power.{name}"), u.dims(), DType::F32))
            .collect::<Result<Vec<_>, _>>()?;
        let updates = f.counters("meta.updates", 1)?[0];
        f.load_adam("adam.", &mut self.adam)?;
        tensor_file::set_vars(&vars, &weights)?;
        self.net.set_power_state(us)?;
        self.updates = updates;
        Ok(())
    }
}

/// Trained variables: everything except the initial power-iteration vectors (no gradient).
fn trainable(map: &VarMap) -> Vec<(String, Var)> {
    sorted_vars(map)
        .into_iter()
        .filter(|(n, _)| !n.ends_with("weight_u"))
        .collect()
}
