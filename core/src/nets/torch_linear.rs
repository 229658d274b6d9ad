//! Linear layers with PyTorch's default initialisation, which the reference networks use
//! (`nn.Linear`: weight and bias ~ U(−1/√fan_in, 1/√fan_in)); candle's own `linear` uses a
//! Kaiming-normal weight instead.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, Linear, VarBuilder};

/// U(±1/√fan_in) initialiser.
pub fn fan_in_uniform(fan_in: usize) -> Init {
    let bound = 1.0 / (fan_in as f64).sqrt();
    Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// `in_dim → out_dim` linear layer (keys `weight` (out, in) and `bias` (out,)) with torch init.
pub fn torch_linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let init = fan_in_uniform(in_dim);
    let w = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
    let b = vb.get_with_hints(out_dim, "bias", init)?;
    Ok(Linear::new(w, Some(b)))
}

/// A stack of linear layers; the first `relu_layers` are followed by a ReLU.
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Linear>,
    relu_layers: usize,
}

impl Mlp {
    /// Layers `dims[0] → dims[1] → …` (prefix `vb.pp(k)` for layer k), ReLU after the first
    /// `relu_layers` of them.
    pub fn new(vb: VarBuilder, dims: &[usize], relu_layers: usize) -> Result<Self> {
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(k, d)| torch_linear(d[0], d[1], vb.pp(k)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Mlp {
            layers,
            relu_layers,
        })
    }
}

impl Module for Mlp {
    /// `(batch, dims[0])` → `(batch, dims.last())`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (k, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if k < self.relu_layers {
                h = h.relu()?;
            }
        }
        Ok(h)
    }
}
