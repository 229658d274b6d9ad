//! The dynamics learner step (spec §4A.1, §2.6): a PER batch from the lower replay's dynamics
//! tree (P ∝ prio^0.6), the masked / mixup update of [`DynamicsTrainer`], the re-inferred graphs
//! written back to the sampled slots (graph counts −old +new, §2.2) and the new dynamics
//! priorities from the per-variable unmasked NLLs.
//!
//! [`replay_update`] is the whole step; the learner may also run its parts apart
//! ([`train_on_sample`] on one core beside a skill step, then [`write_back_update`]).

use rand::Rng;

use super::UpdateError;
use crate::dynamics::{DynamicsBatch, DynamicsTrainer, UpdateStats};
use crate::replay::{LowerReplay, SampledSlots};

/// One dynamics learner step of §4A.1 on a PER batch of `batch` transitions of `replay`.
pub fn replay_update<R: Rng + ?Sized>(
    trainer: &mut DynamicsTrainer,
    replay: &mut LowerReplay,
    batch: usize,
    rng: &mut R,
) -> Result<UpdateStats, UpdateError> {
    let b = replay.sample_dynamics(batch, rng)?;
    let stats = train_on_sample(trainer, &b)?;
    write_back_update(replay, &b.sampled, &stats)?;
    Ok(stats)
}

/// The update of [`replay_update`] on a batch already drawn from the replay.
pub fn train_on_sample(
    trainer: &mut DynamicsTrainer,
    b: &crate::replay::DynamicsBatch,
) -> Result<UpdateStats, UpdateError> {
    // Actions are checked against the env's action count on ingest (< 256 for every env).
    let actions: Vec<u8> = b.action.iter().map(|&a| a as u8).collect();
    Ok(trainer.update(&DynamicsBatch {
        obs: &b.obs,
        actions: &actions,
        next_obs: &b.next_obs,
    })?)
}

/// Write an update's re-inferred graphs and NLL priorities back to the slots it was drawn from.
pub fn write_back_update(
    replay: &mut LowerReplay,
    sampled: &SampledSlots,
    stats: &UpdateStats,
) -> Result<(), UpdateError> {
    replay.write_back_graphs(sampled, &stats.inference.graphs)?;
    let v = replay.num_vars();
    let errors: Vec<Vec<f32>> = stats
        .inference
        .nll_full
        .chunks_exact(v)
        .map(<[f32]>::to_vec)
        .collect();
    replay.update_dynamics_priorities(sampled, &errors)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::synthetic::random_transitions;
    use crate::dynamics::DynamicsConfig;
    use crate::replay::ReplaySettings;
    use crate::transition::{BatchDims, Skill, TransitionBatch, TransitionFlags, TransitionRecord};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use skild_envs::{EnvSpec, Graph, MAX_TASKS};

    /// `len` random in-range transitions ([`random_transitions`]) on two env streams, each
    /// with the graph `graph(k)`.
    fn random_batch(spec: &EnvSpec, len: usize, graph: impl Fn(usize) -> Graph) -> TransitionBatch {
        let (obs, actions, next) = random_transitions(spec, len, 5);
        let v = spec.num_vars();
        let mut batch = TransitionBatch::with_capacity(0, BatchDims::of(spec), len);
        for k in 0..len {
            batch
                .push(&TransitionRecord {
                    env: (k % 2) as u16,
                    obs: &obs[k * v..(k + 1) * v],
                    next_obs: &next[k * v..(k + 1) * v],
                    action: u16::from(actions[k]),
                    skill: Skill::default(),
                    counter_before: 0,
                    counter_after: 0,
                    graph: graph(k),
                    true_graph: graph(k),
                    rewards: [0.0; MAX_TASKS],
                    task_success: 0,
                    flags: TransitionFlags {
                        option_resample: k < 2,
                        ..TransitionFlags::default()
                    },
                    episode: 0,
                    step: (k / 2) as u32,
                })
                .unwrap();
        }
        batch
    }

    #[test]
    fn an_update_writes_back_inferred_graphs_and_new_priorities_of_its_sample() {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let mut trainer =
            DynamicsTrainer::from_spec(spec, DynamicsConfig::tiny_for_tests(), 3).unwrap();
        let mut replay = LowerReplay::new(spec, ReplaySettings::reference(400, 2)).unwrap();
        replay
            .ingest(&random_batch(spec, 40, |_| Graph::identity(3)))
            .unwrap();
        let slots = replay.num_slots();
        let before: Vec<f64> = (0..slots)
            .map(|s| replay.dynamics_tree().stored(s))
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let stats = replay_update(&mut trainer, &mut replay, 16, &mut rng).unwrap();
        assert_eq!(trainer.updates(), 1);
        assert_eq!(stats.inference.graphs.len(), 16);
        let changed = (0..slots)
            .filter(|&s| replay.dynamics_tree().stored(s) != before[s])
            .count();
        assert!(changed > 0, "the sampled slots got new priorities");
        // The same step in its parts: each sampled slot holds the graph inferred for it (the
        // last draw's, where a slot was drawn twice).
        let b = replay.sample_dynamics(16, &mut rng).unwrap();
        let stats = train_on_sample(&mut trainer, &b).unwrap();
        write_back_update(&mut replay, &b.sampled, &stats).unwrap();
        let mut last = std::collections::HashMap::new();
        for (k, &slot) in b.sampled.slots.iter().enumerate() {
            last.insert(slot, stats.inference.graphs[k]);
        }
        for (slot, inferred) in last {
            assert_eq!(replay.graph(slot), inferred, "slot {slot}");
        }
    }

    #[test]
    fn sampling_by_true_row_counts_nontrivial_rows_and_their_draw_share() {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let names = spec.factor_names();
        let pickup = Graph::parse(
            "agent, action -> agent; agent, printer, action -> printer; table -> table",
            &names,
        )
        .unwrap();
        let mut replay = LowerReplay::new(spec, ReplaySettings::reference(400, 2)).unwrap();
        let batch = random_batch(spec, 48, |k| {
            if k % 3 == 0 {
                pickup
            } else {
                Graph::identity(3)
            }
        });
        replay.ingest(&batch).unwrap();
        let (stored, rows) = replay.dynamics_sampling_by_true_row();
        assert_eq!(stored, 48);
        // Two non-trivial rows on 16 transitions each; new slots share one priority.
        assert_eq!(rows.len(), 2);
        let texts: Vec<String> = rows.iter().map(|r| r.row.to_text(&names)).collect();
        assert!(
            texts.contains(&"agent, action -> agent".to_string()),
            "{texts:?}"
        );
        assert!(texts.contains(&"agent, printer, action -> printer".to_string()));
        for r in &rows {
            assert_eq!(r.transitions, 16);
            assert!((r.draw_share - 1.0 / 3.0).abs() < 1e-12, "{}", r.draw_share);
        }
    }
}
