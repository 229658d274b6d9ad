//! `skild experiment run PLAN.toml` and `skild report EXPERIMENT_DIR`: a plan's jobs as child
//! `skild` processes (at most `--workers` at once, a task job after the skill job it uses), and
//! the report of the finished ones.
//!
//! A job is its `skild train --local` command (or that run's `--resume` when it has a
//! checkpoint), then `skild eval graphs|task --json` on its last checkpoint, then its `job.json`
//! and, with `--store`, its record in the results store. A rerun skips jobs with a `job.json` or
//! a record. A failed job fails the jobs that need it; the others go on, and the command exits 1
//! naming the failures.

use crate::train_cmd::{GraphsFlag, RunConfigArgs};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use skild_core::config::SkildConfig;
use skild_learner::experiment::{
    readme, report, Attempt, ExperimentDir, Job, JobKind, JobRecord, JobResult, JobState, Plan,
    ResolvedConfig, ResultStore, EVAL_FILE, JOB_DONE_FILE,
};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::mpsc;
use std::time::Instant;

/// `skild experiment …`.
#[derive(Subcommand)]
pub enum ExperimentCommand {
    /// Run (or continue) every job of a plan: envs × methods × seeds × tasks.
    Run(RunArgs),
    /// List a plan's jobs and where each stands, without running anything.
    Status(RunArgs),
}

/// Flags of `skild experiment run|status`.
#[derive(Args)]
pub struct RunArgs {
    /// The plan (TOML; see `configs/experiments/`).
    plan: PathBuf,
    /// Experiment directory (default /tmp/skild-experiments/<plan file stem>).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Jobs run at once, each a `skild` process.
    #[arg(long, default_value_t = 1)]
    workers: usize,
    /// Results store (e.g. `results/` of the repository): a job with a record there is done;
    /// every job that finishes gets one.
    #[arg(long)]
    store: Option<PathBuf>,
}

/// Flags of `skild report`.
#[derive(Args)]
pub struct ReportArgs {
    /// Experiment directory written by `skild experiment run` (or give --store).
    #[arg(required_unless_present = "store", conflicts_with = "store")]
    experiment: Option<PathBuf>,
    /// Build the report from a results store's records alone.
    #[arg(long)]
    store: Option<PathBuf>,
    /// With --store: only this plan (its file stem); default every plan in the store.
    #[arg(long, requires = "store")]
    plan: Option<String>,
    /// Output folder for report.md and its figures (default <experiment>/report, or
    /// <store>/<plan>/report).
    #[arg(long)]
    out: Option<PathBuf>,
    /// With --store: write the results table of every plan between the
    /// `<!-- results:begin -->` and `<!-- results:end -->` lines of this file (README.md).
    #[arg(long, requires = "store")]
    readme: Option<PathBuf>,
    /// With --readme: change nothing; exit 1 when the file's table differs from the store's.
    #[arg(long, requires = "readme")]
    check: bool,
}

/// `skild experiment`.
pub fn run(cmd: ExperimentCommand) -> Result<ExitCode> {
    match cmd {
        ExperimentCommand::Run(a) => run_plan(&a),
        ExperimentCommand::Status(a) => status(&a),
    }
}

fn experiment_dir(a: &RunArgs) -> ExperimentDir {
    ExperimentDir::new(a.dir.clone().unwrap_or_else(|| {
        let stem = a
            .plan
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "experiment".into());
        PathBuf::from("/tmp/skild-experiments").join(stem)
    }))
}

fn status(a: &RunArgs) -> Result<ExitCode> {
    let plan = Plan::load(&a.plan)?;
    let exp = experiment_dir(a);
    let store = a.store.as_ref().map(ResultStore::new);
    for job in plan.jobs() {
        let recorded = match &store {
            Some(store) => store
                .lookup(&plan.name, &job, &resolve_job_config(&job)?)?
                .is_some(),
            None => false,
        };
        let state = match (recorded, exp.state(&job)) {
            (true, _) => "recorded",
            (false, JobState::Done) => "done",
            (false, JobState::Started) => "started",
            (false, JobState::New) => "new",
        };
        println!("{state:<8} {}", job.id);
    }
    Ok(ExitCode::SUCCESS)
}

/// The config `skild train` resolves for the job's first command: the same flags over the
/// defaults.
fn resolve_job_config(job: &Job) -> Result<ResolvedConfig> {
    let args = RunConfigArgs {
        env: Some(job.env.clone()),
        method: Some(job.method.parse().map_err(anyhow::Error::msg)?),
        task: job.task().map(str::to_string),
        steps: Some(job.steps),
        seed: Some(job.seed),
        graphs: Some(match job.graphs.as_str() {
            "learned" => GraphsFlag::Learned,
            _ => GraphsFlag::GroundTruth,
        }),
        config: crate::config_args::ConfigArgs {
            files: job.configs.clone(),
            sets: Vec::new(),
        },
    };
    let cfg = args
        .resolve(&SkildConfig::default())
        .with_context(|| format!("resolving the config of job {}", job.id))?;
    Ok(ResolvedConfig::of(&cfg))
}

/// The `skild` binary that runs the jobs: this one.
fn skild_binary() -> Result<PathBuf> {
    std::env::current_exe().context("locating the skild binary for the jobs")
}

/// The job's commands, in order: train (or resume), then evaluate.
fn job_commands(exp: &ExperimentDir, jobs: &[Job], job: &Job, plan: &Plan) -> Vec<Vec<String>> {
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
fn run_job(bin: &Path, commands: &[Vec<String>], log: &Path) -> Result<()> {
    std::fs::create_dir_all(log.parent().expect("log files sit in logs/"))?;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("opening {}", log.display()))?;
    for args in commands {
        writeln!(file, "$ skild {}", args.join(" "))?;
        let status = Command::new(bin)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file.try_clone()?)
            .status()
            .with_context(|| format!("starting skild {}", args[0]))?;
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

/// Where each job of the plan stands before the runner starts.
#[derive(Clone, Copy, PartialEq)]
enum S {
    Waiting,
    Running,
    Done,
    Failed,
}

fn run_plan(a: &RunArgs) -> Result<ExitCode> {
    if a.workers == 0 {
        bail!("--workers must be at least 1");
    }
    let plan = Plan::load(&a.plan)?;
    let given = std::fs::read_to_string(&a.plan)?;
    let jobs = plan.jobs();
    let configs: Vec<ResolvedConfig> =
        jobs.iter().map(resolve_job_config).collect::<Result<_>>()?;
    // The store is checked whole before anything runs: a damaged or disagreeing record stops
    // the run here, naming its file.
    let store = a.store.as_ref().map(ResultStore::new);
    let mut recorded: Vec<Option<JobResult>> = vec![None; jobs.len()];
    if let Some(store) = &store {
        store.prepare(&plan.name)?;
        for (k, job) in jobs.iter().enumerate() {
            recorded[k] = store.lookup(&plan.name, job, &configs[k])?;
        }
    }
    let exp = experiment_dir(a);
    std::fs::create_dir_all(&exp.root)
        .with_context(|| format!("creating {}", exp.root.display()))?;
    // The plan beside its results. Without a store a rerun must be of the same plan; with one,
    // each finished job is checked by its config digest instead, so a plan may grow.
    match std::fs::read_to_string(exp.plan_file()) {
        Ok(kept) if kept != given && store.is_none() => bail!(
            "{} holds another plan ({}); pass a new --dir for a changed plan, or --store",
            exp.root.display(),
            exp.plan_file().display()
        ),
        Ok(kept) if kept == given => {}
        _ => std::fs::write(exp.plan_file(), &given)?,
    }
    std::fs::write(exp.plan_name_file(), format!("{}\n", plan.name))?;
    if let Some(store) = &store {
        store.keep_plan(&plan.name, &given)?;
    }
    let bin = skild_binary()?;
    let mut state = vec![S::Waiting; jobs.len()];
    let mut imported = 0;
    for (k, job) in jobs.iter().enumerate() {
        if recorded[k].is_some() {
            state[k] = S::Done;
        } else if exp.state(job) == JobState::Done {
            let digest = exp.done_record(job).and_then(|r| r.config_digest);
            if digest.as_deref() != Some(configs[k].digest.as_str()) {
                if store.is_some() {
                    bail!(
                        "{} finished with another config than the plan's job {} (or before \
                         configs were digested): move it away to rerun the job",
                        exp.run_dir(job).display(),
                        job.id
                    );
                }
            } else if let Some(store) = &store {
                // Finished here before it had a record: record it now, without rerunning it.
                let record = exp.result_of(&plan, job, &configs[k])?;
                store.write_new(&record)?;
                recorded[k] = Some(record);
                imported += 1;
            }
            state[k] = S::Done;
        }
    }
    let needs = |k: usize| match &jobs[k].kind {
        JobKind::Task {
            skills: Some(s), ..
        } => Some(*s),
        _ => None,
    };
    // A recorded skill job whose task jobs still wait needs its checkpoint here: without one
    // (a fresh machine), it trains again; runs are deterministic, so its record stays valid.
    let mut retrain = vec![false; jobs.len()];
    for k in 0..jobs.len() {
        if state[k] == S::Waiting {
            if let Some(s) = needs(k) {
                if state[s] == S::Done && exp.state(&jobs[s]) != JobState::Done {
                    state[s] = S::Waiting;
                    retrain[s] = true;
                }
            }
        }
    }
    let finished = state.iter().filter(|s| **s == S::Done).count();
    println!(
        "experiment {}: {} jobs, {} already finished{}, {} workers",
        exp.root.display(),
        jobs.len(),
        finished,
        match &store {
            Some(s) => format!(
                " ({} recorded in {}, {imported} of them just now)",
                recorded.iter().flatten().count(),
                s.plan_dir(&plan.name).display()
            ),
            None => String::new(),
        },
        a.workers
    );
    for k in (0..jobs.len()).filter(|&k| retrain[k]) {
        println!(
            "retrain  {}: recorded, but its checkpoint is not in {} and its task jobs need it",
            jobs[k].id,
            exp.root.display()
        );
    }
    let (tx, rx) = mpsc::channel::<(usize, Result<f64>)>();
    let mut running = 0;
    let mut failures = Vec::new();
    loop {
        // A job whose skills failed fails too.
        for k in 0..jobs.len() {
            if state[k] == S::Waiting && needs(k).is_some_and(|s| state[s] == S::Failed) {
                state[k] = S::Failed;
                failures.push(format!("{}: its skill job failed", jobs[k].id));
            }
        }
        while running < a.workers {
            let Some(k) = (0..jobs.len())
                .find(|&k| state[k] == S::Waiting && needs(k).is_none_or(|s| state[s] == S::Done))
            else {
                break;
            };
            state[k] = S::Running;
            running += 1;
            let commands = job_commands(&exp, &jobs, &jobs[k], &plan);
            let log = exp.log_file(&jobs[k]);
            let (tx, bin, exp, job) = (tx.clone(), bin.clone(), exp.clone(), jobs[k].clone());
            let digest = configs[k].digest.clone();
            println!("start    {} (log {})", jobs[k].id, log.display());
            std::thread::spawn(move || {
                let start = Instant::now();
                let started_unix = unix_now();
                let ran = run_job(&bin, &commands, &log);
                let seconds = start.elapsed().as_secs_f64();
                let outcome = match &ran {
                    Ok(()) => "finished".to_string(),
                    Err(e) => format!("{e:#}"),
                };
                let attempt = Attempt {
                    started_unix,
                    seconds,
                    outcome,
                };
                // Every attempt counts towards the job's wall seconds, finished or not.
                let _ = exp.add_attempt(&job, &attempt);
                let result = ran.and_then(|()| {
                    let record = JobRecord {
                        commands,
                        seconds,
                        config_digest: Some(digest),
                    };
                    let done = exp.run_dir(&job).join(JOB_DONE_FILE);
                    std::fs::write(&done, serde_json::to_string_pretty(&record)? + "\n")?;
                    Ok(seconds)
                });
                let _ = tx.send((k, result));
            });
        }
        if running == 0 {
            break;
        }
        let (k, result) = rx.recv().expect("a running job reports back");
        running -= 1;
        let result = result.and_then(|seconds| {
            let Some(store) = &store else {
                return Ok(seconds);
            };
            let record = exp.result_of(&plan, &jobs[k], &configs[k])?;
            match &recorded[k] {
                // Retrained for its checkpoint: the record stays; say whether the bits agree.
                Some(kept) if kept.eval != record.eval => eprintln!(
                    "warning  {}: retrained skills evaluate differently from the record {} \
                     (another CPU kind gives other float bits); its task jobs use the retrained \
                     skills",
                    jobs[k].id,
                    store.record_path(&plan.name, &jobs[k]).display()
                ),
                Some(_) => {}
                None => {
                    let path = store.write_new(&record)?;
                    println!("record   {}", path.display());
                    recorded[k] = Some(record);
                }
            }
            Ok(seconds)
        });
        match result {
            Ok(seconds) => {
                state[k] = S::Done;
                let finished = state.iter().filter(|s| **s == S::Done).count();
                println!(
                    "done     {} in {seconds:.0} s ({finished}/{} jobs)",
                    jobs[k].id,
                    jobs.len()
                );
            }
            Err(e) => {
                state[k] = S::Failed;
                eprintln!("failed   {}: {e:#}", jobs[k].id);
                failures.push(format!("{}: {e:#}", jobs[k].id));
            }
        }
    }
    if failures.is_empty() {
        let how = match &a.store {
            Some(s) => format!("skild report --store {} --plan {}", s.display(), plan.name),
            None => format!("skild report {}", exp.root.display()),
        };
        println!("all {} jobs finished; report with: {how}", jobs.len());
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("{} jobs failed:", failures.len());
        for f in &failures {
            eprintln!("  {f}");
        }
        Ok(ExitCode::from(1))
    }
}

fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// `skild report`.
pub fn report(a: ReportArgs) -> Result<ExitCode> {
    if let Some(root) = &a.store {
        return report_from_store(&a, &ResultStore::new(root));
    }
    let dir = a
        .experiment
        .clone()
        .expect("clap requires the experiment or --store");
    let exp = ExperimentDir::new(&dir);
    let plan_file = exp.plan_file();
    if !plan_file.is_file() {
        bail!(
            "{} is not an experiment directory (no plan.toml): run `skild experiment run PLAN --dir {}` first",
            dir.display(),
            dir.display()
        );
    }
    let plan = plan_named(
        &plan_file,
        &std::fs::read_to_string(&plan_file)?,
        Some(&exp.plan_name()),
    )?;
    let out = a.out.unwrap_or_else(|| exp.root.join("report"));
    let finished = report::finished_in_dir(&exp, &plan);
    let summary = report::write_report(&plan, &finished, &out)?;
    println!(
        "{}: {} of {} jobs finished, {} figures",
        out.join("report.md").display(),
        summary.finished_jobs,
        summary.jobs,
        summary.figures.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// A plan from its text; `name` (the store folder) overrides the file stem.
fn plan_named(path: &Path, text: &str, name: Option<&str>) -> Result<Plan> {
    let mut plan = Plan::parse(text, path)?;
    if let Some(name) = name {
        plan.name = name.to_string();
    }
    Ok(plan)
}

fn report_from_store(a: &ReportArgs, store: &ResultStore) -> Result<ExitCode> {
    let names = match &a.plan {
        Some(p) => vec![p.clone()],
        None => store.plans()?,
    };
    if names.is_empty() && a.readme.is_none() {
        bail!(
            "{} holds no plan: run `skild experiment run PLAN --store {}` first",
            store.root.display(),
            store.root.display()
        );
    }
    let mut damaged = 0;
    let mut tables = Vec::new();
    for name in &names {
        let text = store.plan_text(name)?;
        let plan = plan_named(&store.plan_dir(name).join("plan.toml"), &text, Some(name))?;
        let (records, errors) = store.records(name);
        for e in &errors {
            eprintln!("error: {e}");
        }
        damaged += errors.len();
        let finished = report::finished_in_store(&plan, &records);
        tables.push((plan.clone(), records));
        if a.readme.is_some() {
            continue;
        }
        let out = match &a.out {
            Some(o) if names.len() > 1 => o.join(name),
            Some(o) => o.clone(),
            None => store.plan_dir(name).join("report"),
        };
        if finished.is_empty() {
            println!("{name}: no record yet");
            continue;
        }
        let summary = report::write_report(&plan, &finished, &out)?;
        println!(
            "{}: {} of {} jobs recorded, {} figures",
            out.join("report.md").display(),
            summary.finished_jobs,
            summary.jobs,
            summary.figures.len()
        );
    }
    if let Some(file) = &a.readme {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let table = readme::results_table(&tables);
        let updated =
            readme::replace_block(&text, &table).with_context(|| format!("{}", file.display()))?;
        if a.check {
            if let Some((line, was, now)) = readme::first_difference(&text, &updated) {
                eprintln!(
                    "{} line {line} differs from the results store {}:\n  README: {was}\n  store:  {now}\nregenerate it: skild report --store {} --readme {}",
                    file.display(),
                    store.root.display(),
                    store.root.display(),
                    file.display()
                );
                return Ok(ExitCode::from(1));
            }
            println!(
                "{}: results table matches {}",
                file.display(),
                store.root.display()
            );
        } else if updated != text {
            std::fs::write(file, updated).with_context(|| format!("writing {}", file.display()))?;
            println!(
                "{}: results table written from {}",
                file.display(),
                store.root.display()
            );
        } else {
            println!(
                "{}: results table already matches {}",
                file.display(),
                store.root.display()
            );
        }
    }
    if damaged > 0 {
        eprintln!("{damaged} records could not be read (named above); the rest are in the report");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
