//! The results store: one small JSON record per finished job, kept in the repository
//! (`results/`) so that a comparison accumulates across machines and working periods.
//!
//! ```text
//! <store>/<plan>/plan.toml                      the plan as last run (what `skild report` reads)
//! <store>/<plan>/<env label>/<method>/s<seed>/skills.json
//! <store>/<plan>/<env label>/<method>/s<seed>/<task>-<setting>.json
//! ```
//!
//! A record holds the job, a digest of its resolved config (and the config itself, so that a
//! changed key can be named), its budget, who trained it, where and when, its wall seconds over
//! every attempt, its `skild eval --json` result and its test curves. It carries a digest of its
//! content (its compact JSON), so a truncated or hand-edited record is refused by name whatever
//! its layout. Records are written once, in the layout of `record_text.rs`: to a temporary
//! file that is then hard-linked into place, which fails when a record exists.

use super::{EvalResult, Job, JobKind};
use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Version of the record layout.
pub const RECORD_FORMAT: u32 = 1;
/// Most points kept per test curve.
pub const CURVE_POINTS: usize = 200;
/// The plan's copy in its store folder.
pub const STORE_PLAN_FILE: &str = "plan.toml";

/// What can be wrong with a store or one of its records; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("results store {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("results store {path} is not writable ({source}): pass a writable --store")]
    NotWritable {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("results record {path} is damaged: {why}; move it away to rerun its job")]
    Damaged { path: PathBuf, why: String },
    #[error(
        "results record {path} does not match its digest (edited by hand or damaged); restore it \
         from git, or move it away to rerun its job"
    )]
    Edited { path: PathBuf },
    #[error("results record {path} belongs to {found}, not to {expected}")]
    Misplaced {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error(
        "results record {path} was made with another config: `{key}` is {recorded} there and \
         {now} in the plan; restore the plan's value, or give the plan another name"
    )]
    ConfigChanged {
        path: PathBuf,
        key: String,
        recorded: String,
        now: String,
    },
    #[error("results record {path} already exists; a record is never overwritten")]
    Exists { path: PathBuf },
}

/// A resolved run config flattened to `section.key = value` lines, and their digest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResolvedConfig {
    /// sha256 of the lines `key = value\n` in key order, hex.
    pub digest: String,
    /// Every key of the resolved config with its value as TOML text.
    pub keys: BTreeMap<String, String>,
}

impl ResolvedConfig {
    /// Flatten a resolved config (any serialisable config).
    pub fn of<T: Serialize>(config: &T) -> Self {
        let value = toml::Value::try_from(config).expect("a config serialises to TOML");
        let mut keys = BTreeMap::new();
        flatten("", &value, &mut keys);
        ResolvedConfig {
            digest: digest_of_keys(&keys),
            keys,
        }
    }

    /// The first key whose value differs from `other`'s (or that one of them lacks).
    pub fn first_difference(&self, other: &ResolvedConfig) -> Option<(String, String, String)> {
        self.first_difference_but(other, |_, _| false)
    }

    /// The first difference from `now` that matters for a record made with `self`: a key added
    /// to the config since then, at its default value (`defaults`), changes nothing the record
    /// measured (a new key defaults to the old behaviour), so it is not one.
    pub fn first_change_since(
        &self,
        now: &ResolvedConfig,
        defaults: &ResolvedConfig,
    ) -> Option<(String, String, String)> {
        self.first_difference_but(now, |key, value| {
            !self.keys.contains_key(key) && defaults.keys.get(key) == Some(value)
        })
    }

    fn first_difference_but(
        &self,
        other: &ResolvedConfig,
        new_key_is_fine: impl Fn(&str, &String) -> bool,
    ) -> Option<(String, String, String)> {
        let absent = || "absent".to_string();
        let all: std::collections::BTreeSet<&String> =
            self.keys.keys().chain(other.keys.keys()).collect();
        all.into_iter().find_map(|k| {
            let (a, b) = (self.keys.get(k), other.keys.get(k));
            if a.is_none() && b.is_some_and(|v| new_key_is_fine(k, v)) {
                return None;
            }
            (a != b).then(|| {
                (
                    k.clone(),
                    a.cloned().unwrap_or_else(absent),
                    b.cloned().unwrap_or_else(absent),
                )
            })
        })
    }
}

fn flatten(prefix: &str, value: &toml::Value, out: &mut BTreeMap<String, String>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.to_string());
        }
    }
}

fn digest_of_keys(keys: &BTreeMap<String, String>) -> String {
    let mut h = Sha256::new();
    for (k, v) in keys {
        h.update(k.as_bytes());
        h.update(b" = ");
        h.update(v.as_bytes());
        h.update(b"\n");
    }
    hex(&h.finalize())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The job a record is of, as the plan names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordedJob {
    /// The job id (`<env label>/<method>/s<seed>/<skills | task-setting>`).
    pub id: String,
    pub env: String,
    pub method: String,
    pub seed: u64,
    pub graphs: String,
    /// Empty for a skill job.
    pub task: String,
    /// Empty for a skill job.
    pub setting: String,
}

impl RecordedJob {
    pub fn of(job: &Job) -> Self {
        let (task, setting) = match &job.kind {
            JobKind::Task { task, setting, .. } => (task.clone(), setting.clone()),
            JobKind::Skills => (String::new(), String::new()),
        };
        RecordedJob {
            id: job.id.clone(),
            env: job.env.clone(),
            method: job.method.clone(),
            seed: job.seed,
            graphs: job.graphs.clone(),
            task,
            setting,
        }
    }
}

/// One finished job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobResult {
    pub format: u32,
    /// The plan's name (its file stem).
    pub plan: String,
    pub job: RecordedJob,
    /// Env steps the job trained for (its budget).
    pub steps: u64,
    /// Digest of the resolved config.
    pub config_digest: String,
    /// The resolved config, key by key.
    pub config: BTreeMap<String, String>,
    /// skild version and commit that trained the run (its run.json).
    pub trained_by: String,
    /// skild version and commit that wrote this record.
    pub recorded_by: String,
    /// The CPU model the job ran on.
    pub cpu: String,
    /// When the job finished, RFC 3339 UTC.
    pub finished_at: String,
    /// Wall seconds of the job's commands over all its attempts (training and evaluation).
    pub wall_seconds: f64,
    /// How many times the runner started the job.
    pub attempts: usize,
    /// The job's `skild eval graphs|task --json` result.
    pub eval: EvalResult,
    /// Each `test/…` metric of the run as (env step, value), at most [`CURVE_POINTS`] points.
    pub curves: BTreeMap<String, Vec<(u64, f64)>>,
    /// sha256 of this record's JSON text with this field empty.
    pub digest: String,
}

impl JobResult {
    /// The digest of the record's text with `digest` empty.
    fn own_digest(&self) -> String {
        let mut blank = self.clone();
        blank.digest = String::new();
        let text = serde_json::to_string(&blank).expect("a record serialises");
        hex(&Sha256::digest(text.as_bytes()))
    }

    /// Fill in `digest` (the last step before writing).
    pub fn seal(mut self) -> Self {
        self.digest = self.own_digest();
        self
    }

    /// The resolved config the record was made with.
    pub fn resolved_config(&self) -> ResolvedConfig {
        ResolvedConfig {
            digest: self.config_digest.clone(),
            keys: self.config.clone(),
        }
    }
}

/// `points` thinned to at most `max` evenly spaced points, keeping the first and the last.
pub fn thin_curve(points: &[(u64, f64)], max: usize) -> Vec<(u64, f64)> {
    if points.len() <= max || max < 2 {
        return points.to_vec();
    }
    let last = points.len() - 1;
    (0..max)
        .map(|i| points[(i * last + (max - 1) / 2) / (max - 1)])
        .collect()
}

/// A results store folder.
#[derive(Debug, Clone)]
pub struct ResultStore {
    pub root: PathBuf,
}

impl ResultStore {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        ResultStore { root: root.into() }
    }

    /// The folder of one plan's records.
    pub fn plan_dir(&self, plan: &str) -> PathBuf {
        self.root.join(plan)
    }

    /// Where the record of `job` of `plan` lives.
    pub fn record_path(&self, plan: &str, job: &Job) -> PathBuf {
        self.plan_dir(plan).join(format!("{}.json", job.id))
    }

    /// Make the plan's folder and prove it writable, before any job runs.
    pub fn prepare(&self, plan: &str) -> Result<(), StoreError> {
        let dir = self.plan_dir(plan);
        std::fs::create_dir_all(&dir).map_err(|source| StoreError::NotWritable {
            path: dir.clone(),
            source,
        })?;
        let probe = dir.join(format!(".write-probe-{}", std::process::id()));
        std::fs::write(&probe, b"").map_err(|source| StoreError::NotWritable {
            path: dir.clone(),
            source,
        })?;
        let _ = std::fs::remove_file(&probe);
        Ok(())
    }

    /// Keep the plan's text beside its records (the report reads it).
    pub fn keep_plan(&self, plan: &str, text: &str) -> Result<(), StoreError> {
        let path = self.plan_dir(plan).join(STORE_PLAN_FILE);
        if std::fs::read_to_string(&path).is_ok_and(|kept| kept == text) {
            return Ok(());
        }
        write_atomically(&path, text.as_bytes(), true)
    }

    /// Read and check one record file.
    pub fn read(&self, path: &Path) -> Result<JobResult, StoreError> {
        let text = std::fs::read_to_string(path).map_err(|source| StoreError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let record: JobResult = serde_json::from_str(&text).map_err(|e| StoreError::Damaged {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        if record.format != RECORD_FORMAT {
            return Err(StoreError::Damaged {
                path: path.to_path_buf(),
                why: format!(
                    "record format {} (this skild reads {RECORD_FORMAT})",
                    record.format
                ),
            });
        }
        if record.digest != record.own_digest() {
            return Err(StoreError::Edited {
                path: path.to_path_buf(),
            });
        }
        Ok(record)
    }

    /// The record of `job`, if one exists, checked against the plan: the same plan, job and
    /// resolved config (keys added to the config since, at their `defaults`, aside). A record
    /// that disagrees is an error, never a reason to rerun.
    pub fn lookup(
        &self,
        plan: &str,
        job: &Job,
        config: &ResolvedConfig,
        defaults: &ResolvedConfig,
    ) -> Result<Option<JobResult>, StoreError> {
        let path = self.record_path(plan, job);
        if !path.exists() {
            return Ok(None);
        }
        let record = self.read(&path)?;
        let expected = format!("plan {plan}, job {}", job.id);
        let found = format!("plan {}, job {}", record.plan, record.job.id);
        if found != expected || record.job != RecordedJob::of(job) {
            return Err(StoreError::Misplaced {
                path,
                found,
                expected,
            });
        }
        if record.config_digest != config.digest {
            if let Some((key, recorded, now)) = record
                .resolved_config()
                .first_change_since(config, defaults)
            {
                return Err(StoreError::ConfigChanged {
                    path,
                    key,
                    recorded,
                    now,
                });
            }
        }
        Ok(Some(record))
    }

    /// Write a new record; an existing one is an error.
    pub fn write_new(&self, record: &JobResult) -> Result<PathBuf, StoreError> {
        let path = self
            .root
            .join(&record.plan)
            .join(format!("{}.json", record.job.id));
        let text = super::record_text::to_record_text(record);
        write_atomically(&path, text.as_bytes(), false)?;
        Ok(path)
    }

    /// The plans in the store (folders holding a plan.toml), sorted.
    pub fn plans(&self) -> Result<Vec<String>, StoreError> {
        let io = |source| StoreError::Io {
            path: self.root.clone(),
            source,
        };
        let mut plans = Vec::new();
        for entry in std::fs::read_dir(&self.root).map_err(io)? {
            let entry = entry.map_err(io)?;
            if entry.path().join(STORE_PLAN_FILE).is_file() {
                plans.push(entry.file_name().to_string_lossy().into_owned());
            }
        }
        plans.sort();
        Ok(plans)
    }

    /// The text of a plan kept in the store.
    pub fn plan_text(&self, plan: &str) -> Result<String, StoreError> {
        let path = self.plan_dir(plan).join(STORE_PLAN_FILE);
        std::fs::read_to_string(&path).map_err(|source| StoreError::Io { path, source })
    }

    /// Every record file of a plan, read: the good ones, and an error for each bad one (a
    /// damaged record does not hide the others).
    pub fn records(&self, plan: &str) -> (Vec<JobResult>, Vec<StoreError>) {
        let mut files = Vec::new();
        let mut errors = Vec::new();
        collect_json(&self.plan_dir(plan), &mut files, &mut errors);
        files.sort();
        let mut records = Vec::new();
        for path in files {
            match self.read(&path) {
                Ok(r) if r.plan == plan => records.push(r),
                Ok(r) => errors.push(StoreError::Misplaced {
                    path,
                    found: format!("plan {}", r.plan),
                    expected: format!("plan {plan}"),
                }),
                Err(e) => errors.push(e),
            }
        }
        (records, errors)
    }
}

fn collect_json(dir: &Path, files: &mut Vec<PathBuf>, errors: &mut Vec<StoreError>) {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(source) => {
            errors.push(StoreError::Io {
                path: dir.to_path_buf(),
                source,
            });
            return;
        }
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            collect_json(&path, files, errors);
        } else if path.extension().is_some_and(|e| e == "json") {
            files.push(path);
        }
    }
}

/// Write `bytes` to `path` through a synced temporary file. Without `replace`, the file is
/// hard-linked into place, which fails when `path` exists; with it, renamed over it.
fn write_atomically(path: &Path, bytes: &[u8], replace: bool) -> Result<(), StoreError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| StoreError::Io { path, source }
    };
    let dir = path.parent().expect("store files sit in a folder");
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    if !replace && path.exists() {
        return Err(StoreError::Exists {
            path: path.to_path_buf(),
        });
    }
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        path.file_name().expect("a file name").to_string_lossy(),
        std::process::id()
    ));
    let mut file = std::fs::File::create(&tmp).map_err(io(&tmp))?;
    file.write_all(bytes).map_err(io(&tmp))?;
    file.sync_all().map_err(io(&tmp))?;
    drop(file);
    let placed = if replace {
        std::fs::rename(&tmp, path)
    } else {
        std::fs::hard_link(&tmp, path)
    };
    let _ = std::fs::remove_file(&tmp);
    match placed {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            return Err(StoreError::Exists {
                path: path.to_path_buf(),
            })
        }
        Err(source) => return Err(io(path)(source)),
    }
    // The new name is durable once its folder is synced.
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// The CPU model this process runs on (`model name` of /proc/cpuinfo).
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::TaskEval;

    fn job() -> Job {
        Job {
            id: "installing_printer/skild/s0/install_printer-spec".into(),
            label: "installing_printer".into(),
            env: "installing_printer".into(),
            method: "skild".into(),
            seed: 0,
            graphs: "ground-truth".into(),
            steps: 1000,
            kind: JobKind::Task {
                task: "install_printer".into(),
                setting: "spec".into(),
                skills: Some(0),
            },
            configs: Vec::new(),
        }
    }

    fn config(lr: f64) -> ResolvedConfig {
        #[derive(Serialize)]
        struct Upper {
            lr: f64,
            hidden: Vec<u32>,
        }
        #[derive(Serialize)]
        struct Cfg {
            upper: Upper,
        }
        ResolvedConfig::of(&Cfg {
            upper: Upper {
                lr,
                hidden: vec![128, 128],
            },
        })
    }

    fn record(config: &ResolvedConfig) -> JobResult {
        let job = job();
        JobResult {
            format: RECORD_FORMAT,
            plan: "p".into(),
            job: RecordedJob::of(&job),
            steps: job.steps,
            config_digest: config.digest.clone(),
            config: config.keys.clone(),
            trained_by: "0.1.0 (commit abc)".into(),
            recorded_by: "0.1.0 (commit abc)".into(),
            cpu: "test cpu".into(),
            finished_at: "2026-01-01T00:00:00Z".into(),
            wall_seconds: 12.5,
            attempts: 1,
            eval: EvalResult::Task(TaskEval {
                checkpoint: "c".into(),
                env: "installing_printer".into(),
                task: "install_printer".into(),
                episodes: 10,
                seed: 7,
                success: 0.5,
                mean_return: -3.0,
            }),
            curves: BTreeMap::from([("test/episode/success".into(), vec![(10, 0.0), (20, 0.5)])]),
            digest: String::new(),
        }
        .seal()
    }

    #[test]
    fn a_config_flattens_to_keys_and_names_the_first_difference() {
        let (a, b) = (config(1e-3), config(1e-4));
        assert_eq!(a.keys["upper.lr"], "0.001");
        assert_eq!(a.keys["upper.hidden"], "[128, 128]");
        assert_ne!(a.digest, b.digest);
        assert_eq!(a.digest, config(1e-3).digest);
        let (key, x, y) = a.first_difference(&b).unwrap();
        assert_eq!(
            (key.as_str(), x.as_str(), y.as_str()),
            ("upper.lr", "0.001", "0.0001")
        );
    }

    #[test]
    fn a_record_is_written_once_and_read_back() {
        let dir = tempdir();
        let store = ResultStore::new(&dir);
        store.prepare("p").unwrap();
        let cfg = config(1e-3);
        let rec = record(&cfg);
        let path = store.write_new(&rec).unwrap();
        assert!(path.ends_with("p/installing_printer/skild/s0/install_printer-spec.json"));
        assert_eq!(
            store.lookup("p", &job(), &cfg, &cfg).unwrap(),
            Some(rec.clone())
        );
        assert!(matches!(
            store.write_new(&rec),
            Err(StoreError::Exists { .. })
        ));
        // A changed config is refused, naming the key.
        let err = store
            .lookup("p", &job(), &config(1e-4), &config(1e-3))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`upper.lr`") && err.contains(&path.display().to_string()),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_key_added_since_at_its_default_is_no_change() {
        let old = config(1e-3);
        let mut now = old.clone();
        now.keys
            .insert("train.durability".into(), "\"process\"".into());
        let mut defaults = now.clone();
        defaults.keys.insert("upper.lr".into(), "0.5".into());
        assert_eq!(old.first_change_since(&now, &defaults), None);
        // At another value than its default, the new key is a change.
        now.keys
            .insert("train.durability".into(), "\"host\"".into());
        let (key, recorded, value) = old.first_change_since(&now, &defaults).unwrap();
        assert_eq!(
            (key.as_str(), recorded.as_str(), value.as_str()),
            ("train.durability", "absent", "\"host\"")
        );
        // A key the record has and the config lost is a change.
        let mut lost = old.clone();
        lost.keys.remove("upper.lr");
        assert!(old.first_change_since(&lost, &defaults).is_some());
    }

    #[test]
    fn damaged_and_edited_records_are_named_and_do_not_hide_the_others() {
        let dir = tempdir();
        let store = ResultStore::new(&dir);
        let cfg = config(1e-3);
        let good = record(&cfg);
        let path = store.write_new(&good).unwrap();
        let mut other = good.clone();
        other.job.id = "installing_printer/skild/s0/install_printer-tuned".into();
        other.job.setting = "tuned".into();
        let other_path = store.write_new(&other.seal()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        // Truncated.
        std::fs::write(&path, &text[..text.len() / 2]).unwrap();
        let err = store
            .lookup("p", &job(), &cfg, &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("damaged") && err.contains(&path.display().to_string()),
            "{err}"
        );
        let (records, errors) = store.records("p");
        assert_eq!(records.len(), 1);
        assert_eq!(errors.len(), 1);
        // Edited by hand: valid JSON with another figure.
        std::fs::write(&path, text.replace("\"success\": 0.5", "\"success\": 0.9")).unwrap();
        let err = store
            .lookup("p", &job(), &cfg, &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("digest") && err.contains(&path.display().to_string()),
            "{err}"
        );
        assert!(store.read(&other_path).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_record_of_another_plan_is_refused() {
        let dir = tempdir();
        let store = ResultStore::new(&dir);
        let cfg = config(1e-3);
        let mut rec = record(&cfg);
        rec.plan = "q".into();
        let written = store.write_new(&rec.seal()).unwrap();
        let placed = store.record_path("p", &job());
        std::fs::create_dir_all(placed.parent().unwrap()).unwrap();
        std::fs::rename(written, &placed).unwrap();
        let err = store
            .lookup("p", &job(), &cfg, &cfg)
            .unwrap_err()
            .to_string();
        assert!(err.contains("belongs to plan q"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_read_only_store_is_named_before_any_job() {
        let err = ResultStore::new("/proc/skild-store")
            .prepare("p")
            .unwrap_err();
        assert!(err.to_string().contains("/proc/skild-store"), "{err}");
    }

    #[test]
    fn a_record_with_the_full_config_and_three_full_curves_stays_under_20_kb() {
        let cfg = ResolvedConfig::of(&skild_core::config::SkildConfig::default());
        let mut rec = record(&cfg);
        let curve = |value: fn(u64) -> f64| -> Vec<(u64, f64)> {
            (1..=CURVE_POINTS as u64)
                .map(|i| (i * 6500, value(i)))
                .collect()
        };
        rec.curves = BTreeMap::from([
            (
                "test/episode/return".into(),
                curve(|i| -300.0 + i as f64 * 0.37),
            ),
            (
                "test/episode/success".into(),
                curve(|i| (i % 11) as f64 / 10.0),
            ),
            (
                "test/lower/reached_graph".into(),
                curve(|i| (i % 7) as f64 / 10.0),
            ),
        ]);
        let rec = rec.seal();
        let dir = tempdir();
        let store = ResultStore::new(&dir);
        store.prepare("p").unwrap();
        let path = store.write_new(&rec).unwrap();
        let bytes = std::fs::metadata(&path).unwrap().len();
        assert!(bytes < 20_000, "{bytes} bytes");
        assert_eq!(store.read(&path).unwrap(), rec);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn curves_thin_to_evenly_spaced_points_with_both_ends() {
        let points: Vec<(u64, f64)> = (0..1000).map(|i| (i, i as f64)).collect();
        let thin = thin_curve(&points, 200);
        assert_eq!(thin.len(), 200);
        assert_eq!(thin[0], (0, 0.0));
        assert_eq!(thin[199], (999, 999.0));
        assert!(thin.windows(2).all(|w| w[0].0 < w[1].0));
        assert_eq!(thin_curve(&points[..50], 200).len(), 50);
    }

    fn tempdir() -> PathBuf {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let d = std::env::temp_dir().join(format!(
            "skild-store-test-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&d);
        d
    }
}
