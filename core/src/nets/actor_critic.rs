//! PPO actor-critic of the graph-selection / task policy (spec §2.5, §7.1):
//! actor obs → 512 → 512 (ReLU) → actions logits; critic obs → 512 → 512 (ReLU) → 256 (linear)
//! → 1, both with PyTorch default init. Masking of invalid ids happens in the PPO loss
//! ([`crate::algo::ppo::masked_log_softmax`]).

use super::torch_linear::Mlp;
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

/// Sizes of the actor-critic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ActorCriticConfig {
    /// Flat observation size.
    pub obs_dim: usize,
    /// Number of ids (history capacity, 256).
    pub num_actions: usize,
    /// Hidden width (512).
    pub hidden: usize,
    /// Width of the critic's linear layer before the value head (the reference passes the
    /// action count here, §7.1).
    pub critic_bottleneck: usize,
}

impl ActorCriticConfig {
    /// Reference sizes for an observation of `obs_dim` and 256 ids.
    pub fn reference(obs_dim: usize) -> Self {
        ActorCriticConfig {
            obs_dim,
            num_actions: 256,
            hidden: 512,
            critic_bottleneck: 256,
        }
    }
}

/// Separate actor and critic networks (keys `actor.*`, `critic.*`).
#[derive(Debug, Clone)]
pub struct ActorCritic {
    actor: Mlp,
    critic: Mlp,
}

impl ActorCritic {
    /// Build under `vb` with PyTorch default init.
    pub fn new(vb: VarBuilder, cfg: &ActorCriticConfig) -> Result<Self> {
        let h = cfg.hidden;
        let actor = Mlp::new(vb.pp("actor"), &[cfg.obs_dim, h, h, cfg.num_actions], 2)?;
        let critic = Mlp::new(
            vb.pp("critic"),
            &[cfg.obs_dim, h, h, cfg.critic_bottleneck, 1],
            2,
        )?;
        Ok(ActorCritic { actor, critic })
    }

    /// Unmasked logits `(batch, actions)` and values `(batch,)` of observations `(batch, obs)`.
    pub fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.logits(obs)?, self.value(obs)?))
    }

    /// Actor logits `(batch, actions)`.
    pub fn logits(&self, obs: &Tensor) -> Result<Tensor> {
        self.actor.forward(obs)
    }

    /// Critic values `(batch,)`.
    pub fn value(&self, obs: &Tensor) -> Result<Tensor> {
        self.critic.forward(obs)?.squeeze(1)
    }
}
