//! Hyperparameters of the dynamics model, its training and pCMI graph inference
//! (`shared/spec/skild.md` §2.1, §5.1 `dynamics.grad`). Defaults are the reference config's.
//!
//! Fixed by the reference config and therefore not exposed: one attention layer
//! (`num_attns = 1`), residual connections on, weights shared across token positions
//! (`share_weight_across_kqv = true`), no attention biases, `pred_granularity = factor`,
//! `local_causality_type = cmi`.

use serde::{Deserialize, Serialize};
use skild_config_derive::ConfigDocs;

use super::DynamicsError;

/// Every tunable of the learned dynamics model. Loaded from TOML with unknown keys rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ConfigDocs)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsConfig {
    /// Widths of the per-(head, input) encoder MLP; ReLU after every layer. Last = attention width.
    pub feature_fc_dims: Vec<usize>,
    /// Dimension of one attention head (queries/keys/values), `attn_dim`.
    pub attn_dim: usize,
    /// Number of attention heads; embed width = `num_heads · attn_dim`.
    pub num_heads: usize,
    /// Output width of the attention projection (must equal the encoder output for the residual).
    pub attn_out_dim: usize,
    /// Post-attention MLP widths (ReLU between layers, none after); last = `attn_out_dim`.
    pub post_fc_dims: Vec<usize>,
    /// Hidden widths of the per-head predictor before its final linear layer (reference: none).
    pub predictor_fc_dims: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Global gradient-norm clip.
    pub grad_clip_norm: f64,
    /// Mixup Beta(α, α) parameter; 0 disables mixup.
    pub mixup_alpha: f64,
    /// ε: an edge is kept when the factor pCMI is strictly greater than this.
    pub cmi_threshold: f32,
    /// A factor is mispredicted when any of its variables has unmasked NLL ≥ this.
    pub classification_correct_threshold: f32,
    /// Transitions per dynamics update (`train.dynamics_batch_size`).
    pub batch_size: usize,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        DynamicsConfig {
            feature_fc_dims: vec![128, 128],
            attn_dim: 32,
            num_heads: 4,
            attn_out_dim: 128,
            post_fc_dims: vec![128, 128],
            predictor_fc_dims: vec![],
            lr: 3e-4,
            grad_clip_norm: 5.0,
            mixup_alpha: 0.5,
            cmi_threshold: 0.02,
            classification_correct_threshold: 0.05,
            batch_size: 128,
        }
    }
}

impl DynamicsConfig {
    /// A model small enough for unit tests (8-wide layers, 2 heads of 4), batch 16.
    #[cfg(test)]
    pub(crate) fn tiny_for_tests() -> Self {
        DynamicsConfig {
            feature_fc_dims: vec![8],
            attn_dim: 4,
            num_heads: 2,
            attn_out_dim: 8,
            post_fc_dims: vec![8],
            batch_size: 16,
            ..DynamicsConfig::default()
        }
    }

    /// Parse a TOML table (unknown keys are an error) and validate it.
    pub fn from_toml(text: &str) -> Result<Self, DynamicsError> {
        let cfg: DynamicsConfig =
            toml::from_str(text).map_err(|e| DynamicsError::ConfigParse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Embed width of the attention (`num_heads · attn_dim`).
    pub fn embed_dim(&self) -> usize {
        self.num_heads * self.attn_dim
    }

    /// Check the width constraints the residual connections impose.
    pub fn validate(&self) -> Result<(), DynamicsError> {
        let bad = |field: &'static str, value: String, why: &str| {
            Err(DynamicsError::Config {
                field,
                value,
                why: why.to_string(),
            })
        };
        match self.feature_fc_dims.last() {
            None => return bad("feature_fc_dims", "[]".into(), "needs at least one layer"),
            Some(&d) if d != self.attn_out_dim => {
                return bad(
                    "feature_fc_dims",
                    format!("{:?}", self.feature_fc_dims),
                    "last width must equal attn_out_dim (residual)",
                )
            }
            _ => {}
        }
        if let Some(&d) = self.post_fc_dims.last() {
            if d != self.attn_out_dim {
                return bad(
                    "post_fc_dims",
                    format!("{:?}", self.post_fc_dims),
                    "last width must equal attn_out_dim (residual)",
                );
            }
        }
        for (field, dims) in [
            ("feature_fc_dims", &self.feature_fc_dims),
            ("post_fc_dims", &self.post_fc_dims),
            ("predictor_fc_dims", &self.predictor_fc_dims),
        ] {
            if dims.contains(&0) {
                return bad(field, format!("{dims:?}"), "widths must be positive");
            }
        }
        if self.attn_dim == 0 || self.num_heads == 0 || self.attn_out_dim == 0 {
            return bad(
                "attn_dim/num_heads/attn_out_dim",
                format!("{}/{}/{}", self.attn_dim, self.num_heads, self.attn_out_dim),
                "must be positive",
            );
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", self.lr.to_string(), "must be positive and finite");
        }
        if self.grad_clip_norm.is_nan() || self.grad_clip_norm <= 0.0 {
            return bad(
                "grad_clip_norm",
                self.grad_clip_norm.to_string(),
                "must be positive",
            );
        }
        if !(self.mixup_alpha >= 0.0 && self.mixup_alpha.is_finite()) {
            return bad(
                "mixup_alpha",
                self.mixup_alpha.to_string(),
                "must be ≥ 0 and finite",
            );
        }
        if self.batch_size == 0 {
            return bad("batch_size", "0".into(), "must be positive");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_reference_config_and_toml_rejects_unknown_keys() {
        let cfg = DynamicsConfig::default();
        assert_eq!(cfg.embed_dim(), 128);
        assert!(cfg.validate().is_ok());
        let parsed = DynamicsConfig::from_toml("lr = 0.001\ncmi_threshold = 0.05").unwrap();
        assert_eq!(parsed.lr, 0.001);
        assert_eq!(parsed.batch_size, 128);
        let err = DynamicsConfig::from_toml("learning_rate = 0.1").unwrap_err();
        assert!(err.to_string().contains("learning_rate"), "{err}");
        let err = DynamicsConfig::from_toml("post_fc_dims = [64]").unwrap_err();
        assert!(err.to_string().contains("post_fc_dims"), "{err}");
    }
}
