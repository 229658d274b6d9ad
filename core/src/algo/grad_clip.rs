//! Global gradient-norm clipping, as `torch.nn.utils.clip_grad_norm_` (used by PPO with 0.5,
//! spec §2.5, and by the dynamics model with 5, spec §2.1).

use candle_core::{backprop::GradStore, Result as CandleResult, Var};

/// Added to the norm before dividing (torch's constant).
pub const CLIP_EPS: f64 = 1e-6;

/// Total L2 norm of the gradients of `vars` (vars without a gradient count as zero).
pub fn grad_norm(grads: &GradStore, vars: &[Var]) -> CandleResult<f64> {
    let mut sq = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g
                .sqr()?
                .sum_all()?
                .to_dtype(candle_core::DType::F64)?
                .to_scalar::<f64>()?;
        }
    }
    Ok(sq.sqrt())
}

/// Scale all gradients of `vars` by min(1, max_norm / (‖g‖ + 1e-6)); returns the norm before
/// clipping. A non-finite norm is returned unchanged so the caller can skip the step.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> CandleResult<f64> {
    let norm = grad_norm(grads, vars)?;
    let coef = max_norm / (norm + CLIP_EPS);
    if norm.is_finite() && coef < 1.0 {
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * coef)?);
            }
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn clips_to_max_norm_and_leaves_small_gradients() {
        let v = Var::from_tensor(&Tensor::new(&[3.0f32, 4.0], &Device::Cpu).unwrap()).unwrap();
        let loss = v.as_tensor().sum_all().unwrap();
        let mut grads = loss.backward().unwrap();
        // d(sum)/dv = (1, 1): norm √2 > 1 → scaled to norm ≈ 1.
        let before = clip_grad_norm(&mut grads, std::slice::from_ref(&v), 1.0).unwrap();
        assert!((before - 2f64.sqrt()).abs() < 1e-6);
        assert!((grad_norm(&grads, std::slice::from_ref(&v)).unwrap() - 1.0).abs() < 1e-5);
        let mut grads = loss.backward().unwrap();
        clip_grad_norm(&mut grads, std::slice::from_ref(&v), 10.0).unwrap();
        assert_eq!(
            grads.get(v.as_tensor()).unwrap().to_vec1::<f32>().unwrap(),
            vec![1.0, 1.0]
        );
    }
}
