//! What the learner process stored from each actor process, `(actor_id, sender_epoch)`:
//! batches, transitions, first and last seq. It survives a restart of the learner the way the
//! replay does: the tally at a checkpoint is written beside the ingest log
//! (`<run>/ingest-log/streams-<env_steps>.json`) and the resumed learner adds the logged batches
//! to it. So the summary can show, for every actor process of the run, that each acknowledged
//! batch was stored once: seqs `first_seq..=last_seq` with `batches = last_seq - first_seq + 1`.
//!
//! One entry per actor process that ever delivered (a few hundred bytes per restart of an actor).

use crate::ingest_log::INGEST_LOG_DIR;
use skild_core::transition::BatchHeader;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What was stored from one actor process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StreamCount {
    /// Actor id.
    pub actor_id: u32,
    /// The process's sender epoch.
    pub sender_epoch: u64,
    /// Batches stored.
    pub batches: u64,
    /// Transitions in them.
    pub transitions: u64,
    /// Lowest and highest seq stored.
    pub first_seq: u64,
    /// Highest seq stored.
    pub last_seq: u64,
}

/// Why the tally could not be read or written; names the file.
#[derive(Debug, thiserror::Error)]
pub enum TallyError {
    /// A file operation failed.
    #[error("stream tally {path}: {why}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        why: String,
    },
}

/// The tally of every actor process (see the module doc).
#[derive(Debug, Clone, Default)]
pub struct StreamTally {
    streams: BTreeMap<(u32, u64), StreamCount>,
}

fn file_of(run_root: &Path, env_steps: u64) -> PathBuf {
    run_root
        .join(INGEST_LOG_DIR)
        .join(format!("streams-{env_steps}.json"))
}

impl StreamTally {
    /// Count a stored batch of `transitions`.
    pub fn add(&mut self, header: &BatchHeader, transitions: u64) {
        let seq = header.seq;
        let s = self
            .streams
            .entry((header.actor_id, header.sender_epoch))
            .or_insert(StreamCount {
                actor_id: header.actor_id,
                sender_epoch: header.sender_epoch,
                batches: 0,
                transitions: 0,
                first_seq: seq,
                last_seq: seq,
            });
        s.batches += 1;
        s.transitions += transitions;
        s.first_seq = s.first_seq.min(seq);
        s.last_seq = s.last_seq.max(seq);
    }

    /// Every actor process, by (actor, epoch).
    pub fn streams(&self) -> Vec<StreamCount> {
        self.streams.values().copied().collect()
    }

    /// The tally written at the checkpoint at `env_steps`: empty at the run's start, `None`
    /// when no file was written for that checkpoint (the learner stopped between the two).
    pub fn load(run_root: &Path, env_steps: u64) -> Result<Option<Self>, TallyError> {
        let path = file_of(run_root, env_steps);
        if !path.exists() {
            return Ok((env_steps == 0).then(StreamTally::default));
        }
        let err = |why: String| TallyError::File {
            path: path.clone(),
            why,
        };
        let text = std::fs::read_to_string(&path).map_err(|e| err(e.to_string()))?;
        let list: Vec<StreamCount> = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        Ok(Some(StreamTally {
            streams: list
                .into_iter()
                .map(|s| ((s.actor_id, s.sender_epoch), s))
                .collect(),
        }))
    }

    /// Write the tally of the checkpoint at `env_steps` and delete those beyond the newest
    /// `keep` (the checkpoints kept, so a resume that falls back to an older one finds its tally).
    pub fn save(&self, run_root: &Path, env_steps: u64, keep: usize) -> Result<(), TallyError> {
        let path = file_of(run_root, env_steps);
        let err = |p: &Path, e: std::io::Error| TallyError::File {
            path: p.to_path_buf(),
            why: e.to_string(),
        };
        let tmp = path.with_extension("tmp");
        let json = serde_json::to_vec(&self.streams()).expect("counts serialise");
        // Synced as its checkpoint is: a host crash after both keeps both.
        std::fs::File::create(&tmp)
            .and_then(|mut f| {
                std::io::Write::write_all(&mut f, &json)?;
                f.sync_all()
            })
            .map_err(|e| err(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| err(&path, e))?;
        let dir = run_root.join(INGEST_LOG_DIR);
        std::fs::File::open(&dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| err(&dir, e))?;
        let mut saved = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| err(&dir, e))? {
            let p = entry.map_err(|e| err(&dir, e))?.path();
            let step = p.file_name().and_then(|n| n.to_str()).and_then(|n| {
                n.strip_prefix("streams-")?
                    .strip_suffix(".json")?
                    .parse::<u64>()
                    .ok()
            });
            if let Some(step) = step {
                saved.push((step, p));
            }
        }
        saved.sort();
        let excess = saved.len().saturating_sub(keep.max(1));
        for (_, p) in saved.into_iter().take(excess) {
            std::fs::remove_file(&p).map_err(|e| err(&p, e))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_dir::test_dir::TestDir;
    use skild_core::transition::BatchDims;

    fn header(actor_id: u32, sender_epoch: u64, seq: u64) -> BatchHeader {
        BatchHeader {
            actor_id,
            sender_epoch,
            seq,
            dims: BatchDims {
                num_factors: 2,
                num_vars: 2,
                num_tasks: 1,
            },
        }
    }

    #[test]
    fn the_tally_of_a_checkpoint_is_continued_after_a_restart() {
        let dir = TestDir::new("stream-tally");
        std::fs::create_dir_all(dir.path().join(INGEST_LOG_DIR)).unwrap();
        assert!(StreamTally::load(dir.path(), 0)
            .unwrap()
            .unwrap()
            .streams()
            .is_empty());
        assert!(StreamTally::load(dir.path(), 40).unwrap().is_none());
        let mut t = StreamTally::default();
        for seq in 1..=3 {
            t.add(&header(1, 9, seq), 4);
        }
        t.add(&header(0, 5, 1), 4);
        t.save(dir.path(), 8, 2).unwrap();
        t.save(dir.path(), 16, 2).unwrap();
        t.add(&header(1, 9, 4), 4);
        t.save(dir.path(), 20, 2).unwrap();
        assert!(
            !file_of(dir.path(), 8).exists() && file_of(dir.path(), 16).exists(),
            "tallies beyond the newest 2 are deleted"
        );
        let mut back = StreamTally::load(dir.path(), 20).unwrap().unwrap();
        back.add(&header(1, 9, 5), 4);
        let s = back.streams();
        assert_eq!(s.len(), 2);
        assert_eq!(
            s[1],
            StreamCount {
                actor_id: 1,
                sender_epoch: 9,
                batches: 5,
                transitions: 20,
                first_seq: 1,
                last_seq: 5
            }
        );
    }
}
