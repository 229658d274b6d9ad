//! pCMI on a toy factored system with a known local dependency structure (spec §2.1): after a
//! few hundred training steps of a small model, every transition's inferred graph equals the
//! ground-truth local graph.
//!
//! Toy system (factors f0 ∈ {0,1,2}, f1 ∈ {0,1}, f2 ∈ {0,1,2}; actions 0..2):
//! - f0' = f0 + 1 mod 3 if a = 0, else f0         → changed rows: {f0, action}
//! - f1' = 1 − f1 if f0 = 2, else f1             → changed rows: {f0, f1}
//! - f2' = f1 if a = 1, else f2                  → changed rows: {f1, action}
//!
//! Unchanged factors get the self-only row.

use skild_core::dynamics::{DynamicsBatch, DynamicsConfig, DynamicsTrainer, TokenLayout};
use skild_envs::Graph;

const ACTION: u32 = 1 << 3;

fn step(s: [u8; 3], a: u8) -> ([u8; 3], Graph) {
    let mut next = s;
    let mut g = Graph::identity(3);
    if a == 0 {
        next[0] = (s[0] + 1) % 3;
        g.set_row(0, 1 | ACTION);
    }
    if s[0] == 2 {
        next[1] = 1 - s[1];
        g.set_row(1, 0b011);
    }
    if a == 1 && s[2] != s[1] {
        next[2] = s[1];
        g.set_row(2, 0b010 | ACTION);
    }
    (next, g)
}

#[test]
fn training_recovers_the_toy_local_dependencies_exactly() {
    let (mut obs, mut actions, mut next_obs, mut truth) = (vec![], vec![], vec![], vec![]);
    for f0 in 0..3 {
        for f1 in 0..2 {
            for f2 in 0..3 {
                for a in 0..3 {
                    let (next, g) = step([f0, f1, f2], a);
                    obs.extend([f0, f1, f2]);
                    next_obs.extend(next);
                    actions.push(a);
                    truth.push(g);
                }
            }
        }
    }
    let layout = TokenLayout::from_nvecs(&[vec![3], vec![2], vec![3]], 3);
    let cfg = DynamicsConfig {
        feature_fc_dims: vec![32, 32],
        attn_dim: 8,
        num_heads: 4,
        attn_out_dim: 32,
        post_fc_dims: vec![32, 32],
        lr: 3e-3,
        // Mixup (soft targets) slows the sharpening a tiny test budget needs; masking stays on.
        mixup_alpha: 0.0,
        ..DynamicsConfig::default()
    };
    let mut trainer = DynamicsTrainer::new(layout, cfg, 7).unwrap();
    let batch = DynamicsBatch {
        obs: &obs,
        actions: &actions,
        next_obs: &next_obs,
    };
    // Every update sees each transition 4 times, each copy with its own random input mask.
    let (obs4, actions4, next4) = (obs.repeat(4), actions.repeat(4), next_obs.repeat(4));
    let train = DynamicsBatch {
        obs: &obs4,
        actions: &actions4,
        next_obs: &next4,
    };
    let first = trainer.update(&train).unwrap();
    let mut last = first.clone();
    for _ in 0..400 {
        last = trainer.update(&train).unwrap();
        assert!(!last.skipped);
    }
    assert!(
        last.loss < first.loss / 2.0,
        "loss {} → {}",
        first.loss,
        last.loss
    );
    let inferred = trainer.infer(&batch).unwrap();
    let wrong: Vec<(usize, Graph, Graph)> = (0..truth.len())
        .filter(|&k| inferred.graphs[k] != truth[k])
        .map(|k| (k, inferred.graphs[k], truth[k]))
        .collect();
    assert!(
        wrong.is_empty(),
        "{} of {} graphs wrong (index, inferred, truth): {wrong:?}",
        wrong.len(),
        truth.len()
    );
}
