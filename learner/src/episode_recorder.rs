//! `--record FILE` of the evaluation commands: the evaluated episodes in the trace format
//! (`shared/spec/trace-format.md`), so they replay (`skild env replay --trace FILE`) and render
//! (`skild env render --trace FILE`). While the policies act, only each episode's reset seed and
//! actions are kept; `skild_envs::record` plays the episode again to fill in every trace field.

use std::path::Path;

use skild_actor::SkillActor;
use skild_core::transition::TransitionBatch;
use skild_envs::record::record_episode;
use skild_envs::trace::{write_episodes, TraceEpisode, TraceError};
use skild_envs::EnvError;

/// Collects the episodes of an evaluation, one vector step at a time.
pub struct EpisodeRecorder {
    env_id: String,
    policy: serde_json::Value,
    /// Per env slot of the current round: (reset seed, actions so far).
    open: Vec<Option<(u64, Vec<u32>)>>,
    episodes: Vec<TraceEpisode>,
    error: Option<EnvError>,
}

impl EpisodeRecorder {
    /// Record episodes of `env_id`; `policy` is stored in each episode's `policy` field.
    pub fn new(env_id: &str, policy: serde_json::Value) -> Self {
        EpisodeRecorder {
            env_id: env_id.to_string(),
            policy,
            open: Vec::new(),
            episodes: Vec::new(),
            error: None,
        }
    }

    /// See one vector step of `actor` (call after every step, as `run_episodes`' `on_step`).
    pub fn observe(&mut self, actor: &SkillActor, batch: &TransitionBatch) {
        if self.open.len() != actor.num_envs() {
            self.open = vec![None; actor.num_envs()];
        }
        for (k, view) in batch.iter().enumerate() {
            let rec = view.record();
            // First step of an episode: the env has not reset since, so this is its seed.
            let (seed, actions) =
                self.open[k].get_or_insert_with(|| (actor.current_episode_seed(k), Vec::new()));
            actions.push(rec.action as u32);
            if rec.flags.truncated || rec.flags.terminated {
                let (seed, actions) = (*seed, std::mem::take(actions));
                self.open[k] = None;
                let index = self.episodes.len();
                match record_episode(&self.env_id, seed, &actions, index, self.policy.clone()) {
                    Ok(ep) => self.episodes.push(ep),
                    Err(e) => {
                        self.error.get_or_insert(e);
                    }
                }
            }
        }
    }

    /// Episodes recorded so far.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Nothing recorded?
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Write every finished episode to `path` (one JSON line each), or the first replay error.
    pub fn write(&self, path: &Path) -> Result<(), RecordError> {
        if let Some(e) = &self.error {
            return Err(RecordError::Env(e.clone()));
        }
        write_episodes(path, &self.episodes)?;
        Ok(())
    }
}

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Playing an episode again failed (an env bug: the actions were valid when acted).
    #[error("re-playing an evaluated episode for the recording: {0}")]
    Env(EnvError),
    /// Writing the file failed.
    #[error(transparent)]
    Trace(#[from] TraceError),
}
