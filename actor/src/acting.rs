//! The actor's copies of the acting weights (spec §4A.5): the dynamics model for graph
//! inference, the N skill networks, and π_G / π_task with the history table its ids index.
//! They are replaced only between env steps, from a [`WeightsBundle`] the learner published.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use skild_core::algo::goal::SkillGoal;
use skild_core::config::SkildConfig;
use skild_core::dynamics::{DynamicsBatch, DynamicsTrainer, GraphInference};
use skild_core::nets::actor_critic::{ActorCritic, ActorCriticConfig};
use skild_core::nets::skill_input::SkillInputLayout;
use skild_core::nets::skill_network::{SkillNetwork, SkillNetworkConfig};
use skild_core::weights::{Role, WeightsBundle, WeightsError};
use skild_envs::{EnvSpec, GraphRow};

/// Errors of building the acting nets or acting with them.
#[derive(Debug, thiserror::Error)]
pub enum ActingError {
    #[error("acting nets: {0}")]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("graph inference: {0}")]
    Dynamics(#[from] skild_core::dynamics::DynamicsError),
    #[error("{what} is needed to act but no weights have been received yet")]
    NoWeights { what: &'static str },
    /// A history row this env cannot have (a bundle of another env, or corrupt).
    #[error("weights bundle `history.rows`[{index}] = (factor {factor}, parents {parents:#x}) does not fit env {env} (N = {num_factors})")]
    HistoryRow {
        index: usize,
        factor: u8,
        parents: u32,
        env: &'static str,
        num_factors: usize,
    },
}

/// Sizes of the wide skill network for an env and config (shared with the learner).
pub fn skill_network_config(spec: &'static EnvSpec, cfg: &SkildConfig) -> SkillNetworkConfig {
    let layout = SkillInputLayout::for_config(spec, cfg);
    SkillNetworkConfig {
        factors: cfg.train.method.skill_nets(spec.num_factors()),
        input_dim: layout.width(),
        num_actions: spec.num_actions(),
        num_atoms: cfg.lower.num_atoms,
        hidden: cfg.lower.hidden[0],
        sigma0: cfg.lower.noisy_sigma0,
    }
}

/// Sizes of π_G / π_task for an env and config.
pub fn upper_network_config(spec: &'static EnvSpec, cfg: &SkildConfig) -> ActorCriticConfig {
    let mut c = ActorCriticConfig::reference(spec.flat_dim());
    c.num_actions = cfg.upper_action_count();
    // As the learner's net: the reference passes the action count as the critic's last hidden
    // width (§7.1), which differs from 256 when π also picks z.
    c.critic_bottleneck = c.num_actions;
    c.hidden = cfg.upper.hidden[0];
    c
}

/// The acting nets of one actor.
pub struct ActingPolicies {
    spec: &'static EnvSpec,
    input: SkillInputLayout,
    cfg: SkildConfig,
    dynamics: Option<DynamicsTrainer>,
    lower_map: VarMap,
    lower: SkillNetwork,
    upper_map: VarMap,
    upper: ActorCritic,
    history: Vec<GraphRow>,
    version: u64,
    has_lower: bool,
    has_upper: bool,
    // Reused host buffers.
    x: Vec<f32>,
}

impl ActingPolicies {
    /// Nets of the right shapes, not yet usable for acting (version 0) until
    /// [`ActingPolicies::load`] is called; `learned_graphs` adds the dynamics model.
    pub fn new(
        spec: &'static EnvSpec,
        cfg: &SkildConfig,
        learned_graphs: bool,
    ) -> Result<Self, ActingError> {
        let dev = Device::Cpu;
        let lower_map = VarMap::new();
        let lower = SkillNetwork::new(
            VarBuilder::from_varmap(&lower_map, DType::F32, &dev),
            &skill_network_config(spec, cfg),
        )?;
        let upper_map = VarMap::new();
        let upper = ActorCritic::new(
            VarBuilder::from_varmap(&upper_map, DType::F32, &dev),
            &upper_network_config(spec, cfg),
        )?;
        let dynamics = if learned_graphs {
            Some(DynamicsTrainer::from_spec(spec, cfg.dynamics.clone(), 0)?)
        } else {
            None
        };
        Ok(ActingPolicies {
            spec,
            input: SkillInputLayout::for_config(spec, cfg),
            cfg: cfg.clone(),
            dynamics,
            lower_map,
            lower,
            upper_map,
            upper,
            history: Vec::new(),
            version: 0,
            has_lower: false,
            has_upper: false,
            x: Vec::new(),
        })
    }

    /// Swap in a published bundle (roles missing from it keep their previous weights) and draw
    /// the skill networks' NoisyNet noise from `noise_seed` (a function of the version, so a
    /// resumed actor that reloads the same version acts exactly as before).
    pub fn load(&mut self, bundle: &WeightsBundle, noise_seed: u64) -> Result<(), ActingError> {
        // Checked before anything is swapped in: skills are drawn from these rows, and a
        // factor ≥ N would index past the skill networks.
        let n = self.spec.num_factors();
        let mask = (1u64 << (n + 1)) - 1;
        if let Some((index, r)) = bundle
            .history
            .iter()
            .enumerate()
            .find(|(_, r)| r.factor as usize >= n || u64::from(r.parents) & !mask != 0)
        {
            return Err(ActingError::HistoryRow {
                index,
                factor: r.factor,
                parents: r.parents,
                env: self.spec.id,
                num_factors: n,
            });
        }
        if let Some(d) = &self.dynamics {
            if bundle.has_role(Role::Dynamics) {
                bundle.load_into(Role::Dynamics, d.varmap())?;
            }
        }
        if bundle.has_role(Role::Lower) {
            bundle.load_into(Role::Lower, &self.lower_map)?;
            self.has_lower = true;
        }
        if bundle.has_role(Role::Upper) {
            bundle.load_into(Role::Upper, &self.upper_map)?;
            self.has_upper = true;
        }
        self.lower
            .resample_noise(&mut rand_chacha::ChaCha8Rng::seed_from_u64(noise_seed))?;
        self.history = bundle.history.clone();
        self.version = bundle.version;
        Ok(())
    }

    /// Version of the weights in use (0 = none yet).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The history table the upper ids index.
    pub fn history(&self) -> &[GraphRow] {
        &self.history
    }

    /// Infer the graphs of a batch with the current dynamics weights (learned-graph runs only).
    pub fn infer_graphs(&self, batch: &DynamicsBatch<'_>) -> Result<GraphInference, ActingError> {
        let d = self.dynamics.as_ref().ok_or(ActingError::NoWeights {
            what: "the dynamics model",
        })?;
        Ok(d.infer(batch)?)
    }

    /// Greedy primitive actions of the active factor nets: env k acts with net `goals[k].row.factor`
    /// (0 for the one-net methods `diayn` and `csd`, whose skills carry factor 0)
    /// on `[obs_k, goal_k, counter_k]` (spec §1.3 step 3). `noisy` = NoisyNet noise on (training
    /// collection); evaluation uses the mean weights.
    pub fn lower_actions(
        &mut self,
        obs: &[u8],
        goals: &[SkillGoal],
        counters: &[u8],
        noisy: bool,
        out: &mut [u32],
    ) -> Result<(), ActingError> {
        if !self.has_lower {
            return Err(ActingError::NoWeights {
                what: "the skill networks",
            });
        }
        let (b, v, w) = (goals.len(), self.spec.num_vars(), self.input.width());
        self.x.resize(b * w, 0.0);
        for k in 0..b {
            self.input.encode_into(
                &obs[k * v..(k + 1) * v],
                goals[k],
                counters[k] as f32,
                &mut self.x[k * w..(k + 1) * w],
            );
        }
        let x = Tensor::from_slice(&self.x, (b, w), &Device::Cpu)?;
        let probs = self.lower.forward_shared(&x, noisy)?; // (b, N, A, atoms)
        let (_, n, a, atoms) = probs.dims4()?;
        let probs = probs.flatten_all()?.to_vec1::<f32>()?;
        let (v_min, v_max) = (self.cfg.lower.v_min as f32, self.cfg.lower.v_max as f32);
        let dz = (v_max - v_min) / (atoms as f32 - 1.0);
        for k in 0..b {
            let i = goals[k].row.factor as usize;
            let base = (k * n + i) * a * atoms;
            let mut best = (0usize, f32::NEG_INFINITY);
            for act in 0..a {
                let p = &probs[base + act * atoms..base + (act + 1) * atoms];
                let q: f32 = p
                    .iter()
                    .enumerate()
                    .map(|(j, pj)| pj * (v_min + j as f32 * dz))
                    .sum();
                if q > best.1 {
                    best = (act, q);
                }
            }
            out[k] = best.0 as u32;
        }
        Ok(())
    }

    /// Sample π's action ids for the rows of `obs_flat` (b × flat_dim one-hot), masked to `mask`
    /// (spec §2.5); `greedy` takes the arg-max instead.
    pub fn upper_actions<R: Rng + ?Sized>(
        &self,
        obs_flat: &[f32],
        mask: &[bool],
        greedy: bool,
        rng: &mut R,
    ) -> Result<Vec<usize>, ActingError> {
        if !self.has_upper {
            return Err(ActingError::NoWeights {
                what: "the graph-selection policy",
            });
        }
        let d = self.spec.flat_dim();
        let b = obs_flat.len() / d;
        let x = Tensor::from_slice(obs_flat, (b, d), &Device::Cpu)?;
        let logits = self.upper.logits(&x)?.to_vec2::<f32>()?;
        Ok(logits
            .iter()
            .map(|row| sample_masked(row, mask, greedy, rng))
            .collect())
    }

    /// π's probabilities over its action ids for each row of `obs_flat` (b × flat_dim one-hot),
    /// masked to `mask`: what [`Self::upper_actions`] samples from.
    pub fn upper_probabilities(
        &self,
        obs_flat: &[f32],
        mask: &[bool],
    ) -> Result<Vec<Vec<f64>>, ActingError> {
        if !self.has_upper {
            return Err(ActingError::NoWeights {
                what: "the graph-selection policy",
            });
        }
        let d = self.spec.flat_dim();
        let x = Tensor::from_slice(obs_flat, (obs_flat.len() / d, d), &Device::Cpu)?;
        let logits = self.upper.logits(&x)?.to_vec2::<f32>()?;
        Ok(logits.iter().map(|row| masked_softmax(row, mask)).collect())
    }
}

/// The ids valid under `mask`, their largest logit, and their softmax weights exp(logit − max)
/// (unnormalised), in id order.
fn masked_weights(logits: &[f32], mask: &[bool]) -> (Vec<usize>, f32, Vec<f64>) {
    let valid: Vec<usize> = (0..logits.len()).filter(|&j| mask[j]).collect();
    let max = valid
        .iter()
        .map(|&j| logits[j])
        .fold(f32::NEG_INFINITY, f32::max);
    let weights = valid
        .iter()
        .map(|&j| ((logits[j] - max) as f64).exp())
        .collect();
    (valid, max, weights)
}

/// softmax(logits) restricted to `mask`: one probability per id, 0 where masked (all 0 if
/// nothing is valid).
pub fn masked_softmax(logits: &[f32], mask: &[bool]) -> Vec<f64> {
    let (valid, _, weights) = masked_weights(logits, mask);
    let total: f64 = weights.iter().sum();
    let mut p = vec![0.0; logits.len()];
    for (w, &j) in weights.iter().zip(&valid) {
        p[j] = w / total;
    }
    p
}

/// Sample from softmax(logits) restricted to `mask` (id 0 if nothing is valid, as the reference).
pub fn sample_masked<R: Rng + ?Sized>(
    logits: &[f32],
    mask: &[bool],
    greedy: bool,
    rng: &mut R,
) -> usize {
    let (valid, max, weights) = masked_weights(logits, mask);
    if valid.is_empty() {
        return 0;
    }
    if greedy {
        return *valid
            .iter()
            .find(|&&j| logits[j] == max)
            .expect("non-empty");
    }
    let total: f64 = weights.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (w, &j) in weights.iter().zip(&valid) {
        if u < *w {
            return j;
        }
        u -= w;
    }
    *valid.last().expect("non-empty")
}

#[cfg(test)]
mod tests {
    use super::{masked_softmax, sample_masked};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn masked_sampling_never_picks_a_masked_id_and_follows_the_logits() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let logits = [5.0, 0.0, 2.0, 10.0];
        let mask = [true, true, true, false];
        let mut hits = [0usize; 4];
        for _ in 0..4000 {
            hits[sample_masked(&logits, &mask, false, &mut rng)] += 1;
        }
        assert_eq!(hits[3], 0);
        // p(0) = e^5 / (e^5 + 1 + e^2) ≈ 0.947
        let p0 = hits[0] as f64 / 4000.0;
        assert!((p0 - 0.947).abs() < 0.02, "{p0}");
        assert_eq!(sample_masked(&logits, &mask, true, &mut rng), 0);
        assert_eq!(sample_masked(&logits, &[false; 4], false, &mut rng), 0);
    }

    #[test]
    fn masked_softmax_is_zero_off_the_mask_and_sums_to_one_on_it() {
        let p = masked_softmax(&[5.0, 0.0, 2.0, 10.0], &[true, true, true, false]);
        assert_eq!(p[3], 0.0);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // e^5 / (e^5 + 1 + e^2), as the sampling test measures.
        assert!((p[0] - 0.9466).abs() < 1e-3, "{p:?}");
        assert!(p[0] > p[2] && p[2] > p[1]);
        assert_eq!(masked_softmax(&[1.0, 2.0], &[false, false]), vec![0.0, 0.0]);
    }
}
