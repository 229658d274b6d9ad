//! Throughput of the dynamics learner step and of pCMI graph inference on synthetic transitions
//! (for `skild bench dynamics`). The figures depend only on the env's dimensions (factor nvecs,
//! action count), which come from the real env specs.

use std::time::Instant;

use skild_core::dynamics::synthetic::random_transitions;
use skild_core::dynamics::{DynamicsBatch, DynamicsConfig, DynamicsError, DynamicsTrainer};
use skild_envs::EnvSpec;

/// What [`bench_dynamics`] measured for one env.
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicsBench {
    /// Dynamics learner steps per second (each includes the re-inference of its batch).
    pub updates_per_sec: f64,
    /// Transitions per second through the full masked N+2-pass graph inference.
    pub graphs_per_sec: f64,
    /// Updates timed.
    pub updates: u64,
    /// Inference batches timed.
    pub inference_batches: u64,
    /// Worker threads candle's CPU kernels use (`RAYON_NUM_THREADS` / `CANDLE_NUM_THREADS`).
    pub threads: usize,
}

/// Run dynamics updates for `seconds / 2`, then graph inference for `seconds / 2`, on batches of
/// `batch` transitions with the default (reference) config. At least one of each is timed.
/// One update includes the re-inference of its batch's graphs, as in the learner.
pub fn bench_dynamics(
    spec: &EnvSpec,
    batch: usize,
    seconds: f64,
) -> Result<DynamicsBench, DynamicsError> {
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
    let (start, mut batches) = (Instant::now(), 0u64);
    while batches == 0 || start.elapsed().as_secs_f64() < budget {
        trainer.infer(&data)?;
        batches += 1;
    }
    Ok(DynamicsBench {
        updates_per_sec,
        graphs_per_sec: (batches * batch as u64) as f64 / start.elapsed().as_secs_f64(),
        updates,
        inference_batches: batches,
        threads: candle_core::utils::get_num_threads(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zero_budget_times_one_update_and_one_inference_batch() {
        let _alone = crate::MATMUL_TESTS
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let b = bench_dynamics(spec, 8, 0.0).unwrap();
        assert_eq!((b.updates, b.inference_batches), (1, 1));
        assert!(b.updates_per_sec > 0.0 && b.graphs_per_sec > 0.0, "{b:?}");
        assert!(b.threads >= 1);
    }
}
