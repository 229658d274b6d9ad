//! `skild dynamics …`: the dynamics warm-up phase on its own (spec §1.1: random actions, only the
//! dynamics model trains), measured against the env's ground-truth graphs as it goes. Training
//! samples from the dynamics PER of the lower replay (§2.6, §4A.1; see
//! `skild_core::dynamics::warmup`) and checkpoints at every evaluation so `--resume` can continue.

use crate::config_args::ConfigArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use skild_core::config::{GraphSource, SkildConfig};
use skild_core::dynamics::pcmi::{GraphInference, GraphThresholds};
use skild_core::dynamics::warmup::{RawTransition, WarmupReplay};
use skild_core::dynamics::{DynamicsBatch, DynamicsTrainer};
use skild_core::graph_eval::GraphAccuracy;
use skild_core::replay::ReplaySettings;
use skild_envs::vec_env::AnyVecEnv;
use skild_envs::{spec_of, EnvSpec, Graph};
use skild_learner::run_dir::{
    load_checkpoint, MetricsWriter, Phase, ProgressSnapshot, ProgressView, ShutdownSignal,
};
use skild_learner::skill_learner::DYNAMICS_FILE;
use std::io::Write;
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
        /// A `dynamics train` checkpoint (`<run-dir>/checkpoints/latest`, or the run dir), or a
        /// `train --local` checkpoint on learned graphs (its folder, `checkpoints/latest` or the
        /// run dir).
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
        /// A `dynamics train` checkpoint folder (`<run-dir>/checkpoints/latest`, a copy of it with
        /// the run's config.toml beside its files, or the run dir).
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

/// Metadata stored beside the weights.
#[derive(Serialize, Deserialize)]
struct DynamicsCheckpointMeta {
    env: String,
    env_steps: u64,
    updates: u64,
    seed: u64,
    config: skild_core::dynamics::DynamicsConfig,
    /// What `--resume` needs beyond the weights (absent in checkpoints of older runs).
    #[serde(default)]
    resume: Option<ResumeState>,
}

impl DynamicsCheckpointMeta {
    /// Read a checkpoint's `meta.json`; the error names the file.
    fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not a dynamics checkpoint", path.display()))
    }
}

/// Loop state of a warm-up run at its checkpoint.
#[derive(Clone, Serialize, Deserialize)]
struct ResumeState {
    /// Replay capacity (`--capacity`).
    capacity: usize,
    /// Fractional updates owed (updates per env step × steps − updates done).
    credit: f64,
    /// Env step of the next held-out evaluation.
    next_eval: u64,
    /// Episodes started per env slot (envs restart at the next one).
    episodes: Vec<u64>,
    /// Words of the action/sampling RNG.
    rng: Vec<u64>,
}

/// Random-play transitions with their ground-truth graphs, in a bounded ring.
struct TransitionRing {
    num_vars: usize,
    capacity: usize,
    obs: Vec<u8>,
    actions: Vec<u8>,
    next_obs: Vec<u8>,
    graphs: Vec<Graph>,
    next: usize,
}

impl TransitionRing {
    fn new(spec: &EnvSpec, capacity: usize) -> Self {
        TransitionRing {
            num_vars: spec.num_vars(),
            capacity,
            obs: Vec::new(),
            actions: Vec::new(),
            next_obs: Vec::new(),
            graphs: Vec::new(),
            next: 0,
        }
    }

    fn len(&self) -> usize {
        self.actions.len()
    }

    fn push(&mut self, obs: &[u8], action: u8, next_obs: &[u8], graph: Graph) {
        let v = self.num_vars;
        if self.len() < self.capacity {
            self.obs.extend_from_slice(obs);
            self.next_obs.extend_from_slice(next_obs);
            self.actions.push(action);
            self.graphs.push(graph);
        } else {
            let k = self.next;
            self.obs[k * v..(k + 1) * v].copy_from_slice(obs);
            self.next_obs[k * v..(k + 1) * v].copy_from_slice(next_obs);
            self.actions[k] = action;
            self.graphs[k] = graph;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Gather rows `idx` into `out` (obs, actions, next_obs).
    fn gather(&self, idx: &[usize], out: &mut (Vec<u8>, Vec<u8>, Vec<u8>)) {
        let v = self.num_vars;
        out.0.clear();
        out.1.clear();
        out.2.clear();
        for &k in idx {
            out.0.extend_from_slice(&self.obs[k * v..(k + 1) * v]);
            out.1.push(self.actions[k]);
            out.2.extend_from_slice(&self.next_obs[k * v..(k + 1) * v]);
        }
    }
}

/// Step `env` with uniformly random actions, feeding every transition to `sink`.
fn random_play(
    env: &mut AnyVecEnv,
    rng: &mut ChaCha8Rng,
    actions: &mut [u32],
    mut sink: impl FnMut(&[u8], u8, &[u8], Graph),
) -> Result<()> {
    let a = env.spec().num_actions() as u32;
    for x in actions.iter_mut() {
        *x = rng.random_range(0..a);
    }
    env.step(actions)?;
    let v = env.spec().num_vars();
    for (k, &action) in actions.iter().enumerate() {
        sink(
            &env.prev_obs()[k * v..(k + 1) * v],
            action as u8,
            &env.next_obs()[k * v..(k + 1) * v],
            env.graphs()[k],
        );
    }
    Ok(())
}

/// Collect `n` held-out transitions.
fn collect(spec_id: &str, n: usize, seed: u64) -> Result<TransitionRing> {
    let mut env = AnyVecEnv::new(spec_id, 16, seed)?;
    let mut ring = TransitionRing::new(env.spec(), n.max(1));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut actions = vec![0u32; env.batch()];
    while ring.len() < n {
        random_play(&mut env, &mut rng, &mut actions, |o, a, no, g| {
            if ring.len() < n {
                ring.push(o, a, no, g)
            }
        })?;
    }
    Ok(ring)
}

/// Infer the graphs of every transition in `data` and compare them with its ground truth.
fn evaluate(
    trainer: &DynamicsTrainer,
    data: &TransitionRing,
    spec: &EnvSpec,
) -> Result<GraphAccuracy> {
    let configured = [trainer.thresholds()];
    Ok(evaluate_at(trainer, data, spec, &configured, |_, _, _| Ok(()))?.remove(0))
}

/// [`evaluate`] at several edge thresholds ε from one inference pass over `data`; `each` sees
/// every transition `k` of `data` with its inference (row `s` of it).
fn evaluate_at(
    trainer: &DynamicsTrainer,
    data: &TransitionRing,
    spec: &EnvSpec,
    thresholds: &[GraphThresholds],
    mut each: impl FnMut(usize, &GraphInference, usize) -> Result<()>,
) -> Result<Vec<GraphAccuracy>> {
    let mut accs = vec![GraphAccuracy::new(spec.num_factors()); thresholds.len()];
    let mut buf = (Vec::new(), Vec::new(), Vec::new());
    let idx: Vec<usize> = (0..data.len()).collect();
    for chunk in idx.chunks(512) {
        data.gather(chunk, &mut buf);
        let batch = DynamicsBatch {
            obs: &buf.0,
            actions: &buf.1,
            next_obs: &buf.2,
        };
        let inference = trainer.infer(&batch)?;
        let n = spec.num_factors();
        for (s, &k) in chunk.iter().enumerate() {
            each(k, &inference, s)?;
            for (acc, &th) in accs.iter_mut().zip(thresholds) {
                let g = inference.graph_at(s, th);
                acc.add_with_change(&g, &data.graphs[k], |i| inference.changed[s * n + i]);
            }
        }
    }
    Ok(accs)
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
    // Without a checkpoint, reading latest's meta.json fails with an error naming it.
    let dir = warmup_checkpoint_folder(checkpoint)
        .unwrap_or_else(|| CheckpointFiles::new(checkpoint).dir);
    let files = CheckpointFiles { dir };
    let meta = DynamicsCheckpointMeta::read(&files.meta()).context("reading the checkpoint")?;
    let Some(resume) = meta.resume else {
        bail!(
            "{}: written without the replay's capacity (older format)",
            files.meta().display()
        );
    };
    // The run's config sits in the run dir (two levels up), or beside the files of a copy.
    let config = [files.dir.join("config.toml"), files.dir.join("../../config.toml")]
        .into_iter()
        .find(|p| p.is_file())
        .with_context(|| {
            format!(
                "no config.toml in {} or its run dir (copy the run's config.toml beside a copied checkpoint)",
                files.dir.display()
            )
        })?;
    let cfg = SkildConfig::load(&config)?;
    let spec = spec_of(&meta.env)?;
    let replay = skild_core::replay::LowerReplay::load(
        &files.replay(),
        spec,
        replay_settings(&cfg, resume.capacity),
    )
    .with_context(|| format!("loading {}", files.replay().display()))?;
    let (stored, rows) = replay.dynamics_sampling_by_true_row();
    let names = spec.factor_names();
    println!(
        "{} at {} env steps ({} updates): {stored} stored transitions, dynamics priority {:?}",
        meta.env, meta.env_steps, meta.updates, cfg.replay.dynamics_priority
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

/// Where a run keeps the files of its last checkpoint.
struct CheckpointFiles {
    dir: PathBuf,
}

/// The `dynamics train` checkpoint `path` names: the folder itself or a run dir's
/// `checkpoints/latest` (`None` when neither holds a meta.json).
fn warmup_checkpoint_folder(path: &Path) -> Option<PathBuf> {
    [path.to_path_buf(), CheckpointFiles::new(path).dir]
        .into_iter()
        .find(|dir| dir.join("meta.json").is_file())
}

impl CheckpointFiles {
    fn new(run_dir: &Path) -> Self {
        CheckpointFiles {
            dir: run_dir.join("checkpoints").join("latest"),
        }
    }
    fn meta(&self) -> PathBuf {
        self.dir.join("meta.json")
    }
    fn weights(&self) -> PathBuf {
        self.dir.join("dynamics.safetensors")
    }
    fn trainer(&self) -> PathBuf {
        self.dir.join("trainer_state.safetensors")
    }
    fn replay(&self) -> PathBuf {
        self.dir.join("replay.bin")
    }
}

/// Everything of a warm-up run that changes as it goes.
struct WarmupState {
    trainer: DynamicsTrainer,
    replay: WarmupReplay,
    env: AnyVecEnv,
    rng: ChaCha8Rng,
    steps: u64,
    credit: f64,
    next_eval: u64,
    /// Step within the current episode, per env slot.
    episode_step: Vec<u32>,
}

fn replay_settings(cfg: &SkildConfig, capacity: usize) -> ReplaySettings {
    let mut settings = ReplaySettings::from_config(cfg, cfg.env.num_envs);
    settings.capacity = capacity;
    settings
}

/// A fresh run: new run directory, fresh model, empty replay.
fn start_run(args: &TrainArgs, cfg: &SkildConfig, spec: &'static EnvSpec) -> Result<WarmupState> {
    if args.run_dir.exists() {
        bail!(
            "run directory {} already exists; choose a new --run-dir (or pass --resume)",
            args.run_dir.display()
        );
    }
    let files = CheckpointFiles::new(&args.run_dir);
    std::fs::create_dir_all(&files.dir)
        .with_context(|| format!("creating {}", files.dir.display()))?;
    std::fs::write(args.run_dir.join("config.toml"), cfg.to_toml())?;
    let trainer = DynamicsTrainer::from_spec(spec, cfg.dynamics.clone(), args.seed)?;
    Ok(WarmupState {
        trainer,
        replay: WarmupReplay::new(
            spec,
            replay_settings(cfg, args.capacity),
            cfg.dynamics.batch_size,
        )?,
        env: AnyVecEnv::new(&args.env, cfg.env.num_envs, args.seed)?,
        rng: ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(7)),
        steps: 0,
        credit: 0.0,
        next_eval: args.eval_every.unwrap_or((args.steps / 10).max(1)),
        episode_step: vec![0; cfg.env.num_envs],
    })
}

/// Continue a run from its last checkpoint (the run's own config.toml is used; flags that would
/// change what was trained are errors naming the flag).
fn resume_run(args: &TrainArgs, spec: &'static EnvSpec) -> Result<(SkildConfig, WarmupState)> {
    recover_interrupted_swap(&args.run_dir)?;
    let files = CheckpointFiles::new(&args.run_dir);
    let meta = DynamicsCheckpointMeta::read(&files.meta()).context("--resume")?;
    let Some(resume) = meta.resume.clone() else {
        bail!(
            "--resume: {} was written without resume state (older format)",
            files.meta().display()
        );
    };
    let cfg = SkildConfig::load(&args.run_dir.join("config.toml"))?;
    if meta.env != args.env {
        bail!(
            "--resume: --env {} but the run in {} trained {}",
            args.env,
            args.run_dir.display(),
            meta.env
        );
    }
    if meta.seed != args.seed {
        bail!(
            "--resume: --seed {} but the run was started with --seed {}",
            args.seed,
            meta.seed
        );
    }
    if resume.capacity != args.capacity {
        bail!(
            "--resume: --capacity {} but the run's replay holds {}",
            args.capacity,
            resume.capacity
        );
    }
    if !args.config.is_empty() {
        let given = args.config.resolve(&SkildConfig::default())?;
        if given.dynamics != cfg.dynamics
            || given.replay != cfg.replay
            || given.env.num_envs != cfg.env.num_envs
            || given.train.dynamics_updates_per_env_step != cfg.train.dynamics_updates_per_env_step
        {
            bail!(
                "--resume: --config/--set give a config that differs from the run's config.toml \
                 (dynamics, replay, env.num_envs or train.dynamics_updates_per_env_step)"
            );
        }
    }
    let mut trainer = DynamicsTrainer::from_spec(spec, cfg.dynamics.clone(), args.seed)?;
    trainer.load_state(&files.trainer())?;
    let replay = WarmupReplay::load(
        &files.replay(),
        spec,
        replay_settings(&cfg, args.capacity),
        cfg.dynamics.batch_size,
    )
    .with_context(|| format!("--resume: loading {}", files.replay().display()))?;
    let mut env = AnyVecEnv::new(&args.env, cfg.env.num_envs, args.seed)?;
    if resume.episodes.len() != env.batch() {
        bail!(
            "--resume: checkpoint has {} env slots, config {}",
            resume.episodes.len(),
            env.batch()
        );
    }
    // Unfinished episodes are dropped: every env starts its next episode of the seed stream.
    env.restart_at(args.seed, &resume.episodes);
    let rng = skild_core::rng_state::rng_from_words(&resume.rng)
        .map_err(|e| anyhow::anyhow!("--resume: rng state in {}: {e}", files.meta().display()))?;
    let state = WarmupState {
        trainer,
        replay,
        rng,
        steps: meta.env_steps,
        credit: resume.credit,
        next_eval: resume.next_eval,
        episode_step: vec![0; env.batch()],
        env,
    };
    Ok((cfg, state))
}

/// Write weights, trainer state, replay and metadata (into a fresh folder, then swapped in).
fn save_checkpoint(
    run_dir: &Path,
    args: &TrainArgs,
    cfg: &SkildConfig,
    st: &mut WarmupState,
) -> Result<()> {
    let files = CheckpointFiles::new(run_dir);
    let tmp = CheckpointFiles {
        dir: run_dir.join("checkpoints").join("latest.tmp"),
    };
    if tmp.dir.exists() {
        std::fs::remove_dir_all(&tmp.dir)?;
    }
    std::fs::create_dir_all(&tmp.dir)?;
    st.trainer.save_weights(&tmp.weights())?;
    st.trainer.save_state(&tmp.trainer())?;
    st.replay.save(&tmp.replay(), &st.trainer)?;
    let meta = DynamicsCheckpointMeta {
        env: args.env.clone(),
        env_steps: st.steps,
        updates: st.trainer.updates(),
        seed: args.seed,
        config: cfg.dynamics.clone(),
        resume: Some(ResumeState {
            capacity: args.capacity,
            credit: st.credit,
            next_eval: st.next_eval,
            episodes: st.env.episodes_started().to_vec(),
            rng: skild_core::rng_state::rng_words(&st.rng),
        }),
    };
    std::fs::write(tmp.meta(), serde_json::to_string_pretty(&meta)?)?;
    // Swap by renames, so some complete checkpoint exists at every instant (see
    // `recover_interrupted_swap`).
    let old = previous_checkpoint_dir(run_dir);
    if old.exists() {
        std::fs::remove_dir_all(&old)?;
    }
    if files.dir.exists() {
        std::fs::rename(&files.dir, &old)?;
    }
    std::fs::rename(&tmp.dir, &files.dir)?;
    std::fs::remove_dir_all(&old).ok();
    Ok(())
}

/// Where `save_checkpoint` moves the previous checkpoint while it swaps in the new one.
fn previous_checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints").join("latest.old")
}

/// A process that died between the two renames of `save_checkpoint` left no `latest`, only the
/// previous checkpoint in `latest.old`: put it back.
fn recover_interrupted_swap(run_dir: &Path) -> Result<()> {
    let (latest, old) = (
        CheckpointFiles::new(run_dir).dir,
        previous_checkpoint_dir(run_dir),
    );
    if !latest.exists() && old.join("meta.json").exists() {
        tracing::warn!(dir = %old.display(), "a checkpoint swap was interrupted; resuming from the previous checkpoint");
        std::fs::rename(&old, &latest).with_context(|| format!("restoring {}", old.display()))?;
    }
    Ok(())
}

/// Step the envs once with random actions; every transition goes to the replay.
fn collect_step(st: &mut WarmupState, actions: &mut [u32]) -> Result<()> {
    let a = st.env.spec().num_actions() as u32;
    for x in actions.iter_mut() {
        *x = st.rng.random_range(0..a);
    }
    st.env.step(actions)?;
    let v = st.env.spec().num_vars();
    for (k, &action) in actions.iter().enumerate() {
        let episode = st.env.episodes_started()[k].saturating_sub(1) as u32;
        let (terminated, truncated) = (st.env.terminated()[k], st.env.truncated()[k]);
        st.replay.push(
            &RawTransition {
                env: k as u16,
                obs: &st.env.prev_obs()[k * v..(k + 1) * v],
                action: action as u8,
                next_obs: &st.env.next_obs()[k * v..(k + 1) * v],
                true_graph: st.env.graphs()[k],
                terminated,
                truncated,
                episode,
                step: st.episode_step[k],
            },
            &st.trainer,
        )?;
        st.episode_step[k] = if terminated || truncated {
            0
        } else {
            st.episode_step[k] + 1
        };
    }
    Ok(())
}

fn train(args: TrainArgs) -> Result<ExitCode> {
    crate::kernel_threads::set(args.threads)?;
    // Installed before the run directory is written: Ctrl-C from then on ends in a checkpoint.
    let shutdown = ShutdownSignal::install()?;
    let spec = spec_of(&args.env)?;
    let (cfg, mut st) = if args.resume {
        resume_run(&args, spec)?
    } else {
        let mut cfg = args.config.resolve(&SkildConfig::default())?;
        cfg.env.id = args.env.clone();
        cfg.validate()?;
        if args.capacity < cfg.dynamics.batch_size.max(cfg.env.num_envs) {
            bail!(
                "--capacity {} is smaller than the dynamics batch {} or the env count {}",
                args.capacity,
                cfg.dynamics.batch_size,
                cfg.env.num_envs
            );
        }
        let st = start_run(&args, &cfg, spec)?;
        (cfg, st)
    };
    // The same writer as `skild train`: metrics.csv plus tb/, each eval point handed to the OS.
    let mut metrics =
        MetricsWriter::open(&args.run_dir.join("metrics.csv"), &args.run_dir.join("tb"))?;
    let held_out = collect(
        &args.env,
        args.eval_transitions,
        args.seed.wrapping_add(1_000_003),
    )?;
    let mut actions = vec![0u32; st.env.batch()];
    let eval_every = args.eval_every.unwrap_or((args.steps / 10).max(1));
    let ratio = cfg.train.dynamics_updates_per_env_step;
    let names = spec.factor_names();
    let batch = cfg.dynamics.batch_size;

    // A bar on a terminal, an info line every 30 s otherwise (background runs, docker logs).
    let mut progress = ProgressView::auto(args.steps);
    let start = Instant::now();
    let start_steps = st.steps;
    let mut last_loss = f32::NAN;
    while st.steps < args.steps {
        collect_step(&mut st, &mut actions)?;
        st.steps += st.env.batch() as u64;
        st.credit += ratio * st.env.batch() as f64;
        while st.credit >= 1.0 && st.replay.len() >= batch {
            st.credit -= 1.0;
            let stats = st.replay.update(&mut st.trainer, batch, &mut st.rng)?;
            last_loss = stats.loss;
        }
        if st.steps >= st.next_eval || st.steps >= args.steps {
            st.next_eval += eval_every;
            let acc = evaluate(&st.trainer, &held_out, spec)?;
            let all = acc.overall();
            let wall = start.elapsed().as_secs_f64();
            let steps = st.steps;
            let mut rows: Vec<(String, f64)> = vec![
                ("losses/dynamics".into(), last_loss as f64),
                ("graphs/precision".into(), all.precision()),
                ("graphs/recall".into(), all.recall()),
                ("graphs/exact_fraction".into(), acc.exact_fraction()),
                ("charts/SPS".into(), (steps - start_steps) as f64 / wall),
                ("charts/updates".into(), st.trainer.updates() as f64),
            ];
            for (i, name) in names.iter().enumerate() {
                let c = acc.factor(i);
                rows.push((format!("graphs/precision/{name}"), c.precision()));
                rows.push((format!("graphs/recall/{name}"), c.recall()));
            }
            let rows: Vec<(&str, f64)> = rows.iter().map(|(n, v)| (n.as_str(), *v)).collect();
            metrics.scalars(steps, &rows)?;
            tracing::info!(
                env_steps = steps,
                updates = st.trainer.updates(),
                loss = last_loss,
                precision = all.precision(),
                recall = all.recall(),
                exact = acc.exact_fraction(),
                "held-out graph accuracy"
            );
            save_checkpoint(&args.run_dir, &args, &cfg, &mut st)?;
        }
        progress.update(&ProgressSnapshot {
            env_steps: st.steps.min(args.steps),
            updates: st.trainer.updates(),
            phase: Phase::WarmUp,
            graph_coverage: None,
            last_loss: Some(("losses/dynamics".into(), last_loss as f64)),
        });
        if shutdown.is_requested() {
            save_checkpoint(&args.run_dir, &args, &cfg, &mut st)?;
            progress.finish(&format!(
                "stopped at {} env steps ({} updates); checkpoint written, continue with --resume",
                st.steps,
                st.trainer.updates()
            ));
            return Ok(ExitCode::from(130));
        }
    }
    progress.finish(&format!(
        "dynamics warm-up done: {} env steps, {} updates",
        st.steps,
        st.trainer.updates()
    ));
    if !CheckpointFiles::new(&args.run_dir).meta().exists() {
        // Resumed at or past --steps: nothing ran, but leave a complete checkpoint.
        save_checkpoint(&args.run_dir, &args, &cfg, &mut st)?;
    }
    let acc = evaluate(&st.trainer, &held_out, spec)?;
    let report = acc.report(&names);
    std::fs::write(args.run_dir.join("graph_eval.txt"), &report)?;
    println!("{report}");
    println!(
        "checkpoint: {} ({} env steps, {} updates, {:.1} s)",
        CheckpointFiles::new(&args.run_dir).dir.display(),
        st.steps,
        st.trainer.updates(),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// The dynamics model of a checkpoint, for `skild dynamics eval`.
struct EvaluatedModel {
    env: String,
    env_steps: u64,
    updates: u64,
    trainer: DynamicsTrainer,
}

impl EvaluatedModel {
    /// A `dynamics train` checkpoint (or its run dir), or a `train --local` one on learned
    /// graphs (its folder, `checkpoints/latest` or the run dir), so the graphs a skill run
    /// learns from can be checked against the ground truth too.
    fn load(path: &Path) -> Result<Self> {
        match warmup_checkpoint_folder(path) {
            Some(folder) => Self::load_warmup(&folder),
            None => Self::load_skill_run(path),
        }
    }

    /// A checkpoint folder of `skild dynamics train`.
    fn load_warmup(folder: &Path) -> Result<Self> {
        let meta = DynamicsCheckpointMeta::read(&folder.join("meta.json"))?;
        let spec = spec_of(&meta.env)?;
        let mut trainer = DynamicsTrainer::from_spec(spec, meta.config.clone(), meta.seed)?;
        let weights = folder.join("dynamics.safetensors");
        trainer
            .load_weights(&weights)
            .with_context(|| format!("loading {}", weights.display()))?;
        Ok(EvaluatedModel {
            env: meta.env,
            env_steps: meta.env_steps,
            updates: meta.updates,
            trainer,
        })
    }

    /// A checkpoint of `skild train --local`: its dynamics state file.
    fn load_skill_run(path: &Path) -> Result<Self> {
        let folder = crate::train_cmd::resolve_checkpoint(path).with_context(|| {
            format!(
                "{} is neither a `dynamics train` checkpoint (no meta.json) nor a skill run's",
                path.display()
            )
        })?;
        let cfg = SkildConfig::load(&folder.join("config.toml"))?;
        let loaded = load_checkpoint(&folder, &cfg, false, &candle_core::Device::Cpu)?;
        let weights = folder.join(DYNAMICS_FILE);
        if cfg.train.graphs != GraphSource::Learned {
            bail!(
                "{}: this run took the env's ground-truth graphs (train.graphs = ground-truth, as every task phase does), so it has no dynamics model to evaluate",
                folder.display()
            );
        }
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
            env: cfg.env.id,
            env_steps: loaded.state.env_step,
            updates: trainer.updates(),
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
        env,
        env_steps,
        updates,
        trainer,
    } = EvaluatedModel::load(checkpoint)?;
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
    let data = collect(&env, episodes * spec.horizon as usize, seed)?;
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

/// The per-transition CSV of `skild dynamics eval --dump-csv`.
struct TransitionDump {
    out: std::io::BufWriter<std::fs::File>,
    spec: &'static EnvSpec,
}

impl TransitionDump {
    fn create(path: &Path, spec: &'static EnvSpec) -> Result<Self> {
        let file =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut out = std::io::BufWriter::new(file);
        let mut head = vec!["transition".to_string(), "action".to_string()];
        for when in ["obs", "next"] {
            for f in spec.factors {
                head.extend((0..f.nvec.len()).map(|v| format!("{when}_{}_{v}", f.name)));
            }
        }
        let names = spec.factor_names();
        for kind in ["gt", "inferred"] {
            head.extend(names.iter().map(|n| format!("{kind}_{n}")));
        }
        let parents = names.iter().copied().chain(std::iter::once("action"));
        let parents: Vec<&str> = parents.collect();
        for child in &names {
            head.extend(parents.iter().map(|p| format!("cmi_{p}_to_{child}")));
        }
        for f in spec.factors {
            head.extend((0..f.nvec.len()).map(|v| format!("nll_{}_{v}", f.name)));
        }
        writeln!(out, "{}", head.join(","))?;
        Ok(TransitionDump { out, spec })
    }

    fn write(
        &mut self,
        data: &TransitionRing,
        k: usize,
        inf: &GraphInference,
        s: usize,
        thresholds: GraphThresholds,
    ) -> Result<()> {
        let (n, v) = (self.spec.num_factors(), self.spec.num_vars());
        let mut row = vec![k.to_string(), data.actions[k].to_string()];
        for vars in [&data.obs, &data.next_obs] {
            row.extend(vars[k * v..(k + 1) * v].iter().map(u8::to_string));
        }
        for g in [&data.graphs[k], &inf.graph_at(s, thresholds)] {
            row.extend((0..n).map(|i| g.row(i).to_string()));
        }
        let t = n + 1;
        row.extend(
            inf.cmi[s * n * t..(s + 1) * n * t]
                .iter()
                .map(|c| format!("{c:.5}")),
        );
        row.extend(
            inf.nll_full[s * v..(s + 1) * v]
                .iter()
                .map(|e| format!("{e:.5}")),
        );
        writeln!(self.out, "{}", row.join(","))?;
        Ok(())
    }

    fn finish(mut self) -> Result<()> {
        self.out.flush()?;
        Ok(())
    }
}
