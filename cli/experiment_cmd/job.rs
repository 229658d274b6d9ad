//! One job: its commands (train or resume, then evaluate), run with their output in its log,
//! each attempt's seconds kept, then its `job.json` and its record. The local runner runs
//! [`execute`] in a worker thread; `skild experiment run-job` (what a Slurm job runs) runs it
//! here and records the job itself.

use super::prepare::Prepared;
use super::RunJobArgs;
use anyhow::{bail, Context, Result};
use skild_learner::experiment::{
    Attempt, ExperimentDir, Job, JobKind, JobRecord, JobState, Plan, EVAL_FILE, JOB_DONE_FILE,
};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Instant;

/// The `skild` binary that runs the jobs: this one.
pub fn skild_binary() -> Result<PathBuf> {
    std::env::current_exe().context("locating the skild binary for the jobs")
}

/// The job's commands, in order: train (or resume), then evaluate.
pub fn job_commands(exp: &ExperimentDir, jobs: &[Job], job: &Job, plan: &Plan) -> Vec<Vec<String>> {
    let run_dir = exp.run_dir(job);
    let d = run_dir.display().to_string();
    let mut train: Vec<String> = if exp.state(job) == JobState::Started {
        ["train", "--local", "--run-dir", &d, "--resume"]
            .map(String::from)
            .to_vec()
    } else {
        let mut c: Vec<String> = [
            "train",
            "--local",
            "--env",
            &job.env,
            "--graphs",
            &job.graphs,
        ]
        .map(String::from)
        .to_vec();
        c.extend([
            "--seed".into(),
            job.seed.to_string(),
            "--run-dir".into(),
            d.clone(),
        ]);
        if job.method != "skild" {
            c.extend(["--method".into(), job.method.clone()]);
        }
        for file in &job.configs {
            c.extend(["--config".into(), file.display().to_string()]);
        }
        if let JobKind::Task { task, skills, .. } = &job.kind {
            c.extend(["--task".into(), task.clone()]);
            if let Some(s) = skills {
                let latest = exp.run_dir(&jobs[*s]).join("checkpoints").join("latest");
                c.extend(["--skills".into(), latest.display().to_string()]);
            }
        }
        c
    };
    train.extend(["--steps".into(), job.steps.to_string(), "--no-bar".into()]);
    let latest = run_dir.join("checkpoints").join("latest");
    let (what, episodes) = if job.is_skills() {
        ("graphs", plan.eval.graph_episodes)
    } else {
        ("task", plan.eval.task_episodes)
    };
    let eval = vec![
        "eval".into(),
        what.into(),
        "--checkpoint".into(),
        latest.display().to_string(),
        "--episodes".into(),
        episodes.to_string(),
        "--seed".into(),
        plan.eval.seed.to_string(),
        "--json".into(),
        run_dir.join(EVAL_FILE).display().to_string(),
    ];
    vec![train, eval]
}

/// Run one job's commands with their output appended to its log; `Err` names the failing one.
fn run_commands(bin: &Path, commands: &[Vec<String>], log: &Path) -> Result<()> {
    std::fs::create_dir_all(log.parent().expect("log files sit in logs/"))?;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    for args in commands {
        writeln!(file, "$ skild {}", args.join(" "))?;
        let mut child = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file.try_clone()?)
            .spawn()
            .with_context(|| format!("starting skild {}", args[0]))?;
        CHILD.store(child.id() as i32, Ordering::SeqCst);
        let status = child.wait()?;
        CHILD.store(0, Ordering::SeqCst);
        if !status.success() {
            bail!(
                "`skild {}` exited with {status} (log {})",
                args.join(" "),
                log.display()
            );
        }
    }
    Ok(())
}

/// The job's child process, for the signal handler of `run-job` to pass a stop on.
static CHILD: AtomicI32 = AtomicI32::new(0);

/// Run a job's commands, keep the attempt, write `job.json` when they all succeeded. Returns
/// the attempt's seconds.
pub fn execute(
    bin: &Path,
    exp: &ExperimentDir,
    job: &Job,
    commands: Vec<Vec<String>>,
    config_digest: String,
) -> Result<f64> {
    let start = Instant::now();
    let started_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0);
    let ran = run_commands(bin, &commands, &exp.log_file(job));
    let seconds = start.elapsed().as_secs_f64();
    let attempt = Attempt {
        started_unix,
        seconds,
        outcome: match &ran {
            Ok(()) => "finished".to_string(),
            Err(e) => format!("{e:#}"),
        },
    };
    // Every attempt counts towards the job's wall seconds, finished or not.
    let _ = exp.add_attempt(job, &attempt);
    ran?;
    let record = JobRecord {
        commands,
        seconds,
        config_digest: Some(config_digest),
    };
    let done = exp.run_dir(job).join(JOB_DONE_FILE);
    std::fs::write(&done, serde_json::to_string_pretty(&record)? + "\n")
        .with_context(|| format!("writing {}", done.display()))?;
    Ok(seconds)
}

/// `skild experiment run-job`: one job, then its record. A job with a record is not run again
/// (unless its task jobs need its checkpoint here); a task job whose skill job has not finished
/// here is an error.
pub fn run_one(a: &RunJobArgs) -> Result<ExitCode> {
    let mut p = Prepared::load(&a.plan)?;
    let Some(k) = p.jobs.iter().position(|j| j.id == a.job) else {
        bail!(
            "plan {} has no job {:?}; `skild experiment status {}` lists them",
            p.plan.name,
            a.job,
            a.plan.plan.display()
        );
    };
    p.open_for_writing()?;
    if p.import_finished(k)? {
        println!("record   {} (finished before it had a record)", a.job);
    }
    if p.is_done(k) && !p.must_retrain(k) {
        println!("done     {} (already recorded)", a.job);
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(s) = p.needs(k) {
        if p.exp.state(&p.jobs[s]) != JobState::Done {
            bail!(
                "job {} needs the skills of {}, which has not finished in {}",
                a.job,
                p.jobs[s].id,
                p.exp.root.display()
            );
        }
    }
    forward_stops_to_child()?;
    let bin = skild_binary()?;
    let commands = job_commands(&p.exp, &p.jobs, &p.jobs[k], &p.plan);
    println!(
        "start    {} (log {})",
        a.job,
        p.exp.log_file(&p.jobs[k]).display()
    );
    let seconds = execute(
        &bin,
        &p.exp,
        &p.jobs[k],
        commands,
        p.configs[k].digest.clone(),
    )?;
    if let Some(path) = p.record(k)? {
        println!("record   {}", path.display());
    }
    println!("done     {} in {seconds:.0} s", a.job);
    Ok(ExitCode::SUCCESS)
}

/// A stop for `run-job` (Slurm's SIGTERM at a time limit or a cancel, Ctrl-C) goes on to the
/// job's `skild train` as SIGINT, which checkpoints and stops; the job then fails and is
/// resumed from that checkpoint when submitted again.
fn forward_stops_to_child() -> Result<()> {
    ctrlc::set_handler(|| {
        let pid = CHILD.load(Ordering::SeqCst);
        if pid > 0 {
            // SAFETY: kill(2) with a pid this process started; no memory is touched.
            unsafe { libc::kill(pid, libc::SIGINT) };
        }
    })
    .context("installing the stop handler")
}
