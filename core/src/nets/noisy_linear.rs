//! Factorised-Gaussian NoisyLinear (Fortunato et al.; tianshou's `NoisyLinear`, σ0 = 0.5),
//! stacked over F independent copies so all factor nets run as one batched matmul (spec §2.4).
//!
//! W = μ_W + σ_W ⊙ (f(ε_out) ⊗ f(ε_in)), b = μ_b + σ_b ⊙ f(ε_out), f(x) = sign(x)·√|x|,
//! ε ~ N(0, 1) per copy; init μ ~ U(±1/√in), σ = σ0/√in. Evaluation uses μ only.

use super::torch_linear::fan_in_uniform;
use candle_core::{Device, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use rand::Rng;
use rand_distr::StandardNormal;
use std::sync::Mutex;

/// Shape of a stacked noisy layer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoisyLinearConfig {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// Number of independent copies F (one per factor net).
    pub copies: usize,
    /// σ0 of the noise scale init (0.5).
    pub sigma0: f64,
}

/// Current factorised noise f(ε_in) `(F, in)` and f(ε_out) `(F, out)`.
#[derive(Debug, Clone)]
struct Noise {
    eps_in: Tensor,
    eps_out: Tensor,
}

/// F stacked noisy linear layers (keys `mu_w` (F, out, in), `sigma_w`, `mu_b` (F, out), `sigma_b`).
#[derive(Debug)]
pub struct NoisyLinear {
    cfg: NoisyLinearConfig,
    mu_w: Tensor,
    sigma_w: Tensor,
    mu_b: Tensor,
    sigma_b: Tensor,
    noise: Mutex<Noise>,
}

fn scaled_noise<R: Rng + ?Sized>(
    rng: &mut R,
    rows: usize,
    cols: usize,
    dev: &Device,
) -> Result<Tensor> {
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| {
            let x: f32 = rng.sample(StandardNormal);
            x.signum() * x.abs().sqrt()
        })
        .collect();
    Tensor::from_vec(v, (rows, cols), dev)
}

impl NoisyLinear {
    /// Build under `vb`; the noise starts at zero until [`NoisyLinear::resample`] is called.
    pub fn new(vb: VarBuilder, cfg: &NoisyLinearConfig) -> Result<Self> {
        let (f, i, o) = (cfg.copies, cfg.in_dim, cfg.out_dim);
        let mu = fan_in_uniform(i);
        let sigma = Init::Const(cfg.sigma0 / (i as f64).sqrt());
        let mu_w = vb.get_with_hints((f, o, i), "mu_w", mu)?;
        let sigma_w = vb.get_with_hints((f, o, i), "sigma_w", sigma)?;
        let mu_b = vb.get_with_hints((f, o), "mu_b", mu)?;
        let sigma_b = vb.get_with_hints((f, o), "sigma_b", sigma)?;
        let dev = vb.device();
        let noise = Noise {
            eps_in: Tensor::zeros((f, i), mu_w.dtype(), dev)?,
            eps_out: Tensor::zeros((f, o), mu_w.dtype(), dev)?,
        };
        Ok(NoisyLinear {
            cfg: *cfg,
            mu_w,
            sigma_w,
            mu_b,
            sigma_b,
            noise: Mutex::new(noise),
        })
    }

    /// Draw fresh factorised noise for every copy (once per learn call).
    pub fn resample<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<()> {
        let dev = self.mu_w.device();
        let eps_in = scaled_noise(rng, self.cfg.copies, self.cfg.in_dim, dev)?
            .to_dtype(self.mu_w.dtype())?;
        let eps_out = scaled_noise(rng, self.cfg.copies, self.cfg.out_dim, dev)?
            .to_dtype(self.mu_w.dtype())?;
        *self
            .noise
            .lock()
            .map_err(|_| candle_core::Error::Msg("noise lock poisoned".into()))? =
            Noise { eps_in, eps_out };
        Ok(())
    }

    /// The current factorised noise: f(ε_in) `(F, in)` and f(ε_out) `(F, out)`.
    pub fn noise(&self) -> Result<(Tensor, Tensor)> {
        let n = self
            .noise
            .lock()
            .map_err(|_| candle_core::Error::Msg("noise lock poisoned".into()))?;
        Ok((n.eps_in.clone(), n.eps_out.clone()))
    }

    /// Replace the noise (checkpoint restore, target-network copy); shapes must be
    /// `(F, in)` and `(F, out)`.
    pub fn set_noise(&self, eps_in: Tensor, eps_out: Tensor) -> Result<()> {
        let (f, i, o) = (self.cfg.copies, self.cfg.in_dim, self.cfg.out_dim);
        if eps_in.dims() != [f, i] || eps_out.dims() != [f, o] {
            candle_core::bail!(
                "noise shapes {:?} / {:?}, expected [{f}, {i}] / [{f}, {o}]",
                eps_in.dims(),
                eps_out.dims()
            );
        }
        let dtype = self.mu_w.dtype();
        *self
            .noise
            .lock()
            .map_err(|_| candle_core::Error::Msg("noise lock poisoned".into()))? = Noise {
            eps_in: eps_in.to_dtype(dtype)?,
            eps_out: eps_out.to_dtype(dtype)?,
        };
        Ok(())
    }

    /// The layer's config.
    pub fn config(&self) -> &NoisyLinearConfig {
        &self.cfg
    }

    /// Effective weight `(F, out, in)` and bias `(F, out)`: μ + σ·ε when `noisy`, else μ.
    /// Compose once and reuse with [`NoisyLinear::forward_with`] for several inputs.
    pub fn weights(&self, noisy: bool) -> Result<(Tensor, Tensor)> {
        if !noisy {
            return Ok((self.mu_w.clone(), self.mu_b.clone()));
        }
        let n = self
            .noise
            .lock()
            .map_err(|_| candle_core::Error::Msg("noise lock poisoned".into()))?
            .clone();
        let outer = n
            .eps_out
            .unsqueeze(2)?
            .broadcast_mul(&n.eps_in.unsqueeze(1)?)?;
        Ok((
            (&self.mu_w + self.sigma_w.mul(&outer)?)?,
            (&self.mu_b + self.sigma_b.mul(&n.eps_out)?)?,
        ))
    }

    /// `(F, batch, in)` → `(F, batch, out)` with weights from [`NoisyLinear::weights`].
    pub fn forward_with(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
        x.matmul(&w.transpose(1, 2)?)?
            .broadcast_add(&b.unsqueeze(1)?)
    }

    /// `(F, batch, in)` → `(F, batch, out)`; `noisy` = training mode (μ + σ·ε), else μ.
    pub fn forward(&self, x: &Tensor, noisy: bool) -> Result<Tensor> {
        let (w, b) = self.weights(noisy)?;
        Self::forward_with(x, &w, &b)
    }
}

/// F stacked plain linear layers with torch init (keys `weight` (F, out, in), `bias` (F, out)).
#[derive(Debug, Clone)]
pub struct StackedLinear {
    weight: Tensor,
    bias: Tensor,
}

impl StackedLinear {
    /// `copies` independent `in_dim → out_dim` layers.
    pub fn new(vb: VarBuilder, in_dim: usize, out_dim: usize, copies: usize) -> Result<Self> {
        let init = fan_in_uniform(in_dim);
        Ok(StackedLinear {
            weight: vb.get_with_hints((copies, out_dim, in_dim), "weight", init)?,
            bias: vb.get_with_hints((copies, out_dim), "bias", init)?,
        })
    }

    /// `(F, batch, in)` → `(F, batch, out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight.transpose(1, 2)?)?
            .broadcast_add(&self.bias.unsqueeze(1)?)
    }
}
