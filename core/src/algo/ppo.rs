//! Masked PPO of the graph-selection (and task) policy (spec §2.5, §4A.4): the process step
//! (GAE on return-normalised values, logp_old) and the loss of one learn minibatch, as SkiLD's
//! `PPOPolicyMaskEnabled` on tianshou 0.5.1.
//!
//! Process: V is rescaled by σ_ret = √(var_ret + 1e-8) before GAE; returns R/σ_ret are the value
//! targets; the running return statistics are then updated with the unscaled R.
//! Loss of a minibatch (adv normalised with the unbiased std + 1e-8):
//! ratio = exp(logπ(a|s) − logπ_old(a|s)), L_clip = −mean min(ratio·Â, clip(ratio, 1±ε)·Â) over the
//! finite terms, L_vf = mean max((R − V)², (R − V_clip)²), V_clip = V_old + clip(V − V_old, ±ε),
//! L = L_clip + c_vf·L_vf − c_ent·mean H(π). Invalid ids (mask 0) get probability 0 (logit −∞).

use super::gae::{gae, Gae};
use candle_core::{DType, Result as CandleResult, Tensor, D};
use serde::{Deserialize, Serialize};

/// PPO settings; defaults are the reference config (`policy.upper.ppo`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Discount per skill decision γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Ratio clip ε (also the value clip).
    pub eps_clip: f64,
    /// Clip the value loss around the old values.
    pub value_clip: bool,
    /// Value-loss coefficient.
    pub vf_coef: f64,
    /// Entropy bonus coefficient (0.1 code default; paper task phase 0.02).
    pub ent_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Normalise returns by the running return std.
    pub rew_norm: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            gamma: 0.99,
            gae_lambda: 0.95,
            eps_clip: 0.1,
            value_clip: true,
            vf_coef: 1.0,
            ent_coef: 0.1,
            max_grad_norm: 0.5,
            norm_adv: true,
            rew_norm: true,
        }
    }
}

/// ε inside √(var + ε) and after the std in advantage normalisation (tianshou `_eps`).
pub const NORM_EPS: f64 = 1e-8;

/// Running mean / variance of returns (tianshou `RunningMeanStd`, parallel-merge update).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Running mean.
    pub mean: f64,
    /// Running (population) variance.
    pub var: f64,
    /// Number of values merged so far.
    pub count: f64,
}

impl Default for RunningMeanStd {
    fn default() -> Self {
        RunningMeanStd {
            mean: 0.0,
            var: 1.0,
            count: 0.0,
        }
    }
}

impl RunningMeanStd {
    /// √(var + 1e-8).
    pub fn std(&self) -> f64 {
        (self.var + NORM_EPS).sqrt()
    }

    /// Merge a batch of values (population mean / variance of the batch).
    pub fn update(&mut self, xs: &[f64]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let batch_mean = xs.iter().sum::<f64>() / n;
        let batch_var = xs.iter().map(|x| (x - batch_mean).powi(2)).sum::<f64>() / n;
        let delta = batch_mean - self.mean;
        let total = self.count + n;
        let m2 = self.var * self.count + batch_var * n + delta * delta * self.count * n / total;
        self.mean += delta * n / total;
        self.var = m2 / total;
        self.count = total;
    }
}

/// Result of the PPO process step for one rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct PpoTargets {
    /// Advantages before minibatch normalisation, (rows,).
    pub advantage: Vec<f64>,
    /// Value targets (normalised by σ_ret when `rew_norm`), (rows,).
    pub returns: Vec<f64>,
}

/// Process step: GAE with V rescaled by the running return std, then return normalisation and
/// the running-statistics update. `v_s`, `v_s_next` are the raw critic outputs.
pub fn process_returns(
    rew: &[f64],
    v_s: &[f64],
    v_s_next: &[f64],
    terminated: &[bool],
    end: &[bool],
    ret_rms: &mut RunningMeanStd,
    cfg: &PpoConfig,
) -> PpoTargets {
    let scale = if cfg.rew_norm { ret_rms.std() } else { 1.0 };
    let v: Vec<f64> = v_s.iter().map(|x| x * scale).collect();
    let v_next: Vec<f64> = v_s_next.iter().map(|x| x * scale).collect();
    let Gae { advantage, returns } =
        gae(rew, &v, &v_next, terminated, end, cfg.gamma, cfg.gae_lambda);
    let returns = if cfg.rew_norm {
        let normalised = returns.iter().map(|r| r / scale).collect();
        ret_rms.update(&returns);
        normalised
    } else {
        returns
    };
    PpoTargets { advantage, returns }
}

/// Masked log-softmax: `logits` (batch, actions) f32, `mask` (batch, actions) u8 (1 = valid).
/// Returns log π for every id (finite everywhere; only valid ids are meaningful) and π with
/// exactly 0 on invalid ids. Differentiable without NaNs (no −∞ enters the graph).
pub fn masked_log_softmax(logits: &Tensor, mask: &Tensor) -> CandleResult<(Tensor, Tensor)> {
    let mask_f = mask.to_dtype(logits.dtype())?;
    let floor =
        Tensor::full(-1e30f32, logits.shape(), logits.device())?.to_dtype(logits.dtype())?;
    let shift = mask
        .where_cond(logits, &floor)?
        .max_keepdim(D::Minus1)?
        .detach();
    let exp = logits.broadcast_sub(&shift)?.exp()?.mul(&mask_f)?;
    let lse = exp.sum_keepdim(D::Minus1)?.log()?.broadcast_add(&shift)?;
    let log_p = logits.broadcast_sub(&lse)?;
    let p = log_p.exp()?.mul(&mask_f)?;
    Ok((log_p, p))
}

/// log π(a|s) of the taken ids, (batch,); −∞ where the id is invalid under `mask`.
/// Use for logp_old (no gradient needed).
pub fn masked_log_prob(logits: &Tensor, mask: &Tensor, act: &Tensor) -> CandleResult<Vec<f32>> {
    let (log_p, _) = masked_log_softmax(logits, mask)?;
    let act2 = act.unsqueeze(1)?;
    let lp = log_p
        .gather(&act2, 1)?
        .squeeze(1)?
        .to_dtype(DType::F32)?
        .to_vec1::<f32>()?;
    let valid = mask
        .to_dtype(DType::U8)?
        .gather(&act2, 1)?
        .squeeze(1)?
        .to_vec1::<u8>()?;
    Ok(lp
        .into_iter()
        .zip(valid)
        .map(|(l, v)| if v == 1 { l } else { f32::NEG_INFINITY })
        .collect())
}

/// One learn minibatch: the stored (detached) data, all (batch,) unless noted.
#[derive(Debug, Clone)]
pub struct PpoMinibatch {
    /// Taken ids, u32.
    pub act: Tensor,
    /// Action mask (batch, actions), u8.
    pub mask: Tensor,
    /// logπ_old(a|s) from the process step (may be −∞).
    pub logp_old: Vec<f32>,
    /// Un-normalised advantages.
    pub advantage: Vec<f64>,
    /// Value targets.
    pub returns: Tensor,
    /// Critic values at process time V_old(s).
    pub v_old: Tensor,
}

/// Loss terms of one minibatch (scalars except the per-sample tensors).
#[derive(Debug, Clone)]
pub struct PpoLoss {
    /// L = L_clip + c_vf·L_vf − c_ent·H.
    pub total: Tensor,
    /// Clipped surrogate loss.
    pub clip: Tensor,
    /// (Clipped) value loss.
    pub vf: Tensor,
    /// Mean entropy.
    pub entropy: Tensor,
    /// Per-sample entropy, (batch,).
    pub entropy_per_sample: Tensor,
    /// Per-sample logπ(a|s), (batch,) (−∞ where the id is now invalid).
    pub logp: Vec<f32>,
    /// Number of surrogate terms kept (finite).
    pub kept: usize,
}

/// PPO loss of one minibatch from the current `logits` (batch, actions) and `values` (batch,).
pub fn ppo_loss(
    logits: &Tensor,
    values: &Tensor,
    mb: &PpoMinibatch,
    cfg: &PpoConfig,
) -> CandleResult<PpoLoss> {
    let dev = logits.device();
    let n = mb.advantage.len();
    let adv: Vec<f32> = if cfg.norm_adv && n > 1 {
        let mean = mb.advantage.iter().sum::<f64>() / n as f64;
        let std =
            (mb.advantage.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        mb.advantage
            .iter()
            .map(|a| ((a - mean) / (std + NORM_EPS)) as f32)
            .collect()
    } else {
        mb.advantage.iter().map(|a| *a as f32).collect()
    };

    let (log_p, p) = masked_log_softmax(logits, &mb.mask)?;
    let act2 = mb.act.unsqueeze(1)?;
    let logp_act = log_p.gather(&act2, 1)?.squeeze(1)?;
    let valid: Vec<u8> = mb
        .mask
        .to_dtype(DType::U8)?
        .gather(&act2, 1)?
        .squeeze(1)?
        .to_vec1()?;
    let logp_vals = logp_act.to_vec1::<f32>()?;
    let logp: Vec<f32> = logp_vals
        .iter()
        .zip(&valid)
        .map(|(l, v)| if *v == 1 { *l } else { f32::NEG_INFINITY })
        .collect();

    // Keep the rows whose surrogate is finite (the reference drops the others, e.g. ids that were
    // invalid when logp_old was taken); select before building the ratio so no inf enters backprop.
    let keep: Vec<u32> = (0..n)
        .filter(|&b| {
            let ratio = if valid[b] == 1 {
                (logp[b] - mb.logp_old[b]).exp()
            } else {
                0.0
            };
            (ratio * adv[b]).is_finite()
        })
        .map(|b| b as u32)
        .collect();
    let kept = keep.len();
    let clip = if kept == 0 {
        Tensor::zeros((), logits.dtype(), dev)?
    } else {
        let keep_t = Tensor::from_vec(keep.clone(), kept, dev)?;
        let old: Vec<f32> = keep.iter().map(|&b| mb.logp_old[b as usize]).collect();
        let old = Tensor::from_vec(old, kept, dev)?;
        let valid_f: Vec<f32> = keep.iter().map(|&b| f32::from(valid[b as usize])).collect();
        let valid_f = Tensor::from_vec(valid_f, kept, dev)?;
        let adv_k: Vec<f32> = keep.iter().map(|&b| adv[b as usize]).collect();
        let adv_k = Tensor::from_vec(adv_k, kept, dev)?;
        let ratio = (logp_act.index_select(&keep_t, 0)? - old)?
            .exp()?
            .mul(&valid_f)?;
        let surr1 = ratio.mul(&adv_k)?;
        let surr2 = ratio
            .clamp(1.0 - cfg.eps_clip as f32, 1.0 + cfg.eps_clip as f32)?
            .mul(&adv_k)?;
        surr1.minimum(&surr2)?.mean_all()?.neg()?
    };

    let vf = if cfg.value_clip {
        let c = cfg.eps_clip as f32;
        let v_clip = (&mb.v_old + (values - &mb.v_old)?.clamp(-c, c)?)?;
        let vf1 = (&mb.returns - values)?.sqr()?;
        let vf2 = (&mb.returns - v_clip)?.sqr()?;
        vf1.maximum(&vf2)?.mean_all()?
    } else {
        (&mb.returns - values)?.sqr()?.mean_all()?
    };

    let entropy_per_sample = p.mul(&log_p)?.sum(1)?.neg()?;
    let entropy = entropy_per_sample.mean_all()?;
    let total = ((&clip + (&vf * cfg.vf_coef)?)? - (&entropy * cfg.ent_coef)?)?;
    Ok(PpoLoss {
        total,
        clip,
        vf,
        entropy,
        entropy_per_sample,
        logp,
        kept,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn masked_ids_get_zero_probability_and_minus_infinity_logp() {
        let dev = Device::Cpu;
        let logits = Tensor::new(&[[1.0f32, 2.0, 3.0]], &dev).unwrap();
        let mask = Tensor::new(&[[1u8, 1, 0]], &dev).unwrap();
        let (_, p) = masked_log_softmax(&logits, &mask).unwrap();
        let p = p.to_vec2::<f32>().unwrap();
        assert_eq!(p[0][2], 0.0);
        assert!((p[0][0] + p[0][1] - 1.0).abs() < 1e-6);
        let act = Tensor::new(&[2u32], &dev).unwrap();
        assert_eq!(
            masked_log_prob(&logits, &mask, &act).unwrap(),
            vec![f32::NEG_INFINITY]
        );
    }

    #[test]
    fn running_mean_std_merges_batches() {
        let mut r = RunningMeanStd {
            mean: 0.0,
            var: 0.0,
            count: 0.0,
        };
        r.update(&[1.0, 3.0]);
        r.update(&[5.0, 7.0]);
        assert!((r.mean - 4.0).abs() < 1e-12 && (r.var - 5.0).abs() < 1e-12 && r.count == 4.0);
    }
}
