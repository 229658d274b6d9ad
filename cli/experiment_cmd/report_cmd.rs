//! `skild report`: an experiment's tables and figures, from its directory or from the results
//! store's records alone, and the README's results table from the store.

use anyhow::{bail, Context, Result};
use clap::Args;
use skild_learner::experiment::{readme, report, ExperimentDir, Plan, ResultStore};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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
