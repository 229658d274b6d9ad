//! Experiments: a plan of runs (envs × methods × seeds × tasks) kept in one directory, and the
//! report drawn from its finished runs.
//!
//! ```text
//! <experiment>/plan.toml                 the plan, as given
//! <experiment>/plan-name                 its name (the plan file's stem)
//! <experiment>/runs/<job id>/            an ordinary run directory (checkpoints, metrics.csv)
//! <experiment>/runs/<job id>/job.json    written when the job's run and evaluation finished
//! <experiment>/runs/<job id>/eval.json   the job's `skild eval … --json` result
//! <experiment>/runs/<job id>/attempts.jsonl  one line per attempt the runner made: its seconds
//! <experiment>/logs/<job id>.log         the job's commands and their output
//! ```
//!
//! `skild experiment run` skips jobs with a `job.json` (or, with `--store`, a record in the
//! results store, [`store`]), resumes those with a checkpoint and starts the rest; `skild report`
//! reads `eval.json` and `metrics.csv` of finished jobs, or the store's records.

pub mod plan;
pub mod readme;
mod record_text;
pub mod report;
pub mod store;

pub use plan::{is_flat, EnvPlan, EvalPlan, Job, JobKind, Plan, PlanError};
pub use store::{JobResult, RecordedJob, ResolvedConfig, ResultStore, StoreError};

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File marking a finished job.
pub const JOB_DONE_FILE: &str = "job.json";
/// A job's evaluation result.
pub const EVAL_FILE: &str = "eval.json";
/// A job's attempts, one JSON line each, where an earlier version kept them: inside its run
/// folder (now [`ExperimentDir::attempts_file`]).
pub const ATTEMPTS_FILE: &str = "attempts.jsonl";

/// Where a job stands on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    /// Run and evaluation finished.
    Done,
    /// A checkpoint exists: the run resumes from it.
    Started,
    /// Nothing on disk yet.
    New,
}

/// The experiment directory's paths.
#[derive(Debug, Clone)]
pub struct ExperimentDir {
    pub root: PathBuf,
}

impl ExperimentDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        ExperimentDir { root: root.into() }
    }

    /// The plan copy kept with the results.
    pub fn plan_file(&self) -> PathBuf {
        self.root.join("plan.toml")
    }

    /// The plan's name (its file stem, the store's folder of its records), kept beside the copy.
    pub fn plan_name_file(&self) -> PathBuf {
        self.root.join("plan-name")
    }

    /// The name of the plan kept here (the folder's name where none was kept).
    pub fn plan_name(&self) -> String {
        std::fs::read_to_string(self.plan_name_file())
            .map(|t| t.trim().to_string())
            .ok()
            .filter(|n| !n.is_empty())
            .or_else(|| {
                self.root
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
            })
            .unwrap_or_else(|| "experiment".into())
    }

    /// Run directory of a job.
    pub fn run_dir(&self, job: &Job) -> PathBuf {
        self.root.join("runs").join(&job.id)
    }

    /// Log file of a job.
    pub fn log_file(&self, job: &Job) -> PathBuf {
        self.root
            .join("logs")
            .join(format!("{}.log", job.id.replace('/', "__")))
    }

    /// Where the job stands.
    pub fn state(&self, job: &Job) -> JobState {
        let dir = self.run_dir(job);
        if dir.join(JOB_DONE_FILE).is_file() && dir.join(EVAL_FILE).is_file() {
            JobState::Done
        } else if dir.join("checkpoints").join("latest").is_file() {
            JobState::Started
        } else {
            JobState::New
        }
    }

    /// The evaluation result of a finished job, if it has one.
    pub fn eval(&self, job: &Job) -> Option<EvalResult> {
        let text = std::fs::read_to_string(self.run_dir(job).join(EVAL_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// The `job.json` of a finished job.
    pub fn done_record(&self, job: &Job) -> Option<JobRecord> {
        let text = std::fs::read_to_string(self.run_dir(job).join(JOB_DONE_FILE)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// The attempts of a job (`attempts/<job>.jsonl`): beside its run, not in it, so that a run
    /// can start afresh in an empty folder.
    pub fn attempts_file(&self, job: &Job) -> PathBuf {
        self.root
            .join("attempts")
            .join(format!("{}.jsonl", job.id.replace('/', "__")))
    }

    /// Remove the run directory of a job that never reached its first checkpoint (its process
    /// stopped early): it holds no learned state, and `train` refuses a folder that already
    /// holds a run. Its attempts are kept. Returns whether anything was removed.
    pub fn clear_unstarted(&self, job: &Job) -> std::io::Result<bool> {
        let dir = self.run_dir(job);
        if self.state(job) != JobState::New || !dir.is_dir() {
            return Ok(false);
        }
        // Attempts written inside the run by an earlier version move beside it first.
        let legacy = dir.join(ATTEMPTS_FILE);
        if let Ok(text) = std::fs::read_to_string(&legacy) {
            self.append_attempt_lines(job, &text)?;
        }
        std::fs::remove_dir_all(&dir)?;
        Ok(true)
    }

    /// Append one attempt of `job` (kept even when the attempt failed or was interrupted).
    pub fn add_attempt(&self, job: &Job, attempt: &Attempt) -> std::io::Result<()> {
        let line = serde_json::to_string(attempt).expect("an attempt serialises");
        self.append_attempt_lines(job, &format!("{line}\n"))
    }

    fn append_attempt_lines(&self, job: &Job, lines: &str) -> std::io::Result<()> {
        use std::io::Write as _;
        let path = self.attempts_file(job);
        std::fs::create_dir_all(path.parent().expect("attempt files sit in attempts/"))?;
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        file.write_all(lines.as_bytes())
    }

    /// Every attempt of `job` on record (unreadable lines are skipped): those an earlier
    /// version kept in the run directory, then those beside it.
    pub fn attempts(&self, job: &Job) -> Vec<Attempt> {
        [
            self.run_dir(job).join(ATTEMPTS_FILE),
            self.attempts_file(job),
        ]
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .flat_map(|t| {
            t.lines()
                .filter_map(|l| serde_json::from_str(l).ok())
                .collect::<Vec<Attempt>>()
        })
        .collect()
    }

    /// The evaluation file of a skill job's milestone at `steps`.
    pub fn milestone_eval_file(&self, job: &Job, steps: u64) -> PathBuf {
        self.run_dir(job).join(format!("eval-{steps}.json"))
    }

    /// The evaluation of a skill job's milestone, if it has one.
    pub fn milestone_eval(&self, job: &Job, steps: u64) -> Option<EvalResult> {
        let text = std::fs::read_to_string(self.milestone_eval_file(job, steps)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// The env steps of the run's newest checkpoint.
    pub fn checkpoint_step(&self, job: &Job) -> Option<u64> {
        std::fs::read_to_string(self.run_dir(job).join("checkpoints").join("latest"))
            .ok()
            .and_then(|t| t.trim().parse().ok())
    }

    /// The results-store record of a job that finished here: its run's facts (run.json,
    /// eval.json, the `test/…` curves of metrics.csv, the attempts) with the job's config.
    pub fn result_of(
        &self,
        plan: &Plan,
        job: &Job,
        config: &ResolvedConfig,
    ) -> Result<JobResult, StoreError> {
        let dir = self.run_dir(job);
        let eval = self.eval(job).ok_or_else(|| StoreError::Damaged {
            path: dir.clone(),
            why: format!("no readable {EVAL_FILE}"),
        })?;
        self.record_from_run(plan, job, config, eval, None, 0.0)
    }

    /// The record of a skill job's milestone at `steps`, while the job goes on: its own id
    /// (`…/skills@300k`), the milestone's evaluation, the curves up to it, and the seconds of
    /// the earlier attempts plus `seconds_now` of this one.
    pub fn milestone_result_of(
        &self,
        plan: &Plan,
        job: &Job,
        config: &ResolvedConfig,
        steps: u64,
        seconds_now: f64,
    ) -> Result<JobResult, StoreError> {
        let eval = self
            .milestone_eval(job, steps)
            .ok_or_else(|| StoreError::Damaged {
                path: self.milestone_eval_file(job, steps),
                why: "not a readable evaluation".into(),
            })?;
        let mut at = job.clone();
        at.id = job.milestone_id(steps);
        at.steps = steps;
        let mut record = self.record_from_run(plan, job, config, eval, Some(steps), seconds_now)?;
        record.job = RecordedJob::of(&at);
        record.steps = steps;
        Ok(record.seal())
    }

    fn record_from_run(
        &self,
        plan: &Plan,
        job: &Job,
        config: &ResolvedConfig,
        eval: EvalResult,
        up_to: Option<u64>,
        seconds_now: f64,
    ) -> Result<JobResult, StoreError> {
        let dir = self.run_dir(job);
        let damaged = |why: String| StoreError::Damaged {
            path: dir.clone(),
            why,
        };
        let info_path = dir.join(crate::run_dir::directory::RUN_INFO_FILE);
        let info: crate::run_dir::RunInfo = std::fs::read_to_string(&info_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .ok_or_else(|| damaged(format!("no readable {}", info_path.display())))?;
        let mut trained_by = info.skild_version.clone();
        for r in &info.resumes {
            if !trained_by.contains(&r.skild_version) {
                trained_by.push_str(&format!("; resumed by {}", r.skild_version));
            }
        }
        let metrics = crate::run_dir::read_metrics_csv(&dir.join("metrics.csv"))
            .map_err(|e| damaged(format!("metrics.csv: {e}")))?;
        let curves = metrics
            .names()
            .filter(|n| n.starts_with("test/"))
            .map(|n| {
                let points: Vec<(u64, f64)> = metrics
                    .get(n)
                    .iter()
                    .filter(|p| up_to.is_none_or(|m| p.step <= m))
                    .map(|p| (p.step, p.value))
                    .collect();
                (
                    n.to_string(),
                    store::thin_curve(&points, store::CURVE_POINTS),
                )
            })
            .collect();
        let attempts = self.attempts(job);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        Ok(JobResult {
            format: store::RECORD_FORMAT,
            plan: plan.name.clone(),
            job: RecordedJob::of(job),
            steps: job.steps,
            config_digest: config.digest.clone(),
            config: config.keys.clone(),
            trained_by,
            recorded_by: crate::run_dir::run_info::SKILD_VERSION.to_string(),
            cpu: store::cpu_model(),
            finished_at: crate::run_dir::run_info::utc_rfc3339(now),
            wall_seconds: attempts.iter().map(|a| a.seconds).sum::<f64>() + seconds_now,
            attempts: attempts.len(),
            eval,
            curves,
            digest: String::new(),
        }
        .seal())
    }
}

/// What a finished job records beside its run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// The job's commands, as run.
    pub commands: Vec<Vec<String>>,
    /// Seconds from the job's start (or resume) to its end.
    pub seconds: f64,
    /// Digest of the job's resolved config (what a results record must match).
    #[serde(default)]
    pub config_digest: Option<String>,
}

/// One attempt at a job: when it started, how long its commands ran, how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// Start, seconds since the Unix epoch.
    pub started_unix: f64,
    pub seconds: f64,
    /// `finished`, or the failure.
    pub outcome: String,
}

/// The result `skild eval graphs|task --json FILE` writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EvalResult {
    /// Induced-graph visitation with random skills (spec §6.3).
    Graphs(GraphEval),
    /// Task success of a task policy.
    Task(TaskEval),
}

/// `skild eval graphs` as data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphEval {
    pub checkpoint: PathBuf,
    pub env: String,
    pub episodes: usize,
    pub seed: u64,
    /// Row text (`agent, rag, action -> rag`) → % of episodes that induced it, ground-truth graphs.
    pub ground_truth: BTreeMap<String, f64>,
    /// The same with the learned graphs (empty for ground-truth runs).
    pub learned: BTreeMap<String, f64>,
    /// What π_G chose from at this checkpoint: every history row in π_G's order
    /// ([`crate::graph_selection`]). Empty for methods without graph skills, released skill
    /// sets, and the records of binaries that did not read it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub selection: Vec<SelectionEntry>,
}

/// One history row of [`GraphEval::selection`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectionEntry {
    /// Row text, as the visitation keys.
    pub row: String,
    /// Stored transitions that induced it, C(i, c).
    pub replay_count: i64,
    /// Skill executions in the replay that had it as their desired row (every phase).
    pub executions: usize,
    /// π_G's mean probability of it at the replay's skill-start states, % (3 decimals).
    pub policy_percent: f64,
    /// Executions of it in this evaluation that reached it, and all of them.
    pub eval_reached: [usize; 2],
}

/// `skild eval task` as data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskEval {
    pub checkpoint: PathBuf,
    pub env: String,
    pub task: String,
    pub episodes: usize,
    pub seed: u64,
    pub success: f64,
    pub mean_return: f64,
}

impl EvalResult {
    /// Write as pretty JSON.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).expect("eval result serialises");
        std::fs::write(path, text + "\n")
    }
}

impl GraphEval {
    /// From the visitation counts of an evaluation.
    pub fn from_visitation(
        v: &crate::evaluation::Visitation,
        spec: &skild_envs::EnvSpec,
        checkpoint: &Path,
        seed: u64,
    ) -> Self {
        let names = spec.factor_names();
        let percent = |m: &BTreeMap<skild_envs::GraphRow, usize>| {
            m.iter()
                .map(|(row, n)| {
                    (
                        row.to_text(&names),
                        100.0 * *n as f64 / v.episodes.max(1) as f64,
                    )
                })
                .collect()
        };
        GraphEval {
            checkpoint: checkpoint.to_path_buf(),
            env: spec.id.to_string(),
            episodes: v.episodes,
            seed,
            ground_truth: percent(&v.ground_truth),
            learned: percent(&v.learned),
            selection: Vec::new(),
        }
    }

    /// With the checkpoint's graph selection, and how often this evaluation's random skills of
    /// each row reached it (`reached_by_row`: desired row → (reached, executions)).
    pub fn with_selection(
        mut self,
        selection: &[crate::graph_selection::RowSelection],
        reached_by_row: &BTreeMap<skild_envs::GraphRow, (usize, usize)>,
        spec: &skild_envs::EnvSpec,
    ) -> Self {
        let names = spec.factor_names();
        self.selection = selection
            .iter()
            .map(|s| {
                let (hit, all) = reached_by_row.get(&s.row).copied().unwrap_or((0, 0));
                SelectionEntry {
                    row: s.row.to_text(&names),
                    replay_count: s.replay_count,
                    executions: s.executions,
                    policy_percent: (s.policy_probability * 1e5).round() / 1e3,
                    eval_reached: [hit, all],
                }
            })
            .collect();
        self
    }
}
