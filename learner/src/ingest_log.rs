//! The learner process's log of the batches it stored since its last checkpoint. The learner
//! acknowledges a batch only after the batch is in this log. So a learner that crashes and
//! resumes still has every acknowledged transition: the checkpoint holds those up to it, and the
//! log those after it. The actors resend only what was never acknowledged.
//!
//! One file per checkpoint: `<run>/ingest-log/after-<env_steps>.bin` holds the batches stored
//! after the checkpoint at `env_steps` (0 = the run's start). A checkpoint starts the next file
//! and deletes the older ones. A file whose checkpoint is not the one resumed from is stale: its
//! batches are in that newer checkpoint. Records are `len: u32 LE`, `crc32c(payload): u32 LE`,
//! payload = the protobuf `TransitionBatch`. A torn last record (the crash came in the middle of
//! a write) is cut off; that batch was never acknowledged.
//!
//! Writes go to the OS with no fsync. That survives a crash of the process, which is what this
//! guards against, but not a crash of the machine.

use prost::Message;
use skild_core::transition::{BatchView, TransitionBatch};
use skild_transport::wire::{batch_from_proto, batch_to_proto, WireError};
use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Folder of the logs inside a run dir.
pub const INGEST_LOG_DIR: &str = "ingest-log";

/// What can go wrong with the log; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum IngestLogError {
    /// A file operation failed (`action`: creating, opening, writing …).
    #[error("ingest log: {action} {path}: {error}")]
    Io {
        action: &'static str,
        path: PathBuf,
        error: std::io::Error,
    },
    /// An intact record (its checksum holds) whose payload is not a protobuf `TransitionBatch`.
    #[error("ingest log {path} at byte {at}: not a TransitionBatch: {error}")]
    Decode {
        path: PathBuf,
        at: usize,
        error: prost::DecodeError,
    },
    /// An intact record whose batch breaks the wire rules.
    #[error("ingest log {path} at byte {at}: invalid batch: {error}")]
    Batch {
        path: PathBuf,
        at: usize,
        error: WireError,
    },
    /// A corrupt record followed by more bytes than a torn last record can leave.
    #[error(
        "ingest log {path}: corrupt record at byte {at} with {rest} bytes after it (not a torn \
         tail); move the file away to resume without its batches"
    )]
    Corrupt {
        path: PathBuf,
        at: usize,
        rest: usize,
    },
}

/// `Result` of a file operation on `path`, with what was being done.
fn io<T>(action: &'static str, path: &Path, r: std::io::Result<T>) -> Result<T, IngestLogError> {
    r.map_err(|error| IngestLogError::Io {
        action,
        path: path.to_path_buf(),
        error,
    })
}

/// The open log (see the module doc).
#[derive(Debug)]
pub struct IngestLog {
    dir: PathBuf,
    file: File,
    after: u64,
}

impl IngestLog {
    /// Open the log that continues from the checkpoint at `env_steps`. Returns it with the
    /// batches it already holds (to store again, in order) and deletes every other log.
    pub fn open(
        run_root: &Path,
        env_steps: u64,
    ) -> Result<(Self, Vec<TransitionBatch>), IngestLogError> {
        let dir = run_root.join(INGEST_LOG_DIR);
        io("creating", &dir, std::fs::create_dir_all(&dir))?;
        let path = file_of(&dir, env_steps);
        let batches = if path.exists() {
            read_valid_prefix(&path)?
        } else {
            Vec::new()
        };
        let file = io(
            "opening",
            &path,
            OpenOptions::new().create(true).append(true).open(&path),
        )?;
        let log = IngestLog {
            dir,
            file,
            after: env_steps,
        };
        log.remove_others()?;
        Ok((log, batches))
    }

    /// Append `batch` (call after storing it, before acknowledging it).
    pub fn append<'b>(&mut self, batch: impl Into<BatchView<'b>>) -> Result<(), IngestLogError> {
        let payload = batch_to_proto(batch.into().to_owned()).encode_to_vec();
        let mut record = Vec::with_capacity(payload.len() + 8);
        record.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        record.extend_from_slice(&crc32c::crc32c(&payload).to_le_bytes());
        record.extend_from_slice(&payload);
        io("writing", &self.path(), self.file.write_all(&record))
    }

    /// The checkpoint at `env_steps` now holds everything logged so far: start its log and
    /// delete the old one.
    pub fn rotate(&mut self, env_steps: u64) -> Result<(), IngestLogError> {
        if env_steps == self.after {
            return Ok(());
        }
        let path = file_of(&self.dir, env_steps);
        self.file = io("creating", &path, File::create(&path))?;
        self.after = env_steps;
        self.remove_others()
    }

    /// The file being appended to.
    pub fn path(&self) -> PathBuf {
        file_of(&self.dir, self.after)
    }

    fn remove_others(&self) -> Result<(), IngestLogError> {
        let keep = self.path();
        for entry in io("listing", &self.dir, std::fs::read_dir(&self.dir))? {
            let path = io("listing", &self.dir, entry)?.path();
            if path != keep && path.extension().is_some_and(|e| e == "bin") {
                io("removing", &path, std::fs::remove_file(&path))?;
            }
        }
        Ok(())
    }
}

fn file_of(dir: &Path, env_steps: u64) -> PathBuf {
    dir.join(format!("after-{env_steps:012}.bin"))
}

/// Every complete record of `path`; a torn or corrupt tail is cut off the file. A corrupt
/// record followed by valid ones is an error (that is not what a crash leaves).
fn read_valid_prefix(path: &Path) -> Result<Vec<TransitionBatch>, IngestLogError> {
    let mut bytes = Vec::new();
    io(
        "reading",
        path,
        File::open(path).and_then(|mut f| f.read_to_end(&mut bytes)),
    )?;
    let mut batches = Vec::new();
    let mut at = 0usize;
    while at < bytes.len() {
        let Some(record) = parse_record(&bytes[at..]) else {
            break;
        };
        let (payload, used) = record;
        let msg = skild_proto::v1::TransitionBatch::decode(payload).map_err(|error| {
            IngestLogError::Decode {
                path: path.to_path_buf(),
                at,
                error,
            }
        })?;
        let batch = batch_from_proto(msg).map_err(|error| IngestLogError::Batch {
            path: path.to_path_buf(),
            at,
            error,
        })?;
        batches.push(batch);
        at += used;
    }
    if at < bytes.len() {
        let rest = bytes.len() - at;
        // A crash tears at most the last record, which is shorter than the rest of the file.
        if rest > 8 && parse_len(&bytes[at..]).is_some_and(|len| len + 8 < rest) {
            return Err(IngestLogError::Corrupt {
                path: path.to_path_buf(),
                at,
                rest,
            });
        }
        tracing::warn!(path = %path.display(), bytes = rest, "cutting a torn last record off the ingest log");
        io(
            "truncating",
            path,
            OpenOptions::new()
                .write(true)
                .open(path)
                .and_then(|f| f.set_len(at as u64)),
        )?;
    }
    Ok(batches)
}

fn parse_len(bytes: &[u8]) -> Option<usize> {
    Some(u32::from_le_bytes(bytes.get(..4)?.try_into().ok()?) as usize)
}

/// (payload, record length) of the record at the start of `bytes`, if complete and intact.
fn parse_record(bytes: &[u8]) -> Option<(&[u8], usize)> {
    let len = parse_len(bytes)?;
    let crc = u32::from_le_bytes(bytes.get(4..8)?.try_into().ok()?);
    let payload = bytes.get(8..8 + len)?;
    (crc32c::crc32c(payload) == crc).then_some((payload, 8 + len))
}

#[cfg(test)]
mod tests {
    use super::*;
    use skild_core::transition::{synthetic_batch, BatchDims};
    use skild_envs::spec_of;

    fn batch(seq: u64, salt: u32) -> TransitionBatch {
        let dims = BatchDims::of(spec_of("installing_printer").unwrap());
        let mut b = synthetic_batch(3, dims, 5, salt);
        b.header_mut().seq = seq;
        b.header_mut().sender_epoch = 9;
        b
    }

    fn scratch(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("skild-ingest-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn logged_batches_come_back_after_a_reopen_and_a_checkpoint_starts_a_new_log() {
        let dir = scratch("reopen");
        let (mut log, old) = IngestLog::open(&dir, 0).unwrap();
        assert!(old.is_empty());
        let sent = [batch(1, 1), batch(2, 2), batch(3, 3)];
        for b in &sent {
            log.append(b).unwrap();
        }
        drop(log);
        let (mut log, back) = IngestLog::open(&dir, 0).unwrap();
        assert_eq!(back, sent.to_vec());
        log.append(&batch(4, 4)).unwrap();
        log.rotate(20).unwrap();
        log.append(&batch(5, 5)).unwrap();
        drop(log);
        // Resuming from the checkpoint at 20: only what came after it; the old log is gone.
        let (_, back) = IngestLog::open(&dir, 20).unwrap();
        assert_eq!(back, vec![batch(5, 5)]);
        let files: Vec<_> = std::fs::read_dir(dir.join(INGEST_LOG_DIR))
            .unwrap()
            .collect();
        assert_eq!(files.len(), 1);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_torn_last_record_is_cut_off_and_a_corrupt_middle_is_an_error() {
        let dir = scratch("torn");
        let (mut log, _) = IngestLog::open(&dir, 0).unwrap();
        log.append(&batch(1, 1)).unwrap();
        log.append(&batch(2, 2)).unwrap();
        let path = log.path();
        drop(log);
        let full = std::fs::read(&path).unwrap();
        std::fs::write(&path, &full[..full.len() - 7]).unwrap();
        let (mut log, back) = IngestLog::open(&dir, 0).unwrap();
        assert_eq!(
            back,
            vec![batch(1, 1)],
            "the torn batch was never acknowledged"
        );
        log.append(&batch(2, 2)).unwrap();
        drop(log);
        assert_eq!(
            std::fs::read(&path).unwrap(),
            full,
            "appends continue after the cut"
        );

        let mut corrupt = full.clone();
        corrupt[10] ^= 0xff; // inside the first record's payload
        std::fs::write(&path, &corrupt).unwrap();
        let e = IngestLog::open(&dir, 0).unwrap_err().to_string();
        assert!(e.contains("corrupt record at byte 0"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
