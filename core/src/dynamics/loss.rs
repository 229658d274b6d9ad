//! Training objective of the dynamics model (`shared/spec/skild.md` §2.1 "Loss",
//! "Training-time masking", "Mixup"; §4A.1).
//!
//! loss = mean over the batch of Σ_variables CE(p(s'_v | masked s, a), target_v), where every
//! (head, sample) independently drops one uniformly chosen input with probability ½ and, for
//! discrete envs, inputs and targets are mixed: x ← λ·x + (1−λ)·x_π, λ ~ Beta(α, α) per sample,
//! π a random permutation of the batch.

use candle_core::Tensor;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_distr::{Beta, Distribution};

use super::mask::TokenMask;
use super::model::DynamicsModel;

type Result<T> = candle_core::Result<T>;

/// Σ over variables of the cross-entropy, mean over the batch: a scalar tensor.
/// `tokens (batch, N+1, D_in)`, `targets (batch, V, var_longest)`, `mask` with one pass.
pub fn prediction_loss(
    model: &DynamicsModel,
    tokens: &Tensor,
    targets: &Tensor,
    mask: &TokenMask,
) -> Result<Tensor> {
    let logits = model.forward(tokens, mask)?;
    let ce = model.cross_entropy(&model.log_probs(&logits)?, targets)?; // (1, batch, V)
    ce.sum(2)?.mean_all()
}

/// Mix rows in place: `row_b ← λ_b·row_b + (1−λ_b)·row_{π(b)}` for both tokens and targets
/// (rows of `token_row` and `target_row` values). The source rows are the unmixed originals.
pub fn mixup_in_place(
    tokens: &mut [f32],
    targets: &mut [f32],
    token_row: usize,
    target_row: usize,
    lambdas: &[f32],
    perm: &[usize],
) {
    for (data, row) in [(tokens, token_row), (targets, target_row)] {
        let original = data.to_vec();
        for (b, (&lambda, &src)) in lambdas.iter().zip(perm).enumerate() {
            let (dst, other) = (
                &mut data[b * row..(b + 1) * row],
                &original[src * row..(src + 1) * row],
            );
            for (x, &y) in dst.iter_mut().zip(other) {
                *x = lambda * *x + (1.0 - lambda) * y;
            }
        }
    }
}

/// Draw the mixup coefficients λ_b ~ Beta(α, α) and the permutation π for a batch.
pub fn draw_mixup<R: Rng>(batch: usize, alpha: f64, rng: &mut R) -> (Vec<f32>, Vec<usize>) {
    let beta = Beta::new(alpha, alpha).expect("mixup alpha validated positive");
    let lambdas = (0..batch).map(|_| beta.sample(rng) as f32).collect();
    let mut perm: Vec<usize> = (0..batch).collect();
    perm.shuffle(rng);
    (lambdas, perm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{init::SeededInit, DynamicsConfig, TokenLayout};
    use candle_core::Device;
    use candle_nn::VarMap;
    use rand::SeedableRng;

    fn tiny() -> (DynamicsModel, TokenLayout) {
        let cfg = DynamicsConfig {
            feature_fc_dims: vec![4],
            attn_dim: 2,
            num_heads: 2,
            attn_out_dim: 4,
            post_fc_dims: vec![4],
            ..DynamicsConfig::default()
        };
        let layout = TokenLayout::from_nvecs(&[vec![2], vec![3]], 2);
        let map = VarMap::new();
        let model = DynamicsModel::new(SeededInit::var_builder(&map, 3), &cfg, &layout).unwrap();
        (model, layout)
    }

    #[test]
    fn loss_is_the_mean_over_samples_of_summed_variable_cross_entropy() {
        let (model, layout) = tiny();
        let dev = Device::Cpu;
        let (obs, act, next) = ([1u8, 2, 0, 0], [1u8, 0], [0u8, 2, 1, 1]);
        let (mut tok, mut tgt) = (vec![], vec![]);
        layout.encode_tokens(&obs, &act, &mut tok);
        layout.encode_targets(&next, &mut tgt);
        let tokens = Tensor::from_vec(tok, (2, 3, 3), &dev).unwrap();
        let targets = Tensor::from_vec(tgt, (2, 2, 3), &dev).unwrap();
        let mask = TokenMask::none(2, 3, &dev).unwrap();
        let loss: f32 = prediction_loss(&model, &tokens, &targets, &mask)
            .unwrap()
            .to_scalar()
            .unwrap();
        // Hand computation from the raw logits: head h's first nvec_h logits form variable h.
        let logits: Vec<f32> = model
            .forward(&tokens, &mask)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let l = layout.logit_dim; // 3; logits (heads=2, passes=1, batch=2, 3)
        let ce = |h: usize, b: usize, target: usize| {
            let row = &logits[(h * 2 + b) * l..(h * 2 + b) * l + layout.var_card[h]];
            let lse = row.iter().map(|x| x.exp()).sum::<f32>().ln();
            lse - row[target]
        };
        let expect = ((ce(0, 0, 0) + ce(1, 0, 2)) + (ce(0, 1, 1) + ce(1, 1, 1))) / 2.0;
        assert!((loss - expect).abs() < 1e-5, "loss {loss} vs hand {expect}");
    }

    #[test]
    fn mixup_mixes_rows_with_their_permuted_partner() {
        let mut tokens = vec![1.0, 0.0, 0.0, 1.0];
        let mut targets = vec![0.0, 1.0, 1.0, 0.0];
        mixup_in_place(&mut tokens, &mut targets, 2, 2, &[0.25, 1.0], &[1, 0]);
        assert_eq!(tokens, vec![0.25, 0.75, 0.0, 1.0]);
        assert_eq!(targets, vec![0.75, 0.25, 1.0, 0.0]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (lambdas, mut perm) = draw_mixup(64, 0.5, &mut rng);
        assert!(lambdas.iter().all(|&l| (0.0..=1.0).contains(&l)));
        // Beta(½, ½) is U-shaped: most mass near 0 and 1.
        assert!(
            lambdas
                .iter()
                .filter(|&&l| !(0.1..=0.9).contains(&l))
                .count()
                > 20
        );
        perm.sort();
        assert_eq!(perm, (0..64).collect::<Vec<_>>());
    }
}
