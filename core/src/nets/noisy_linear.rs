//! Factorised-Gaussian NoisyLinear (Fortunato et al.; tianshou's `NoisyLinear`, σ0 = 0.5),
//! stacked over F independent copies so all factor nets run as one batched matmul (spec §2.4).
//!
//! W = μ_W + σ_W ⊙ (f(ε_out) ⊗ f(ε_in)), b = μ_b + σ_b ⊙ f(ε_out), f(x) = sign(x)·√|x|,
//! ε ~ N(0, 1) per copy; init μ ~ U(±1/√in), σ = σ0/√in. Evaluation uses μ only.
//!
//! Weights are stored transposed, `(F, in, out)` (keys end in `_t`), so that `x · Wᵀ` is a
//! matmul with a contiguous right-hand side and the backward pass writes the weight gradient
//! in the weight's own layout; with `(F, out, in)` storage every weight gradient went through
//! a strided transposing copy. The noisy weight is composed by one fused pass
//! ([`NoisyCompose`]) whose backward pass is one more.

use super::torch_linear::fan_in_uniform;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Device, Layout, Result, Shape, Tensor, Var};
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

/// F stacked noisy linear layers (keys `mu_wt` (F, in, out), `sigma_wt`, `mu_b` (F, out),
/// `sigma_b`).
#[derive(Debug)]
pub struct NoisyLinear {
    cfg: NoisyLinearConfig,
    mu_wt: Tensor,
    sigma_wt: Tensor,
    mu_b: Tensor,
    sigma_b: Tensor,
    noise: Mutex<Noise>,
}

/// A stacked `(F, in, out)` weight. A fresh one takes its drawn values as `(F, out, in)`
/// (torch's layout, and these layers' before they stored the transpose) and transposes them,
/// so a seed builds the same networks as before; a weight the builder already holds (a loaded
/// one) is returned as it is.
fn transposed_weight(
    vb: &VarBuilder,
    (f, i, o): (usize, usize, usize),
    name: &str,
    init: Init,
) -> Result<Tensor> {
    let fresh = !vb.contains_tensor(name);
    let wt = vb.get_with_hints((f, i, o), name, init)?;
    if fresh && wt.is_variable() {
        let drawn = wt.reshape((f, o, i))?.transpose(1, 2)?.contiguous()?;
        Var::from_tensor(&wt)?.set(&drawn)?;
    }
    Ok(wt)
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
        let mu_wt = transposed_weight(&vb, (f, i, o), "mu_wt", mu)?;
        let sigma_wt = transposed_weight(&vb, (f, i, o), "sigma_wt", sigma)?;
        let mu_b = vb.get_with_hints((f, o), "mu_b", mu)?;
        let sigma_b = vb.get_with_hints((f, o), "sigma_b", sigma)?;
        let dev = vb.device();
        let noise = Noise {
            eps_in: Tensor::zeros((f, i), mu_wt.dtype(), dev)?,
            eps_out: Tensor::zeros((f, o), mu_wt.dtype(), dev)?,
        };
        Ok(NoisyLinear {
            cfg: *cfg,
            mu_wt,
            sigma_wt,
            mu_b,
            sigma_b,
            noise: Mutex::new(noise),
        })
    }

    /// Draw fresh factorised noise for every copy (once per learn call).
    pub fn resample<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<()> {
        let dev = self.mu_wt.device();
        let eps_in = scaled_noise(rng, self.cfg.copies, self.cfg.in_dim, dev)?
            .to_dtype(self.mu_wt.dtype())?;
        let eps_out = scaled_noise(rng, self.cfg.copies, self.cfg.out_dim, dev)?
            .to_dtype(self.mu_wt.dtype())?;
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
        let dtype = self.mu_wt.dtype();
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

    /// Effective transposed weight `(F, in, out)` and bias `(F, out)`: μ + σ·ε when `noisy`,
    /// else μ. Compose once and reuse with [`NoisyLinear::forward_with`] for several inputs.
    pub fn weights(&self, noisy: bool) -> Result<(Tensor, Tensor)> {
        if !noisy {
            return Ok((self.mu_wt.clone(), self.mu_b.clone()));
        }
        let n = self
            .noise
            .lock()
            .map_err(|_| candle_core::Error::Msg("noise lock poisoned".into()))?
            .clone();
        let compose = NoisyCompose {
            copies: self.cfg.copies,
            eps_in: n.eps_in.flatten_all()?.to_vec1()?,
            eps_out: n.eps_out.flatten_all()?.to_vec1()?,
        };
        Ok((
            self.mu_wt.apply_op2(&self.sigma_wt, compose)?,
            (&self.mu_b + self.sigma_b.mul(&n.eps_out)?)?,
        ))
    }

    /// `(F, batch, in)` → `(F, batch, out)` with weights from [`NoisyLinear::weights`].
    pub fn forward_with(x: &Tensor, wt: &Tensor, b: &Tensor) -> Result<Tensor> {
        x.matmul(wt)?.broadcast_add(&b.unsqueeze(1)?)
    }

    /// `(F, batch, in)` → `(F, batch, out)`; `noisy` = training mode (μ + σ·ε), else μ.
    pub fn forward(&self, x: &Tensor, noisy: bool) -> Result<Tensor> {
        let (w, b) = self.weights(noisy)?;
        Self::forward_with(x, &w, &b)
    }
}

/// Wᵀ = μᵀ + σᵀ ⊙ (f(ε_in) ⊗ f(ε_out)) of every copy in one pass over `(F, in, out)`, with
/// the same f32 operations as the composed tensor form (ε_out·ε_in, then σ·that, then μ + that),
/// so the weights are the same bits. Backward: dμ = dW, dσ = dW ⊙ (ε_in ⊗ ε_out), one pass.
struct NoisyCompose {
    /// F, the number of stacked copies.
    copies: usize,
    /// f(ε_in), `F·in` values.
    eps_in: Vec<f32>,
    /// f(ε_out), `F·out` values.
    eps_out: Vec<f32>,
}

impl NoisyCompose {
    /// `(F, in, out)` of a weight with `len` elements: the noise sizes must match it.
    fn dims(&self, len: usize) -> Result<(usize, usize, usize)> {
        let f = self.copies;
        let (i, o) = (self.eps_in.len() / f.max(1), self.eps_out.len() / f.max(1));
        if f == 0 || f * i != self.eps_in.len() || f * o != self.eps_out.len() || f * i * o != len {
            candle_core::bail!(
                "noisy-compose: a weight of {len} values does not match {f} copies of noise of \
                 {} / {} values",
                self.eps_in.len(),
                self.eps_out.len()
            );
        }
        Ok((f, i, o))
    }

    /// `out[c, j, k] = a[c, j, k] + b[c, j, k] · (ε_out[c, k] · ε_in[c, j])`, or without `a`
    /// just the product (the σ gradient).
    fn apply(&self, a: Option<&[f32]>, b: &[f32]) -> Result<Vec<f32>> {
        let dims = self.dims(b.len())?;
        // On x86-64 CPUs with AVX-512 (or AVX2) the same loop runs compiled for it: the same
        // IEEE operations in the same order on wider vectors, so the same bits.
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F, checked on the line above.
            return Ok(unsafe { self.apply_avx512(dims, a, b) });
        } else if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked on the line above.
            return Ok(unsafe { self.apply_avx2(dims, a, b) });
        }
        Ok(self.apply_portable(dims, a, b))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn apply_avx512(&self, dims: (usize, usize, usize), a: Option<&[f32]>, b: &[f32]) -> Vec<f32> {
        self.apply_portable(dims, a, b)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn apply_avx2(&self, dims: (usize, usize, usize), a: Option<&[f32]>, b: &[f32]) -> Vec<f32> {
        self.apply_portable(dims, a, b)
    }

    #[inline(always)]
    fn apply_portable(
        &self,
        (f, i, o): (usize, usize, usize),
        a: Option<&[f32]>,
        b: &[f32],
    ) -> Vec<f32> {
        let mut out = Vec::with_capacity(b.len());
        for c in 0..f {
            let eo = &self.eps_out[c * o..(c + 1) * o];
            for j in 0..i {
                let ei = self.eps_in[c * i + j];
                let row = (c * i + j) * o..(c * i + j + 1) * o;
                let b_row = &b[row.clone()];
                match a {
                    Some(a) => out.extend(
                        a[row]
                            .iter()
                            .zip(b_row)
                            .zip(eo)
                            .map(|((&a, &b), &eo)| a + b * (eo * ei)),
                    ),
                    None => out.extend(b_row.iter().zip(eo).map(|(&b, &eo)| b * (eo * ei))),
                }
            }
        }
        out
    }
}

/// The contiguous f32 values of a storage, or an error naming `what`.
fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("noisy-compose: {what} must be contiguous f32"),
    }
}

impl CustomOp2 for NoisyCompose {
    fn name(&self) -> &'static str {
        "noisy-compose"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.dims() != l2.dims() {
            candle_core::bail!(
                "noisy-compose: μ {:?} and σ {:?} differ",
                l1.dims(),
                l2.dims()
            );
        }
        let mu = contiguous_f32(s1, l1, "μ")?;
        let sigma = contiguous_f32(s2, l2, "σ")?;
        let w = self.apply(Some(mu), sigma)?;
        Ok((CpuStorage::F32(w), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _mu: &Tensor,
        _sigma: &Tensor,
        _w: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = grad.contiguous()?;
        let d_sigma = g.apply_op1_no_bwd(self)?;
        Ok((Some(g), Some(d_sigma)))
    }
}

/// The σ gradient of [`NoisyCompose`]: `dW ⊙ (ε_in ⊗ ε_out)`, read straight from the storage.
impl CustomOp1 for NoisyCompose {
    fn name(&self) -> &'static str {
        "noisy-compose-sigma-grad"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let grad = contiguous_f32(s, l, "the weight gradient")?;
        Ok((CpuStorage::F32(self.apply(None, grad)?), l.shape().clone()))
    }
}

/// F stacked plain linear layers with torch init (keys `weight_t` (F, in, out), `bias`
/// (F, out)); stored transposed for the reason in the module doc.
#[derive(Debug, Clone)]
pub struct StackedLinear {
    weight_t: Tensor,
    bias: Tensor,
}

impl StackedLinear {
    /// `copies` independent `in_dim → out_dim` layers.
    pub fn new(vb: VarBuilder, in_dim: usize, out_dim: usize, copies: usize) -> Result<Self> {
        let init = fan_in_uniform(in_dim);
        Ok(StackedLinear {
            weight_t: transposed_weight(&vb, (copies, in_dim, out_dim), "weight_t", init)?,
            bias: vb.get_with_hints((copies, out_dim), "bias", init)?,
        })
    }

    /// `(F, batch, in)` → `(F, batch, out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight_t)?
            .broadcast_add(&self.bias.unsqueeze(1)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::SeededInit;
    use candle_core::DType;
    use candle_nn::VarMap;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    /// The fused composition against the tensor-op form it replaced: the same weight bits,
    /// and the same μ and σ gradients for a random upstream gradient.
    #[test]
    fn fused_compose_matches_the_tensor_op_form() {
        let dev = Device::Cpu;
        // 37 outputs: whole 16-lane vectors and a remainder, where the wide loop runs.
        let (f, i, o) = (3, 5, 37);
        let cfg = NoisyLinearConfig {
            in_dim: i,
            out_dim: o,
            copies: f,
            sigma0: 0.5,
        };
        let map = VarMap::new();
        let layer = NoisyLinear::new(crate::nets::SeededInit::var_builder(&map, 3), &cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        layer.resample(&mut rng).unwrap();
        // σ = σ0/√in everywhere at init; perturb it so every element differs.
        let sigma = Var::from_tensor(&layer.sigma_wt).unwrap();
        sigma
            .set(&(&layer.sigma_wt + Tensor::randn(0f32, 0.1, (f, i, o), &dev).unwrap()).unwrap())
            .unwrap();
        let mu = Var::from_tensor(&layer.mu_wt).unwrap();
        let (ei, eo) = layer.noise().unwrap();

        let compose = NoisyCompose {
            copies: f,
            eps_in: values(&ei),
            eps_out: values(&eo),
        };
        let fused = mu
            .as_tensor()
            .apply_op2(sigma.as_tensor(), compose)
            .unwrap();
        let outer = eo
            .unsqueeze(1)
            .unwrap()
            .broadcast_mul(&ei.unsqueeze(2).unwrap())
            .unwrap();
        let reference = (mu.as_tensor() + sigma.as_tensor().mul(&outer).unwrap()).unwrap();
        assert_eq!(fused.dims(), &[f, i, o]);
        let bits = |t: &Tensor| values(t).iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fused), bits(&reference));

        let upstream = Tensor::randn(0f32, 1.0, (f, i, o), &dev).unwrap();
        let grads = |w: &Tensor| {
            let g = (w * &upstream)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            (
                values(g.get(mu.as_tensor()).unwrap()),
                values(g.get(sigma.as_tensor()).unwrap()),
            )
        };
        let (dmu_f, dsig_f) = grads(&fused);
        let (dmu_r, dsig_r) = grads(&reference);
        assert_eq!(dmu_f, dmu_r);
        assert_eq!(dsig_f, dsig_r);
        assert_eq!(dmu_f, values(&upstream));
    }

    #[test]
    fn fused_compose_rejects_mismatched_noise() {
        let dev = Device::Cpu;
        let mu = Tensor::zeros((2, 3, 4), DType::F32, &dev).unwrap();
        let compose = NoisyCompose {
            copies: 2,
            eps_in: vec![0.0; 2 * 3],
            eps_out: vec![0.0; 2 * 5],
        };
        let err = mu.apply_op2(&mu, compose).unwrap_err().to_string();
        assert!(err.contains("noisy-compose"), "{err}");
    }

    /// A seed builds the same layer as when the weight was stored `(F, out, in)`: the stored
    /// transpose holds the same drawn values.
    #[test]
    fn transposed_storage_keeps_the_seeded_init() {
        let (f, i, o) = (2, 3, 5);
        let map = VarMap::new();
        let layer = StackedLinear::new(SeededInit::var_builder(&map, 11), i, o, f).unwrap();
        let old_map = VarMap::new();
        let old = SeededInit::var_builder(&old_map, 11)
            .get_with_hints((f, o, i), "weight", fan_in_uniform(i))
            .unwrap();
        let expect: Vec<f32> = old
            .transpose(1, 2)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let got: Vec<f32> = layer.weight_t.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(got, expect);
        // A weight the builder already holds is not reshuffled.
        let again = StackedLinear::new(SeededInit::var_builder(&map, 99), i, o, f).unwrap();
        let kept: Vec<f32> = again.weight_t.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(kept, got);
    }
}
