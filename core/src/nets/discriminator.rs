//! DIAYN discriminator q(z | g, s'^i) with spectral normalisation (spec §2.3):
//! input = graph one-hot of the desired sub-graph (N + 2(N+1)) ++ s'^i zero-padded to L;
//! MLP in → 512 → 512 → K with ReLU, spectral norm on all three linear layers
//! (`torch.nn.utils.spectral_norm`: one power iteration per training forward, W / σ(W)).

use super::torch_linear::fan_in_uniform;
use candle_core::{Result, Tensor, D};
use candle_nn::{Init, VarBuilder};
use std::sync::Mutex;

/// ε of the power-iteration normalisation (torch's default).
pub const SN_EPS: f64 = 1e-12;

/// A linear layer whose weight is divided by its largest singular value, estimated by power
/// iteration on a vector u (keys `weight_orig`, `bias`, `weight_u`). `weight_u` holds the
/// initial u; the iterated u lives in memory (after loading a checkpoint the estimate
/// re-converges within a few training forwards).
#[derive(Debug)]
pub struct SpectralNormLinear {
    weight: Tensor,
    bias: Tensor,
    u: Mutex<Tensor>,
}

fn l2_normalise(x: &Tensor) -> Result<Tensor> {
    let norm = x.sqr()?.sum_all()?.sqrt()?;
    x.broadcast_div(&(norm + SN_EPS)?)
}

impl SpectralNormLinear {
    /// `in_dim → out_dim` with torch default init; u ~ N(0, 1) normalised.
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints((out_dim, in_dim), "weight_orig", fan_in_uniform(in_dim))?;
        let bias = vb.get_with_hints(out_dim, "bias", fan_in_uniform(in_dim))?;
        let u0 = vb.get_with_hints(
            out_dim,
            "weight_u",
            Init::Randn {
                mean: 0.0,
                stdev: 1.0,
            },
        )?;
        let u = l2_normalise(&u0.detach())?;
        Ok(SpectralNormLinear {
            weight,
            bias,
            u: Mutex::new(u),
        })
    }

    /// The power-iteration vector u `(out,)` as iterated so far.
    pub fn u(&self) -> Result<Tensor> {
        Ok(self
            .u
            .lock()
            .map_err(|_| candle_core::Error::Msg("spectral-norm u poisoned".into()))?
            .clone())
    }

    /// Replace u (checkpoint restore); the shape must be `(out,)`.
    pub fn set_u(&self, u: Tensor) -> Result<()> {
        let out = self.weight.dims()[0];
        if u.dims() != [out] {
            candle_core::bail!("spectral-norm u has shape {:?}, expected [{out}]", u.dims());
        }
        *self
            .u
            .lock()
            .map_err(|_| candle_core::Error::Msg("spectral-norm u poisoned".into()))? =
            u.to_dtype(self.weight.dtype())?;
        Ok(())
    }

    /// Current estimate of σ(W) (uses the stored u; differentiable in W).
    fn sigma(&self, train: bool) -> Result<Tensor> {
        let mut u_guard = self
            .u
            .lock()
            .map_err(|_| candle_core::Error::Msg("spectral-norm u poisoned".into()))?;
        let w = self.weight.detach();
        let mut u = u_guard.clone();
        let v = l2_normalise(&w.t()?.matmul(&u.unsqueeze(1)?)?.squeeze(1)?)?;
        if train {
            u = l2_normalise(&w.matmul(&v.unsqueeze(1)?)?.squeeze(1)?)?;
            *u_guard = u.clone();
        }
        // σ = uᵀ W v with u, v constants.
        u.unsqueeze(0)?
            .matmul(&self.weight.matmul(&v.unsqueeze(1)?)?)?
            .squeeze(1)?
            .squeeze(0)
    }

    /// `(batch, in)` → `(batch, out)`; `train` runs one power iteration first.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let w = self.weight.broadcast_div(&self.sigma(train)?)?;
        x.matmul(&w.t()?)?.broadcast_add(&self.bias)
    }
}

/// Sizes of the discriminator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DiscriminatorConfig {
    /// Graph one-hot size N + 2(N+1).
    pub graph_size: usize,
    /// Padded factor width L.
    pub factor_width: usize,
    /// Hidden width (512).
    pub hidden: usize,
    /// Number of classes K (4).
    pub num_classes: usize,
}

/// q(z | g, s'^i) (keys `fc0.*`, `fc1.*`, `fc2.*`).
#[derive(Debug)]
pub struct Discriminator {
    layers: [SpectralNormLinear; 3],
}

impl Discriminator {
    /// Build under `vb`.
    pub fn new(vb: VarBuilder, cfg: &DiscriminatorConfig) -> Result<Self> {
        let i = cfg.graph_size + cfg.factor_width;
        Ok(Discriminator {
            layers: [
                SpectralNormLinear::new(i, cfg.hidden, vb.pp("fc0"))?,
                SpectralNormLinear::new(cfg.hidden, cfg.hidden, vb.pp("fc1"))?,
                SpectralNormLinear::new(cfg.hidden, cfg.num_classes, vb.pp("fc2"))?,
            ],
        })
    }

    /// Logits `(batch, K)` from `(batch, graph_size + factor_width)`; `train` advances the
    /// power iterations (training step) — evaluation leaves them unchanged.
    pub fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let h = self.layers[0].forward(x, train)?.relu()?;
        let h = self.layers[1].forward(&h, train)?.relu()?;
        self.layers[2].forward(&h, train)
    }

    /// The iterated power-iteration vectors, named `fc<k>.u` (not variables: they are not
    /// trained, but a checkpoint must keep them for bit-identical resumption).
    pub fn power_state(&self) -> Result<Vec<(String, Tensor)>> {
        self.layers
            .iter()
            .enumerate()
            .map(|(k, l)| Ok((format!("fc{k}.u"), l.u()?)))
            .collect()
    }

    /// Restore vectors written by [`Discriminator::power_state`] (layer order).
    pub fn set_power_state(&self, us: Vec<Tensor>) -> Result<()> {
        if us.len() != self.layers.len() {
            candle_core::bail!(
                "{} power-iteration vectors for {} layers",
                us.len(),
                self.layers.len()
            );
        }
        for (l, u) in self.layers.iter().zip(us) {
            l.set_u(u)?;
        }
        Ok(())
    }

    /// log softmax over the classes `(batch, K)`.
    pub fn log_probs(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        candle_nn::ops::log_softmax(&self.forward(x, train)?, D::Minus1)
    }
}
