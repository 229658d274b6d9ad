//! The CSD learner (Park, Lee, Lee, Abbeel, "Controllability-Aware Unsupervised Skill
//! Discovery", ICML 2023; baselines.md §3): the state representation φ: S → R^K, the transition
//! density model q_θ(s' | s) behind the controllability-aware distance d(s, s') = −log q_θ(s' | s),
//! and the Lagrange multiplier λ of φ's constraint.
//!
//! One step on `csd.batch_size` uniform replayed transitions (s, s', z):
//! - Δ = φ(s') − φ(s), reward r = Δᵀ(z − 1/K) (one-hot z centred, the paper's discrete skills);
//! - penalty c = min(ε, d(s, s') − ‖Δ‖²) with d from q_θ before its step (no gradient into q_θ);
//! - φ ascends E[r + λ·c] (λ held fixed): the constrained objective max E[Δᵀz] s.t.
//!   ‖φ(s) − φ(s')‖² ≤ d(s, s') with slack ε, by dual gradient descent;
//! - λ = exp(log λ) ≥ 0 descends log λ · E[c] (c held fixed): λ grows while the constraint is
//!   violated (E[c] < 0) and shrinks while it holds with room, as the CSD code's
//!   `_update_loss_dual_lam` (Adam on log λ, so λ stays positive);
//! - q_θ descends its negative log-likelihood of s' given s on the same transitions.
//!
//! choice: q_θ is a factored categorical model of its own, an MLP on the flat one-hot s whose
//! output has one softmax block per variable of s' (the paper fits a Gaussian with learned
//! diagonal covariance on continuous states). The code base's dynamics model is not used: it
//! models s' given (s, a), while CSD's distance is the density of s' given s under the current
//! skills, so transitions the skills already master get small distances.
//! choice: ‖·‖² is the squared Euclidean norm over the K dimensions (the paper's), ε, the
//! initial λ and the learning rates are the CSD code's locomotion settings (`[csd]`).

use std::path::Path;

use crate::config::SkildConfig;
use crate::nets::adam::Adam;
use crate::nets::torch_linear::Mlp;
use crate::nets::{sorted_vars, SeededInit};
use crate::replay::LowerReplay;
use candle_core::{DType, Device, Module, Tensor, Var, D};
use candle_nn::VarMap;
use rand::Rng;
use skild_envs::EnvSpec;

use super::tensor_file::{self, TensorFile, TensorWriter};
use super::UpdateError;

/// What one CSD step reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CsdStats {
    /// Mean reward Δᵀ(z − 1/K) of the batch (before the step).
    pub reward: f64,
    /// Mean penalty min(ε, d − ‖Δ‖²) (before the step).
    pub penalty: f64,
    /// λ after the step.
    pub lambda: f64,
    /// Mean −log q_θ(s' | s) (before the step).
    pub density_nll: f64,
}

/// Reward and penalty of one transition from its φ values (the step's maths on plain numbers,
/// for checks): r = (φ(s') − φ(s))ᵀ(onehot(z) − 1/K), c = min(ε, d − ‖φ(s') − φ(s)‖²).
pub fn csd_terms(phi_s: &[f32], phi_next: &[f32], z: usize, d: f64, eps: f64) -> (f64, f64) {
    let k = phi_s.len() as f64;
    let (mut r, mut sq) = (0.0, 0.0);
    for (j, (a, b)) in phi_s.iter().zip(phi_next).enumerate() {
        let delta = (*b - *a) as f64;
        let zc = f64::from(u8::from(j == z)) - 1.0 / k;
        r += delta * zc;
        sq += delta * delta;
    }
    (r, (d - sq).min(eps))
}

/// φ, q_θ and λ with their optimisers (see the module doc).
pub struct CsdLearner {
    spec: &'static EnvSpec,
    k: usize,
    batch_size: usize,
    slack: f64,
    phi_map: VarMap,
    phi: Mlp,
    phi_adam: Adam,
    density_map: VarMap,
    density: Mlp,
    density_adam: Adam,
    log_lambda: Var,
    lambda_adam: Adam,
    updates: u64,
}

impl CsdLearner {
    /// Fresh, seeded learner for `spec` with the `csd` settings of `cfg` (K = `option.num_skills`).
    pub fn new(spec: &'static EnvSpec, cfg: &SkildConfig, seed: u64) -> Result<Self, UpdateError> {
        let c = &cfg.csd;
        if c.hidden == 0 || c.batch_size == 0 {
            return Err(UpdateError::Config {
                key: "csd.hidden / csd.batch_size",
                value: format!("{} / {}", c.hidden, c.batch_size),
                why: "must be at least 1",
            });
        }
        if !(c.dual_lambda_init > 0.0 && c.dual_lambda_init.is_finite()) {
            return Err(UpdateError::Config {
                key: "csd.dual_lambda_init",
                value: c.dual_lambda_init.to_string(),
                why: "λ starts positive (it is kept as log λ)",
            });
        }
        let (d, k, h) = (spec.flat_dim(), cfg.skill_classes(), c.hidden);
        let phi_map = VarMap::new();
        let phi = Mlp::new(SeededInit::var_builder(&phi_map, seed), &[d, h, h, k], 2)?;
        let density_map = VarMap::new();
        let density = Mlp::new(
            SeededInit::var_builder(&density_map, seed.wrapping_add(1)),
            &[d, h, h, d],
            2,
        )?;
        let log_lambda = Var::from_tensor(&Tensor::new(
            &[c.dual_lambda_init.ln() as f32],
            &Device::Cpu,
        )?)?;
        Ok(CsdLearner {
            spec,
            k,
            batch_size: c.batch_size,
            slack: c.dual_slack,
            phi_adam: Adam::new(sorted_vars(&phi_map), c.lr)?,
            phi_map,
            phi,
            density_adam: Adam::new(sorted_vars(&density_map), c.lr)?,
            density_map,
            density,
            lambda_adam: Adam::new(vec![("log_lambda".into(), log_lambda.clone())], c.dual_lr)?,
            log_lambda,
            updates: 0,
        })
    }

    /// Flat one-hot rows `(rows, D)` of compact observations.
    fn flat(&self, rows: &[&[u8]]) -> Result<Tensor, UpdateError> {
        let (v, d) = (self.spec.num_vars(), self.spec.flat_dim());
        let cards = self.spec.var_cardinalities();
        let mut x = vec![0f32; rows.len() * d];
        for (r, obs) in rows.iter().enumerate() {
            if obs.len() != v {
                return Err(UpdateError::Length {
                    what: "observation row",
                    got: obs.len(),
                    expected: v,
                });
            }
            if let Some((j, &bad)) = obs.iter().enumerate().find(|(j, &x)| x >= cards[*j]) {
                return Err(UpdateError::BadValue {
                    what: "observation value",
                    index: j,
                    value: bad as u64,
                    why: "beyond the variable's cardinality",
                });
            }
            self.spec.one_hot_into(obs, &mut x[r * d..(r + 1) * d]);
        }
        Ok(Tensor::from_vec(x, (rows.len(), d), &Device::Cpu)?)
    }

    /// Centred one-hot skills z − 1/K, `(rows, K)`.
    fn centred(&self, z: &[usize]) -> Result<Tensor, UpdateError> {
        let k = self.k;
        let mut v = vec![-1.0 / k as f32; z.len() * k];
        for (r, &zi) in z.iter().enumerate() {
            if zi >= k {
                return Err(UpdateError::BadValue {
                    what: "skill z",
                    index: r,
                    value: zi as u64,
                    why: "z must be below K = option.num_skills",
                });
            }
            v[r * k + zi] += 1.0;
        }
        Ok(Tensor::from_vec(v, (z.len(), k), &Device::Cpu)?)
    }

    /// −log q_θ(s' | s) per row, `(rows,)`: one log-softmax per variable block of the logits,
    /// read at s' through its one-hot (same layout).
    fn density_nll(&self, xs: &Tensor, xn: &Tensor) -> Result<Tensor, UpdateError> {
        let logits = self.density.forward(xs)?;
        let mut blocks = Vec::with_capacity(self.spec.num_vars());
        let mut offset = 0;
        for card in self.spec.var_cardinalities() {
            let card = card as usize;
            let block = logits.narrow(1, offset, card)?;
            blocks.push(candle_nn::ops::log_softmax(&block, D::Minus1)?);
            offset += card;
        }
        let log_q = Tensor::cat(&blocks, 1)?;
        Ok((log_q * xn)?.sum(1)?.neg()?)
    }

    /// The reward (φ(s') − φ(s))ᵀ(z − 1/K) of many transitions, one φ forward.
    pub fn rewards(
        &self,
        obs: &[&[u8]],
        next_obs: &[&[u8]],
        z: &[usize],
    ) -> Result<Vec<f32>, UpdateError> {
        if obs.len() != next_obs.len() || obs.len() != z.len() {
            return Err(UpdateError::Length {
                what: "next_obs and z (one per obs)",
                got: next_obs.len().min(z.len()),
                expected: obs.len(),
            });
        }
        if obs.is_empty() {
            return Ok(Vec::new());
        }
        let delta =
            (self.phi.forward(&self.flat(next_obs)?)? - self.phi.forward(&self.flat(obs)?)?)?;
        Ok((delta * self.centred(z)?)?.sum(1)?.to_vec1()?)
    }

    /// λ = exp(log λ).
    pub fn lambda(&self) -> Result<f64, UpdateError> {
        Ok(self.log_lambda.as_tensor().to_vec1::<f32>()?[0].exp() as f64)
    }

    /// One step of φ, λ and q_θ on a uniform replay batch (module doc).
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        replay: &LowerReplay,
        rng: &mut R,
    ) -> Result<CsdStats, UpdateError> {
        let batch = replay.sample_uniform(self.batch_size, false, rng)?;
        let obs: Vec<&[u8]> = batch.sampled.slots.iter().map(|&s| replay.obs(s)).collect();
        let next: Vec<&[u8]> = batch
            .sampled
            .slots
            .iter()
            .map(|&s| replay.next_obs(s))
            .collect();
        let z: Vec<usize> = batch.desired.iter().map(|g| g.z).collect();
        self.step(&obs, &next, &z)
    }

    /// One step on given transitions (what [`Self::update`] runs on its batch).
    pub fn step(
        &mut self,
        obs: &[&[u8]],
        next_obs: &[&[u8]],
        z: &[usize],
    ) -> Result<CsdStats, UpdateError> {
        let (xs, xn, zc) = (self.flat(obs)?, self.flat(next_obs)?, self.centred(z)?);
        let nll = self.density_nll(&xs, &xn)?;
        let d = nll.detach();
        let delta = (self.phi.forward(&xn)? - self.phi.forward(&xs)?)?;
        let reward = (&delta * &zc)?.sum(1)?;
        let sq = delta.sqr()?.sum(1)?;
        let penalty = (d - sq)?.minimum(self.slack)?;
        let lambda = self.log_lambda.as_tensor().exp()?.detach();
        let objective = (&reward + penalty.broadcast_mul(&lambda)?)?;
        let phi_loss = objective.mean_all()?.neg()?;
        let penalty_mean = penalty.detach().mean_all()?;
        let lambda_loss = self
            .log_lambda
            .as_tensor()
            .broadcast_mul(&penalty_mean)?
            .sum_all()?;
        let density_loss = nll.mean_all()?;
        let grads = ((phi_loss + lambda_loss)? + &density_loss)?.backward()?;
        self.phi_adam.step(&grads, 1.0)?;
        self.lambda_adam.step(&grads, 1.0)?;
        self.density_adam.step(&grads, 1.0)?;
        self.updates += 1;
        Ok(CsdStats {
            reward: reward.mean_all()?.to_scalar::<f32>()? as f64,
            penalty: penalty_mean.to_scalar::<f32>()? as f64,
            lambda: self.lambda()?,
            density_nll: density_loss.to_scalar::<f32>()? as f64,
        })
    }

    /// Steps taken.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Save φ, q_θ, log λ, their Adam states and the step counter to one file.
    pub fn save(&self, path: &Path) -> Result<(), UpdateError> {
        let mut t = TensorWriter::default();
        t.vars("phi.", &sorted_vars(&self.phi_map))
            .vars("density.", &sorted_vars(&self.density_map))
            .tensor("log_lambda", self.log_lambda.as_tensor().clone());
        for (tag, adam) in [
            ("phi", &self.phi_adam),
            ("density", &self.density_adam),
            ("lambda", &self.lambda_adam),
        ] {
            t.adam(&format!("adam_{tag}."), adam)?;
        }
        t.counter("meta.updates", self.updates)?.write(path)
    }

    /// Restore a file written by [`CsdLearner::save`]; on error nothing changes.
    pub fn load(&mut self, path: &Path) -> Result<(), UpdateError> {
        let f = TensorFile::read(path)?;
        let phi_vars = sorted_vars(&self.phi_map);
        let density_vars = sorted_vars(&self.density_map);
        let phi = f.vars("phi.", &phi_vars)?;
        let density = f.vars("density.", &density_vars)?;
        let log_lambda = f.get("log_lambda", &[1], DType::F32)?;
        let updates = f.counters("meta.updates", 1)?[0];
        for (tag, adam) in [
            ("phi", &mut self.phi_adam),
            ("density", &mut self.density_adam),
            ("lambda", &mut self.lambda_adam),
        ] {
            f.load_adam(&format!("adam_{tag}."), adam)?;
        }
        tensor_file::set_vars(&phi_vars, &phi)?;
        tensor_file::set_vars(&density_vars, &density)?;
        self.log_lambda.set(&log_lambda)?;
        self.updates = updates;
        Ok(())
    }
}

/// CSD's reward (φ(s') − φ(s))ᵀ(z − 1/K) of every step, in one φ forward.
impl super::StepRewardModel for CsdLearner {
    fn step_rewards(&self, steps: &[&crate::replay::PolicyStep]) -> Result<Vec<f32>, UpdateError> {
        let obs: Vec<&[u8]> = steps.iter().map(|s| s.obs.as_slice()).collect();
        let next_obs: Vec<&[u8]> = steps.iter().map(|s| s.next_obs.as_slice()).collect();
        let z: Vec<usize> = steps.iter().map(|s| s.desired.z).collect();
        self.rewards(&obs, &next_obs, &z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Method;

    #[test]
    fn reward_and_penalty_match_hand_computed_values() {
        // K = 2: z = 0 → centred (½, −½); Δ = (0.3, −0.1): r = 0.15 + 0.05 = 0.2, ‖Δ‖² = 0.1.
        let (r, c) = csd_terms(&[0.1, 0.2], &[0.4, 0.1], 0, 0.5, 1e-3);
        assert!((r - 0.2).abs() < 1e-6, "{r}");
        // d − ‖Δ‖² = 0.4 is clipped at the slack ε.
        assert!((c - 1e-3).abs() < 1e-9, "{c}");
        // A violated constraint passes its (negative) margin through: 0.05 − 0.1.
        let (_, c) = csd_terms(&[0.1, 0.2], &[0.4, 0.1], 1, 0.05, 1e-3);
        assert!((c + 0.05).abs() < 1e-6, "{c}");
    }

    fn tiny() -> (SkildConfig, &'static EnvSpec) {
        let mut cfg = SkildConfig::default();
        cfg.train.method = Method::Csd;
        cfg.option.num_skills = 4;
        cfg.csd.hidden = 8;
        (cfg, skild_envs::spec_of("installing_printer").unwrap())
    }

    #[test]
    fn the_step_follows_the_constrained_objective_and_the_lambda_step() {
        let (cfg, spec) = tiny();
        let mut csd = CsdLearner::new(spec, &cfg, 3).unwrap();
        let v = spec.num_vars();
        let s = vec![0u8; v];
        let mut s2 = vec![0u8; v];
        s2[0] = 1;
        let (obs, next, z): (Vec<&[u8]>, Vec<&[u8]>, Vec<usize>) =
            (vec![&s, &s2], vec![&s2, &s], vec![1, 2]);
        // The learner's reward and penalty are csd_terms of its own φ and q_θ.
        let phi = |x: &[u8]| -> Vec<f32> {
            let t = csd.flat(&[x]).unwrap();
            csd.phi
                .forward(&t)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let d: Vec<f32> = csd
            .density_nll(&csd.flat(&obs).unwrap(), &csd.flat(&next).unwrap())
            .unwrap()
            .to_vec1()
            .unwrap();
        let mut want_r = 0.0;
        let mut want_c = 0.0;
        for k in 0..2 {
            let (r, c) = csd_terms(&phi(obs[k]), &phi(next[k]), z[k], d[k] as f64, 1e-6);
            want_r += r / 2.0;
            want_c += c / 2.0;
        }
        let got = csd.rewards(&obs, &next, &z).unwrap();
        assert!(((got[0] + got[1]) as f64 / 2.0 - want_r).abs() < 1e-5);
        let lambda0 = csd.lambda().unwrap();
        assert!((lambda0 - 3000.0).abs() < 0.01, "{lambda0}");
        let stats = csd.step(&obs, &next, &z).unwrap();
        assert!(
            (stats.reward - want_r).abs() < 1e-5,
            "{stats:?} vs {want_r}"
        );
        assert!(
            (stats.penalty - want_c).abs() < 1e-5,
            "{stats:?} vs {want_c}"
        );
        // Adam's first step moves log λ by lr against the sign of E[c]: with a fresh φ the
        // constraint holds with room (c = ε > 0), so λ shrinks by the factor e^(−lr).
        assert!(stats.penalty > 0.0, "{stats:?}");
        let want = lambda0 * (-cfg.csd.dual_lr).exp();
        assert!(
            (stats.lambda - want).abs() < 0.05,
            "{} vs {want}",
            stats.lambda
        );
        // q_θ learns: its NLL of the same transitions falls.
        let before = stats.density_nll;
        for _ in 0..50 {
            csd.step(&obs, &next, &z).unwrap();
        }
        let after = csd.step(&obs, &next, &z).unwrap().density_nll;
        assert!(after < before, "{after} !< {before}");
    }

    #[test]
    fn a_checkpoint_restores_every_part() {
        let (cfg, spec) = tiny();
        let mut a = CsdLearner::new(spec, &cfg, 3).unwrap();
        let s = vec![0u8; spec.num_vars()];
        a.step(&[&s], &[&s], &[0]).unwrap();
        let dir = std::env::temp_dir().join(format!("skild-csd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("csd.safetensors");
        a.save(&path).unwrap();
        let mut b = CsdLearner::new(spec, &cfg, 9).unwrap();
        b.load(&path).unwrap();
        let sa = a.step(&[&s], &[&s], &[1]).unwrap();
        let sb = b.step(&[&s], &[&s], &[1]).unwrap();
        assert_eq!(sa, sb);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
