//! The per-factor-head attention dynamics model (`shared/spec/skild.md` §2.1 "Architecture").
//!
//! For every output head h (one per factor) and input token j (N factors + action): an own
//! encoder MLP with ReLU after every layer → feature `f[h,j]`. Masking multiplies a token's
//! *feature* by 0 (the token stays, with its positional encoding). One multi-head attention per
//! head, weights shared across positions and without biases: sinusoidal PE is added to the query
//! and key inputs (values come from the PE-augmented keys), scaled dot-product softmax over the
//! N+1 keys, output projection, residual with the query input (without PE), post-FC MLP with a
//! second residual. Head h reads only its own position h, then a linear predictor to L logits.
//!
//! # How the masked passes stay cheap
//! Projections are linear, so for a token kept with factor `k ∈ {0,1}`:
//! `(k·f + pe)·W = k·(f·W) + pe·W`. The encoder and the q/k/v projections therefore run once per
//! transition, and any number of mask patterns ("passes") only re-weight the attention scores and
//! values. Only query position h is computed for head h (other positions are discarded by the
//! reference). Results equal the reference's masked-input forward up to float reassociation.
//!
//! Parameter names and shapes are the reference's (`DynamicsGrad` state dict), so its weights
//! load 1:1: `saz_feature_{weights,biases}.{l}`, `attns.0.{query,key,value,proj}_weight`,
//! `attns.0.post_fc_{weights,biases}.{l}`, `predictor_{weights,biases}.{l}`.

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{Init, VarBuilder};

use super::config::DynamicsConfig;
use super::encoding::{TokenLayout, INVALID_LOGIT};
use super::mask::TokenMask;

type Result<T> = candle_core::Result<T>;

/// One batched linear layer: weight `(heads, [tokens,] in, out)`, bias `(heads, [tokens,] 1, out)`.
#[derive(Debug, Clone)]
struct Layer {
    w: Tensor,
    b: Tensor,
}

/// Encoder features of one batch, computed once and reused by every mask pass.
#[derive(Debug, Clone)]
pub struct Features {
    /// `(heads, batch, feat)`: each head's feature of its own factor token (the query input).
    own: Tensor,
    /// `(heads, tokens, batch, embed)`: unmasked keys without PE.
    keys: Tensor,
    /// `(heads, tokens, batch, embed)`: unmasked values without PE.
    values: Tensor,
    /// `(heads, batch, embed)`: scaled queries without PE.
    queries: Tensor,
    batch: usize,
}

/// The dynamics network (`DynamicsGrad` with `pred_granularity = factor`).
#[derive(Debug, Clone)]
pub struct DynamicsModel {
    layout: TokenLayout,
    heads: usize,
    tokens: usize,
    attn_heads: usize,
    attn_dim: usize,
    encoder: Vec<Layer>,
    query_w: Tensor,
    key_w: Tensor,
    value_w: Tensor,
    proj_w: Tensor,
    post_fc: Vec<Layer>,
    predictor: Vec<Layer>,
    /// `(tokens, feat)` positional encoding of the token positions.
    pe: Tensor,
    /// `(heads, feat)`: PE row of each head's own position.
    pe_own: Tensor,
    own_index: Tensor,
    gather_index: Tensor,
    /// `(embed, attn_heads)`: 1 where embed column e belongs to attention head n.
    head_blocks: Tensor,
    device: Device,
}

/// Sinusoidal positional encoding rows `(positions, dim)`: `pe[p, 2i] = sin(p·10000^(−2i/d))`,
/// `pe[p, 2i+1] = cos(p·10000^(−2i/d))` (reference `PositionalEncoding`).
pub fn positional_encoding(positions: usize, dim: usize) -> Vec<f32> {
    let mut pe = vec![0f32; positions * dim];
    for p in 0..positions {
        for i in (0..dim).step_by(2) {
            let div = (i as f64 * -(10000f64.ln()) / dim as f64).exp();
            pe[p * dim + i] = (p as f64 * div).sin() as f32;
            if i + 1 < dim {
                pe[p * dim + i + 1] = (p as f64 * div).cos() as f32;
            }
        }
    }
    pe
}

fn uniform(bound: f64) -> Init {
    Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

impl DynamicsModel {
    /// Build (or load) the weights through `vb` with the reference initialisation:
    /// encoder and predictor U(±1/√fan_in) for weights and biases, q/k/v U(±1/√attn_dim),
    /// projection U(±1/√attn_out_dim), post-FC U(±1/√width) with zero biases.
    pub fn new(vb: VarBuilder, cfg: &DynamicsConfig, layout: &TokenLayout) -> Result<Self> {
        let (h, t) = (layout.num_factors, layout.num_tokens());
        let device = vb.device().clone();
        let mut encoder = vec![];
        let mut in_dim = layout.token_dim;
        for (l, &out) in cfg.feature_fc_dims.iter().enumerate() {
            let bound = 1.0 / (in_dim as f64).sqrt();
            let w = vb.pp("saz_feature_weights").get_with_hints(
                (h, t, in_dim, out),
                &l.to_string(),
                uniform(bound),
            )?;
            let b = vb.pp("saz_feature_biases").get_with_hints(
                (h, t, 1, out),
                &l.to_string(),
                uniform(bound),
            )?;
            encoder.push(Layer { w, b });
            in_dim = out;
        }
        let feat = in_dim;
        let embed = cfg.embed_dim();
        let attn = vb.pp("attns").pp("0");
        let qkv_bound = 1.0 / (cfg.attn_dim as f64).sqrt();
        let query_w =
            attn.get_with_hints((h, 1, feat, embed), "query_weight", uniform(qkv_bound))?;
        let key_w = attn.get_with_hints((h, 1, feat, embed), "key_weight", uniform(qkv_bound))?;
        let value_w =
            attn.get_with_hints((h, 1, feat, embed), "value_weight", uniform(qkv_bound))?;
        let proj_bound = 1.0 / (cfg.attn_out_dim as f64).sqrt();
        let proj_w = attn.get_with_hints(
            (h, 1, embed, cfg.attn_out_dim),
            "proj_weight",
            uniform(proj_bound),
        )?;
        let mut post_fc = vec![];
        let mut in_dim = cfg.attn_out_dim;
        for (l, &out) in cfg.post_fc_dims.iter().enumerate() {
            let bound = 1.0 / (out as f64).sqrt();
            let w = attn.pp("post_fc_weights").get_with_hints(
                (h, 1, in_dim, out),
                &l.to_string(),
                uniform(bound),
            )?;
            let b = attn.pp("post_fc_biases").get_with_hints(
                (h, 1, 1, out),
                &l.to_string(),
                Init::Const(0.0),
            )?;
            post_fc.push(Layer { w, b });
            in_dim = out;
        }
        let mut predictor = vec![];
        let widths = cfg
            .predictor_fc_dims
            .iter()
            .copied()
            .chain([layout.logit_dim]);
        for (l, out) in widths.enumerate() {
            let bound = 1.0 / (in_dim as f64).sqrt();
            let w = vb.pp("predictor_weights").get_with_hints(
                (h, in_dim, out),
                &l.to_string(),
                uniform(bound),
            )?;
            let b = vb.pp("predictor_biases").get_with_hints(
                (h, 1, out),
                &l.to_string(),
                uniform(bound),
            )?;
            predictor.push(Layer { w, b });
            in_dim = out;
        }
        let own: Vec<u32> = (0..h).map(|i| (i * t + i) as u32).collect();
        let own_index = Tensor::from_vec(own, h, &device)?;
        let gather = layout.logit_gather_index();
        let gather_index = Tensor::from_vec(gather.clone(), gather.len(), &device)?;
        let pe = Tensor::from_vec(positional_encoding(t, feat), (t, feat), &device)?;
        let pe_own = pe.narrow(0, 0, h)?;
        let blocks: Vec<f32> = (0..embed * cfg.num_heads)
            .map(|i| {
                f32::from(u8::from(
                    i / cfg.num_heads / cfg.attn_dim == i % cfg.num_heads,
                ))
            })
            .collect();
        let head_blocks = Tensor::from_vec(blocks, (embed, cfg.num_heads), &device)?;
        Ok(DynamicsModel {
            layout: layout.clone(),
            heads: h,
            tokens: t,
            attn_heads: cfg.num_heads,
            attn_dim: cfg.attn_dim,
            encoder,
            query_w: query_w.reshape((h, feat, embed))?,
            key_w: key_w.reshape((h, feat, embed))?,
            value_w: value_w.reshape((h, feat, embed))?,
            proj_w: proj_w.reshape((h, embed, cfg.attn_out_dim))?,
            post_fc,
            predictor,
            pe,
            pe_own,
            own_index,
            gather_index,
            head_blocks,
            device,
        })
    }

    /// The token layout the model was built for.
    pub fn layout(&self) -> &TokenLayout {
        &self.layout
    }

    /// Device of the weights.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Run the per-(head, input) encoders and the q/k/v projections once:
    /// `tokens (batch, N+1, D_in)` → [`Features`].
    pub fn features(&self, tokens: &Tensor) -> Result<Features> {
        let (h, t) = (self.heads, self.tokens);
        let (batch, _, d_in) = tokens.dims3()?;
        // (N+1, batch, D_in) shared by all heads → (heads·tokens, batch, D_in)
        let x = tokens
            .transpose(0, 1)?
            .unsqueeze(0)?
            .broadcast_as((h, t, batch, d_in))?
            .contiguous()?;
        let mut x = x.reshape((h * t, batch, d_in))?;
        for layer in &self.encoder {
            let (_, _, i, o) = layer.w.dims4()?;
            let w = layer.w.reshape((h * t, i, o))?;
            let b = layer.b.reshape((h * t, 1, o))?;
            x = x.matmul(&w)?.broadcast_add(&b)?.relu()?;
        }
        let feat = x.dim(2)?;
        let own = x.index_select(&self.own_index, 0)?; // (heads, batch, feat)
        let flat = x.reshape((h, t * batch, feat))?;
        let embed = self.attn_heads * self.attn_dim;
        let keys = flat.matmul(&self.key_w)?.reshape((h, t, batch, embed))?;
        let values = flat.matmul(&self.value_w)?.reshape((h, t, batch, embed))?;
        let scale = 1.0 / (self.attn_dim as f64).sqrt();
        let queries = (own.matmul(&self.query_w)? * scale)?;
        Ok(Features {
            own,
            keys,
            values,
            queries,
            batch,
        })
    }

    /// Logits `(heads, passes, batch, L)` of every mask pass of `mask` over precomputed features.
    pub fn forward_features(&self, f: &Features, mask: &TokenMask) -> Result<Tensor> {
        let (h, t, nh, ad) = (self.heads, self.tokens, self.attn_heads, self.attn_dim);
        let (b, p) = (f.batch, mask.passes());
        let embed = nh * ad;
        let scale = 1.0 / (ad as f64).sqrt();
        let (pe, pe_own) = (&self.pe, &self.pe_own);
        let pe_b = pe
            .unsqueeze(0)?
            .broadcast_as((h, t, pe.dim(1)?))?
            .contiguous()?;
        let key_pe = pe_b.matmul(&self.key_w)?.reshape((h, t, 1, nh, ad))?; // (heads, tokens, 1, nh, ad)
        let value_pe = pe_b.matmul(&self.value_w)?; // (heads, tokens, embed)
        let query_pe =
            (pe_own.unsqueeze(1)?.matmul(&self.query_w)? * scale)?.reshape((h, 1, 1, nh, ad))?;

        let q = f.queries.reshape((h, 1, b, nh, ad))?;
        let k = f.keys.reshape((h, t, b, nh, ad))?;
        // Score terms (heads, tokens, batch, nh): feature·feature, pe·feature, feature·pe, pe·pe.
        let s_ff = q.broadcast_mul(&k)?.sum(4)?.unsqueeze(2)?;
        // The PE cross terms as matmuls with block-diagonal PE matrices (block n = attention
        // head n), which avoids materialising (heads, tokens, batch, embed) products.
        let blocks = self.head_blocks.unsqueeze(0)?; // (1, embed, nh)
        let query_pe_bd = query_pe.reshape((h, embed, 1))?.broadcast_mul(&blocks)?;
        let s_pf = f
            .keys
            .reshape((h, t * b, embed))?
            .matmul(&query_pe_bd)?
            .reshape((h, t, 1, b, nh))?;
        let key_pe_bd = key_pe
            .reshape((h, t, embed))?
            .transpose(1, 2)?
            .unsqueeze(3)?
            .broadcast_mul(&blocks.unsqueeze(2)?)? // (heads, embed, tokens, nh)
            .reshape((h, embed, t * nh))?;
        let s_fp = f
            .queries
            .matmul(&key_pe_bd)?
            .reshape((h, b, t, nh))?
            .permute((0, 2, 1, 3))?
            .unsqueeze(2)?;
        let s_pp = query_pe.broadcast_mul(&key_pe)?.sum(4)?.unsqueeze(2)?;
        let keep = mask.keep().unsqueeze(4)?; // (H|1, tokens, passes, B|1, 1)
        let keep_own = mask.keep_own().unsqueeze(4)?; // (heads, 1, passes, B|1, 1)
                                                      // (heads, tokens, passes, batch, nh)
        let scores = keep
            .broadcast_mul(&keep_own.broadcast_mul(&s_ff)?.broadcast_add(&s_pf)?)?
            .broadcast_add(&keep_own.broadcast_mul(&s_fp)?.broadcast_add(&s_pp)?)?;
        let attn = candle_nn::ops::softmax(&scores, 1)?;

        // Σ_t attn·keep·v_feature: batched over (head, sample, attention head).
        let w_feat = attn
            .broadcast_mul(&keep)?
            .permute((0, 3, 4, 2, 1))?
            .contiguous()?
            .reshape((h * b * nh, p, t))?;
        let v = f
            .values
            .reshape((h, t, b, nh, ad))?
            .permute((0, 2, 3, 1, 4))?
            .contiguous()?
            .reshape((h * b * nh, t, ad))?;
        let out_feat = w_feat
            .matmul(&v)?
            .reshape((h, b, nh, p, ad))?
            .permute((0, 3, 1, 2, 4))?;
        // Σ_t attn·v_pe: batched over (head, attention head).
        let w_pe = attn
            .permute((0, 4, 2, 3, 1))?
            .contiguous()?
            .reshape((h * nh, p * b, t))?;
        let v_pe = value_pe
            .reshape((h, t, nh, ad))?
            .permute((0, 2, 1, 3))?
            .contiguous()?
            .reshape((h * nh, t, ad))?;
        let out_pe = w_pe
            .matmul(&v_pe)?
            .reshape((h, nh, p, b, ad))?
            .permute((0, 2, 3, 1, 4))?;
        let out = (out_feat + out_pe)?.reshape((h, p * b, embed))?;

        // Projection + residual with the (masked) query input, no PE.
        let own = f.own.unsqueeze(1)?; // (heads, 1, batch, feat)
        let residual = mask
            .keep_own()
            .reshape((h, p, mask.keep_own().dim(3)?, 1))?
            .broadcast_mul(&own)?;
        let residual =
            residual
                .broadcast_as((h, p, b, own.dim(3)?))?
                .reshape((h, p * b, own.dim(3)?))?;
        let mut x = (out.matmul(&self.proj_w)? + residual)?;
        if !self.post_fc.is_empty() {
            let mut y = x.clone();
            for (l, layer) in self.post_fc.iter().enumerate() {
                let (_, _, i, o) = layer.w.dims4()?;
                y = y
                    .matmul(&layer.w.reshape((h, i, o))?)?
                    .broadcast_add(&layer.b.reshape((h, 1, o))?)?;
                if l + 1 < self.post_fc.len() {
                    y = y.relu()?;
                }
            }
            x = (y + x)?;
        }
        for (l, layer) in self.predictor.iter().enumerate() {
            x = x.matmul(&layer.w)?.broadcast_add(&layer.b)?;
            if l + 1 < self.predictor.len() {
                x = x.relu()?;
            }
        }
        x.reshape((h, p, b, self.layout.logit_dim))
    }

    /// Logits `(heads, passes, batch, L)` of `tokens (batch, N+1, D_in)` under `mask`.
    pub fn forward(&self, tokens: &Tensor, mask: &TokenMask) -> Result<Tensor> {
        self.forward_features(&self.features(tokens)?, mask)
    }

    /// Per-variable log-probabilities `(passes·batch, V, var_longest)` from head logits
    /// `(heads, passes, batch, L)`; invalid classes get probability 0.
    pub fn log_probs(&self, logits: &Tensor) -> Result<Tensor> {
        let (h, p, b, l) = logits.dims4()?;
        let rows = logits
            .permute((1, 2, 0, 3))?
            .contiguous()?
            .reshape((p * b, h * l))?;
        let pad = Tensor::full(INVALID_LOGIT, (p * b, 1), &self.device)?;
        let rows = Tensor::cat(&[&rows, &pad], 1)?;
        let gathered = rows.index_select(&self.gather_index, 1)?;
        let per_var = gathered.reshape((p * b, self.layout.num_vars(), self.layout.var_longest))?;
        candle_nn::ops::log_softmax(&per_var, D::Minus1)
    }

    /// Per-variable cross-entropy `(passes, batch, V)` of log-probs against targets
    /// `(batch, V, var_longest)` (one-hot or mixed).
    pub fn cross_entropy(&self, log_probs: &Tensor, targets: &Tensor) -> Result<Tensor> {
        let (b, v, w) = targets.dims3()?;
        let p = log_probs.dim(0)? / b;
        let lp = log_probs.reshape((p, b, v, w))?;
        lp.broadcast_mul(&targets.unsqueeze(0)?)?.sum(3)?.neg()
    }

    /// dtype of all weights (f32).
    pub fn dtype(&self) -> DType {
        DType::F32
    }
}
