//! Masked PPO of the graph-selection policy π_G and the task policy π_task (spec §2.5, §4A.4),
//! with tianshou 0.5.1's PPO semantics:
//! - old values V(s), V(s') and log π_old(a|s) from the current net before any step;
//! - GAE (γ, λ) on values rescaled by the running return std, returns normalised by it, the
//!   running statistics updated with the unnormalised returns ([`process_returns`]);
//! - `repeat_per_collect` epochs of shuffled minibatches (`minibatch_size`, a short last chunk
//!   merged into the one before); with `recompute_advantage` (reference: on) epochs after the
//!   first recompute values and GAE;
//! - per minibatch: clipped surrogate + clipped value loss + entropy bonus ([`ppo_loss`]),
//!   global gradient-norm clip (`max_grad_norm`), Adam(`upper.lr`) over actor and critic.
//!
//! Ids outside the history are masked: logit −∞, probability exactly 0.

use std::path::Path;

use crate::algo::gae::episode_ends;
use crate::algo::grad_clip::{grad_norm, CLIP_EPS};
use crate::algo::ppo::{
    masked_log_prob, masked_log_softmax, ppo_loss, process_returns, PpoConfig, PpoMinibatch,
    PpoTargets, RunningMeanStd,
};
use crate::config::SkildConfig;
use crate::nets::actor_critic::{ActorCritic, ActorCriticConfig};
use crate::nets::adam::Adam;
use crate::nets::{sorted_vars, SeededInit};
use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::seq::SliceRandom;
use rand::Rng;

use super::tensor_file::{self, TensorFile, TensorWriter};
use super::UpdateError;

/// Skill-level records in chronological order, streams concatenated (spec §4.2).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UpperBatch {
    /// n × obs_size flat one-hot observations at skill start.
    pub obs: Vec<f32>,
    /// n × obs_size at skill end.
    pub obs_next: Vec<f32>,
    /// Ids in 0..upper.action_space_n.
    pub actions: Vec<u32>,
    /// R of each record (novelty sum, or task reward sum), computed by the caller.
    pub rewards: Vec<f64>,
    /// Env terminated at skill end.
    pub terminated: Vec<bool>,
    /// Env truncated at skill end.
    pub truncated: Vec<bool>,
    /// Last record of its stream chunk (episode not finished: GAE must not run past it).
    pub stream_end: Vec<bool>,
}

impl UpperBatch {
    /// Number of records.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No records?
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// What one PPO update reports (means over its minibatches).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PpoStats {
    /// Records trained on.
    pub records: usize,
    /// Minibatch steps taken (non-finite ones skipped and not counted).
    pub minibatches: usize,
    /// Total loss.
    pub loss: f64,
    /// Clipped surrogate loss.
    pub clip_loss: f64,
    /// Value loss.
    pub vf_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Minibatch steps skipped (non-finite loss or gradient).
    pub skipped: usize,
}

/// The PPO actor-critic with its optimiser and return statistics.
pub struct UpperLearner {
    obs_dim: usize,
    num_actions: usize,
    ppo: PpoConfig,
    minibatch_size: usize,
    repeat: usize,
    recompute_advantage: bool,
    varmap: VarMap,
    net: ActorCritic,
    net_cfg: ActorCriticConfig,
    adam: Adam,
    ret_rms: RunningMeanStd,
    updates: u64,
}

impl UpperLearner {
    /// Fresh, seeded π_G (or π_task with `task_phase`: entropy coef `upper.task_ent_coef`) over
    /// flat observations of `obs_dim` and `num_actions` ids (`SkildConfig::upper_action_count`).
    pub fn new(
        obs_dim: usize,
        num_actions: usize,
        cfg: &SkildConfig,
        task_phase: bool,
        seed: u64,
    ) -> Result<Self, UpdateError> {
        let u = &cfg.upper;
        let hidden = match u.hidden.as_slice() {
            [a, b] if a == b && *a > 0 => *a,
            _ => {
                return Err(UpdateError::Config {
                    key: "upper.hidden",
                    value: format!("{:?}", u.hidden),
                    why: "the actor-critic has two equal hidden layers, e.g. [512, 512]",
                })
            }
        };
        if u.minibatch_size == 0 || u.repeat_per_collect == 0 || obs_dim == 0 {
            return Err(UpdateError::Config {
                key: "upper.minibatch_size / upper.repeat_per_collect / obs_dim",
                value: format!(
                    "{} / {} / {obs_dim}",
                    u.minibatch_size, u.repeat_per_collect
                ),
                why: "must be at least 1",
            });
        }
        let net_cfg = ActorCriticConfig {
            obs_dim,
            num_actions,
            hidden,
            // The reference passes the action count as the critic's last hidden width (§7.1).
            critic_bottleneck: num_actions,
        };
        let varmap = VarMap::new();
        let net = ActorCritic::new(SeededInit::var_builder(&varmap, seed), &net_cfg)?;
        let adam = Adam::new(sorted_vars(&varmap), u.lr)?;
        Ok(UpperLearner {
            obs_dim,
            num_actions,
            ppo: PpoConfig {
                gamma: u.gamma,
                gae_lambda: u.gae_lambda,
                eps_clip: u.eps_clip,
                value_clip: true,
                vf_coef: u.vf_coef,
                ent_coef: if task_phase {
                    u.task_ent_coef
                } else {
                    u.ent_coef
                },
                max_grad_norm: u.max_grad_norm,
                norm_adv: true,
                rew_norm: u.reward_normalization,
            },
            minibatch_size: u.minibatch_size,
            repeat: u.repeat_per_collect,
            recompute_advantage: true,
            varmap,
            net,
            net_cfg,
            adam,
            ret_rms: RunningMeanStd::default(),
            updates: 0,
        })
    }

    fn check(&self, batch: &UpperBatch, mask: &[bool]) -> Result<(), UpdateError> {
        let n = batch.len();
        let len = |what, got, expected| {
            if got == expected {
                Ok(())
            } else {
                Err(UpdateError::Length {
                    what,
                    got,
                    expected,
                })
            }
        };
        len("mask", mask.len(), self.num_actions)?;
        len("obs", batch.obs.len(), n * self.obs_dim)?;
        len("obs_next", batch.obs_next.len(), n * self.obs_dim)?;
        len("rewards", batch.rewards.len(), n)?;
        len("terminated", batch.terminated.len(), n)?;
        len("truncated", batch.truncated.len(), n)?;
        len("stream_end", batch.stream_end.len(), n)?;
        if let Some((index, &a)) = batch
            .actions
            .iter()
            .enumerate()
            .find(|(_, &a)| a as usize >= self.num_actions)
        {
            return Err(UpdateError::BadValue {
                what: "actions",
                index,
                value: a as u64,
                why: "id beyond the action space",
            });
        }
        if let Some(index) = batch.rewards.iter().position(|r| !r.is_finite()) {
            return Err(UpdateError::BadValue {
                what: "rewards",
                index,
                value: 0,
                why: "reward is not finite",
            });
        }
        Ok(())
    }

    /// `(rows, actions)` u8 mask tensor; with no valid id, id 0 stays valid (reference).
    fn mask_tensor(&self, mask: &[bool], rows: usize) -> Result<Tensor, UpdateError> {
        let mut row: Vec<u8> = mask.iter().map(|&m| u8::from(m)).collect();
        if !mask.iter().any(|m| *m) {
            row[0] = 1;
        }
        let data: Vec<u8> = row
            .iter()
            .copied()
            .cycle()
            .take(rows * self.num_actions)
            .collect();
        Ok(Tensor::from_vec(
            data,
            (rows, self.num_actions),
            &Device::Cpu,
        )?)
    }

    /// Critic values of `(rows, obs)` flat observations, as f64.
    fn values(&self, obs: &Tensor) -> Result<Vec<f64>, UpdateError> {
        let v: Vec<f32> = self.net.value(obs)?.detach().to_vec1()?;
        Ok(v.into_iter().map(f64::from).collect())
    }

    /// GAE targets with the current critic; returns (targets, raw V(s)).
    fn targets(
        &mut self,
        batch: &UpperBatch,
        obs: &Tensor,
        obs_next: &Tensor,
        end: &[bool],
    ) -> Result<(PpoTargets, Vec<f64>), UpdateError> {
        let v_s = self.values(obs)?;
        let v_next = self.values(obs_next)?;
        let t = process_returns(
            &batch.rewards,
            &v_s,
            &v_next,
            &batch.terminated,
            end,
            &mut self.ret_rms,
            &self.ppo,
        );
        Ok((t, v_s))
    }

    /// One PPO update on `batch` with the current action `mask` (one flag per id).
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        batch: &UpperBatch,
        mask: &[bool],
        rng: &mut R,
    ) -> Result<PpoStats, UpdateError> {
        self.check(batch, mask)?;
        let n = batch.len();
        if n == 0 {
            return Ok(PpoStats::default());
        }
        let dev = Device::Cpu;
        let obs = Tensor::from_slice(&batch.obs, (n, self.obs_dim), &dev)?;
        let obs_next = Tensor::from_slice(&batch.obs_next, (n, self.obs_dim), &dev)?;
        let act = Tensor::from_slice(&batch.actions, n, &dev)?;
        let logp_old = masked_log_prob(
            &self.net.logits(&obs)?.detach(),
            &self.mask_tensor(mask, n)?,
            &act,
        )?;
        let unfinished: Vec<usize> = (0..n).filter(|&k| batch.stream_end[k]).collect();
        let end = episode_ends(&batch.terminated, &batch.truncated, &unfinished);
        let (mut targets, mut v_old) = self.targets(batch, &obs, &obs_next, &end)?;

        let vars: Vec<Var> = self.adam.vars().iter().map(|(_, v)| v.clone()).collect();
        let mut stats = PpoStats {
            records: n,
            ..PpoStats::default()
        };
        let mut order: Vec<usize> = (0..n).collect();
        for epoch in 0..self.repeat {
            if epoch > 0 && self.recompute_advantage {
                (targets, v_old) = self.targets(batch, &obs, &obs_next, &end)?;
            }
            order.shuffle(rng);
            for rows in minibatches(&order, self.minibatch_size) {
                let m = rows.len();
                let idx =
                    Tensor::from_vec(rows.iter().map(|&r| r as u32).collect::<Vec<_>>(), m, &dev)?;
                let mb_obs = obs.index_select(&idx, 0)?;
                let gather_f32 =
                    |xs: &[f64]| -> Vec<f32> { rows.iter().map(|&r| xs[r] as f32).collect() };
                let mb = PpoMinibatch {
                    act: act.index_select(&idx, 0)?,
                    mask: self.mask_tensor(mask, m)?,
                    logp_old: rows.iter().map(|&r| logp_old[r]).collect(),
                    advantage: rows.iter().map(|&r| targets.advantage[r]).collect(),
                    returns: Tensor::from_vec(gather_f32(&targets.returns), m, &dev)?,
                    v_old: Tensor::from_vec(gather_f32(&v_old), m, &dev)?,
                };
                let (logits, values) = self.net.forward(&mb_obs)?;
                let loss = ppo_loss(&logits, &values, &mb, &self.ppo)?;
                let total = loss.total.to_scalar::<f32>()? as f64;
                let grads = loss.total.backward()?;
                let norm = grad_norm(&grads, &vars)?;
                if !(total.is_finite() && norm.is_finite()) {
                    stats.skipped += 1;
                    continue;
                }
                let scale = (self.ppo.max_grad_norm / (norm + CLIP_EPS)).min(1.0);
                self.adam.step(&grads, scale)?;
                stats.minibatches += 1;
                stats.loss += total;
                stats.clip_loss += loss.clip.to_scalar::<f32>()? as f64;
                stats.vf_loss += loss.vf.to_scalar::<f32>()? as f64;
                stats.entropy += loss.entropy.to_scalar::<f32>()? as f64;
                stats.grad_norm += norm;
            }
        }
        let k = stats.minibatches.max(1) as f64;
        stats.loss /= k;
        stats.clip_loss /= k;
        stats.vf_loss /= k;
        stats.entropy /= k;
        stats.grad_norm /= k;
        self.updates += 1;
        Ok(stats)
    }

    /// π(·|s) of one flat observation under `mask` (invalid ids get exactly 0).
    pub fn probs(&self, obs: &[f32], mask: &[bool]) -> Result<Vec<f32>, UpdateError> {
        if obs.len() != self.obs_dim {
            return Err(UpdateError::Length {
                what: "obs",
                got: obs.len(),
                expected: self.obs_dim,
            });
        }
        if mask.len() != self.num_actions {
            return Err(UpdateError::Length {
                what: "mask",
                got: mask.len(),
                expected: self.num_actions,
            });
        }
        let x = Tensor::from_slice(obs, (1, self.obs_dim), &Device::Cpu)?;
        let (_, p) = masked_log_softmax(&self.net.logits(&x)?, &self.mask_tensor(mask, 1)?)?;
        Ok(p.flatten_all()?.to_vec1()?)
    }

    /// Its sizes.
    pub fn net_config(&self) -> ActorCriticConfig {
        self.net_cfg
    }

    /// The network.
    pub fn net(&self) -> &ActorCritic {
        &self.net
    }

    /// Its weights (keys `actor.<k>.*`, `critic.<k>.*`).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// PPO updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Running return statistics.
    pub fn return_stats(&self) -> RunningMeanStd {
        self.ret_rms
    }

    /// Number of ids.
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }

    /// Save weights, Adam state, return statistics and the update counter to one file.
    pub fn save(&self, path: &Path) -> Result<(), UpdateError> {
        let r = self.ret_rms;
        TensorWriter::default()
            .vars("weights.", &sorted_vars(&self.varmap))
            .adam("adam.", &self.adam)?
            .tensor(
                "meta.ret_rms",
                tensor_file::f64s(&[r.mean, r.var, r.count])?,
            )
            .counter("meta.updates", self.updates)?
            .write(path)
    }

    /// Restore a file written by [`UpperLearner::save`]; on error nothing changes.
    pub fn load(&mut self, path: &Path) -> Result<(), UpdateError> {
        let f = TensorFile::read(path)?;
        let vars = sorted_vars(&self.varmap);
        let weights = f.vars("weights.", &vars)?;
        let r = f.f64s("meta.ret_rms", 3)?;
        let updates = f.counters("meta.updates", 1)?[0];
        f.load_adam("adam.", &mut self.adam)?;
        tensor_file::set_vars(&vars, &weights)?;
        self.ret_rms = RunningMeanStd {
            mean: r[0],
            var: r[1],
            count: r[2],
        };
        self.updates = updates;
        Ok(())
    }
}

/// tianshou `Batch.split(size, shuffle, merge_last=True)` over an already shuffled order: chunks
/// of `size`; once fewer than two full chunks remain, the rest is one chunk.
fn minibatches(order: &[usize], size: usize) -> Vec<&[usize]> {
    let mut out = Vec::new();
    let mut idx = 0;
    while idx < order.len() {
        if idx + 2 * size >= order.len() {
            out.push(&order[idx..]);
            break;
        }
        out.push(&order[idx..idx + size]);
        idx += size;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::minibatches;

    #[test]
    fn short_last_chunk_is_merged_like_tianshou() {
        let o: Vec<usize> = (0..10).collect();
        let sizes: Vec<usize> = minibatches(&o, 4).iter().map(|c| c.len()).collect();
        assert_eq!(sizes, vec![4, 6]);
        let o: Vec<usize> = (0..12).collect();
        let sizes: Vec<usize> = minibatches(&o, 4).iter().map(|c| c.len()).collect();
        assert_eq!(
            sizes,
            vec![4, 8],
            "idx + 2·size ≥ len merges (tianshou's >=)"
        );
        let sizes: Vec<usize> = minibatches(&o[..3], 4).iter().map(|c| c.len()).collect();
        assert_eq!(sizes, vec![3]);
    }
}
