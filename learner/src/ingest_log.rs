//! The learner process's log of the batches it stored since its last checkpoint. The learner
//! acknowledges a batch only after the batch is in this log. So a learner that crashes and
//! resumes still has every acknowledged transition: the checkpoint holds those up to it, and the
//! log those after it. The actors resend only what was never acknowledged.
//!
//! One file per checkpoint: `<run>/ingest-log/after-<env_steps>.bin` holds the batches stored
//! after the checkpoint at `env_steps` (0 = the run's start) until the next one. A checkpoint
//! starts the next file; the files of the checkpoints kept (`train.keep_checkpoints`) stay, so a
//! resume that falls back from a damaged checkpoint to an older one still finds every batch
//! since: it reads the files from that checkpoint's on, in order (older files are not read: their
//! batches are in the checkpoint). Records are
//! `len: u32 LE`, `crc32c(payload): u32 LE`, payload = the protobuf `TransitionBatch`. A torn
//! last record (the crash came in the middle of a write) is cut off; that batch was never
//! acknowledged. A bad record with an intact one anywhere after it is corruption, not a tear:
//! an error naming the offset, and the file is left as it is.
//!
//! Appends go to the OS with no fsync. That survives a crash of the process but not of the
//! machine. With `train.durability = host` the learner calls [`IngestLog::sync`] (fdatasync, and
//! the folder once per new file) before it acknowledges the batches of a drain: one fsync for
//! all of them, so its cost is per drain, not per batch (group commit).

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
    /// The device is full: the batch being written is not acknowledged, and a torn record it
    /// leaves is cut off at the next start.
    #[error("ingest log: no space left on the device of {path} ({action}); free space there, then --resume")]
    NoSpace { action: &'static str, path: PathBuf },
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
    /// A corrupt record with an intact record after it (not what a crash leaves).
    #[error(
        "ingest log {path}: corrupt record at byte {at}, with an intact record at byte {next} \
         after it (not a torn tail); the {kept} records before byte {at} are intact: \
         `truncate -s {at}` the file to resume with them, losing the batches from byte {at} on"
    )]
    Corrupt {
        path: PathBuf,
        at: usize,
        next: usize,
        kept: usize,
    },
}

/// `Result` of a file operation on `path`, with what was being done.
fn io<T>(action: &'static str, path: &Path, r: std::io::Result<T>) -> Result<T, IngestLogError> {
    r.map_err(|error| match crate::run_dir::error::is_no_space(&error) {
        true => IngestLogError::NoSpace {
            action,
            path: path.to_path_buf(),
        },
        false => IngestLogError::Io {
            action,
            path: path.to_path_buf(),
            error,
        },
    })
}

/// The open log (see the module doc).
#[derive(Debug)]
pub struct IngestLog {
    dir: PathBuf,
    file: File,
    after: u64,
    keep: usize,
    /// The folder entry of `file` is durable (fsynced since the file was created).
    dir_synced: bool,
}

impl IngestLog {
    /// Open the log that continues from the checkpoint at `env_steps`, keeping the files of the
    /// newest `keep` checkpoints. Returns it with the batches logged since that checkpoint (to
    /// store again, in order).
    pub fn open(
        run_root: &Path,
        env_steps: u64,
        keep: usize,
    ) -> Result<(Self, Vec<TransitionBatch>), IngestLogError> {
        let dir = run_root.join(INGEST_LOG_DIR);
        io("creating", &dir, std::fs::create_dir_all(&dir))?;
        let mut after = env_steps;
        let mut batches = Vec::new();
        // Files of older checkpoints hold what this one holds; they stay for a fall-back.
        for (start, path) in list(&dir)?.into_iter().filter(|(s, _)| *s >= env_steps) {
            batches.extend(read_valid_prefix(&path)?);
            after = start;
        }
        // Appends continue the newest file: the order of the records is the order stored.
        let path = file_of(&dir, after);
        let file = io(
            "opening",
            &path,
            OpenOptions::new().create(true).append(true).open(&path),
        )?;
        let log = IngestLog {
            dir,
            file,
            after,
            keep: keep.max(1),
            dir_synced: false,
        };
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
    /// delete the files beyond the newest `keep`.
    pub fn rotate(&mut self, env_steps: u64) -> Result<(), IngestLogError> {
        if env_steps == self.after {
            return Ok(());
        }
        let path = file_of(&self.dir, env_steps);
        self.file = io("creating", &path, File::create(&path))?;
        self.after = env_steps;
        self.dir_synced = false;
        let files = list(&self.dir)?;
        let excess = files.len().saturating_sub(self.keep);
        for (_, path) in files.into_iter().take(excess) {
            io("removing", &path, std::fs::remove_file(&path))?;
        }
        Ok(())
    }

    /// Make every append so far durable on the device: survives the loss of the machine.
    pub fn sync(&mut self) -> Result<(), IngestLogError> {
        io("fsyncing", &self.path(), self.file.sync_data())?;
        if !self.dir_synced {
            // The new file's entry, and the log folder's own in the run directory.
            for dir in [Some(self.dir.as_path()), self.dir.parent()]
                .into_iter()
                .flatten()
            {
                io("fsyncing", dir, File::open(dir).and_then(|d| d.sync_all()))?;
            }
            self.dir_synced = true;
        }
        Ok(())
    }

    /// The file being appended to.
    pub fn path(&self) -> PathBuf {
        file_of(&self.dir, self.after)
    }
}

fn file_of(dir: &Path, env_steps: u64) -> PathBuf {
    dir.join(format!("after-{env_steps:012}.bin"))
}

/// The log files of `dir` with the checkpoint each follows, oldest first.
fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>, IngestLogError> {
    let mut files = Vec::new();
    for entry in io("listing", dir, std::fs::read_dir(dir))? {
        let path = io("listing", dir, entry)?.path();
        let start = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("after-")?.strip_suffix(".bin")?.parse().ok());
        if let Some(start) = start {
            files.push((start, path));
        }
    }
    files.sort();
    Ok(files)
}

/// Every complete record of `path`; a torn tail is cut off the file. A bad record with an intact
/// one after it is an error (that is not what a crash leaves), and the file is not changed.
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
        // A crash tears the last record only: no intact record can follow it. (A flipped length
        // field can make a middle record look torn; the intact records after it give it away.)
        if let Some(next) = next_intact(&bytes, at + 1) {
            return Err(IngestLogError::Corrupt {
                path: path.to_path_buf(),
                at,
                next,
                kept: batches.len(),
            });
        }
        tracing::warn!(path = %path.display(), at, bytes = rest, "cutting a torn last record off the ingest log");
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

/// The first offset from `from` on where an intact, non-empty record starts.
fn next_intact(bytes: &[u8], from: usize) -> Option<usize> {
    (from..bytes.len().saturating_sub(8)).find(|&at| {
        let rest = &bytes[at..];
        parse_len(rest).is_some_and(|len| len > 0 && len + 8 <= rest.len())
            && parse_record(rest).is_some()
    })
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
        let (mut log, old) = IngestLog::open(&dir, 0, 1).unwrap();
        assert!(old.is_empty());
        let sent = [batch(1, 1), batch(2, 2), batch(3, 3)];
        for b in &sent {
            log.append(b).unwrap();
        }
        drop(log);
        let (mut log, back) = IngestLog::open(&dir, 0, 1).unwrap();
        assert_eq!(back, sent.to_vec());
        log.append(&batch(4, 4)).unwrap();
        log.rotate(20).unwrap();
        log.append(&batch(5, 5)).unwrap();
        drop(log);
        // Resuming from the checkpoint at 20: only what came after it; the old log is gone.
        let (_, back) = IngestLog::open(&dir, 20, 1).unwrap();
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
        let (mut log, _) = IngestLog::open(&dir, 0, 1).unwrap();
        log.append(&batch(1, 1)).unwrap();
        log.append(&batch(2, 2)).unwrap();
        let path = log.path();
        drop(log);
        let full = std::fs::read(&path).unwrap();
        std::fs::write(&path, &full[..full.len() - 7]).unwrap();
        let (mut log, back) = IngestLog::open(&dir, 0, 1).unwrap();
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
        let e = IngestLog::open(&dir, 0, 1).unwrap_err().to_string();
        assert!(e.contains("corrupt record at byte 0"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// Three records; the middle one damaged in its length, its checksum or its payload.
    #[test]
    fn a_corrupt_middle_record_is_refused_naming_its_offset_and_the_file_is_kept() {
        for (what, offset) in [("length", 2), ("checksum", 5), ("payload", 40)] {
            let dir = scratch(&format!("middle-{what}"));
            let (mut log, _) = IngestLog::open(&dir, 0, 1).unwrap();
            log.append(&batch(1, 1)).unwrap();
            let second = std::fs::metadata(log.path()).unwrap().len() as usize;
            log.append(&batch(2, 2)).unwrap();
            log.append(&batch(3, 3)).unwrap();
            let path = log.path();
            drop(log);
            let mut bytes = std::fs::read(&path).unwrap();
            // A length made huge makes the record look torn; the record after it is intact.
            bytes[second + offset] ^= if what == "length" { 0x7f } else { 0x01 };
            std::fs::write(&path, &bytes).unwrap();
            let e = IngestLog::open(&dir, 0, 1).unwrap_err().to_string();
            assert!(
                e.contains(&format!("corrupt record at byte {second}"))
                    && e.contains("the 1 records before")
                    && e.contains(&path.display().to_string()),
                "{what}: {e}"
            );
            assert_eq!(
                std::fs::read(&path).unwrap(),
                bytes,
                "{what}: file untouched"
            );
            // Truncated as the error says, the log resumes with the records before it.
            let f = OpenOptions::new().write(true).open(&path).unwrap();
            f.set_len(second as u64).unwrap();
            let (_, back) = IngestLog::open(&dir, 0, 1).unwrap();
            assert_eq!(back, vec![batch(1, 1)], "{what}");
            std::fs::remove_dir_all(&dir).ok();
        }
    }

    #[test]
    fn the_files_of_kept_checkpoints_stay_so_a_fall_back_finds_every_batch_since() {
        let dir = scratch("chain");
        let (mut log, _) = IngestLog::open(&dir, 0, 2).unwrap();
        log.append(&batch(1, 1)).unwrap();
        log.rotate(10).unwrap();
        log.append(&batch(2, 2)).unwrap();
        log.rotate(20).unwrap();
        log.append(&batch(3, 3)).unwrap();
        drop(log);
        // Kept: the files after 10 and after 20; the one from the start is gone.
        let names: Vec<_> = list(&dir.join(INGEST_LOG_DIR))
            .unwrap()
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        assert_eq!(names, [10, 20]);
        // Resumed from 20: its batches only. Fallen back to 10: everything since 10, in order,
        // and appends go after the newest.
        let (_, back) = IngestLog::open(&dir, 20, 2).unwrap();
        assert_eq!(back, vec![batch(3, 3)]);
        let (mut log, back) = IngestLog::open(&dir, 10, 2).unwrap();
        assert_eq!(back, vec![batch(2, 2), batch(3, 3)]);
        log.append(&batch(4, 4)).unwrap();
        drop(log);
        let (_, back) = IngestLog::open(&dir, 10, 2).unwrap();
        assert_eq!(back, vec![batch(2, 2), batch(3, 3), batch(4, 4)]);
        std::fs::remove_dir_all(&dir).ok();
    }
}
