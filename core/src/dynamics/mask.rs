//! Which input tokens each head sees in each forward pass (`shared/spec/skild.md` §2.1
//! "Masking", "Training-time masking", "Graph inference").
//!
//! A mask holds keep factors (1 = token kept, 0 = its feature zeroed) for several *passes*
//! over the same batch, so that the N+2 pCMI forwards run as one batched forward.

use candle_core::{Device, Tensor};
use rand::Rng;

type Result<T> = candle_core::Result<T>;

/// Keep factors of shape `(heads | 1, tokens, passes, batch | 1)` plus each head's own-token
/// factor `(heads, 1, passes, batch | 1)` (the query input is the head's own token).
#[derive(Debug, Clone)]
pub struct TokenMask {
    keep: Tensor,
    keep_own: Tensor,
    passes: usize,
}

impl TokenMask {
    /// Build from host keep factors `(hk, tokens, passes, bk)` with `hk ∈ {1, heads}`.
    fn from_host(
        keep: Vec<f32>,
        (hk, t, p, bk): (usize, usize, usize, usize),
        heads: usize,
        device: &Device,
    ) -> Result<Self> {
        let mut own = vec![0f32; heads * p * bk];
        for h in 0..heads {
            let src = if hk == 1 { 0 } else { h };
            for q in 0..p * bk {
                own[h * p * bk + q] = keep[(src * t + h) * p * bk + q];
            }
        }
        Ok(TokenMask {
            keep: Tensor::from_vec(keep, (hk, t, p, bk), device)?,
            keep_own: Tensor::from_vec(own, (heads, 1, p, bk), device)?,
            passes: p,
        })
    }

    /// One pass with every token kept.
    pub fn none(heads: usize, tokens: usize, device: &Device) -> Result<Self> {
        Self::from_host(vec![1.0; tokens], (1, tokens, 1, 1), heads, device)
    }

    /// One pass with token `j` masked for all heads and samples (`None` = nothing masked).
    pub fn single(heads: usize, tokens: usize, j: Option<usize>, device: &Device) -> Result<Self> {
        let keep = (0..tokens)
            .map(|t| if Some(t) == j { 0.0 } else { 1.0 })
            .collect();
        Self::from_host(keep, (1, tokens, 1, 1), heads, device)
    }

    /// The N+2 pCMI passes: pass 0 keeps everything, pass 1+j masks token j.
    pub fn cmi_passes(heads: usize, tokens: usize, device: &Device) -> Result<Self> {
        let p = tokens + 1;
        let mut keep = vec![1f32; tokens * p];
        for j in 0..tokens {
            keep[j * p + j + 1] = 0.0;
        }
        Self::from_host(keep, (1, tokens, p, 1), heads, device)
    }

    /// One pass where head h, sample b drops token `dropped[h·batch + b]` (or nothing).
    pub fn per_head_sample(
        heads: usize,
        tokens: usize,
        batch: usize,
        dropped: &[Option<usize>],
        device: &Device,
    ) -> Result<Self> {
        let mut keep = vec![1f32; heads * tokens * batch];
        for h in 0..heads {
            for b in 0..batch {
                if let Some(j) = dropped[h * batch + b] {
                    keep[(h * tokens + j) * batch + b] = 0.0;
                }
            }
        }
        Self::from_host(keep, (heads, tokens, 1, batch), heads, device)
    }

    /// Training-time draw: for every (head, sample) u ~ U{0..2(N+1)−1}; u < N+1 masks token u,
    /// otherwise nothing (so P(no mask) = ½).
    pub fn random_training<R: Rng>(
        heads: usize,
        tokens: usize,
        batch: usize,
        rng: &mut R,
        device: &Device,
    ) -> Result<Self> {
        let dropped: Vec<Option<usize>> = (0..heads * batch)
            .map(|_| {
                let u = rng.random_range(0..2 * tokens);
                (u < tokens).then_some(u)
            })
            .collect();
        Self::per_head_sample(heads, tokens, batch, &dropped, device)
    }

    /// Number of passes.
    pub fn passes(&self) -> usize {
        self.passes
    }

    /// Keep factors `(heads | 1, tokens, passes, batch | 1)`.
    pub fn keep(&self) -> &Tensor {
        &self.keep
    }

    /// Each head's own-token keep factor `(heads, 1, passes, batch | 1)`.
    pub fn keep_own(&self) -> &Tensor {
        &self.keep_own
    }
}
