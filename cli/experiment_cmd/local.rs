//! The local runner: a plan's jobs as child `skild` processes of this command, at most
//! `--workers` at once, each task job after the skill job it uses. Jobs are taken in plan
//! order, so a unit (a skill job and the task phases on its skills) finishes before most of the
//! next one starts.

use super::job::{execute, job_commands, skild_binary};
use super::prepare::Prepared;
use super::RunArgs;
use anyhow::{bail, Result};
use std::process::ExitCode;
use std::sync::mpsc;

/// Where a job stands in this run.
#[derive(Clone, Copy, PartialEq)]
enum S {
    Waiting,
    Running,
    Done,
    Failed,
}

pub fn run_plan(a: &RunArgs) -> Result<ExitCode> {
    if a.workers == 0 {
        bail!("--workers must be at least 1");
    }
    let mut p = Prepared::load(&a.plan)?;
    p.open_for_writing()?;
    let n = p.jobs.len();
    let mut imported = 0;
    for k in 0..n {
        imported += usize::from(p.import_finished(k)?);
    }
    let retrain: Vec<bool> = (0..n).map(|k| p.must_retrain(k)).collect();
    let mut state: Vec<S> = (0..n)
        .map(|k| {
            if p.is_done(k) && !retrain[k] {
                S::Done
            } else {
                S::Waiting
            }
        })
        .collect();
    let finished = (0..n).filter(|&k| p.is_done(k)).count();
    println!(
        "experiment {}: {} jobs, {} already finished{}, {} workers",
        p.exp.root.display(),
        n,
        finished,
        match &p.store {
            Some(s) => format!(
                " ({} recorded in {}, {imported} of them just now)",
                p.recorded.iter().flatten().count(),
                s.plan_dir(&p.plan.name).display()
            ),
            None => String::new(),
        },
        a.workers
    );
    for k in (0..n).filter(|&k| retrain[k]) {
        println!(
            "retrain  {}: recorded, but its checkpoint is not in {} and its task jobs need it",
            p.jobs[k].id,
            p.exp.root.display()
        );
    }
    let bin = skild_binary()?;
    let (tx, rx) = mpsc::channel::<(usize, Result<f64>)>();
    let mut running = 0;
    let mut failures = Vec::new();
    loop {
        // A job whose skills failed fails too.
        for k in 0..n {
            if state[k] == S::Waiting && p.needs(k).is_some_and(|s| state[s] == S::Failed) {
                state[k] = S::Failed;
                failures.push(format!("{}: its skill job failed", p.jobs[k].id));
            }
        }
        while running < a.workers {
            let Some(k) = (0..n).find(|&k| {
                state[k] == S::Waiting && p.needs(k).is_none_or(|s| state[s] == S::Done)
            }) else {
                break;
            };
            state[k] = S::Running;
            running += 1;
            let commands = job_commands(&p.exp, &p.jobs, &p.jobs[k], &p.plan);
            let (tx, bin, exp, job) = (tx.clone(), bin.clone(), p.exp.clone(), p.jobs[k].clone());
            let digest = p.configs[k].digest.clone();
            println!("start    {} (log {})", job.id, exp.log_file(&job).display());
            std::thread::spawn(move || {
                let result = execute(&bin, &exp, &job, commands, digest);
                let _ = tx.send((k, result));
            });
        }
        if running == 0 {
            break;
        }
        let (k, result) = rx.recv().expect("a running job reports back");
        running -= 1;
        let result = result.and_then(|seconds| {
            if let Some(path) = p.record(k)? {
                println!("record   {}", path.display());
            }
            Ok(seconds)
        });
        match result {
            Ok(seconds) => {
                state[k] = S::Done;
                let finished = state.iter().filter(|s| **s == S::Done).count();
                println!(
                    "done     {} in {seconds:.0} s ({finished}/{n} jobs)",
                    p.jobs[k].id
                );
            }
            Err(e) => {
                state[k] = S::Failed;
                eprintln!("failed   {}: {e:#}", p.jobs[k].id);
                failures.push(format!("{}: {e:#}", p.jobs[k].id));
            }
        }
    }
    if failures.is_empty() {
        let how = match &a.plan.store {
            Some(s) => format!(
                "skild report --store {} --plan {}",
                s.display(),
                p.plan.name
            ),
            None => format!("skild report {}", p.exp.root.display()),
        };
        println!("all {n} jobs finished; report with: {how}");
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!("{} jobs failed:", failures.len());
        for f in &failures {
            eprintln!("  {f}");
        }
        Ok(ExitCode::from(1))
    }
}
