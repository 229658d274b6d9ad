//! Checkpoints: `checkpoints/<env_step, 12 digits>/` with `state.json`, `config.toml`,
//! `digests.txt` and the named files of the run's parts (learner, replay, acting weights, …),
//! plus a `latest` pointer file. Every run directory — `train --local`, the learner process, `dynamics train` — uses
//! this one layout.
//!
//! A checkpoint is written into a hidden temp folder, every file fsynced, then renamed into place
//! (one atomic step), and only then is `latest` replaced (write `latest.tmp`, fsync, rename). A
//! crash at any point leaves `latest` naming a complete checkpoint; half-written folders are
//! hidden (`.tmp-*`) and removed by the next save. After each save the numbered folders beyond the
//! newest K are deleted.
//!
//! Every file of a checkpoint has a digest in `digests.txt` ([`super::digests`]), checked before
//! anything is loaded. Resuming refuses a checkpoint with a damaged or missing file, naming it,
//! and falls back to the newest intact one, saying so; a missing or dangling `latest` falls back
//! the same way. The schedule (every `train.checkpoint_every_env_steps`, keep
//! `train.keep_checkpoints`) is the config's (`shared/spec/skild.md` §1.1 "checkpoint").

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use skild_core::config::SkildConfig;

use super::checkpoint_state::{
    config_changes, config_hash, config_mismatch, ConfigChange, StateFile, TrainingState,
    CHECKPOINT_FORMAT_VERSION,
};
use super::digests::{self, Digesting, FileDigest, DIGESTS_FILE};
use super::error::{io_err, Result, RunDirError};
use super::metrics::unix_now;

/// The metadata of a checkpoint.
pub const STATE_FILE: &str = "state.json";
/// The config the checkpoint was trained with.
pub const CONFIG_FILE: &str = "config.toml";
/// The pointer to the newest complete checkpoint (holds its folder name).
pub const LATEST_FILE: &str = "latest";

/// Writes an extra blob's bytes into its file.
type BlobWriter<'a> = Box<dyn FnOnce(&mut dyn Write) -> std::io::Result<()> + 'a>;

/// An extra blob to store beside the weights (replay contents, graph history JSON, …).
pub struct Extra<'a> {
    name: String,
    write: BlobWriter<'a>,
}

impl<'a> Extra<'a> {
    /// A blob already in memory.
    pub fn bytes(name: impl Into<String>, bytes: &'a [u8]) -> Self {
        Extra {
            name: name.into(),
            write: Box::new(move |w: &mut dyn Write| w.write_all(bytes)),
        }
    }

    /// A blob streamed by `write` (for large ones such as replay, without an in-memory copy).
    pub fn streamed(
        name: impl Into<String>,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()> + 'a,
    ) -> Self {
        Extra {
            name: name.into(),
            write: Box::new(write),
        }
    }
}

/// Check an extra's name: a plain file name that does not shadow the checkpoint's own files.
fn check_extra_name(name: &str) -> Result<()> {
    let bad = |why| {
        Err(RunDirError::ExtraName {
            name: name.to_string(),
            why,
        })
    };
    if name.is_empty() || name.starts_with('.') {
        return bad("must be non-empty and not start with `.`");
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
    {
        return bad("use only ASCII letters, digits and _ - .");
    }
    if [STATE_FILE, CONFIG_FILE, LATEST_FILE, DIGESTS_FILE].contains(&name) {
        return bad("is the name of a checkpoint file");
    }
    Ok(())
}

/// The folder name of the checkpoint at `env_step`.
pub fn checkpoint_folder_name(env_step: u64) -> String {
    format!("{env_step:012}")
}

/// Writes and finds the checkpoints of one run (its `checkpoints/` folder).
#[derive(Debug, Clone)]
pub struct CheckpointStore {
    dir: PathBuf,
    keep: usize,
}

/// A checkpoint read back from disk, config already checked.
#[derive(Debug)]
pub struct LoadedCheckpoint {
    /// The checkpoint's folder.
    pub folder: PathBuf,
    /// The trainer's state.
    pub state: TrainingState,
    /// Names of the extra blobs.
    pub extras: Vec<String>,
    /// Config keys that differ from the checkpoint's (non-empty only with the override flag).
    pub config_changes: Vec<ConfigChange>,
}

impl CheckpointStore {
    /// The store in `dir` keeping the newest `keep` numbered checkpoints (at least one).
    pub fn new(dir: impl Into<PathBuf>, keep: usize) -> Self {
        CheckpointStore {
            dir: dir.into(),
            keep: keep.max(1),
        }
    }

    /// The `checkpoints/` folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Write a checkpoint with `extras` beside its own files ([`CheckpointStore::save_with`]).
    pub fn save(
        &self,
        state: &TrainingState,
        extras: Vec<Extra<'_>>,
        config: &SkildConfig,
    ) -> Result<PathBuf> {
        for extra in &extras {
            check_extra_name(&extra.name)?;
        }
        self.save_with(state, config, |tmp| {
            for extra in extras {
                write_synced(tmp, &extra.name, extra.write)?;
            }
            Ok::<(), RunDirError>(())
        })
    }

    /// Write a checkpoint atomically, point `latest` at it and prune old ones; returns its folder.
    /// `write_parts` writes the run's files (learner, replay, acting weights, …) straight into
    /// the checkpoint's temporary folder, so each is written once; every file it leaves there
    /// becomes an extra of the checkpoint, fsynced and digested.
    /// Saving the same env step twice (e.g. Ctrl-C right after a periodic save) replaces it.
    /// A save that fails (a full disk) removes what it wrote; `latest` still names the
    /// checkpoint before it.
    pub fn save_with<E: From<RunDirError>>(
        &self,
        state: &TrainingState,
        config: &SkildConfig,
        write_parts: impl FnOnce(&Path) -> std::result::Result<(), E>,
    ) -> std::result::Result<PathBuf, E> {
        std::fs::create_dir_all(&self.dir).map_err(io_err("create", &self.dir))?;
        let name = checkpoint_folder_name(state.env_step);
        let tmp = self.dir.join(format!(".tmp-{name}-{}", std::process::id()));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(io_err("remove", &tmp))?;
        }
        std::fs::create_dir(&tmp).map_err(io_err("create", &tmp))?;
        let written =
            write_parts(&tmp).and_then(|()| Ok(self.write_folder(&tmp, &name, state, config)?));
        if written.is_err() && tmp.exists() {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        written
    }

    /// [`CheckpointStore::save_with`] once the parts are in its temp folder `tmp`.
    fn write_folder(
        &self,
        tmp: &Path,
        name: &str,
        state: &TrainingState,
        config: &SkildConfig,
    ) -> Result<PathBuf> {
        let mut extra_names = Vec::new();
        for entry in std::fs::read_dir(tmp).map_err(io_err("list", tmp))? {
            let entry = entry.map_err(io_err("list", tmp))?;
            extra_names.push(entry.file_name().to_string_lossy().into_owned());
        }
        extra_names.sort();
        let mut files = Vec::with_capacity(extra_names.len() + 2);
        for extra in &extra_names {
            check_extra_name(extra)?;
            let path = tmp.join(extra);
            let file = File::open(&path).map_err(io_err("open", &path))?;
            file.sync_all().map_err(io_err("fsync", &path))?;
            files.push(digests::digest_of(file, &path, extra)?);
        }
        let config_toml = config.to_toml();
        files.push(write_synced(tmp, CONFIG_FILE, |w| {
            w.write_all(config_toml.as_bytes())
        })?);
        let state_file = StateFile {
            format_version: CHECKPOINT_FORMAT_VERSION,
            config_hash: config_hash(&config_toml),
            wall_time: unix_now(),
            extras: extra_names,
            digests: true,
            training: state.clone(),
        };
        let json = serde_json::to_vec_pretty(&state_file).expect("state serialises");
        // state.json after the parts: a folder without it was never finished.
        files.push(write_synced(tmp, STATE_FILE, |w| w.write_all(&json))?);
        let manifest = digests::render(&files);
        write_synced(tmp, DIGESTS_FILE, |w| w.write_all(manifest.as_bytes()))?;
        fsync_dir(tmp)?;

        let folder = self.dir.join(name);
        if folder.exists() {
            let old = self.dir.join(format!(".old-{name}-{}", std::process::id()));
            std::fs::rename(&folder, &old).map_err(io_err("rename", &folder))?;
            std::fs::rename(tmp, &folder).map_err(io_err("rename", tmp))?;
            std::fs::remove_dir_all(&old).map_err(io_err("remove", &old))?;
        } else {
            std::fs::rename(tmp, &folder).map_err(io_err("rename", tmp))?;
        }
        fsync_dir(&self.dir)?;
        self.point_latest_at(name)?;
        self.prune(name)?;
        Ok(folder)
    }

    /// Replace `latest` atomically with one naming `name`.
    fn point_latest_at(&self, name: &str) -> Result<()> {
        let tmp_name = format!("{LATEST_FILE}.tmp");
        let tmp = self.dir.join(&tmp_name);
        write_synced(&self.dir, &tmp_name, |w| writeln!(w, "{name}"))?;
        let latest = self.dir.join(LATEST_FILE);
        std::fs::rename(&tmp, &latest).map_err(io_err("rename", &tmp))?;
        fsync_dir(&self.dir)
    }

    /// Every finished numbered checkpoint, oldest first.
    pub fn numbered(&self) -> Result<Vec<(u64, PathBuf)>> {
        let mut found = Vec::new();
        if !self.dir.exists() {
            return Ok(found);
        }
        for entry in std::fs::read_dir(&self.dir).map_err(io_err("list", &self.dir))? {
            let entry = entry.map_err(io_err("list", &self.dir))?;
            let name = entry.file_name();
            let Some(step) = name.to_str().and_then(parse_folder_name) else {
                continue;
            };
            if entry.path().join(STATE_FILE).is_file() {
                found.push((step, entry.path()));
            }
        }
        found.sort();
        Ok(found)
    }

    /// The folder `latest` names, or `None` if the run has no checkpoint yet. Without a `latest`
    /// file (a crash between the rename and the pointer), the newest finished folder is used.
    pub fn latest(&self) -> Result<Option<PathBuf>> {
        let latest = self.dir.join(LATEST_FILE);
        let text = match std::fs::read_to_string(&latest) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let newest = self.numbered()?.pop().map(|(_, path)| path);
                if let Some(folder) = &newest {
                    tracing::warn!(latest = %latest.display(), checkpoint = %folder.display(), "no `latest`; using the newest complete checkpoint");
                }
                return Ok(newest);
            }
            Err(e) => {
                return Err(RunDirError::Io {
                    op: "read",
                    path: latest,
                    source: e,
                })
            }
        };
        let name = text.trim();
        let why = if parse_folder_name(name).is_none() {
            format!("holds {name:?}, not a checkpoint folder name")
        } else if !self.dir.join(name).join(STATE_FILE).is_file() {
            format!("names {name}, which is not a complete checkpoint (no {STATE_FILE})")
        } else {
            return Ok(Some(self.dir.join(name)));
        };
        Err(RunDirError::Latest { path: latest, why })
    }

    /// Delete numbered checkpoints beyond the newest `keep` (never `current`) and leftover temp
    /// folders of earlier crashed saves.
    fn prune(&self, current: &str) -> Result<()> {
        let numbered = self.numbered()?;
        let excess = numbered.len().saturating_sub(self.keep);
        for (_, path) in numbered.into_iter().take(excess) {
            if path.file_name().and_then(|n| n.to_str()) != Some(current) {
                std::fs::remove_dir_all(&path).map_err(io_err("remove", &path))?;
            }
        }
        for entry in std::fs::read_dir(&self.dir).map_err(io_err("list", &self.dir))? {
            let entry = entry.map_err(io_err("list", &self.dir))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if (name.starts_with(".tmp-") || name.starts_with(".old-")) && entry.path().is_dir() {
                std::fs::remove_dir_all(entry.path()).map_err(io_err("remove", &entry.path()))?;
            }
        }
        Ok(())
    }

    /// Load the checkpoint `latest` names (see [`load_checkpoint`]); `None` if there is none.
    /// A damaged one is refused, naming the file, and the newest intact one is loaded instead,
    /// saying so; so is a missing or dangling `latest`. An error only when none is intact.
    pub fn load_latest(
        &self,
        config: &SkildConfig,
        allow_config_change: bool,
    ) -> Result<Option<LoadedCheckpoint>> {
        let mut candidates: Vec<PathBuf> = Vec::new();
        match self.latest() {
            Ok(Some(folder)) => candidates.push(folder),
            Ok(None) => return Ok(None),
            Err(e @ RunDirError::Latest { .. }) => {
                tracing::warn!(error = %e, "ignoring `latest`; trying the newest complete checkpoint");
            }
            Err(e) => return Err(e),
        }
        for (_, folder) in self.numbered()?.into_iter().rev() {
            if !candidates.contains(&folder) {
                candidates.push(folder);
            }
        }
        let mut refused = Vec::new();
        for folder in candidates {
            match load_checkpoint(&folder, config, allow_config_change) {
                Ok(loaded) => {
                    if !refused.is_empty() {
                        tracing::warn!(checkpoint = %folder.display(), refused = refused.len(), "falling back to the newest intact checkpoint");
                    }
                    return Ok(Some(loaded));
                }
                Err(e) if e.is_damage() => {
                    tracing::error!(checkpoint = %folder.display(), error = %e, "refusing a damaged checkpoint");
                    refused.push(e.to_string());
                }
                Err(e) => return Err(e),
            }
        }
        if refused.is_empty() {
            return Ok(None);
        }
        Err(RunDirError::NoIntactCheckpoint {
            path: self.dir.clone(),
            refused: refused.join("; "),
        })
    }
}

impl LoadedCheckpoint {
    /// The path of an extra blob, if the checkpoint has it.
    pub fn extra_path(&self, name: &str) -> Option<std::path::PathBuf> {
        self.extras
            .iter()
            .any(|n| n == name)
            .then(|| self.folder.join(name))
    }

    /// Read an extra blob into memory; `None` if the checkpoint has no such extra.
    pub fn read_extra(&self, name: &str) -> Result<Option<Vec<u8>>> {
        let Some(path) = self.extra_path(name) else {
            return Ok(None);
        };
        std::fs::read(&path)
            .map(Some)
            .map_err(super::error::io_err("read", &path))
    }
}

/// Load one checkpoint folder: check the format version, then the config (a different config is
/// an error naming the first differing key unless `allow_config_change`), then check that every listed file is there.
pub fn load_checkpoint(
    folder: &Path,
    config: &SkildConfig,
    allow_config_change: bool,
) -> Result<LoadedCheckpoint> {
    let verified = check_digests(folder)?;
    let state_path = folder.join(STATE_FILE);
    let text = std::fs::read_to_string(&state_path).map_err(io_err("read", &state_path))?;
    let state = StateFile::parse(&text, &state_path)?;
    match (&verified, state.digests) {
        (Some(files), _) => {
            let listed = |n: &str| files.iter().any(|f| f.name == n);
            for name in state.extras.iter().map(String::as_str).chain([CONFIG_FILE]) {
                if !listed(name) {
                    return Err(RunDirError::Damaged {
                        path: folder.join(DIGESTS_FILE),
                        why: format!("does not list `{name}`, which {STATE_FILE} names"),
                    });
                }
            }
        }
        (None, true) => {
            return Err(RunDirError::Damaged {
                path: folder.join(DIGESTS_FILE),
                why: format!("missing; {STATE_FILE} says the checkpoint has one"),
            })
        }
        (None, false) => {
            tracing::warn!(checkpoint = %folder.display(), "a checkpoint written without digests: its files are not checked")
        }
    }

    let current_toml = config.to_toml();
    let mut changes = Vec::new();
    if state.config_hash != config_hash(&current_toml) {
        let saved_path = folder.join(CONFIG_FILE);
        let saved_toml =
            std::fs::read_to_string(&saved_path).map_err(io_err("read", &saved_path))?;
        changes = config_changes(&saved_toml, &current_toml, &saved_path)?;
        if !allow_config_change {
            if let Some(err) = config_mismatch(folder, &changes) {
                return Err(err);
            }
        }
        for c in &changes {
            tracing::warn!(key = %c.key, saved = %c.saved, current = %c.current, "resuming with a changed config key");
        }
    }

    for name in &state.extras {
        if !folder.join(name).is_file() {
            return Err(RunDirError::ExtraMissing {
                path: folder.to_path_buf(),
                name: name.clone(),
            });
        }
    }
    Ok(LoadedCheckpoint {
        folder: folder.to_path_buf(),
        state: state.training,
        extras: state.extras,
        config_changes: changes,
    })
}

/// `000000050000` → 50000; anything else (temp folders, `latest`) → None.
fn parse_folder_name(name: &str) -> Option<u64> {
    if name.len() == 12 && name.bytes().all(|b| b.is_ascii_digit()) {
        name.parse().ok()
    } else {
        None
    }
}

/// Every file of `folder` checked against its `digests.txt`, which is returned; `None` when the
/// folder has none (a checkpoint of an earlier build, or one whose manifest was lost).
fn check_digests(folder: &Path) -> Result<Option<Vec<FileDigest>>> {
    let manifest = folder.join(DIGESTS_FILE);
    if !manifest.is_file() {
        return Ok(None);
    }
    let files = digests::parse(&manifest)?;
    for f in &files {
        digests::check(folder, f)?;
    }
    Ok(Some(files))
}

/// Create `dir/name`, fill it with `write`, fsync it; its digest.
fn write_synced(
    dir: &Path,
    name: &str,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<FileDigest> {
    let path = &dir.join(name);
    let file = File::create(path).map_err(io_err("create", path))?;
    let mut out = Digesting::new(BufWriter::new(file));
    write(&mut out).map_err(io_err("write", path))?;
    let (out, len, crc) = out.finish();
    let file = out.into_inner().map_err(|e| RunDirError::Io {
        op: "write",
        path: path.to_path_buf(),
        source: e.into_error(),
    })?;
    file.sync_all().map_err(io_err("fsync", path))?;
    Ok(FileDigest {
        name: name.to_string(),
        len,
        crc,
    })
}

/// fsync a directory so the renames and creations inside it survive a power loss.
fn fsync_dir(path: &Path) -> Result<()> {
    File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(io_err("fsync", path))
}
