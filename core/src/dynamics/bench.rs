//! Throughput of the dynamics learner step and of pCMI graph inference on synthetic transitions
//! (for `skild bench dynamics`). The figures depend only on the env's dimensions (factor nvecs,
//! action count), so [`PRINTER_DIMS`], [`CLEANING_CAR_DIMS`] and [`MINECRAFT_DIMS`] stand in for the
//! envs (`shared/spec/envs.md` §2.2, §4.2, §5.3).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skild_envs::EnvSpec;

use super::{DynamicsBatch, DynamicsConfig, DynamicsError, DynamicsTrainer};

/// Synthetic transitions: uniform states and actions; each variable changes with probability ¼.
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

/// Run dynamics updates for `seconds / 2`, then graph inference for `seconds / 2`, on batches of
/// `batch` transitions with the default (reference) config. Returns (updates/s, graphs/s).
/// One update includes the re-inference of its batch's graphs, as in the learner.
pub fn bench_dynamics(
    spec: &EnvSpec,
    batch: usize,
    seconds: f64,
) -> Result<(f64, f64), DynamicsError> {
    let cfg = DynamicsConfig {
        batch_size: batch,
        ..DynamicsConfig::default()
    };
    let mut trainer = DynamicsTrainer::from_spec(spec, cfg, 0)?;
    let (obs, actions, next_obs) = random_transitions(spec, batch, 1);
    let data = DynamicsBatch {
        obs: &obs,
        actions: &actions,
        next_obs: &next_obs,
    };
    trainer.update(&data)?; // warm-up (allocations, thread pool)
    let budget = seconds / 2.0;
    let (start, mut updates) = (Instant::now(), 0u64);
    while updates == 0 || start.elapsed().as_secs_f64() < budget {
        trainer.update(&data)?;
        updates += 1;
    }
    let updates_per_sec = updates as f64 / start.elapsed().as_secs_f64();
    let (start, mut graphs) = (Instant::now(), 0u64);
    while graphs == 0 || start.elapsed().as_secs_f64() < budget {
        trainer.infer(&data)?;
        graphs += batch as u64;
    }
    Ok((
        updates_per_sec,
        graphs as f64 / start.elapsed().as_secs_f64(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_transitions_have_the_env_shapes() {
        let spec = skild_envs::spec_of("cleaning_car").unwrap();
        let (obs, actions, next) = random_transitions(spec, 4, 0);
        assert_eq!((obs.len(), actions.len(), next.len()), (72, 4, 72));
    }
}
