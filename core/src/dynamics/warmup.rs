//! The dynamics warm-up's data path as the spec runs it (`shared/spec/skild.md` §1.1, §1.3 steps
//! 6 and 10, §2.6, §4A.1): random-play transitions get a graph inferred by the *current* model and
//! go into the lower replay; every dynamics update samples from the dynamics PER (P ∝ prio^0.6),
//! writes the re-inferred graphs back (counts −old +new) and sets the new priorities from the
//! per-variable unmasked NLLs.
//!
//! Collection-time inference runs on chunks of at least one dynamics batch (a 20-transition
//! vector step alone would be dominated by per-call overhead); transitions wait in `pending` until
//! their chunk is full, which delays them by a few vector steps at most.

use std::path::Path;

use rand::Rng;
use skild_envs::{EnvSpec, Graph};

use super::trainer::{DynamicsTrainer, UpdateStats};
use super::{DynamicsBatch, DynamicsError};
use crate::replay::{LowerReplay, ReplayError, ReplaySettings, SampledSlots};
use crate::transition::{BatchDims, Skill, TransitionBatch, TransitionFlags, TransitionRecord};

/// Errors of the warm-up data path.
#[derive(Debug, thiserror::Error)]
pub enum WarmupError {
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error("warm-up batch: {0}")]
    Batch(#[from] crate::transition::BatchError),
}

/// One random-play transition as the env produced it.
#[derive(Debug, Clone, Copy)]
pub struct RawTransition<'a> {
    /// Env slot (the replay stream).
    pub env: u16,
    pub obs: &'a [u8],
    pub action: u8,
    pub next_obs: &'a [u8],
    /// The env's ground-truth graph (stored beside the inferred one).
    pub true_graph: Graph,
    pub terminated: bool,
    pub truncated: bool,
    /// Episode id of the env slot and step within it.
    pub episode: u32,
    pub step: u32,
}

/// Transitions collected but not yet stored (they wait for their collection-time graphs).
#[derive(Debug, Default)]
struct Pending {
    env: Vec<u16>,
    obs: Vec<u8>,
    actions: Vec<u8>,
    next_obs: Vec<u8>,
    true_graphs: Vec<Graph>,
    flags: Vec<TransitionFlags>,
    episode: Vec<u32>,
    step: Vec<u32>,
}

/// The lower replay of the warm-up plus its pending collection chunk.
pub struct WarmupReplay {
    replay: LowerReplay,
    dims: BatchDims,
    num_vars: usize,
    chunk: usize,
    pending: Pending,
}

impl WarmupReplay {
    /// An empty store; collection-time inference runs on chunks of `chunk` transitions.
    pub fn new(
        spec: &'static EnvSpec,
        settings: ReplaySettings,
        chunk: usize,
    ) -> Result<Self, WarmupError> {
        Ok(Self::wrap(LowerReplay::new(spec, settings)?, spec, chunk))
    }

    /// A store saved by [`WarmupReplay::save`].
    pub fn load(
        path: &Path,
        spec: &'static EnvSpec,
        settings: ReplaySettings,
        chunk: usize,
    ) -> Result<Self, WarmupError> {
        Ok(Self::wrap(
            LowerReplay::load(path, spec, settings)?,
            spec,
            chunk,
        ))
    }

    fn wrap(replay: LowerReplay, spec: &'static EnvSpec, chunk: usize) -> Self {
        WarmupReplay {
            replay,
            dims: BatchDims::of(spec),
            num_vars: spec.num_vars(),
            chunk: chunk.max(1),
            pending: Pending::default(),
        }
    }

    /// The underlying store (graph counts, priorities).
    pub fn replay(&self) -> &LowerReplay {
        &self.replay
    }

    /// Stored transitions (pending ones not included).
    pub fn len(&self) -> usize {
        self.replay.len()
    }

    /// Nothing stored yet?
    pub fn is_empty(&self) -> bool {
        self.replay.is_empty()
    }

    /// Queue one transition; stores the chunk once it is full.
    pub fn push(
        &mut self,
        t: &RawTransition<'_>,
        trainer: &DynamicsTrainer,
    ) -> Result<(), WarmupError> {
        let p = &mut self.pending;
        p.env.push(t.env);
        p.obs.extend_from_slice(t.obs);
        p.actions.push(t.action);
        p.next_obs.extend_from_slice(t.next_obs);
        p.true_graphs.push(t.true_graph);
        let done = t.terminated || t.truncated;
        p.flags.push(TransitionFlags {
            terminated: t.terminated,
            truncated: t.truncated,
            skill_done: done,
            option_resample: t.step == 0,
        });
        p.episode.push(t.episode);
        p.step.push(t.step);
        if p.actions.len() >= self.chunk {
            self.flush(trainer)?;
        }
        Ok(())
    }

    /// Infer the pending transitions' graphs with the current model and store them.
    pub fn flush(&mut self, trainer: &DynamicsTrainer) -> Result<(), WarmupError> {
        let p = std::mem::take(&mut self.pending);
        if p.actions.is_empty() {
            return Ok(());
        }
        let inferred = trainer.infer(&DynamicsBatch {
            obs: &p.obs,
            actions: &p.actions,
            next_obs: &p.next_obs,
        })?;
        let v = self.num_vars;
        let mut batch = TransitionBatch::with_capacity(0, self.dims, p.actions.len());
        for k in 0..p.actions.len() {
            batch.push(&TransitionRecord {
                env: p.env[k],
                obs: &p.obs[k * v..(k + 1) * v],
                next_obs: &p.next_obs[k * v..(k + 1) * v],
                action: u16::from(p.actions[k]),
                skill: Skill::default(),
                counter_before: 0,
                counter_after: 0,
                graph: inferred.graphs[k],
                true_graph: p.true_graphs[k],
                rewards: [0.0; skild_envs::MAX_TASKS],
                task_success: 0,
                flags: p.flags[k],
                episode: p.episode[k],
                step: p.step[k],
            })?;
        }
        self.replay.ingest(&batch)?;
        // Reuse the buffers' capacity for the next chunk.
        let mut p = p;
        p.env.clear();
        p.obs.clear();
        p.actions.clear();
        p.next_obs.clear();
        p.true_graphs.clear();
        p.flags.clear();
        p.episode.clear();
        p.step.clear();
        self.pending = p;
        Ok(())
    }

    /// One dynamics learner step of §4A.1 on a PER batch of `batch` transitions.
    pub fn update<R: Rng + ?Sized>(
        &mut self,
        trainer: &mut DynamicsTrainer,
        batch: usize,
        rng: &mut R,
    ) -> Result<UpdateStats, WarmupError> {
        replay_update(trainer, &mut self.replay, batch, rng)
    }
    /// Store the pending chunk, then save the whole replay to `path`.
    pub fn save(&mut self, path: &Path, trainer: &DynamicsTrainer) -> Result<(), WarmupError> {
        self.flush(trainer)?;
        Ok(self.replay.save(path)?)
    }
}

/// One dynamics learner step of §4A.1 against a replay: a PER batch, the masked/mixup update,
/// the re-inferred graphs written back (counts follow) and the dynamics priorities from the
/// unmasked per-variable NLLs. Shared by the warm-up CLI and the learner, which may also run
/// the three parts apart ([`train_on_sample`] beside other work, then [`write_back_update`]).
pub fn replay_update<R: Rng + ?Sized>(
    trainer: &mut DynamicsTrainer,
    replay: &mut LowerReplay,
    batch: usize,
    rng: &mut R,
) -> Result<UpdateStats, WarmupError> {
    let b = replay.sample_dynamics(batch, rng)?;
    let stats = train_on_sample(trainer, &b)?;
    write_back_update(replay, &b.sampled, &stats)?;
    Ok(stats)
}

/// The update of [`replay_update`] on a batch already drawn from the replay.
pub fn train_on_sample(
    trainer: &mut DynamicsTrainer,
    b: &crate::replay::DynamicsBatch,
) -> Result<UpdateStats, WarmupError> {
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
) -> Result<(), WarmupError> {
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
    use rand::SeedableRng;

    fn tiny_trainer(spec: &EnvSpec) -> DynamicsTrainer {
        DynamicsTrainer::from_spec(spec, DynamicsConfig::tiny_for_tests(), 3).unwrap()
    }

    #[test]
    fn chunks_are_stored_with_inferred_graphs_and_updates_reprioritise_the_sample() {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let mut trainer = tiny_trainer(spec);
        let mut replay = WarmupReplay::new(spec, ReplaySettings::reference(400, 2), 16).unwrap();
        let (obs, actions, next) = random_transitions(spec, 40, 5);
        let v = spec.num_vars();
        for k in 0..40 {
            replay
                .push(
                    &RawTransition {
                        env: (k % 2) as u16,
                        obs: &obs[k * v..(k + 1) * v],
                        action: actions[k],
                        next_obs: &next[k * v..(k + 1) * v],
                        true_graph: Graph::identity(spec.num_factors()),
                        terminated: false,
                        truncated: false,
                        episode: 0,
                        step: (k / 2) as u32,
                    },
                    &trainer,
                )
                .unwrap();
        }
        // Two full chunks stored, 8 pending.
        assert_eq!(replay.len(), 32);
        let expected = trainer
            .infer(&DynamicsBatch {
                obs: &obs[..v],
                actions: &actions[..1],
                next_obs: &next[..v],
            })
            .unwrap();
        assert_eq!(replay.replay().graph(0), expected.graphs[0]);
        assert_eq!(replay.replay().true_graph(0), Graph::identity(3));

        let slots = replay.replay().num_slots();
        let before: Vec<f64> = (0..slots)
            .map(|s| replay.replay().dynamics_tree().stored(s))
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let stats = replay.update(&mut trainer, 16, &mut rng).unwrap();
        assert_eq!(trainer.updates(), 1);
        assert_eq!(stats.inference.graphs.len(), 16);
        let changed = (0..slots)
            .filter(|&s| replay.replay().dynamics_tree().stored(s) != before[s])
            .count();
        assert!(changed > 0, "the sampled slots got new priorities");
        let dir = std::env::temp_dir().join(format!("skild-warmup-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        replay.save(&dir.join("r.bin"), &trainer).unwrap();
        let back = WarmupReplay::load(
            &dir.join("r.bin"),
            spec,
            ReplaySettings::reference(400, 2),
            16,
        )
        .unwrap();
        assert_eq!(back.len(), 40, "the pending chunk is stored before saving");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn sampling_by_true_row_counts_nontrivial_rows_and_their_draw_share() {
        let spec = skild_envs::spec_of("installing_printer").unwrap();
        let trainer = tiny_trainer(spec);
        let mut replay = WarmupReplay::new(spec, ReplaySettings::reference(400, 2), 16).unwrap();
        let (obs, actions, next) = random_transitions(spec, 48, 9);
        let v = spec.num_vars();
        let names = spec.factor_names();
        let pickup = Graph::parse(
            "agent, action -> agent; agent, printer, action -> printer; table -> table",
            &names,
        )
        .unwrap();
        for k in 0..48 {
            let true_graph = if k % 3 == 0 {
                pickup
            } else {
                Graph::identity(3)
            };
            let t = RawTransition {
                env: (k % 2) as u16,
                obs: &obs[k * v..(k + 1) * v],
                action: actions[k],
                next_obs: &next[k * v..(k + 1) * v],
                true_graph,
                terminated: false,
                truncated: false,
                episode: 0,
                step: (k / 2) as u32,
            };
            replay.push(&t, &trainer).unwrap();
        }
        replay.flush(&trainer).unwrap();
        let (stored, rows) = replay.replay().dynamics_sampling_by_true_row();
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
