//! The one error type of the run directory: every variant names the file (and where useful the
//! line, offset, key or tensor) so a user can fix a broken run without reading the code.

use std::path::{Path, PathBuf};

/// What can go wrong creating, reading or writing a run directory.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// A file-system call failed; `op` says what was being done.
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    /// The device under `path` is full.
    #[error("no space left on the device of {path} ({op}); free space there, then --resume")]
    NoSpace { op: &'static str, path: PathBuf },
    /// The run directory (or a folder in it) cannot be written: checked before any training.
    #[error(
        "run directory {path} is not writable ({source}); a run writes its checkpoints, metrics \
         and ingest log there: mount it read-write or choose another --run-dir"
    )]
    NotWritable {
        path: PathBuf,
        source: std::io::Error,
    },
    /// `--run-dir` points at an existing run and `--resume` was not given.
    #[error(
        "run directory {path} already holds a run ({marker} exists): pass --resume to continue it, \
         or choose another --run-dir"
    )]
    AlreadyExists { path: PathBuf, marker: &'static str },
    /// `--run-dir` points at a non-empty directory that is not a run.
    #[error(
        "run directory {path} is not empty and holds no run; choose an empty or new --run-dir"
    )]
    NotEmpty { path: PathBuf },
    /// `--resume` on a directory that lacks a file every run has.
    #[error("cannot resume {path}: it is not a run directory ({missing} is missing)")]
    NotARun {
        path: PathBuf,
        missing: &'static str,
    },
    /// A JSON file (run.json, state.json) does not parse.
    #[error("{path}: {msg}")]
    Json { path: PathBuf, msg: String },
    /// The run's config.toml does not load.
    #[error(transparent)]
    Config(#[from] skild_core::config::ConfigError),
    /// A TOML document (a checkpoint's config copy) does not parse.
    #[error("{path}: invalid TOML: {msg}")]
    Toml { path: PathBuf, msg: String },
    /// A metric name that would break metrics.csv or TensorBoard.
    #[error("metric name {name:?}: {why}")]
    MetricName { name: String, why: &'static str },
    /// A malformed line of metrics.csv (1-based line number).
    #[error("{path}:{line}: {why}: {text:?}")]
    MetricsLine {
        path: PathBuf,
        line: usize,
        text: String,
        why: String,
    },
    /// A corrupt TFRecord or Event in a TensorBoard file.
    #[error("{path} at byte {offset}: {why}")]
    EventFile {
        path: PathBuf,
        offset: u64,
        why: String,
    },
    /// A checkpoint written by another format version.
    #[error("checkpoint {path}: format version {found}, this skild reads version {expected}")]
    FormatVersion {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    /// Resuming with a config that differs from the checkpoint's, without the override flag.
    #[error(
        "{path} holds a different config: `{key}` is {saved} there but {current} now{more}; \
         resume with the same config, or pass --allow-config-change"
    )]
    ConfigMismatch {
        path: PathBuf,
        key: String,
        saved: String,
        current: String,
        more: String,
    },
    /// An extra blob name that cannot be a file name.
    #[error("checkpoint extra {name:?}: {why}")]
    ExtraName { name: String, why: &'static str },
    /// An extra blob the checkpoint's state.json lists but whose file is gone.
    #[error("checkpoint {path}: extra `{name}` is listed in state.json but its file is missing")]
    ExtraMissing { path: PathBuf, name: String },
    /// A checkpoint file that is not what was written: truncated, flipped bits, or missing.
    #[error("damaged checkpoint file {path}: {why}")]
    Damaged { path: PathBuf, why: String },
    /// Every checkpoint of the run is damaged (each refusal was logged as it was found).
    #[error("no intact checkpoint in {path}: {refused}")]
    NoIntactCheckpoint { path: PathBuf, refused: String },
    /// The `latest` pointer names something that is not a complete checkpoint.
    #[error("{path}: {why}")]
    Latest { path: PathBuf, why: String },
    /// Drawing or encoding the learning-curve PNG failed.
    #[error("plot {path}: {msg}")]
    Plot { path: PathBuf, msg: String },
    /// The Ctrl-C / SIGTERM handler could not be installed.
    #[error("cannot install the Ctrl-C handler: {0}")]
    Signal(String),
}

impl RunDirError {
    /// A checkpoint file that is damaged or gone, as opposed to a config or version mismatch:
    /// resuming falls back to an older checkpoint on these only.
    pub fn is_damage(&self) -> bool {
        matches!(
            self,
            RunDirError::Damaged { .. }
                | RunDirError::ExtraMissing { .. }
                | RunDirError::Json { .. }
                | RunDirError::Toml { .. }
        ) || matches!(self, RunDirError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound)
    }
}

/// The run directory's result type.
pub type Result<T, E = RunDirError> = std::result::Result<T, E>;

/// Wrap an io::Error with what was being done and on which path.
pub(crate) fn io_err<'p>(
    op: &'static str,
    path: &'p Path,
) -> impl FnOnce(std::io::Error) -> RunDirError + 'p {
    move |source| {
        if is_no_space(&source) {
            return RunDirError::NoSpace {
                op,
                path: path.to_path_buf(),
            };
        }
        RunDirError::Io {
            op,
            path: path.to_path_buf(),
            source,
        }
    }
}

/// ENOSPC or EDQUOT: the device (or the user's quota on it) is full.
pub fn is_no_space(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
    )
}
