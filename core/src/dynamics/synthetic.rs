//! Synthetic dynamics transitions of a real env's dimensions, for tests and benchmarks: the
//! values are pseudo-random, the shapes and ranges those the model's encoding accepts.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skild_envs::EnvSpec;

/// `batch` transitions `(obs, actions, next_obs)` in compact form: uniform states and actions;
/// each variable changes with probability ¼.
pub fn random_transitions(spec: &EnvSpec, batch: usize, seed: u64) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cards = spec.var_cardinalities();
    let (mut obs, mut next) = (
        Vec::with_capacity(batch * cards.len()),
        Vec::with_capacity(batch * cards.len()),
    );
    for _ in 0..batch {
        for &c in &cards {
            let x = rng.random_range(0..c);
            obs.push(x);
            next.push(if rng.random_bool(0.25) {
                rng.random_range(0..c)
            } else {
                x
            });
        }
    }
    let actions = (0..batch)
        .map(|_| rng.random_range(0..spec.num_actions() as u8))
        .collect();
    (obs, actions, next)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_transitions_have_the_env_shapes_and_ranges() {
        let spec = skild_envs::spec_of("cleaning_car").unwrap();
        let (obs, actions, next) = random_transitions(spec, 4, 0);
        assert_eq!((obs.len(), actions.len(), next.len()), (72, 4, 72));
        let cards = spec.var_cardinalities();
        for (k, (&o, &n)) in obs.iter().zip(&next).enumerate() {
            let c = cards[k % cards.len()];
            assert!(o < c && n < c, "variable {k}: {o}, {n} of {c}");
        }
        assert!(actions.iter().all(|&a| (a as usize) < spec.num_actions()));
    }
}
