//! `skild dynamics …`: the dynamics warm-up phase on its own (spec §1.1: random actions, only the
//! dynamics model trains), measured against the env's ground-truth graphs as it goes. `train` is
//! the one training round (`skild_learner::round`) stopped at the end of the dynamics warm-up,
//! in an ordinary run directory; `eval` and `sampling` read any run's checkpoint on learned
//! graphs. The evaluation itself is `skild_core::dynamics::evaluation`.

use crate::config_args::ConfigArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use skild_core::config::{GraphSource, Mode, SkildConfig};
use skild_core::dynamics::evaluation::{evaluate_at, RandomPlaySet, TransitionDump};
use skild_core::dynamics::pcmi::GraphThresholds;
use skild_core::dynamics::DynamicsTrainer;
use skild_core::replay::{LowerReplay, ReplaySettings};
use skild_envs::spec_of;
use skild_learner::local_run::{run_local, LocalRunOptions};
use skild_learner::round::GraphEvalOptions;
use skild_learner::round::RunOptions;
use skild_learner::run_dir::{load_checkpoint, ShutdownSignal, RUN_CONFIG_FILE};
use skild_learner::skill_learner::{DYNAMICS_FILE, REPLAY_FILE};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Subcommands of `skild dynamics`.
#[derive(Subcommand)]
pub enum DynamicsCommand {
    /// Train the dynamics model on random-policy data and track graph precision/recall.
    Train(TrainArgs),
    /// Evaluate a trained model on fresh random episodes: precision/recall table and row confusion.
    Eval {
        /// A checkpoint of a run on learned graphs (`dynamics train`, `train --local`, the learner
        /// process): its folder, the run's `checkpoints/latest` or the run dir.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Random-policy episodes to evaluate on.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        /// Edge thresholds ε to evaluate (comma-separated; default: the run's `cmi_threshold`).
        /// One forward pass per transition; each ε re-thresholds the same pCMI values.
        #[arg(long, value_delimiter = ',')]
        cmi_thresholds: Vec<f32>,
        /// Correctness threshold of the "mispredicted → empty row" rule for this evaluation
        /// (NLL of every changed variable below it; default: the run's
        /// `classification_correct_threshold`).
        #[arg(long)]
        correct_threshold: Option<f32>,
        /// Also write every evaluated transition to this CSV: its variables before and after,
        /// the action, the ground-truth and inferred graph rows (bit masks over factors, then the
        /// action; inferred at the first ε given and the correctness threshold of this
        /// evaluation), the factor-level pCMI of every (child, parent) pair and the unmasked NLL
        /// of every variable.
        #[arg(long)]
        dump_csv: Option<PathBuf>,
    },
    /// Where the dynamics PER draws: per non-trivial ground-truth row of a `dynamics train`
    /// checkpoint's replay, its share of the stored transitions and of one dynamics draw.
    Sampling {
        /// A checkpoint of a run on learned graphs: its folder, the run's `checkpoints/latest`
        /// or the run dir.
        #[arg(long)]
        checkpoint: PathBuf,
    },
}

/// Flags of `skild dynamics train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Env id.
    #[arg(long)]
    env: String,
    /// Env steps of random play (the spec's warm-up budget is 300000).
    #[arg(long, default_value_t = 300_000)]
    steps: u64,
    /// Run directory (created; must not exist yet unless --resume).
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Config files and overrides; this command reads `[dynamics]`, `env.num_envs`,
    /// `train.dynamics_updates_per_env_step` and the `[replay]` PER keys such as
    /// `dynamics_priority`.
    #[command(flatten)]
    config: ConfigArgs,
    /// Replay slots (split evenly over the env streams; oldest overwritten per stream).
    #[arg(long, default_value_t = 300_000)]
    capacity: usize,
    /// Env steps between evaluations on the held-out transitions.
    #[arg(long)]
    eval_every: Option<u64>,
    /// Held-out random-play transitions used for the precision/recall figures.
    #[arg(long, default_value_t = 4096)]
    eval_transitions: usize,
    /// Continue the run in --run-dir from its last checkpoint up to --steps env steps in total
    /// (uses the run's config.toml; --env, --seed and --capacity must match the run).
    #[arg(long)]
    resume: bool,
    /// Worker threads of the tensor kernels (see `skild bench dynamics --threads`).
    #[arg(long)]
    threads: Option<usize>,
}

/// Run one `skild dynamics` subcommand.
pub fn run(cmd: DynamicsCommand) -> Result<ExitCode> {
    match cmd {
        DynamicsCommand::Train(args) => train(args),
        DynamicsCommand::Eval {
            checkpoint,
            episodes,
            seed,
            cmi_thresholds,
            correct_threshold,
            dump_csv,
        } => eval(
            &checkpoint,
            episodes,
            seed,
            &cmi_thresholds,
            correct_threshold,
            dump_csv.as_deref(),
        ),
        DynamicsCommand::Sampling { checkpoint } => sampling(&checkpoint),
    }
}

/// `skild dynamics sampling`: the dynamics tree's draw probability by ground-truth row.
fn sampling(checkpoint: &Path) -> Result<ExitCode> {
    let model = EvaluatedModel::load(checkpoint)?;
    let spec = spec_of(&model.cfg.env.id)?;
    let path = model.folder.join(REPLAY_FILE);
    // The replay keeps its streams' rings as saved; the stream bound only caps new streams.
    let settings = ReplaySettings::from_config(&model.cfg, model.cfg.env.num_envs);
    let replay = LowerReplay::load(&path, spec, settings)
        .with_context(|| format!("loading {}", path.display()))?;
    let (stored, rows) = replay.dynamics_sampling_by_true_row();
    let names = spec.factor_names();
    println!(
        "{} at {} env steps ({} updates): {stored} stored transitions, dynamics priority {:?}",
        model.cfg.env.id,
        model.env_steps,
        model.trainer.updates(),
        model.cfg.replay.dynamics_priority
    );
    println!(
        "{:<44} {:>12} {:>8} {:>10} {:>7}",
        "ground-truth row", "transitions", "data %", "draw %", "ratio"
    );
    for r in rows {
        let data = r.transitions as f64 / stored.max(1) as f64;
        println!(
            "{:<44} {:>12} {:>8.3} {:>10.3} {:>7.2}",
            r.row.to_text(&names),
            r.transitions,
            100.0 * data,
            100.0 * r.draw_share,
            r.draw_share / data
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The config of a dynamics-only run: learned graphs, no pre-fill, the dynamics warm-up for the
/// whole budget of `steps` env steps, a checkpoint at every held-out evaluation.
fn dynamics_only(mut cfg: SkildConfig, steps: u64, eval_every: u64) -> SkildConfig {
    cfg.train.graphs = GraphSource::Learned;
    cfg.train.mode = Mode::SkillLearning;
    cfg.train.init_random_steps = 0;
    cfg.train.env_steps = steps;
    cfg.train.dynamics_warmup_steps = steps;
    cfg.train.checkpoint_every_env_steps = eval_every;
    cfg
}

/// The run's config for `--resume`: its own, with the new budget. Flags that would change what
/// was trained are errors naming the flag.
fn resume_config(args: &TrainArgs) -> Result<SkildConfig> {
    let path = args.run_dir.join(RUN_CONFIG_FILE);
    let saved =
        SkildConfig::load(&path).with_context(|| format!("--resume: {}", path.display()))?;
    let named = |flag: &str, given: &dyn std::fmt::Display, run: &dyn std::fmt::Display| {
        anyhow::anyhow!(
            "--resume: {flag} {given} but the run in {} has {run}",
            args.run_dir.display()
        )
    };
    if saved.env.id != args.env {
        return Err(named("--env", &args.env, &saved.env.id));
    }
    if saved.train.seed != args.seed {
        return Err(named("--seed", &args.seed, &saved.train.seed));
    }
    if saved.replay.capacity != args.capacity {
        return Err(named("--capacity", &args.capacity, &saved.replay.capacity));
    }
    let every = args
        .eval_every
        .unwrap_or(saved.train.checkpoint_every_env_steps);
    if !args.config.is_empty() {
        let given = args.config.resolve(&SkildConfig::default())?;
        if given.dynamics != saved.dynamics
            || given.replay.dynamics_priority != saved.replay.dynamics_priority
            || given.env.num_envs != saved.env.num_envs
            || given.train.dynamics_updates_per_env_step
                != saved.train.dynamics_updates_per_env_step
        {
            bail!(
                "--resume: --config/--set give a config that differs from the run's config.toml \
                 (dynamics, replay.dynamics_priority, env.num_envs or \
                 train.dynamics_updates_per_env_step)"
            );
        }
    }
    Ok(dynamics_only(saved, args.steps, every))
}

fn train(args: TrainArgs) -> Result<ExitCode> {
    crate::kernel_threads::set(args.threads)?;
    // Installed before the run directory is written: Ctrl-C from then on ends in a checkpoint.
    let shutdown = ShutdownSignal::install()?;
    spec_of(&args.env)?;
    let eval_every = args.eval_every.unwrap_or((args.steps / 10).max(1));
    let cfg = if args.resume {
        resume_config(&args)?
    } else {
        let mut cfg = args.config.resolve(&SkildConfig::default())?;
        cfg.env.id = args.env.clone();
        cfg.train.seed = args.seed;
        cfg.replay.capacity = args.capacity;
        if args.capacity < cfg.dynamics.batch_size.max(cfg.env.num_envs) {
            bail!(
                "--capacity {} is smaller than the dynamics batch {} or the env count {}",
                args.capacity,
                cfg.dynamics.batch_size,
                cfg.env.num_envs
            );
        }
        dynamics_only(cfg, args.steps, eval_every)
    };
    let start = Instant::now();
    let summary = run_local(
        &cfg,
        &LocalRunOptions {
            run: RunOptions {
                run_dir: args.run_dir.clone(),
                resume: args.resume,
                // The budget (and with it the evaluation interval) may change on resume.
                allow_config_change: args.resume,
                command_line: std::env::args().collect(),
            },
            skills: None,
            progress_bar: None,
            graph_eval: Some(GraphEvalOptions {
                transitions: args.eval_transitions,
                every: cfg.train.checkpoint_every_env_steps,
                seed: args.seed.wrapping_add(1_000_003),
            }),
        },
        &shutdown,
    )?;
    let updates = summary.gradient_steps;
    if summary.interrupted {
        println!(
            "stopped at {} env steps ({updates} updates); checkpoint written, continue with --resume",
            summary.env_steps
        );
        return Ok(ExitCode::from(130));
    }
    if let Some(acc) = &summary.last_graph_eval {
        let report = acc.report(&spec_of(&cfg.env.id)?.factor_names());
        std::fs::write(args.run_dir.join("graph_eval.txt"), &report)?;
        println!("{report}");
    }
    println!(
        "checkpoint: {} ({} env steps, {updates} updates, {:.1} s)",
        summary.checkpoint.display(),
        summary.env_steps,
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// The dynamics model of a run's checkpoint, for `skild dynamics eval` and `sampling`.
struct EvaluatedModel {
    folder: PathBuf,
    cfg: SkildConfig,
    env_steps: u64,
    trainer: DynamicsTrainer,
}

impl EvaluatedModel {
    /// The checkpoint `path` names (its folder, `checkpoints/latest` or the run dir) of a run on
    /// learned graphs: `dynamics train`, or `train --local` / the learner process.
    fn load(path: &Path) -> Result<Self> {
        let folder = crate::train_cmd::resolve_checkpoint(path)?;
        let cfg = SkildConfig::load(&folder.join("config.toml"))?;
        let loaded = load_checkpoint(&folder, &cfg, false)?;
        if cfg.train.graphs != GraphSource::Learned {
            bail!(
                "{}: this run took the env's ground-truth graphs (train.graphs = ground-truth, as every task phase does), so it has no dynamics model to evaluate",
                folder.display()
            );
        }
        let weights = folder.join(DYNAMICS_FILE);
        if !weights.is_file() {
            bail!(
                "{}: no {DYNAMICS_FILE} in this checkpoint",
                folder.display()
            );
        }
        let spec = spec_of(&cfg.env.id)?;
        let mut trainer = DynamicsTrainer::from_spec(spec, cfg.dynamics.clone(), cfg.train.seed)?;
        trainer
            .load_state(&weights)
            .with_context(|| format!("loading {}", weights.display()))?;
        Ok(EvaluatedModel {
            folder,
            env_steps: loaded.state.env_step,
            cfg,
            trainer,
        })
    }
}

fn eval(
    checkpoint: &Path,
    episodes: usize,
    seed: u64,
    thresholds: &[f32],
    correct_threshold: Option<f32>,
    dump_csv: Option<&Path>,
) -> Result<ExitCode> {
    if let Some(bad) = thresholds.iter().find(|e| !e.is_finite() || **e < 0.0) {
        bail!("--cmi-thresholds: {bad} is not a finite threshold ≥ 0");
    }
    if let Some(bad) = correct_threshold.filter(|c| !c.is_finite() || *c <= 0.0) {
        bail!("--correct-threshold: {bad} is not a finite threshold > 0");
    }
    let EvaluatedModel {
        cfg,
        env_steps,
        trainer,
        ..
    } = EvaluatedModel::load(checkpoint)?;
    let (env, updates) = (cfg.env.id, trainer.updates());
    let spec = spec_of(&env)?;
    let configured = trainer.thresholds();
    let correct = correct_threshold.unwrap_or(configured.correct);
    let thresholds: Vec<GraphThresholds> = if thresholds.is_empty() {
        vec![configured.cmi]
    } else {
        thresholds.to_vec()
    }
    .into_iter()
    .map(|cmi| GraphThresholds { cmi, correct })
    .collect();
    let data = RandomPlaySet::collect(&env, episodes * spec.horizon as usize, seed)?;
    let mut dump = dump_csv
        .map(|p| TransitionDump::create(p, spec))
        .transpose()?;
    let accs = evaluate_at(
        &trainer,
        &data,
        spec,
        &thresholds,
        |k, inf, s| match &mut dump {
            Some(d) => d.write(&data, k, inf, s, thresholds[0]),
            None => Ok(()),
        },
    )?;
    if let (Some(d), Some(path)) = (dump, dump_csv) {
        d.finish()?;
        println!("wrote {} transitions to {}", data.len(), path.display());
    }
    println!(
        "{env} after {env_steps} env steps ({updates} updates); {episodes} random episodes; correct iff NLL < {correct}"
    );
    for (acc, th) in accs.iter().zip(&thresholds) {
        if thresholds.len() > 1 {
            println!("\n== edge threshold ε = {} ==", th.cmi);
        }
        println!("{}", acc.report(&spec.factor_names()));
    }
    if thresholds.len() > 1 {
        println!(
            "\n{:>8} {:>10} {:>8} {:>8}",
            "ε", "precision", "recall", "exact"
        );
        for (acc, th) in accs.iter().zip(&thresholds) {
            let all = acc.overall();
            let (p, r, x) = (all.precision(), all.recall(), acc.exact_fraction());
            println!("{:>8} {p:>10.3} {r:>8.3} {x:>8.3}", th.cmi);
        }
    }
    Ok(ExitCode::SUCCESS)
}
