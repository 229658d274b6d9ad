//! The run directory itself (`--run-dir`): create a new run or resume one, never clobber one.
//!
//! ```text
//! <run-dir>/
//!   config.toml     the full resolved config (SkildConfig::to_toml)
//!   run.json        env id, seed, start time, skild version, command line, resumes
//!   metrics.csv     step,wall_time,name,value (long format)
//!   tb/             TensorBoard event files
//!   checkpoints/    000000050000/ … and `latest`
//!   logs/           one log file per role (`learner.log`, `actor-0.log`, …)
//! ```

use std::path::{Path, PathBuf};

use skild_core::config::SkildConfig;

use super::checkpoint::CheckpointStore;
use super::checkpoint_state::{config_changes, config_mismatch};
use super::error::{io_err, Result, RunDirError};
use super::metrics::{unix_now, MetricsWriter};
use super::metrics_csv::{read_metrics_csv, MetricsTable};
use super::run_info::{utc_rfc3339, ResumeRecord, RunInfo, SKILD_VERSION};

/// The resolved config of the run.
pub const RUN_CONFIG_FILE: &str = "config.toml";
/// Run facts (see [`RunInfo`]).
pub const RUN_INFO_FILE: &str = "run.json";
/// All scalars of the run.
pub const METRICS_FILE: &str = "metrics.csv";
/// TensorBoard event files.
pub const TB_DIR: &str = "tb";
/// Numbered checkpoints and `latest`.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// Per-role log files.
pub const LOGS_DIR: &str = "logs";

/// How to open a run directory (the CLI's `--resume` and `--allow-config-change`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OpenMode {
    /// Continue an existing run instead of starting a new one.
    pub resume: bool,
    /// On resume, accept a config that differs from the run's (the differences are logged and
    /// recorded in run.json).
    pub allow_config_change: bool,
}

/// An open run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
    config: SkildConfig,
    info: RunInfo,
}

impl RunDir {
    /// Start a new run in `root` (created if missing, refused if it holds anything), or with
    /// `mode.resume` continue the run there. `config` is the config to train with; on resume it
    /// must equal the run's config.toml unless `mode.allow_config_change`.
    pub fn open(
        root: &Path,
        config: &SkildConfig,
        mode: OpenMode,
        command_line: Vec<String>,
    ) -> Result<Self> {
        if mode.resume {
            Self::resume(root, config, mode.allow_config_change, command_line)
        } else {
            Self::create(root, config, command_line)
        }
    }

    /// Start a new run; refuses an existing run or a non-empty directory.
    pub fn create(root: &Path, config: &SkildConfig, command_line: Vec<String>) -> Result<Self> {
        if root.exists() {
            for marker in [
                RUN_CONFIG_FILE,
                RUN_INFO_FILE,
                CHECKPOINTS_DIR,
                METRICS_FILE,
            ] {
                if root.join(marker).exists() {
                    return Err(RunDirError::AlreadyExists {
                        path: root.to_path_buf(),
                        marker,
                    });
                }
            }
            let mut entries = std::fs::read_dir(root).map_err(io_err("list", root))?;
            if entries.next().is_some() {
                return Err(RunDirError::NotEmpty {
                    path: root.to_path_buf(),
                });
            }
        }
        check_writable(root, &[])?;
        for dir in [TB_DIR, CHECKPOINTS_DIR, LOGS_DIR] {
            let path = root.join(dir);
            std::fs::create_dir_all(&path).map_err(io_err("create", &path))?;
        }
        let now = unix_now();
        let info = RunInfo {
            env_id: config.env.id.clone(),
            seed: config.train.seed,
            started_at: utc_rfc3339(now),
            started_unix: now,
            skild_version: SKILD_VERSION.into(),
            command_line,
            resumes: Vec::new(),
        };
        let run = RunDir {
            root: root.to_path_buf(),
            config: config.clone(),
            info,
        };
        write_replacing(&run.config_path(), config.to_toml().as_bytes())?;
        run.write_info()?;
        Ok(run)
    }

    /// Continue the run in `root`: its config.toml must match `config` (else an error naming the
    /// first differing key, unless `allow_config_change`). Records the resume in run.json.
    pub fn resume(
        root: &Path,
        config: &SkildConfig,
        allow_config_change: bool,
        command_line: Vec<String>,
    ) -> Result<Self> {
        for missing in [RUN_CONFIG_FILE, RUN_INFO_FILE] {
            if !root.join(missing).is_file() {
                return Err(RunDirError::NotARun {
                    path: root.to_path_buf(),
                    missing,
                });
            }
        }
        check_writable(root, &[CHECKPOINTS_DIR, LOGS_DIR, TB_DIR])?;
        let config_path = root.join(RUN_CONFIG_FILE);
        let saved = std::fs::read_to_string(&config_path).map_err(io_err("read", &config_path))?;
        let changes = config_changes(&saved, &config.to_toml(), &config_path)?;
        if !allow_config_change {
            if let Some(err) = config_mismatch(&config_path, &changes) {
                return Err(err);
            }
        }
        let info_path = root.join(RUN_INFO_FILE);
        let text = std::fs::read_to_string(&info_path).map_err(io_err("read", &info_path))?;
        let mut info: RunInfo =
            serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(&text))
                .map_err(|e| RunDirError::Json {
                    path: info_path.clone(),
                    msg: format!("`{}`: {}", e.path(), e.inner()),
                })?;
        info.resumes.push(ResumeRecord {
            at: utc_rfc3339(unix_now()),
            skild_version: SKILD_VERSION.into(),
            command_line,
            changed_keys: changes.iter().map(|c| c.key.clone()).collect(),
        });
        for dir in [TB_DIR, CHECKPOINTS_DIR, LOGS_DIR] {
            let path = root.join(dir);
            std::fs::create_dir_all(&path).map_err(io_err("create", &path))?;
        }
        let run = RunDir {
            root: root.to_path_buf(),
            config: config.clone(),
            info,
        };
        if !changes.is_empty() {
            for c in &changes {
                tracing::warn!(key = %c.key, saved = %c.saved, current = %c.current, "resuming with a changed config key");
            }
            write_replacing(&run.config_path(), config.to_toml().as_bytes())?;
        }
        run.write_info()?;
        Ok(run)
    }

    /// Rewrite run.json atomically.
    fn write_info(&self) -> Result<()> {
        let json = serde_json::to_vec_pretty(&self.info).expect("run info serialises");
        write_replacing(&self.info_path(), &json)
    }

    /// The run directory.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// The config the run trains with.
    pub fn config(&self) -> &SkildConfig {
        &self.config
    }
    /// The contents of run.json.
    pub fn info(&self) -> &RunInfo {
        &self.info
    }
    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join(RUN_CONFIG_FILE)
    }
    /// `run.json`.
    pub fn info_path(&self) -> PathBuf {
        self.root.join(RUN_INFO_FILE)
    }
    /// `metrics.csv`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join(METRICS_FILE)
    }
    /// `tb/`.
    pub fn tb_dir(&self) -> PathBuf {
        self.root.join(TB_DIR)
    }
    /// `logs/<role>.log`, e.g. `logs/learner.log`.
    pub fn log_path(&self, role: &str) -> PathBuf {
        self.root.join(LOGS_DIR).join(format!("{role}.log"))
    }

    /// The run's checkpoints, keeping `train.keep_checkpoints`.
    pub fn checkpoints(&self) -> CheckpointStore {
        CheckpointStore::new(
            self.root.join(CHECKPOINTS_DIR),
            self.config.train.keep_checkpoints,
        )
    }

    /// The folder of the newest complete checkpoint, if any.
    pub fn latest_checkpoint(&self) -> Result<Option<PathBuf>> {
        self.checkpoints().latest()
    }

    /// A writer appending to metrics.csv and a new event file in tb/.
    pub fn metrics_writer(&self) -> Result<MetricsWriter> {
        MetricsWriter::open(&self.metrics_path(), &self.tb_dir())
    }

    /// metrics.csv read back.
    pub fn read_metrics(&self) -> Result<MetricsTable> {
        read_metrics_csv(&self.metrics_path())
    }
}

/// Refuse a run directory that cannot be written (a read-only mount, say) before any training:
/// create and delete a probe file in `root` (created if missing) and in each existing `sub`.
fn check_writable(root: &Path, subs: &[&str]) -> Result<()> {
    let not_writable = |path: &Path| {
        let path = path.to_path_buf();
        move |source| RunDirError::NotWritable { path, source }
    };
    std::fs::create_dir_all(root).map_err(not_writable(root))?;
    let dirs = std::iter::once(root.to_path_buf()).chain(subs.iter().map(|s| root.join(s)));
    for dir in dirs.filter(|d| d.is_dir()) {
        let probe = dir.join(format!(".write-probe-{}", std::process::id()));
        std::fs::write(&probe, b"")
            .and_then(|()| std::fs::remove_file(&probe))
            .map_err(not_writable(&dir))?;
    }
    Ok(())
}

/// Write `path` by writing a sibling temp file, fsyncing it and renaming it over `path`.
fn write_replacing(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io_err("write", &tmp))?;
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(io_err("fsync", &tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err("rename", &tmp))
}
