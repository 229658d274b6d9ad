//! `skild experiment run|status|run-job PLAN.toml` and `skild report`: a plan's jobs as child
//! `skild` processes on this machine (at most `--workers` at once, a task job after the skill
//! job it uses) or as Slurm jobs (`--on slurm`), and the report of the finished ones.
//!
//! A job is its `skild train --local` command (or that run's `--resume` when it has a
//! checkpoint), then `skild eval graphs|task --json` on its last checkpoint, then its `job.json`
//! and, with `--store`, its record in the results store. A rerun skips jobs with a `job.json` or
//! a record. A failed job fails the jobs that need it; the others go on, and the command exits 1
//! naming the failures.
//!
//! - `prepare.rs`: the plan, its jobs' configs, the store's records, what is finished;
//! - `job.rs`: one job's commands, run and recorded;
//! - `local.rs`: the local runner; `slurm.rs`: submission to Slurm and its status;
//! - `report_cmd.rs`: `skild report`.

mod job;
mod local;
mod prepare;
mod report_cmd;
mod slurm;

pub use report_cmd::{report, ReportArgs};

use anyhow::Result;
use clap::{Args, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

/// `skild experiment …`.
#[derive(Subcommand)]
pub enum ExperimentCommand {
    /// Run (or continue) every job of a plan: envs × methods × seeds × tasks.
    Run(RunArgs),
    /// List a plan's jobs and where each stands (with Slurm's view of submitted ones), without
    /// running anything.
    Status(PlanArgs),
    /// Run one job of a plan, as a Slurm job does: train (or resume), evaluate, record.
    RunJob(RunJobArgs),
}

/// The plan and where its jobs and records live.
#[derive(Args, Clone)]
pub struct PlanArgs {
    /// The plan (TOML; see `configs/experiments/`).
    pub plan: PathBuf,
    /// Experiment directory (default /tmp/skild-experiments/<plan file stem>); on a cluster, a
    /// folder every node sees.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Results store (e.g. `results/` of the repository): a job with a record there is done;
    /// every job that finishes gets one.
    #[arg(long)]
    pub store: Option<PathBuf>,
}

/// Where the jobs run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Placement {
    /// Child processes of this command.
    Local,
    /// One `sbatch` job per plan job; task jobs depend on their skill job.
    Slurm,
}

/// Flags of `skild experiment run`.
#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub plan: PlanArgs,
    /// Jobs run at once, each a `skild` process (local placement).
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Where the jobs run.
    #[arg(long, value_enum, default_value_t = Placement::Local)]
    pub on: Placement,
    #[command(flatten)]
    pub slurm: slurm::SlurmArgs,
}

/// Flags of `skild experiment run-job`.
#[derive(Args)]
pub struct RunJobArgs {
    #[command(flatten)]
    pub plan: PlanArgs,
    /// The job's id, as `experiment status` lists it (`<env>/<method>/s<seed>/skills`).
    #[arg(long)]
    pub job: String,
}

/// `skild experiment`.
pub fn run(cmd: ExperimentCommand) -> Result<ExitCode> {
    match cmd {
        ExperimentCommand::Run(a) => match a.on {
            Placement::Local => local::run_plan(&a),
            Placement::Slurm => slurm::submit_plan(&a),
        },
        ExperimentCommand::Status(a) => status(&a),
        ExperimentCommand::RunJob(a) => job::run_one(&a),
    }
}

fn status(a: &PlanArgs) -> Result<ExitCode> {
    let p = prepare::Prepared::load(a)?;
    let slurm = slurm::SlurmView::read(&p.exp)?;
    for (k, job) in p.jobs.iter().enumerate() {
        let state = if p.recorded[k].is_some() {
            "recorded"
        } else {
            match p.exp.state(job) {
                skild_learner::experiment::JobState::Done => "done",
                skild_learner::experiment::JobState::Started => "started",
                skild_learner::experiment::JobState::New => "new",
            }
        };
        match slurm.line(&job.id) {
            Some(s) => println!("{state:<8} {} ({s})", job.id),
            None => println!("{state:<8} {}", job.id),
        }
    }
    Ok(ExitCode::SUCCESS)
}
