//! `skild experiment run PLAN --on slurm`: every unfinished job of the plan as one `sbatch` job
//! that runs `skild experiment run-job`, each task job `--dependency=afterok:` on its skill job
//! (and cancelled by Slurm when that fails), so a unit needs no waiting runner. Submissions are
//! kept in `<experiment>/slurm.json`; `skild experiment status` reads Slurm's view of them
//! (`squeue` for queued jobs, `sacct` for ended ones).
//!
//! A job that was cancelled, pre-empted or stopped at its time limit is submitted again by the
//! next `experiment run --on slurm` and resumes from its last checkpoint (`--requeue` lets Slurm
//! do the same after a pre-emption); a job with a record, or one still in the queue, is never
//! submitted again.

use super::job::skild_binary;
use super::prepare::Prepared;
use super::RunArgs;
use anyhow::{bail, Context, Result};
use clap::Args;
use serde::{Deserialize, Serialize};
use skild_learner::experiment::{ExperimentDir, JobState};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// The `--on slurm` options of `skild experiment run`.
#[derive(Args, Default)]
pub struct SlurmArgs {
    /// Slurm partition of every job (default: the cluster's default partition).
    #[arg(long)]
    pub partition: Option<String>,
    /// CPUs per job, also its thread count (default: RAYON_NUM_THREADS of this shell, else 2).
    #[arg(long)]
    pub cpus_per_job: Option<usize>,
    /// Time limit per job in Slurm's format (`90` minutes, `4:00:00`, `1-00:00:00`).
    #[arg(long)]
    pub time_limit: Option<String>,
    /// Memory per job (Slurm's `--mem`, e.g. `4G`).
    #[arg(long)]
    pub mem: Option<String>,
    /// An extra `sbatch` argument, repeatable (`--sbatch-arg=--qos=long`).
    #[arg(long = "sbatch-arg", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
}

/// The submissions of a plan's jobs.
const STATE_FILE: &str = "slurm.json";

/// One `sbatch` of one job.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Submission {
    slurm_id: String,
    /// RFC 3339 UTC.
    submitted_at: String,
    script: PathBuf,
    log: PathBuf,
}

/// Every submission, by job id, oldest first.
#[derive(Debug, Default, Serialize, Deserialize)]
struct Submissions {
    jobs: BTreeMap<String, Vec<Submission>>,
}

impl Submissions {
    fn read(exp: &ExperimentDir) -> Result<Submissions> {
        let path = exp.root.join(STATE_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text)
                .with_context(|| format!("{} is damaged", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Submissions::default()),
            Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
        }
    }

    fn write(&self, exp: &ExperimentDir) -> Result<()> {
        let path = exp.root.join(STATE_FILE);
        let tmp = exp.root.join(format!(".{STATE_FILE}.tmp"));
        std::fs::write(&tmp, serde_json::to_string_pretty(self)? + "\n")
            .with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
    }

    fn latest(&self, job: &str) -> Option<&Submission> {
        self.jobs.get(job).and_then(|s| s.last())
    }
}

/// Slurm's state of a job, as `squeue` or `sacct` print it (`PENDING`, `COMPLETED`, …).
#[derive(Debug, Clone, PartialEq, Eq)]
struct SlurmState {
    state: String,
    reason: String,
}

impl SlurmState {
    /// Queued or running: Slurm will still run it.
    fn is_active(&self) -> bool {
        matches!(
            self.state.as_str(),
            "PENDING"
                | "RUNNING"
                | "CONFIGURING"
                | "COMPLETING"
                | "REQUEUED"
                | "REQUEUE_HOLD"
                | "REQUEUE_FED"
                | "RESIZING"
                | "SUSPENDED"
                | "STAGE_OUT"
                | "SIGNALING"
        )
    }

    /// The word `experiment status` shows.
    fn word(&self) -> &'static str {
        match self.state.as_str() {
            "COMPLETED" => "done",
            "RUNNING" | "CONFIGURING" | "COMPLETING" | "STAGE_OUT" | "SIGNALING" => "running",
            s if s.starts_with("CANCELLED") => "cancelled",
            "TIMEOUT" | "DEADLINE" => "past its time limit",
            "PREEMPTED" => "pre-empted",
            "FAILED" | "OUT_OF_MEMORY" | "NODE_FAIL" | "BOOT_FAIL" => "failed",
            _ if self.is_active() => "pending",
            _ => "unknown",
        }
    }
}

/// Slurm's view of the plan's submissions, for `experiment status` and the submitter.
pub struct SlurmView {
    submissions: Submissions,
    states: BTreeMap<String, SlurmState>,
    /// Why Slurm could not be asked, when it could not.
    unreachable: Option<String>,
}

impl SlurmView {
    /// The submissions kept in the experiment directory and, when there are any, their states.
    pub fn read(exp: &ExperimentDir) -> Result<SlurmView> {
        let submissions = Submissions::read(exp)?;
        let ids: Vec<String> = submissions
            .jobs
            .values()
            .flatten()
            .map(|s| s.slurm_id.clone())
            .collect();
        let (states, unreachable) = if ids.is_empty() {
            (BTreeMap::new(), None)
        } else {
            match query_states(&ids) {
                Ok(states) => (states, None),
                Err(e) => (BTreeMap::new(), Some(format!("{e:#}"))),
            }
        };
        Ok(SlurmView {
            submissions,
            states,
            unreachable,
        })
    }

    /// The latest submission of `job` and its state, as one line of `experiment status`.
    pub fn line(&self, job: &str) -> Option<String> {
        let sub = self.submissions.latest(job)?;
        let id = &sub.slurm_id;
        Some(match (&self.unreachable, self.states.get(id)) {
            (Some(why), _) => format!("slurm job {id}: Slurm not reachable: {why}"),
            (None, None) => format!("slurm job {id}: unknown to squeue and sacct"),
            (None, Some(s)) => {
                let mut line = format!("slurm job {id}: {} ({}", s.word(), s.state);
                if !s.reason.is_empty() && s.reason != "None" {
                    line.push_str(&format!(", {}", s.reason));
                }
                line.push(')');
                if matches!(s.word(), "failed" | "past its time limit" | "cancelled") {
                    line.push_str(&format!(", log {}", sub.log.display()));
                }
                line
            }
        })
    }
}

/// `squeue` for jobs in the queue, then `sacct` for the others (with `--completion` where the
/// cluster keeps job completions but no accounting database).
fn query_states(ids: &[String]) -> Result<BTreeMap<String, SlurmState>> {
    let mut states = BTreeMap::new();
    let queue = slurm_command("squeue", &["-h", "-o", "%i|%T|%r"])?;
    for line in queue.lines() {
        let f: Vec<&str> = line.split('|').collect();
        if f.len() == 3 && ids.iter().any(|i| i == f[0]) {
            states.insert(
                f[0].to_string(),
                SlurmState {
                    state: f[1].to_string(),
                    reason: f[2].to_string(),
                },
            );
        }
    }
    let ended: Vec<&String> = ids.iter().filter(|i| !states.contains_key(*i)).collect();
    if ended.is_empty() {
        return Ok(states);
    }
    let list = ended
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(",");
    let accounting = ["-n", "-P", "-X", "-j", &list, "-o", "JobID,State,Reason"];
    let text = match slurm_command("sacct", &accounting) {
        Ok(t) => t,
        Err(e) if format!("{e:#}").contains("accounting storage is disabled") => slurm_command(
            "sacct",
            &["-c", "-n", "-P", "-j", &list, "-o", "JobID,State"],
        )?,
        Err(e) => return Err(e),
    };
    for line in text.lines() {
        let f: Vec<&str> = line.split('|').collect();
        if f.len() >= 2 && ended.iter().any(|i| *i == f[0]) {
            // `CANCELLED by 0` → `CANCELLED`.
            let state = f[1].split_whitespace().next().unwrap_or("").to_string();
            // A requeued job has several lines; the last one is its current state.
            states.insert(
                f[0].to_string(),
                SlurmState {
                    state,
                    reason: f.get(2).unwrap_or(&"").to_string(),
                },
            );
        }
    }
    Ok(states)
}

/// Run a Slurm client command; its stdout, or an error with its stderr.
fn slurm_command(program: &str, args: &[&str]) -> Result<String> {
    let out = Command::new(program)
        .args(args)
        .output()
        .with_context(|| format!("running {program}"))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() || stderr.contains("accounting storage is disabled") {
        bail!(
            "`{program} {}` failed ({}): {}",
            args.join(" "),
            out.status,
            stderr.trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Is `program` an executable file in a folder of PATH?
fn on_path(program: &str) -> bool {
    std::env::var_os("PATH").is_some_and(|paths| {
        std::env::split_paths(&paths).any(|dir| {
            std::fs::metadata(dir.join(program)).is_ok_and(|m| {
                use std::os::unix::fs::PermissionsExt as _;
                m.is_file() && m.permissions().mode() & 0o111 != 0
            })
        })
    })
}

/// `path` as an absolute path (the jobs run on other nodes, from another folder).
fn absolute(path: &Path) -> Result<PathBuf> {
    if path.is_absolute() {
        Ok(path.to_path_buf())
    } else {
        Ok(std::env::current_dir()?.join(path))
    }
}

/// A shell word in single quotes.
fn quoted(word: &str) -> String {
    format!("'{}'", word.replace('\'', r"'\''"))
}

/// `skild experiment run PLAN --on slurm`.
pub fn submit_plan(a: &RunArgs) -> Result<ExitCode> {
    // Everything that can be wrong is found before anything is submitted.
    for program in ["sbatch", "squeue", "sacct"] {
        if !on_path(program) {
            bail!(
                "`{program}` is not on PATH: --on slurm needs the Slurm client commands \
                 (Debian: slurm-client); nothing was submitted"
            );
        }
    }
    let mut plan_args = a.plan.clone();
    plan_args.plan = absolute(&plan_args.plan)?;
    plan_args.dir = Some(absolute(&super::prepare::experiment_dir(&a.plan).root)?);
    plan_args.store = plan_args.store.as_deref().map(absolute).transpose()?;
    let mut p = Prepared::load(&plan_args)?;
    if let Some(partition) = &a.slurm.partition {
        let listed = slurm_command("sinfo", &["-h", "-o", "%P"])?;
        let partitions: Vec<&str> = listed.lines().map(|l| l.trim_end_matches('*')).collect();
        if !partitions.contains(&partition.as_str()) {
            bail!(
                "partition {partition:?} does not exist on this cluster (sinfo lists: {}); \
                 nothing was submitted",
                partitions.join(", ")
            );
        }
    }
    let cpus = match a.slurm.cpus_per_job {
        Some(0) => bail!("--cpus-per-job must be at least 1"),
        Some(n) => n,
        None => std::env::var("RAYON_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok())
            .filter(|&n: &usize| n > 0)
            .unwrap_or(2),
    };
    p.open_for_writing()?;
    let n = p.jobs.len();
    for k in 0..n {
        p.import_finished(k)?;
    }
    let view = SlurmView::read(&p.exp)?;
    if let Some(why) = &view.unreachable {
        bail!("cannot read the state of this plan's Slurm jobs: {why}; nothing was submitted");
    }
    let mut submissions = view.submissions;
    let bin = skild_binary()?;
    let cwd = std::env::current_dir()?;
    let scripts = p.exp.root.join("slurm");
    std::fs::create_dir_all(&scripts).with_context(|| format!("creating {}", scripts.display()))?;
    std::fs::create_dir_all(p.exp.root.join("logs"))?;
    // The Slurm id each job can be waited on with, when it is queued or running.
    let mut queued: Vec<Option<String>> = (0..n)
        .map(|k| view_active(&view.states, &submissions, &p.jobs[k].id))
        .collect();
    let (mut submitted, mut done) = (Vec::new(), 0);
    for k in 0..n {
        let job = &p.jobs[k];
        if p.is_done(k) && !p.must_retrain(k) {
            done += 1;
            continue;
        }
        if queued[k].is_some() {
            continue;
        }
        let dependency = match p.needs(k) {
            Some(s) if p.exp.state(&p.jobs[s]) != JobState::Done => match &queued[s] {
                Some(id) => Some(id.clone()),
                None => bail!(
                    "internal: skill job {} is neither finished nor queued",
                    p.jobs[s].id
                ),
            },
            _ => None,
        };
        let name = job.id.replace('/', "__");
        let script = scripts.join(format!("{name}.sh"));
        let log = p.exp.root.join("logs").join(format!("{name}.slurm.out"));
        let mut run_job = vec![
            quoted(&bin.display().to_string()),
            "experiment run-job".into(),
            quoted(&plan_args.plan.display().to_string()),
            "--job".into(),
            quoted(&job.id),
            "--dir".into(),
            quoted(&p.exp.root.display().to_string()),
        ];
        if let Some(store) = &plan_args.store {
            run_job.extend(["--store".into(), quoted(&store.display().to_string())]);
        }
        let text = format!(
            "#!/bin/sh\n# Job {} of plan {}, submitted by `skild experiment run --on slurm`.\n\
             export RAYON_NUM_THREADS={cpus}\nexec {}\n",
            job.id,
            p.plan.name,
            run_job.join(" ")
        );
        std::fs::write(&script, text).with_context(|| format!("writing {}", script.display()))?;
        let mut args: Vec<String> = vec![
            "--parsable".into(),
            format!("--job-name=skild:{}", job.id),
            format!("--output={}", log.display()),
            "--open-mode=append".into(),
            format!("--cpus-per-task={cpus}"),
            format!("--chdir={}", cwd.display()),
            "--requeue".into(),
            "--kill-on-invalid-dep=yes".into(),
        ];
        if let Some(part) = &a.slurm.partition {
            args.push(format!("--partition={part}"));
        }
        if let Some(t) = &a.slurm.time_limit {
            args.push(format!("--time={t}"));
        }
        if let Some(m) = &a.slurm.mem {
            args.push(format!("--mem={m}"));
        }
        if let Some(id) = &dependency {
            args.push(format!("--dependency=afterok:{id}"));
        }
        args.extend(a.slurm.sbatch_args.iter().cloned());
        args.push(script.display().to_string());
        let arg_refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = slurm_command("sbatch", &arg_refs)
            .with_context(|| format!("submitting job {}", job.id))?;
        let slurm_id = out
            .trim()
            .split(';')
            .next()
            .filter(|id| !id.is_empty())
            .with_context(|| format!("sbatch printed no job id for {}: {out:?}", job.id))?
            .to_string();
        println!(
            "submit   {} as slurm job {slurm_id}{}",
            job.id,
            dependency
                .as_ref()
                .map(|d| format!(" (after {d})"))
                .unwrap_or_default()
        );
        submissions
            .jobs
            .entry(job.id.clone())
            .or_default()
            .push(Submission {
                slurm_id: slurm_id.clone(),
                submitted_at: skild_learner::run_dir::run_info::utc_rfc3339(unix_now()),
                script,
                log,
            });
        // Kept after each submission, so an error later loses no job id.
        submissions.write(&p.exp)?;
        queued[k] = Some(slurm_id.clone());
        submitted.push(slurm_id);
    }
    let in_queue = n - done - submitted.len();
    println!(
        "experiment {}: {n} jobs, {done} finished, {} submitted, {in_queue} already in the \
         queue; follow them with: skild experiment status {} --dir {}{}",
        p.exp.root.display(),
        submitted.len(),
        a.plan.plan.display(),
        p.exp.root.display(),
        a.plan
            .store
            .as_ref()
            .map(|s| format!(" --store {}", s.display()))
            .unwrap_or_default()
    );
    Ok(ExitCode::SUCCESS)
}

fn view_active(
    states: &BTreeMap<String, SlurmState>,
    submissions: &Submissions,
    job: &str,
) -> Option<String> {
    let sub = submissions.latest(job)?;
    states
        .get(&sub.slurm_id)
        .filter(|s| s.is_active())
        .map(|_| sub.slurm_id.clone())
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slurm_states_read_as_the_status_words() {
        let s = |state: &str| SlurmState {
            state: state.into(),
            reason: String::new(),
        };
        assert_eq!(s("PENDING").word(), "pending");
        assert!(s("PENDING").is_active() && s("RUNNING").is_active());
        assert_eq!(s("COMPLETED").word(), "done");
        assert_eq!(s("CANCELLED").word(), "cancelled");
        assert_eq!(s("TIMEOUT").word(), "past its time limit");
        assert_eq!(s("OUT_OF_MEMORY").word(), "failed");
        assert!(!s("COMPLETED").is_active() && !s("TIMEOUT").is_active());
    }

    #[test]
    fn shell_words_are_quoted() {
        assert_eq!(quoted("a b"), "'a b'");
        assert_eq!(quoted("it's"), r"'it'\''s'");
    }
}
