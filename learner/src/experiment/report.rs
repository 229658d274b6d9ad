//! `skild report`: the tables and figures of an experiment, from its finished jobs' `eval.json`
//! (written by `skild eval … --json`, so a table row is what `skild eval` printed for that
//! checkpoint) and `metrics.csv`, or from the same facts in a results store's records: both
//! sources become [`FinishedJob`]s, and one writer draws the report from them.
//!
//! - the visitation table in the paper's layout (Cleaning Car: the paper's rows, methods as
//!   columns, mean ± std over seeds, the paper's figures beside ours);
//! - the full visitation table per env (every row any method induced);
//! - final task success per task, setting and method;
//! - one PNG per task and setting: test success against task steps, mean ± std band per method.

use super::store::{thin_curve, JobResult, CURVE_POINTS};
use super::{EvalResult, ExperimentDir, GraphEval, Job, JobKind, Plan};
use crate::run_dir::metrics::TEST_SUCCESS;
use crate::run_dir::read_metrics_csv;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use skild_envs::GraphRow;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What can stop a report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("writing {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("drawing {path}: {msg}")]
    Plot { path: PathBuf, msg: String },
    #[error("no job of plan {0} has finished: run `skild experiment run` first")]
    Empty(String),
}

/// The paper's Cleaning Car visitation (% of 500 episodes after 10M reward-free steps;
/// SkiLD / CSD / DIAYN), from `shared/spec/baselines.md`.
pub const PAPER_CLEANING_CAR: &[(&str, [f64; 3])] = &[
    ("agent, rag, action -> rag", [92.5, 32.4, 9.0]),
    ("agent, soap, action -> soap", [76.1, 13.7, 0.9]),
    ("agent, sink, action -> sink", [64.8, 47.9, 2.5]),
    ("agent, sink, rag, action -> rag", [33.9, 0.1, 0.0]),
    ("sink, rag -> rag", [25.5, 0.4, 0.0]),
    ("car, rag -> car", [19.0, 0.0, 0.0]),
    ("bucket, soap -> bucket", [16.6, 0.1, 0.0]),
];

/// Methods of the paper's visitation table, in its column order.
const PAPER_METHODS: [&str; 3] = ["skild", "csd", "diayn"];

/// What the report holds, for the caller to print.
#[derive(Debug, Clone, Default)]
pub struct ReportSummary {
    pub finished_jobs: usize,
    pub jobs: usize,
    pub figures: Vec<PathBuf>,
}

/// mean ± std (population std over the seeds present) and the seed count, as text; one seed
/// gives its value and `(n=1)`, never a std of 0.
pub fn mean_std(values: &[f64], digits: usize) -> String {
    if values.is_empty() {
        return "–".into();
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() == 1 {
        return format!("{mean:.digits$} (n=1)");
    }
    let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
    format!("{mean:.digits$} ± {std:.digits$} (n={})", values.len())
}

/// One finished job with what the report reads of it.
#[derive(Debug, Clone, PartialEq)]
pub struct FinishedJob {
    pub job: Job,
    /// The evaluation at the job's end; `None` for a skill job on its way whose milestones are
    /// recorded (it shows in the against-steps tables only).
    pub eval: Option<EvalResult>,
    /// `test/episode/success` against env steps, thinned as a record keeps it.
    pub success: Vec<(u64, f64)>,
    /// A skill job's evaluations on its way (`eval_every`), by env steps.
    pub milestones: Vec<(u64, GraphEval)>,
}

impl FinishedJob {
    /// Did the job reach its end (not only milestones)?
    fn is_finished(&self) -> bool {
        self.eval.is_some()
    }

    /// The graph evaluation at `step`: a milestone's, or the end's at the job's own steps.
    fn graphs_at(&self, step: u64) -> Option<&GraphEval> {
        if step == self.job.steps {
            return graphs(self.eval.as_ref()?);
        }
        self.milestones
            .iter()
            .find(|(m, _)| *m == step)
            .map(|(_, g)| g)
    }
}

/// The graph evaluation of a skill job (none for a task evaluation).
fn graphs(eval: &EvalResult) -> Option<&GraphEval> {
    match eval {
        EvalResult::Graphs(g) => Some(g),
        EvalResult::Task(_) => None,
    }
}

/// The milestones of `plan`'s env of `job`.
fn milestones_of(plan: &Plan, job: &Job) -> Vec<u64> {
    plan.env
        .iter()
        .find(|e| e.label() == job.label)
        .filter(|_| job.is_skills())
        .map(|e| e.milestones())
        .unwrap_or_default()
}

/// The plan's finished jobs in an experiment directory, and its skill jobs on their way with
/// evaluated milestones.
pub fn finished_in_dir(exp: &ExperimentDir, plan: &Plan) -> Vec<FinishedJob> {
    plan.jobs()
        .into_iter()
        .filter_map(|job| {
            let eval = (exp.state(&job) == super::JobState::Done)
                .then(|| exp.eval(&job))
                .flatten();
            let milestones: Vec<(u64, GraphEval)> = milestones_of(plan, &job)
                .into_iter()
                .filter_map(|m| Some((m, graphs(&exp.milestone_eval(&job, m)?)?.clone())))
                .collect();
            if eval.is_none() && milestones.is_empty() {
                return None;
            }
            let success = read_metrics_csv(&exp.run_dir(&job).join("metrics.csv"))
                .map(|t| {
                    let points: Vec<(u64, f64)> = t
                        .get(TEST_SUCCESS)
                        .iter()
                        .map(|p| (p.step, p.value))
                        .collect();
                    thin_curve(&points, CURVE_POINTS)
                })
                .unwrap_or_default();
            Some(FinishedJob {
                job,
                eval,
                success,
                milestones,
            })
        })
        .collect()
}

/// The plan's jobs that have a record, and its skill jobs on their way with milestone records
/// (records of jobs the plan no longer has are left out).
pub fn finished_in_store(plan: &Plan, records: &[JobResult]) -> Vec<FinishedJob> {
    plan.jobs()
        .into_iter()
        .filter_map(|job| {
            let r = records.iter().find(|r| r.job.id == job.id);
            let milestones: Vec<(u64, GraphEval)> = milestones_of(plan, &job)
                .into_iter()
                .filter_map(|m| {
                    let id = job.milestone_id(m);
                    let at = records.iter().find(|r| r.job.id == id)?;
                    Some((m, graphs(&at.eval)?.clone()))
                })
                .collect();
            if r.is_none() && milestones.is_empty() {
                return None;
            }
            Some(FinishedJob {
                eval: r.map(|r| r.eval.clone()),
                success: r
                    .and_then(|r| r.curves.get(TEST_SUCCESS).cloned())
                    .unwrap_or_default(),
                milestones,
                job,
            })
        })
        .collect()
}

/// The row text in this code base's form (`agent, rag, action -> rag`, factor order).
fn canonical_row(text: &str, names: &[&str]) -> String {
    GraphRow::parse(text, names)
        .map(|r| r.to_text(names))
        .unwrap_or_else(|_| text.to_string())
}

/// Write `report.md` and its figures to `out`.
pub fn write_report(
    plan: &Plan,
    finished: &[FinishedJob],
    out: &Path,
) -> Result<ReportSummary, ReportError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReportError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let jobs = plan.jobs();
    if finished.is_empty() {
        return Err(ReportError::Empty(plan.name.clone()));
    }
    let done = finished.iter().filter(|f| f.is_finished()).count();
    let mut summary = ReportSummary {
        finished_jobs: done,
        jobs: jobs.len(),
        figures: Vec::new(),
    };
    let mut md = String::new();
    let title = if plan.title.is_empty() {
        "Experiment report"
    } else {
        &plan.title
    };
    let _ = writeln!(md, "# {title}\n");
    let _ = writeln!(
        md,
        "Plan `{}`: {} of {} jobs finished. Methods {}; seeds {:?}. Every figure is the mean ± \
         population std over the seeds that finished, with n = how many.\n",
        plan.name,
        done,
        jobs.len(),
        plan.methods.join(", "),
        plan.seeds
    );
    for env in &plan.env {
        let spec = skild_envs::spec_of(&env.id).expect("plan envs were checked");
        let names = spec.factor_names();
        let _ = writeln!(md, "## {}\n", env.label());
        let _ = writeln!(
            md,
            "Env {}, {} graphs. Budgets: {} reward-free skill steps (K_pt) and {} steps per task \
             phase (K_ft) for a skill method; {} task steps (K_pt + K_ft) for a flat method.\n",
            env.id,
            env.graphs,
            steps_text(env.skill_steps),
            steps_text(env.task_steps),
            steps_text(env.flat_steps())
        );
        // Visitation: method → one row → % map per finished seed.
        let mut per_seed: BTreeMap<&str, Vec<BTreeMap<String, f64>>> = BTreeMap::new();
        let mut episodes = 0;
        for f in finished
            .iter()
            .filter(|f| f.job.label == env.label() && f.job.is_skills())
        {
            if let Some(EvalResult::Graphs(g)) = &f.eval {
                episodes = g.episodes;
                per_seed
                    .entry(f.job.method.as_str())
                    .or_default()
                    .push(g.ground_truth.clone());
            }
        }
        // A row a seed never induced counts 0 % for that seed.
        let visits: BTreeMap<&str, BTreeMap<String, Vec<f64>>> = per_seed
            .iter()
            .map(|(m, seeds)| {
                let mut rows: BTreeMap<String, Vec<f64>> = BTreeMap::new();
                for row in seeds.iter().flat_map(|s| s.keys()) {
                    rows.entry(row.clone()).or_insert_with(|| {
                        seeds
                            .iter()
                            .map(|s| s.get(row).copied().unwrap_or(0.0))
                            .collect()
                    });
                }
                (*m, rows)
            })
            .collect();
        // A row no seed of the method induced is 0 % for each of its seeds, so its n shows too.
        let visits_of = |m: &str, row: &str| -> Vec<f64> {
            visits[m]
                .get(row)
                .cloned()
                .unwrap_or_else(|| vec![0.0; per_seed[m].len()])
        };
        if !visits.is_empty() {
            let methods: Vec<&str> = visits.keys().copied().collect();
            let caption =
                format!(
                "{} episodes of random skills per seed (`skild eval graphs --episodes {} --seed \
                 {}`), ground-truth graphs, after {} skill steps",
                episodes, plan.eval.graph_episodes, plan.eval.seed, steps_text(env.skill_steps)
            );
            if env.id == "cleaning_car" {
                let _ = writeln!(md, "### Visitation, the paper's rows\n");
                let _ = writeln!(
                    md,
                    "% of episodes; {caption}. Paper: after 10M steps, 500 episodes.\n"
                );
                let _ = write!(md, "| row |");
                for m in &methods {
                    let _ = write!(md, " {m} |");
                }
                for m in PAPER_METHODS {
                    let _ = write!(md, " paper {m} |");
                }
                let _ = writeln!(md, "\n|---|{}", "---|".repeat(methods.len() + 3));
                for (row, paper) in PAPER_CLEANING_CAR {
                    let row = canonical_row(row, &names);
                    let _ = write!(md, "| {row} |");
                    for m in &methods {
                        let cell = mean_std(&visits_of(m, &row), 1);
                        let _ = write!(md, " {cell} |");
                    }
                    for p in paper {
                        let _ = write!(md, " {p:.1} |");
                    }
                    let _ = writeln!(md);
                }
                let _ = writeln!(md);
            }
            let _ = writeln!(md, "### Visitation, every induced row\n");
            let _ = writeln!(md, "% of episodes; {caption}.\n");
            let mut rows: Vec<String> = visits.values().flat_map(|r| r.keys().cloned()).collect();
            rows.sort();
            rows.dedup();
            let _ = write!(md, "| row |");
            for m in &methods {
                let _ = write!(md, " {m} |");
            }
            let _ = writeln!(md, "\n|---|{}", "---|".repeat(methods.len()));
            for row in &rows {
                let _ = write!(md, "| {row} |");
                for m in &methods {
                    let cell = mean_std(&visits_of(m, row), 1);
                    let _ = write!(md, " {cell} |");
                }
                let _ = writeln!(md);
            }
            let _ = writeln!(md);
        }
        if !env.milestones().is_empty() {
            write_milestones(&mut md, &mut summary, plan, env, finished, &names, out)?;
        }
        if env.tasks.is_empty() {
            continue;
        }
        let _ = writeln!(md, "### Task success\n");
        let _ = writeln!(
            md,
            "Success rate of the final task policy over {} episodes (`skild eval task --seed {}`), \
             after {} task steps; skill methods on frozen skills of {} steps.\n",
            plan.eval.task_episodes, plan.eval.seed, steps_text(env.task_steps), steps_text(env.skill_steps)
        );
        let _ = write!(md, "| task | setting |");
        let methods = env.methods(plan);
        for m in methods {
            let _ = write!(md, " {m} |");
        }
        let _ = writeln!(md, "\n|---|---|{}", "---|".repeat(methods.len()));
        let mut figures = String::new();
        for task in &env.tasks {
            for setting in plan.task_settings.keys() {
                let _ = write!(md, "| {task} | {setting} |");
                let mut curves = Vec::new();
                for method in env.methods(plan) {
                    let of_cell: Vec<&FinishedJob> = finished
                        .iter()
                        .filter(|f| {
                            f.job.label == env.label()
                                && &f.job.method == method
                                && matches!(&f.job.kind, JobKind::Task { task: t, setting: s, .. } if t == task && s == setting)
                        })
                        .collect();
                    let success: Vec<f64> = of_cell
                        .iter()
                        .filter_map(|f| match &f.eval {
                            Some(EvalResult::Task(t)) => Some(t.success),
                            _ => None,
                        })
                        .collect();
                    let cell = if plan.settings_of(method).contains(&setting.as_str()) {
                        mean_std(&success, 2)
                    } else {
                        "not run".to_string()
                    };
                    let _ = write!(md, " {cell} |");
                    let runs: Vec<Vec<(u64, f64)>> = of_cell
                        .iter()
                        .filter(|f| !f.success.is_empty())
                        .map(|f| f.success.clone())
                        .collect();
                    if !runs.is_empty() {
                        curves.push((method.clone(), band(&runs), runs.len()));
                    }
                }
                let _ = writeln!(md);
                if !curves.is_empty() {
                    let file = format!("success-{}-{task}-{setting}.png", env.label());
                    let path = out.join(&file);
                    draw_bands(&path, &format!("{task} ({setting})"), &curves)?;
                    summary.figures.push(path);
                    let legend = curves
                        .iter()
                        .map(|(m, _, n)| format!("{m} {n} seeds"))
                        .collect::<Vec<_>>()
                        .join(", ");
                    let _ = writeln!(
                        figures,
                        "![{task} {setting}]({file})\n\n*{task}, task setting {setting}: test \
                         success (`{TEST_SUCCESS}`) against task steps, mean ± std band over \
                         seeds ({legend}); {} task steps, skills of {} steps.*\n",
                        steps_text(env.task_steps),
                        steps_text(env.skill_steps)
                    );
                }
            }
        }
        let _ = writeln!(md, "\n{figures}");
    }
    let path = out.join("report.md");
    std::fs::write(&path, md).map_err(io(&path))?;
    Ok(summary)
}

/// Env steps as a reader writes them: 300k, 1M, 1.3M, 2500.
pub fn steps_text(steps: u64) -> String {
    let short = |v: f64, unit: &str| {
        let t = format!("{v:.1}");
        format!("{}{unit}", t.trim_end_matches(".0"))
    };
    if steps >= 1_000_000 && steps.is_multiple_of(100_000) {
        short(steps as f64 / 1e6, "M")
    } else if steps >= 10_000 && steps.is_multiple_of(1_000) {
        short(steps as f64 / 1e3, "k")
    } else {
        steps.to_string()
    }
}

/// An axis tick in env steps: 0, 250k, 1M, 1.5M.
fn tick_text(x: f64) -> String {
    let x = x.max(0.0);
    if x >= 1e6 {
        format!(
            "{}M",
            format!("{:.2}", x / 1e6)
                .trim_end_matches('0')
                .trim_end_matches('.')
        )
    } else if x >= 1e3 {
        format!(
            "{}k",
            format!("{:.1}", x / 1e3)
                .trim_end_matches('0')
                .trim_end_matches('.')
        )
    } else {
        format!("{x:.0}")
    }
}

/// The rows a visitation-against-budget table follows: the paper's on Cleaning Car, else the
/// seven rows most induced at the end.
fn followed_rows(
    env_id: &str,
    runs: &[&FinishedJob],
    names: &[&str],
) -> Vec<(String, Option<f64>)> {
    if env_id == "cleaning_car" {
        return PAPER_CLEANING_CAR
            .iter()
            .map(|(row, paper)| (canonical_row(row, names), Some(paper[0])))
            .collect();
    }
    let mut last: BTreeMap<String, f64> = BTreeMap::new();
    for f in runs {
        if let Some(g) = f
            .graphs_at(f.job.steps)
            .or(f.milestones.last().map(|(_, g)| g))
        {
            for (row, v) in &g.ground_truth {
                *last.entry(row.clone()).or_default() += v;
            }
        }
    }
    let mut rows: Vec<(String, f64)> = last.into_iter().collect();
    rows.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    rows.into_iter().take(7).map(|(r, _)| (r, None)).collect()
}

/// Visitation against skill steps (`eval_every`): per method, a table of the followed rows at
/// each milestone and at the end (mean over seeds), and a figure with the paper's values.
fn write_milestones(
    md: &mut String,
    summary: &mut ReportSummary,
    plan: &Plan,
    env: &super::EnvPlan,
    finished: &[FinishedJob],
    names: &[&str],
    out: &Path,
) -> Result<(), ReportError> {
    let mut steps = env.milestones();
    steps.push(env.skill_steps);
    for method in env.methods(plan) {
        let runs: Vec<&FinishedJob> = finished
            .iter()
            .filter(|f| f.job.label == env.label() && f.job.is_skills() && &f.job.method == method)
            .collect();
        if runs.is_empty() {
            continue;
        }
        let rows = followed_rows(&env.id, &runs, names);
        // row → step → shares over seeds.
        let at = |row: &str, step: u64| -> Vec<f64> {
            runs.iter()
                .filter_map(|f| {
                    Some(
                        f.graphs_at(step)?
                            .ground_truth
                            .get(row)
                            .copied()
                            .unwrap_or(0.0),
                    )
                })
                .collect()
        };
        let _ = writeln!(md, "### Visitation against skill steps, {method}\n");
        let _ = writeln!(
            md,
            "% of {} episodes of random skills (`skild eval graphs --seed {}`) at each {} skill \
             steps, ground-truth graphs; mean over the seeds evaluated there.\n",
            plan.eval.graph_episodes,
            plan.eval.seed,
            steps_text(env.eval_every)
        );
        let _ = write!(md, "| row |");
        for s in &steps {
            let _ = write!(md, " {} |", steps_text(*s));
        }
        let paper_col = rows.iter().any(|(_, p)| p.is_some());
        if paper_col {
            let _ = write!(md, " paper, 10M |");
        }
        let _ = writeln!(
            md,
            "\n|---|{}{}",
            "---|".repeat(steps.len()),
            if paper_col { "---|" } else { "" }
        );
        let mut lines: Vec<RowLine> = Vec::new();
        for (row, paper) in &rows {
            let _ = write!(md, "| {row} |");
            let mut line = Vec::new();
            for s in &steps {
                let v = at(row, *s);
                if v.is_empty() {
                    let _ = write!(md, " – |");
                } else {
                    let mean = v.iter().sum::<f64>() / v.len() as f64;
                    let _ = write!(md, " {mean:.1} |");
                    line.push((*s, mean));
                }
            }
            if let Some(p) = paper {
                let _ = write!(md, " {p:.1} |");
            }
            let _ = writeln!(md);
            lines.push((row.clone(), line, *paper));
        }
        let file = format!("visitation-{}-{method}.png", env.label());
        let path = out.join(&file);
        draw_rows(&path, &format!("{} visitation, {method}", env.id), &lines)?;
        summary.figures.push(path);
        let _ = writeln!(
            md,
            "\n![visitation against steps]({file})\n\n*% of episodes that induce each row \
             against skill steps; dashed: the paper's SkiLD at 10M steps.*\n"
        );
        write_selection(md, method, &runs, &rows, &steps);
    }
    Ok(())
}

/// Can π_G choose the followed rows, and does it? Per row and evaluation: its probability under
/// π_G at the replay's skill starts and its replay count C(i, c), or "not in history". Only the
/// evaluations that read the selection off their checkpoint count.
fn write_selection(
    md: &mut String,
    method: &str,
    runs: &[&FinishedJob],
    rows: &[(String, Option<f64>)],
    steps: &[u64],
) {
    // step → the selections evaluated there, one per seed.
    let at: Vec<(u64, Vec<&GraphEval>)> = steps
        .iter()
        .map(|s| {
            let evals = runs
                .iter()
                .filter_map(|f| f.graphs_at(*s))
                .filter(|g| !g.selection.is_empty())
                .collect();
            (*s, evals)
        })
        .filter(|(_, e): &(u64, Vec<&GraphEval>)| !e.is_empty())
        .collect();
    if at.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "### Can π_G choose these rows? {method}
"
    );
    let _ = writeln!(
        md,
        "Per evaluation: π_G's mean probability of the row at the skill starts stored in the \
         replay, %; C, the stored transitions whose graph (the run's own: learned or ground \
         truth) has the row; and how many of \
         the evaluation's random skills of that row reached it. \"not in history\" where π_G \
         cannot choose it. π_G and C are means and the reached counts sums over the seeds that hold \
         it, (k/n seeds) where not every seed does.\n"
    );
    let _ = write!(md, "| row |");
    for (s, _) in &at {
        let _ = write!(md, " {} |", steps_text(*s));
    }
    let _ = writeln!(md, "\n|---|{}", "---|".repeat(at.len()));
    for (row, _) in rows {
        let _ = write!(md, "| {row} |");
        for (_, evals) in &at {
            let held: Vec<_> = evals
                .iter()
                .filter_map(|g| g.selection.iter().find(|e| &e.row == row))
                .collect();
            if held.is_empty() {
                let _ = write!(md, " not in history |");
                continue;
            }
            let k = held.len() as f64;
            let p = held.iter().map(|e| e.policy_percent).sum::<f64>() / k;
            let c = held.iter().map(|e| e.replay_count as f64).sum::<f64>() / k;
            let hit: usize = held.iter().map(|e| e.eval_reached[0]).sum();
            let all: usize = held.iter().map(|e| e.eval_reached[1]).sum();
            let part = if held.len() < evals.len() {
                format!(" ({}/{} seeds)", held.len(), evals.len())
            } else {
                String::new()
            };
            let _ = write!(md, " {p:.2} % · C {c:.0} · reached {hit}/{all}{part} |");
        }
        let _ = writeln!(md);
    }
    let _ = writeln!(md);
}

type RowLine = (String, Vec<(u64, f64)>, Option<f64>);

/// One PNG: a line per row against env steps, and its paper value as a dashed line.
fn draw_rows(path: &Path, title: &str, lines: &[RowLine]) -> Result<(), ReportError> {
    let x1 = last_step(lines.iter().flat_map(|(_, l, _)| l.iter().map(|p| p.0)));
    let frame = Frame {
        title,
        x_max: x1,
        y: 0.0..100.0,
        x_desc: "skill env steps",
        y_desc: "% of episodes",
    };
    draw_png(path, &frame, |chart| {
        for (i, (row, line, paper)) in lines.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            line_with_markers(chart, line, color, row)?;
            if let Some(p) = paper {
                // Dashes: short segments along the paper's value.
                let dashes = (0..40).map(|k| {
                    let a = x1 * k as f64 / 40.0;
                    PathElement::new(vec![(a, *p), (a + x1 / 80.0, *p)], color.stroke_width(1))
                });
                chart.draw_series(dashes).map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    })
}

/// (step, mean, std) over runs at every step any run logged (a run counts where it has the step).
fn band(runs: &[Vec<(u64, f64)>]) -> Vec<(u64, f64, f64)> {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for run in runs {
        for &(step, v) in run {
            if v.is_finite() {
                at.entry(step).or_default().push(v);
            }
        }
    }
    at.into_iter()
        .map(|(step, v)| {
            let n = v.len() as f64;
            let mean = v.iter().sum::<f64>() / n;
            let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
            (step, mean, std)
        })
        .collect()
}

type Curve = (String, Vec<(u64, f64, f64)>, usize);

/// One PNG: a mean line and a ± std band per method.
fn draw_bands(path: &Path, title: &str, curves: &[Curve]) -> Result<(), ReportError> {
    let x1 = last_step(curves.iter().flat_map(|(_, b, _)| b.iter().map(|p| p.0)));
    let frame = Frame {
        title,
        x_max: x1,
        y: -0.02..1.02,
        x_desc: "task env steps",
        y_desc: "test success",
    };
    draw_png(path, &frame, |chart| {
        for (i, (method, band, _)) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let upper = band.iter().map(|p| (p.0 as f64, (p.1 + p.2).min(1.0)));
            let lower = band
                .iter()
                .rev()
                .map(|p| (p.0 as f64, (p.1 - p.2).max(0.0)));
            let outline: Vec<(f64, f64)> = upper.chain(lower).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    outline,
                    color.mix(0.2).filled(),
                )))
                .map_err(|e| e.to_string())?;
            let mean: Vec<(u64, f64)> = band.iter().map(|p| (p.0, p.1)).collect();
            line_with_markers(chart, &mean, color, method)?;
        }
        Ok(())
    })
}

/// The largest env step of a figure's points (at least 1), the end of its x axis.
fn last_step(steps: impl Iterator<Item = u64>) -> f64 {
    steps.max().unwrap_or(1).max(1) as f64
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What every report figure shares: a title, env steps on x from 0, a y range, axis names.
struct Frame<'a> {
    title: &'a str,
    x_max: f64,
    y: std::ops::Range<f64>,
    x_desc: &'a str,
    y_desc: &'a str,
}

/// An 800×480 PNG: the frame, then `draw`'s series, then their legend.
fn draw_png(
    path: &Path,
    frame: &Frame,
    draw: impl FnOnce(&mut Chart) -> Result<(), String>,
) -> Result<(), ReportError> {
    let (w, h) = (800u32, 480u32);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    let err = |msg: String| ReportError::Plot {
        path: path.to_path_buf(),
        msg,
    };
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(frame.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0f64..frame.x_max * 1.02, frame.y.clone())
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc(frame.x_desc)
            .x_label_formatter(&|x| tick_text(*x))
            .y_desc(frame.y_desc)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        draw(&mut chart).map_err(err)?;
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    crate::run_dir::plot::write_png(path, w, h, &rgb).map_err(|e| err(e.to_string()))
}

/// A labelled line with a marker at each point (so a line of one point still shows).
fn line_with_markers(
    chart: &mut Chart,
    points: &[(u64, f64)],
    color: RGBAColor,
    label: &str,
) -> Result<(), String> {
    chart
        .draw_series(
            points
                .iter()
                .map(|p| Circle::new((p.0 as f64, p.1), 3, color.filled())),
        )
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(
            points.iter().map(|p| (p.0 as f64, p.1)),
            color.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?
        .label(label.to_string())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_is_over_the_seeds_present_and_names_n() {
        assert_eq!(mean_std(&[1.0, 3.0], 1), "2.0 ± 1.0 (n=2)");
        assert_eq!(mean_std(&[0.5], 2), "0.50 (n=1)");
        assert_eq!(mean_std(&[], 2), "–");
    }

    #[test]
    fn steps_read_as_100k_and_1m() {
        assert_eq!(steps_text(300_000), "300k");
        assert_eq!(steps_text(1_000_000), "1M");
        assert_eq!(steps_text(1_300_000), "1.3M");
        assert_eq!(steps_text(2500), "2500");
        assert_eq!(tick_text(100_000.0), "100k");
        assert_eq!(tick_text(1_000_000.0), "1M");
        assert_eq!(tick_text(1_250_000.0), "1.25M");
        assert_eq!(tick_text(0.0), "0");
    }

    #[test]
    fn bands_average_the_runs_logged_at_each_step() {
        let b = band(&[vec![(10, 0.0), (20, 1.0)], vec![(10, 1.0)]]);
        assert_eq!(b, vec![(10, 0.5, 0.5), (20, 1.0, 0.0)]);
    }

    #[test]
    fn the_papers_rows_read_as_cleaning_car_rows() {
        let spec = skild_envs::spec_of("cleaning_car").unwrap();
        let names = spec.factor_names();
        for (row, _) in PAPER_CLEANING_CAR {
            let parsed = GraphRow::parse(row, &names).unwrap();
            assert_eq!(canonical_row(row, &names), parsed.to_text(&names));
        }
    }
}
