//! `skild train --local`, `skild eval graphs|task`, `skild plot`: flags and config in, the
//! learner crate's local run and evaluation out.

use crate::config_args::ConfigArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use skild_core::config::{Durability, GraphSource, Method, Mode, SkildConfig};
use skild_core::replay::LowerReplay;
use skild_learner::episode_recorder::EpisodeRecorder;
use skild_learner::evaluation::{graph_visitation, run_episodes, EVAL_SEED_OFFSET};
use skild_learner::experiment::{EvalResult, GraphEval, TaskEval};
use skild_learner::graph_selection::{graph_selection, RowSelection};
use skild_learner::local_run::{run_local, task_index, LocalRunOptions};
use skild_learner::round::RunOptions;
use skild_learner::run_dir::{load_checkpoint, plot_run, ShutdownSignal};
use skild_learner::skill_learner::{SkillLearner, REPLAY_FILE};
use skild_learner::skill_set::{SkillSet, SKILLS_FILE};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `--graphs`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum GraphsFlag {
    /// Learned dynamics model + pCMI.
    Learned,
    /// The env's ground-truth graphs.
    GroundTruth,
}

/// The flags every run role shares (`train`, `launch`, `learner`, `actor`).
#[derive(Args, Clone)]
pub struct RunConfigArgs {
    /// Env id (overrides the config's `env.id`).
    #[arg(long)]
    pub env: Option<String>,
    /// Method of the comparison (sets `train.method`; `skild methods` lists them): skild,
    /// skild-no-diversity, skild-no-graph, diayn, csd, coins, dusdi (docs/methods.md), or a flat
    /// method, ppo or elden, which learns --task over primitive actions without skills
    /// (docs/methods-flat.md).
    #[arg(long, value_parser = parse_method)]
    pub method: Option<Method>,
    /// Downstream task: the task phase (SkiLD: with frozen skills, `train --skills`), or the
    /// task a flat method learns.
    #[arg(long)]
    pub task: Option<String>,
    /// Env steps to train (counted after the random pre-fill; `train --local` stops at the
    /// first episode boundary at or after it).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed of every RNG stream.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Where per-transition graphs come from.
    #[arg(long, value_enum)]
    pub graphs: Option<GraphsFlag>,
    /// Learner process: acknowledge a batch once it is in the ingest log (`process`, survives a
    /// crash of the learner) or once an fsync covers it (`host`, survives the loss of the
    /// machine). Sets `train.durability`.
    #[arg(long, value_enum)]
    pub durability: Option<DurabilityFlag>,
    #[command(flatten)]
    pub config: ConfigArgs,
}

/// `--durability`.
#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
pub enum DurabilityFlag {
    /// Acknowledged once written to the OS.
    Process,
    /// Acknowledged once fsynced.
    Host,
}

/// `--method NAME` (the config's spelling, `skild-no-graph`).
pub fn parse_method(name: &str) -> Result<Method, String> {
    name.parse()
}

impl RunConfigArgs {
    /// `--config` files and `--set` overrides over `base`, then the dedicated flags, validated.
    pub fn resolve(&self, base: &SkildConfig) -> Result<SkildConfig> {
        let mut cfg = self.config.resolve_for(base, self.method)?;
        if let Some(env) = &self.env {
            cfg.env.id = env.clone();
        }
        if let Some(steps) = self.steps {
            cfg.train.env_steps = steps;
        }
        if let Some(seed) = self.seed {
            cfg.train.seed = seed;
        }
        if let Some(g) = self.graphs {
            cfg.train.graphs = match g {
                GraphsFlag::Learned => GraphSource::Learned,
                GraphsFlag::GroundTruth => GraphSource::GroundTruth,
            };
        }
        if let Some(m) = self.method {
            cfg.train.method = m;
        }
        if let Some(d) = self.durability {
            cfg.train.durability = match d {
                DurabilityFlag::Process => Durability::Process,
                DurabilityFlag::Host => Durability::Host,
            };
        }
        if let Some(task) = &self.task {
            cfg.env.task = task.clone();
        }
        if self.task.is_some() || cfg.train.method.is_flat() {
            if cfg.env.task.is_empty() {
                bail!(
                    "--method {} learns a task reward: pass --task <task> (see `skild env list`)",
                    cfg.train.method.name()
                );
            }
            cfg.train.mode = Mode::TaskLearning;
            // Spec §1.2: the task phase needs no graphs to learn (they are only logged).
            cfg.train.graphs = GraphSource::GroundTruth;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Flags of `skild train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Run actor and learner in this process (the only placement of `train`; `skild launch`
    /// runs them as separate processes).
    #[arg(long)]
    local: bool,
    #[command(flatten)]
    run: RunConfigArgs,
    /// Run directory (default /tmp/skild-runs/<env>-<mode>-s<seed>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// On --resume, accept a config that differs from the run's (logged in run.json).
    #[arg(long)]
    allow_config_change: bool,
    /// Skill-phase checkpoint folder (e.g. <run>/checkpoints/latest) or released skill set
    /// (`models/<name>`, `skild skills export`) whose skills are frozen.
    #[arg(long)]
    skills: Option<PathBuf>,
    /// Periodic log lines instead of a progress bar.
    #[arg(long)]
    no_bar: bool,
    /// Alias of `--method ppo` (flat PPO over primitive actions on --task).
    #[arg(long, value_enum, conflicts_with = "method")]
    baseline: Option<BaselineFlag>,
}

/// `--baseline`.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BaselineFlag {
    /// Vanilla PPO over primitive actions, no skills (= `--method ppo`).
    Ppo,
}

/// Resolve the config: the run's config (on resume without --config) or the defaults, then
/// the --config files, the --set overrides and the flags.
fn resolve_config(a: &TrainArgs, run_dir: &Path) -> Result<SkildConfig> {
    let base = if a.resume && a.run.config.files.is_empty() {
        let path = run_dir.join("config.toml");
        SkildConfig::load(&path).with_context(|| format!("--resume: reading {}", path.display()))?
    } else {
        SkildConfig::default()
    };
    let mut run = a.run.clone();
    if a.baseline.is_some() {
        run.method = Some(Method::Ppo);
    }
    run.resolve(&base)
}

/// `skild train`.
pub fn train(a: TrainArgs) -> Result<ExitCode> {
    if !a.local {
        bail!("`skild train` runs in one process and needs --local; for separate processes use `skild launch --local`");
    }
    if a.resume && a.run_dir.is_none() {
        bail!("--resume needs --run-dir (the run to continue)");
    }
    if a.skills.is_some() && a.run.task.is_none() && !a.resume {
        bail!("--skills is for the task phase: also pass --task <task>");
    }
    let provisional = a.run_dir.clone().unwrap_or_default();
    let cfg = resolve_config(&a, &provisional)?;
    let run_dir = a.run_dir.clone().unwrap_or_else(|| {
        let mode = match cfg.train.mode {
            _ if cfg.train.method.is_flat() => {
                format!("{}-{}", cfg.train.method.name(), cfg.env.task)
            }
            Mode::SkillLearning => "skills".to_string(),
            Mode::TaskLearning => format!("task-{}", cfg.env.task),
        };
        PathBuf::from(format!(
            "/tmp/skild-runs/{}-{}-s{}",
            cfg.env.id, mode, cfg.train.seed
        ))
    });
    // --steps may grow on resume without counting as a config change.
    let allow_change = a.allow_config_change || (a.resume && only_steps_changed(&run_dir, &cfg));
    let skills = match &a.skills {
        Some(p) => Some(resolve_checkpoint(p)?),
        None => None,
    };
    let shutdown = ShutdownSignal::install()?;
    eprintln!(
        "skild train --local: env {}, method {} ({} graphs, {}), {} env steps, run dir {}",
        cfg.env.id,
        cfg.train.method.name(),
        cfg.train.graphs.name(),
        match cfg.train.mode {
            Mode::SkillLearning => "skill learning".to_string(),
            Mode::TaskLearning => format!("task {}", cfg.env.task),
        },
        cfg.train.env_steps,
        run_dir.display()
    );
    let summary = run_local(
        &cfg,
        &LocalRunOptions {
            run: RunOptions {
                run_dir: run_dir.clone(),
                resume: a.resume,
                allow_config_change: allow_change,
                command_line: std::env::args().collect(),
            },
            skills,
            progress_bar: if a.no_bar { Some(false) } else { None },
            graph_eval: None,
        },
        &shutdown,
    )?;
    println!(
        "{} at {} env steps, {} gradient steps, {} graph-history rows",
        if summary.interrupted {
            "stopped"
        } else {
            "finished"
        },
        summary.env_steps,
        summary.gradient_steps,
        summary.history_rows
    );
    if let Some(t) = &summary.last_test {
        println!(
            "last test: success {:.3}, return {:.3}, reached graph {:.3} ({} episodes)",
            t.success, t.mean_return, t.reached_graph, t.episodes
        );
    }
    for s in &summary.phase_speeds {
        println!(
            "phase {:<16} {:>9} env steps in {:>8.1} s = {:>7.1} env steps/s, {:>6.1} gradient steps/s",
            s.phase.name(),
            s.env_steps,
            s.seconds,
            s.env_steps_per_sec(),
            s.gradient_steps as f64 / s.seconds.max(1e-9)
        );
    }
    println!("checkpoint: {}", summary.checkpoint.display());
    println!(
        "continue with: skild train --local --run-dir {} --resume --steps <more>",
        run_dir.display()
    );
    Ok(if summary.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// Does `cfg` equal the config of the run in `run_dir` but for `train.env_steps`?
pub fn only_steps_changed(run_dir: &Path, cfg: &SkildConfig) -> bool {
    match SkildConfig::load(&run_dir.join("config.toml")) {
        Ok(mut saved) => {
            saved.train.env_steps = cfg.train.env_steps;
            saved == *cfg
        }
        Err(_) => false,
    }
}

/// The policy file of the retired `--baseline ppo` loop (its run dirs are not evaluated).
const RETIRED_BASELINE_FILE: &str = "ppo_baseline.safetensors";

/// A checkpoint path: a folder, or a `latest` pointer file / a run's `checkpoints` folder.
pub fn resolve_checkpoint(p: &Path) -> Result<PathBuf> {
    if SkillSet::is_skill_set(p) {
        return Ok(p.to_path_buf());
    }
    let pointer = if p.is_file() {
        Some(p.to_path_buf())
    } else if p.join("latest").is_file() {
        Some(p.join("latest"))
    } else if p.join("checkpoints").join("latest").is_file() {
        Some(p.join("checkpoints").join("latest"))
    } else {
        None
    };
    let folder = match pointer {
        Some(latest) => {
            let name = std::fs::read_to_string(&latest)
                .with_context(|| format!("reading {}", latest.display()))?;
            latest
                .parent()
                .expect("a file has a parent")
                .join(name.trim())
        }
        None => p.to_path_buf(),
    };
    if !folder.join("state.json").is_file() {
        bail!(
            "{} is not a checkpoint (no state.json) or skill set (no {SKILLS_FILE}); pass a checkpoint folder, a run dir, its checkpoints/latest or a skill set in models/",
            folder.display()
        );
    }
    Ok(folder)
}

/// `skild eval …`.
#[derive(Subcommand)]
pub enum EvalCommand {
    /// Induced-graph visitation with random skills (spec §6.3).
    Graphs(EvalArgs),
    /// Task success rate of a task-phase checkpoint (or of a skill checkpoint's π_G).
    Task(EvalArgs),
}

/// Flags of `skild eval graphs|task`.
#[derive(Args)]
pub struct EvalArgs {
    /// Checkpoint folder, `<run>/checkpoints/latest`, the run dir, or a skill set (`models/<name>`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Episodes to roll out.
    #[arg(long, default_value_t = 500)]
    episodes: usize,
    /// Seed of the evaluation envs.
    #[arg(long)]
    seed: Option<u64>,
    /// Also write the evaluated episodes to FILE in the trace format (JSON lines), for
    /// `skild env replay --trace FILE` and `skild env render --trace FILE`.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// `eval graphs`: who acts for the random skills — the skill networks, or uniformly random
    /// actions (the baseline the skills must beat).
    #[arg(long, value_enum, default_value = "skills")]
    actions: EvalActions,
    /// Also write the result to FILE as JSON (what `skild experiment` and `skild report` read).
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// `--actions` of `skild eval graphs`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EvalActions {
    /// The trained skill networks.
    Skills,
    /// Uniformly random primitive actions.
    Random,
}

impl EvalArgs {
    /// The recorder of `--record`, if given (the file is created first, so a bad path fails
    /// before the evaluation runs).
    fn recorder(&self, env_id: &str, kind: &str, mode: &str) -> Result<Option<EpisodeRecorder>> {
        let Some(path) = &self.record else {
            return Ok(None);
        };
        let policy = serde_json::json!({
            "kind": kind,
            "checkpoint": self.checkpoint.display().to_string(),
            "skills": mode,
        });
        Ok(Some(
            EpisodeRecorder::create(path, env_id, policy).context("--record")?,
        ))
    }
}

fn write_recording(recorder: Option<EpisodeRecorder>, path: &Option<PathBuf>) -> Result<()> {
    if let (Some(r), Some(path)) = (recorder, path) {
        let n = r.finish().context("--record")?;
        println!("recorded {n} episodes to {}", path.display());
    }
    Ok(())
}

/// A checkpoint (or released set) loaded for evaluation: what a [`SkillSet`] holds — its config,
/// its published weights (for an evaluation actor), its graph history and its replay's counts.
pub(crate) fn load_for_eval(checkpoint: &Path) -> Result<SkillSet> {
    Ok(load_with_selection(checkpoint, false)?.0)
}

/// [`load_for_eval`], and, with `read_selection`, what π_G chooses from at this checkpoint
/// ([`graph_selection`]; empty for a released skill set, which keeps no replay). Only `eval
/// graphs` reads it: it runs π_G over every skill start in the replay.
fn load_with_selection(
    checkpoint: &Path,
    read_selection: bool,
) -> Result<(SkillSet, Vec<RowSelection>)> {
    let folder = resolve_checkpoint(checkpoint)?;
    if SkillSet::is_skill_set(&folder) {
        return Ok((SkillSet::load(&folder)?, Vec::new()));
    }
    let cfg = SkildConfig::load(&folder.join("config.toml"))?;
    load_checkpoint(&folder, &cfg, false)?;
    // The replay is laid out for the streams of the learner that saved it (actors × envs).
    let streams = LowerReplay::saved_max_streams(&folder.join(REPLAY_FILE))
        .with_context(|| format!("loading {}", folder.display()))?;
    let mut learner = SkillLearner::new(&cfg, streams)?;
    learner
        .load(&folder)
        .with_context(|| format!("loading {}", folder.display()))?;
    let history = learner.history().clone();
    let counts = learner.replay().counts().clone();
    let bundle = learner.publish()?;
    let selection = if read_selection {
        graph_selection(&cfg, &learner, &bundle)
            .with_context(|| format!("reading π_G's choices off {}", folder.display()))?
    } else {
        Vec::new()
    };
    Ok((
        SkillSet {
            config: cfg,
            weights: bundle,
            history,
            counts,
        },
        selection,
    ))
}

/// The history rows as π_G sees them: replay count, executions, its probability, reached.
fn print_selection(eval: &GraphEval) {
    if eval.selection.is_empty() {
        return;
    }
    println!(
        "graph selection: the {} history rows, π_G's mean probability at the replay's skill starts",
        eval.selection.len()
    );
    println!(
        "  {:>8}  {:>7}  {:>11}  {:>9}  row",
        "π_G %", "replay", "executions", "reached"
    );
    for s in &eval.selection {
        println!(
            "  {:>8.3}  {:>7}  {:>11}  {:>4}/{:<4}  {}",
            s.policy_percent,
            s.replay_count,
            s.executions,
            s.eval_reached[0],
            s.eval_reached[1],
            s.row
        );
    }
}

/// `skild eval`.
pub fn eval(cmd: EvalCommand) -> Result<ExitCode> {
    match cmd {
        EvalCommand::Graphs(a) => {
            let (
                SkillSet {
                    config: cfg,
                    weights: bundle,
                    history,
                    counts,
                },
                selection,
            ) = load_with_selection(&a.checkpoint, true)?;
            if cfg.train.method.is_flat() {
                bail!(
                    "`eval graphs` plays random skills; a {} run has none (use `eval task`)",
                    cfg.train.method.name()
                );
            }
            let seed = a.seed.unwrap_or(cfg.train.seed + EVAL_SEED_OFFSET);
            let random = a.actions == EvalActions::Random;
            let method = cfg.train.method;
            let skills = method
                .spec()
                .random_skills_text(cfg.skill_classes(), bundle.history.len());
            let mut recorder = a.recorder(
                &cfg.env.id,
                method.name(),
                &if random {
                    format!("{skills}, random actions")
                } else {
                    skills.clone()
                },
            )?;
            let (vis, result) =
                graph_visitation(&cfg, &bundle, a.episodes, seed, random, |actor, b| {
                    if let Some(r) = recorder.as_mut() {
                        r.observe(actor, b)
                    }
                })?;
            let spec = skild_envs::spec_of(&cfg.env.id)?;
            println!(
                "graph visitation with {skills}{}: {} episodes, {} history rows, env {}, method {method}",
                if random { " and random actions" } else { "" },
                vis.episodes,
                bundle.history.len(),
                cfg.env.id
            );
            if cfg.upper.history_min_count > 1 {
                println!(
                    "  {} more non-trivial rows seen, held back below upper.history_min_count = {}",
                    history.unlisted_rows(&counts).count(),
                    cfg.upper.history_min_count
                );
            }
            print!("{}", vis.report(spec));
            let eval = GraphEval::from_visitation(&vis, spec, &a.checkpoint, seed).with_selection(
                &selection,
                &result.reached_by_row,
                spec,
            );
            if let Some(path) = &a.json {
                write_json(&EvalResult::Graphs(eval.clone()), path)?;
            }
            println!(
                "skills that reached their desired row: {:.1}%",
                100.0 * result.reached_graph
            );
            let names = spec.factor_names();
            // The replay count beside each row: rarely inferred rows are often inference errors.
            for (row, (hit, all)) in &result.reached_by_row {
                println!(
                    "  {:>5.1}% of {:>5} executions reached {} (replay count {})",
                    100.0 * *hit as f64 / (*all).max(1) as f64,
                    all,
                    row.to_text(&names),
                    counts.count(row.factor as usize, row.parents)
                );
            }
            print_selection(&eval);
            write_recording(recorder, &a.record)?;
        }
        EvalCommand::Task(a) => {
            if a.actions != EvalActions::Skills {
                bail!("--actions random is for `skild eval graphs`; `eval task` evaluates the policies");
            }
            let folder = resolve_checkpoint(&a.checkpoint)?;
            if folder.join(RETIRED_BASELINE_FILE).is_file() {
                bail!(
                    "{} was written by the retired `--baseline ppo` loop ({RETIRED_BASELINE_FILE}); train it again with `skild train --local --method ppo --task <task>`",
                    folder.display()
                );
            }
            let SkillSet {
                config: cfg,
                weights: bundle,
                ..
            } = load_for_eval(&a.checkpoint)?;
            let seed = a.seed.unwrap_or(cfg.train.seed + EVAL_SEED_OFFSET);
            let t = task_index(&cfg);
            let flat = cfg.train.method.is_flat();
            let mut recorder = a.recorder(
                &cfg.env.id,
                cfg.train.method.name(),
                if flat {
                    "none: primitive actions"
                } else {
                    "chosen by the upper policy"
                },
            )?;
            let result = run_episodes(
                &cfg,
                &bundle,
                a.episodes,
                t,
                skild_actor::CollectMode::Policy,
                seed,
                |actor, b| {
                    if let Some(r) = recorder.as_mut() {
                        r.observe(actor, b)
                    }
                },
            )?;
            let spec = skild_envs::spec_of(&cfg.env.id)?;
            if flat {
                println!(
                    "task {} (method {}): success rate {:.3} over {} episodes (mean return {:.3})",
                    spec.tasks[t],
                    cfg.train.method.name(),
                    result.success,
                    result.episodes,
                    result.mean_return
                );
            } else {
                println!(
                    "task {}: success rate {:.3} over {} episodes (mean return {:.3}, skills reaching their row {:.1}%)",
                    spec.tasks[t],
                    result.success,
                    result.episodes,
                    result.mean_return,
                    100.0 * result.reached_graph
                );
            }
            if let Some(path) = &a.json {
                let task = task_eval(&a.checkpoint, spec, t, seed, &result);
                write_json(&EvalResult::Task(task), path)?;
            }
            write_recording(recorder, &a.record)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `eval task` as data for `--json`.
fn task_eval(
    checkpoint: &Path,
    spec: &skild_envs::EnvSpec,
    task: usize,
    seed: u64,
    result: &skild_learner::evaluation::TestResult,
) -> TaskEval {
    TaskEval {
        checkpoint: checkpoint.to_path_buf(),
        env: spec.id.to_string(),
        task: spec.tasks[task].to_string(),
        episodes: result.episodes,
        seed,
        success: result.success,
        mean_return: result.mean_return,
    }
}

fn write_json(result: &EvalResult, path: &Path) -> Result<()> {
    result
        .write(path)
        .with_context(|| format!("--json {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

/// Flags of `skild plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// Run directory with metrics.csv.
    #[arg(long)]
    run_dir: PathBuf,
    /// Output PNG (default <run-dir>/curves.png).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `skild plot`.
pub fn plot(a: PlotArgs) -> Result<ExitCode> {
    let out = a.out.unwrap_or_else(|| a.run_dir.join("curves.png"));
    let panels = plot_run(&a.run_dir, &out)?;
    println!(
        "{} ({} panels: {})",
        out.display(),
        panels.len(),
        panels.join(", ")
    );
    Ok(ExitCode::SUCCESS)
}
