//! The wide lower skill network (spec §2.4): N independent Rainbow C51 nets, one per factor,
//! evaluated together as batched matmuls over a leading factor dimension.
//!
//! Per factor: x → 512 → 512 (ReLU), dueling distributional head with NoisyLinear (σ0 0.5):
//! advantage 512 → 512 → A·atoms, value 512 → 512 → atoms; logits = Q − mean_a Q + V;
//! probabilities = softmax over atoms. Input x = [observation, desired goal, reached counter].

use super::noisy_linear::{NoisyLinear, NoisyLinearConfig, StackedLinear};
use crate::algo::c51::taken_action_dist;
use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;
use rand::Rng;

/// Sizes of the wide skill network.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SkillNetworkConfig {
    /// Number of factor nets N.
    pub factors: usize,
    /// Input width obs_size + 3N + 2 + K + 1.
    pub input_dim: usize,
    /// Number of primitive actions A.
    pub num_actions: usize,
    /// C51 atoms (51).
    pub num_atoms: usize,
    /// Hidden width (512) of the trunk and of both head streams.
    pub hidden: usize,
    /// σ0 of the noisy layers (0.5).
    pub sigma0: f64,
}

impl SkillNetworkConfig {
    /// Reference sizes for N factors, input width and A actions.
    pub fn reference(factors: usize, input_dim: usize, num_actions: usize) -> Self {
        SkillNetworkConfig {
            factors,
            input_dim,
            num_actions,
            num_atoms: 51,
            hidden: 512,
            sigma0: 0.5,
        }
    }
}

/// What [`SkillNetwork::forward_heads`] returns for one input.
#[derive(Debug, Clone, Copy)]
pub enum Head<'a> {
    /// Probabilities of every action, `(factors, batch, actions, atoms)`.
    AllActions,
    /// Logits of every action before the softmax over atoms, `(factors, batch, actions, atoms)`.
    Logits,
    /// Probabilities `(factors·batch, atoms)` of one action per row, `act` `(factors·batch,)`
    /// u32. The softmax (and its backward pass) runs over that action's atoms only; each value
    /// is computed as in `AllActions`, so both give the same bits for that action.
    Action(&'a Tensor),
}

/// Softmax over the atoms (last dim) of a row-wise logit tensor.
fn atom_softmax(logits: &Tensor) -> Result<Tensor> {
    // softmax_last_dim has no backward pass in candle 0.11; the composed form does.
    candle_nn::ops::softmax(logits, D::Minus1)
}

/// N Rainbow nets (keys `trunk0`, `trunk1`, `adv0`, `adv1`, `val0`, `val1`).
#[derive(Debug)]
pub struct SkillNetwork {
    cfg: SkillNetworkConfig,
    trunk: [StackedLinear; 2],
    adv: [NoisyLinear; 2],
    val: [NoisyLinear; 2],
}

impl SkillNetwork {
    /// Build under `vb` (torch default init for the trunk, NoisyNet init for the heads).
    pub fn new(vb: VarBuilder, cfg: &SkillNetworkConfig) -> Result<Self> {
        let (f, h) = (cfg.factors, cfg.hidden);
        let noisy = |in_dim, out_dim| NoisyLinearConfig {
            in_dim,
            out_dim,
            copies: f,
            sigma0: cfg.sigma0,
        };
        Ok(SkillNetwork {
            cfg: *cfg,
            trunk: [
                StackedLinear::new(vb.pp("trunk0"), cfg.input_dim, h, f)?,
                StackedLinear::new(vb.pp("trunk1"), h, h, f)?,
            ],
            adv: [
                NoisyLinear::new(vb.pp("adv0"), &noisy(h, h))?,
                NoisyLinear::new(vb.pp("adv1"), &noisy(h, cfg.num_actions * cfg.num_atoms))?,
            ],
            val: [
                NoisyLinear::new(vb.pp("val0"), &noisy(h, h))?,
                NoisyLinear::new(vb.pp("val1"), &noisy(h, cfg.num_atoms))?,
            ],
        })
    }

    /// Fresh NoisyNet noise for all factor nets (once per learn call).
    pub fn resample_noise<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<()> {
        for l in self.adv.iter().chain(&self.val) {
            l.resample(rng)?;
        }
        Ok(())
    }

    /// Per-factor inputs `(factors, batch, input)` → probabilities `(factors, batch, actions, atoms)`.
    /// Each factor net sees only its own rows, so summing per-factor losses trains them independently.
    pub fn forward_per_factor(&self, x: &Tensor, noisy: bool) -> Result<Tensor> {
        let mut out = self.forward_many(&[x], noisy)?;
        Ok(out.remove(0))
    }

    /// [`SkillNetwork::forward_per_factor`] of several inputs with the noisy weights composed
    /// once (a learn step evaluates s and s' under the same noise).
    pub fn forward_many(&self, xs: &[&Tensor], noisy: bool) -> Result<Vec<Tensor>> {
        let heads: Vec<_> = xs.iter().map(|x| (*x, Head::AllActions)).collect();
        self.forward_heads(&heads, noisy)
    }

    /// Per-factor inputs `(factors, batch, input)`, each with what to return of it, under one
    /// composition of the noisy weights. See [`Head`].
    pub fn forward_heads(&self, xs: &[(&Tensor, Head)], noisy: bool) -> Result<Vec<Tensor>> {
        let layers = [
            self.adv[0].weights(noisy)?,
            self.adv[1].weights(noisy)?,
            self.val[0].weights(noisy)?,
            self.val[1].weights(noisy)?,
        ];
        let fwd = NoisyLinear::forward_with;
        xs.iter()
            .map(|(x, head)| {
                let (f, b, _) = x.dims3()?;
                let h = self.trunk[0].forward(x)?.relu()?;
                let h = self.trunk[1].forward(&h)?.relu()?;
                let (a0, a1, v0, v1) = (&layers[0], &layers[1], &layers[2], &layers[3]);
                let q = fwd(&fwd(&h, &a0.0, &a0.1)?.relu()?, &a1.0, &a1.1)?;
                let q = q.reshape((f, b, self.cfg.num_actions, self.cfg.num_atoms))?;
                let v = fwd(&fwd(&h, &v0.0, &v0.1)?.relu()?, &v1.0, &v1.1)?;
                let v = v.reshape((f, b, 1, self.cfg.num_atoms))?;
                let mean = q.mean_keepdim(2)?;
                match head {
                    Head::AllActions => atom_softmax(&q.broadcast_sub(&mean)?.broadcast_add(&v)?),
                    Head::Logits => q.broadcast_sub(&mean)?.broadcast_add(&v),
                    Head::Action(act) => {
                        let rows = (f * b, self.cfg.num_atoms);
                        let q_a = taken_action_dist(
                            &q.reshape((f * b, self.cfg.num_actions, self.cfg.num_atoms))?,
                            act,
                        )?;
                        let logits = ((q_a - mean.reshape(rows)?)? + v.reshape(rows)?)?;
                        atom_softmax(&logits)
                    }
                }
            })
            .collect()
    }

    /// Probabilities `(factors·batch, atoms)` of one action per row from logits
    /// `(factors, batch, actions, atoms)` ([`Head::Logits`]); `act` `(factors·batch,)` u32.
    pub fn action_probs(logits: &Tensor, act: &Tensor) -> Result<Tensor> {
        let (f, b, a, atoms) = logits.dims4()?;
        atom_softmax(&taken_action_dist(
            &logits.reshape((f * b, a, atoms))?,
            act,
        )?)
    }

    /// The noisy layers with their key prefixes (`adv0`, `adv1`, `val0`, `val1`), for
    /// checkpointing and copying the NoisyNet noise.
    pub fn noisy_layers(&self) -> [(&'static str, &NoisyLinear); 4] {
        [
            ("adv0", &self.adv[0]),
            ("adv1", &self.adv[1]),
            ("val0", &self.val[0]),
            ("val1", &self.val[1]),
        ]
    }

    /// The sizes.
    pub fn config(&self) -> &SkillNetworkConfig {
        &self.cfg
    }

    /// One shared input `(batch, input)` for all nets (acting) → `(batch, factors, actions, atoms)`.
    pub fn forward_shared(&self, x: &Tensor, noisy: bool) -> Result<Tensor> {
        let (b, i) = x.dims2()?;
        let xs = x
            .unsqueeze(0)?
            .broadcast_as((self.cfg.factors, b, i))?
            .contiguous()?;
        self.forward_per_factor(&xs, noisy)?
            .transpose(0, 1)?
            .contiguous()
    }

    /// Expected Q `(…, actions)` of probabilities `(…, actions, atoms)` on `support` (atoms,).
    pub fn expected_q(probs: &Tensor, support: &Tensor) -> Result<Tensor> {
        probs.broadcast_mul(support)?.sum(D::Minus1)
    }
}
