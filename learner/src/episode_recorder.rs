//! `--record FILE` of the evaluation commands: the evaluated episodes in the trace format
//! (`shared/spec/trace-format.md`), so they replay (`skild env replay FILE`) and render
//! (`skild env render --trace FILE`). While the policies act, only each open episode's reset
//! seed and actions are kept; `skild_envs::record` plays a finished episode again to fill in
//! every trace field, and it goes to the file at once (memory stays bounded by the open ones).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use skild_actor::SkillActor;
use skild_core::transition::TransitionBatch;
use skild_envs::record::record_episode;
use skild_envs::EnvError;

/// Writes the episodes of an evaluation to a trace file, one vector step at a time.
pub struct EpisodeRecorder {
    env_id: String,
    policy: serde_json::Value,
    path: PathBuf,
    out: BufWriter<File>,
    /// Per env slot of the current round: (reset seed, actions so far).
    open: Vec<Option<(u64, Vec<u32>)>>,
    written: usize,
    error: Option<RecordError>,
}

impl EpisodeRecorder {
    /// Create (truncate) `path` for episodes of `env_id`; `policy` is stored in each episode's
    /// `policy` field.
    pub fn create(
        path: &Path,
        env_id: &str,
        policy: serde_json::Value,
    ) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(EpisodeRecorder {
            env_id: env_id.to_string(),
            policy,
            path: path.to_path_buf(),
            out: BufWriter::new(file),
            open: Vec::new(),
            written: 0,
            error: None,
        })
    }

    /// See one vector step of `actor` (call after every step, as `run_episodes`' `on_step`).
    pub fn observe(&mut self, actor: &SkillActor, batch: &TransitionBatch) {
        let steps = batch.iter().map(|view| {
            let rec = view.record();
            (
                rec.action as u32,
                rec.flags.truncated || rec.flags.terminated,
            )
        });
        self.observe_step(actor.num_envs(), |k| actor.current_episode_seed(k), steps);
    }

    /// See one vector step of any acting loop: per env, `(action, episode ended)`.
    /// Call it after every step: `episode_seed(k)` is read on an episode's first step, when
    /// env k has not reset since, so it names that episode.
    pub fn observe_step(
        &mut self,
        num_envs: usize,
        episode_seed: impl Fn(usize) -> u64,
        steps: impl IntoIterator<Item = (u32, bool)>,
    ) {
        if self.open.len() != num_envs {
            self.open = vec![None; num_envs];
        }
        for (k, (action, ended)) in steps.into_iter().enumerate() {
            let (seed, actions) = self.open[k].get_or_insert_with(|| (episode_seed(k), Vec::new()));
            actions.push(action);
            if ended {
                let (seed, actions) = (*seed, std::mem::take(actions));
                self.open[k] = None;
                if self.error.is_none() {
                    if let Err(e) = self.write_episode(seed, &actions) {
                        self.error = Some(e);
                    }
                }
            }
        }
    }

    fn write_episode(&mut self, seed: u64, actions: &[u32]) -> Result<(), RecordError> {
        let ep = record_episode(
            &self.env_id,
            seed,
            actions,
            self.written,
            self.policy.clone(),
        )
        .map_err(RecordError::Env)?;
        let io = |source| RecordError::Io {
            path: self.path.clone(),
            source,
        };
        serde_json::to_writer(&mut self.out, &ep).map_err(|e| io(e.into()))?;
        self.out.write_all(b"\n").map_err(io)?;
        self.written += 1;
        Ok(())
    }

    /// Flush the file; the number of episodes written, or the first error.
    pub fn finish(mut self) -> Result<usize, RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.out.flush().map_err(|source| RecordError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.written)
    }
}

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// Playing an episode again failed (an env bug: the actions were valid when acted).
    #[error("re-playing an evaluated episode for the recording: {0}")]
    Env(EnvError),
    /// Creating or writing the file failed.
    #[error("writing {path}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}
