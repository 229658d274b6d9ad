//! `skild dynamics …`: the dynamics warm-up phase on its own (spec §1.1: random actions, only the
//! dynamics model trains), measured against the env's ground-truth graphs as it goes.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use skild_core::config::SkildConfig;
use skild_core::dynamics::{DynamicsBatch, DynamicsTrainer};
use skild_core::graph_eval::GraphAccuracy;
use skild_envs::vec_env::AnyVecEnv;
use skild_envs::{spec_of, EnvSpec, Graph};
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
        /// Checkpoint folder written by `dynamics train` (`<run-dir>/checkpoints/latest`).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Random-policy episodes to evaluate on.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        #[arg(long, default_value_t = 12345)]
        seed: u64,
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
    /// Run directory (created; must not exist yet).
    #[arg(long)]
    run_dir: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TOML config (`[dynamics]`, `[env] num_envs`, `[train] dynamics_updates_per_env_step`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Transitions kept for sampling (bounded memory; oldest overwritten).
    #[arg(long, default_value_t = 300_000)]
    capacity: usize,
    /// Env steps between evaluations on the held-out transitions.
    #[arg(long)]
    eval_every: Option<u64>,
    /// Held-out random-play transitions used for the precision/recall figures.
    #[arg(long, default_value_t = 4096)]
    eval_transitions: usize,
}

/// Metadata stored beside the weights.
#[derive(Serialize, Deserialize)]
struct DynamicsCheckpointMeta {
    env: String,
    env_steps: u64,
    updates: u64,
    seed: u64,
    config: skild_core::dynamics::DynamicsConfig,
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
    let mut acc = GraphAccuracy::new(spec.num_factors());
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
        for (g, &k) in inference.graphs.iter().zip(chunk) {
            acc.add(g, &data.graphs[k]);
        }
    }
    Ok(acc)
}

/// Run one `skild dynamics` subcommand.
pub fn run(cmd: DynamicsCommand) -> Result<ExitCode> {
    match cmd {
        DynamicsCommand::Train(args) => train(args),
        DynamicsCommand::Eval {
            checkpoint,
            episodes,
            seed,
        } => eval(&checkpoint, episodes, seed),
    }
}

fn train(args: TrainArgs) -> Result<ExitCode> {
    let spec = spec_of(&args.env)?;
    let mut cfg = match &args.config {
        Some(path) => SkildConfig::load(path)?,
        None => SkildConfig::default(),
    };
    cfg.env.id = args.env.clone();
    cfg.validate()?;
    if args.capacity < cfg.dynamics.batch_size {
        bail!(
            "--capacity {} is smaller than the dynamics batch {}",
            args.capacity,
            cfg.dynamics.batch_size
        );
    }
    if args.run_dir.exists() {
        bail!(
            "run directory {} already exists; choose a new --run-dir",
            args.run_dir.display()
        );
    }
    let ckpt_dir = args.run_dir.join("checkpoints").join("latest");
    std::fs::create_dir_all(&ckpt_dir)
        .with_context(|| format!("creating {}", ckpt_dir.display()))?;
    std::fs::write(args.run_dir.join("config.toml"), cfg.to_toml())?;
    let mut metrics =
        std::io::BufWriter::new(std::fs::File::create(args.run_dir.join("metrics.csv"))?);
    writeln!(metrics, "step,wall_time,name,value")?;

    let mut trainer = DynamicsTrainer::from_spec(spec, cfg.dynamics.clone(), args.seed)?;
    let held_out = collect(
        &args.env,
        args.eval_transitions,
        args.seed.wrapping_add(1_000_003),
    )?;
    let mut env = AnyVecEnv::new(&args.env, cfg.env.num_envs, args.seed)?;
    let mut data = TransitionRing::new(spec, args.capacity);
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed.wrapping_add(7));
    let mut actions = vec![0u32; env.batch()];
    let eval_every = args.eval_every.unwrap_or((args.steps / 10).max(1));
    let ratio = cfg.train.dynamics_updates_per_env_step;
    let names = spec.factor_names();

    let bar = ProgressBar::new(args.steps);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} env steps  {msg}")?
            .progress_chars("=> "),
    );
    let start = Instant::now();
    let (mut steps, mut credit, mut next_eval, mut last_loss) = (0u64, 0f64, eval_every, f32::NAN);
    let mut batch_buf = (Vec::new(), Vec::new(), Vec::new());
    let mut last_pr = (f64::NAN, f64::NAN);
    while steps < args.steps {
        random_play(&mut env, &mut rng, &mut actions, |o, a, no, g| {
            data.push(o, a, no, g)
        })?;
        steps += env.batch() as u64;
        credit += ratio * env.batch() as f64;
        while credit >= 1.0 && data.len() >= cfg.dynamics.batch_size {
            credit -= 1.0;
            let idx: Vec<usize> = (0..cfg.dynamics.batch_size)
                .map(|_| rng.random_range(0..data.len()))
                .collect();
            data.gather(&idx, &mut batch_buf);
            let stats = trainer.update(&DynamicsBatch {
                obs: &batch_buf.0,
                actions: &batch_buf.1,
                next_obs: &batch_buf.2,
            })?;
            last_loss = stats.loss;
        }
        if steps >= next_eval || steps >= args.steps {
            next_eval += eval_every;
            let acc = evaluate(&trainer, &held_out, spec)?;
            let all = acc.overall();
            let wall = start.elapsed().as_secs_f64();
            for (name, value) in [
                ("losses/dynamics", last_loss as f64),
                ("graphs/precision", all.precision()),
                ("graphs/recall", all.recall()),
                ("graphs/exact_fraction", acc.exact_fraction()),
                ("charts/SPS", steps as f64 / wall),
                ("charts/updates", trainer.updates() as f64),
            ] {
                writeln!(metrics, "{steps},{wall:.3},{name},{value}")?;
            }
            for (i, name) in names.iter().enumerate() {
                let c = acc.factor(i);
                writeln!(
                    metrics,
                    "{steps},{wall:.3},graphs/precision/{name},{}",
                    c.precision()
                )?;
                writeln!(
                    metrics,
                    "{steps},{wall:.3},graphs/recall/{name},{}",
                    c.recall()
                )?;
            }
            metrics.flush()?;
            last_pr = (all.precision(), all.recall());
            tracing::info!(
                env_steps = steps,
                updates = trainer.updates(),
                loss = last_loss,
                precision = all.precision(),
                recall = all.recall(),
                exact = acc.exact_fraction(),
                "held-out graph accuracy"
            );
        }
        let secs = start.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(steps.min(args.steps));
        bar.set_message(format!(
            "{:.0} steps/s  {:.1} updates/s  loss {:.4}  precision {:.3} recall {:.3}",
            steps as f64 / secs,
            trainer.updates() as f64 / secs,
            last_loss,
            last_pr.0,
            last_pr.1
        ));
    }
    bar.finish();
    trainer.save_weights(&ckpt_dir.join("dynamics.safetensors"))?;
    let meta = DynamicsCheckpointMeta {
        env: args.env.clone(),
        env_steps: steps,
        updates: trainer.updates(),
        seed: args.seed,
        config: cfg.dynamics.clone(),
    };
    std::fs::write(
        ckpt_dir.join("meta.json"),
        serde_json::to_string_pretty(&meta)?,
    )?;
    let acc = evaluate(&trainer, &held_out, spec)?;
    let report = acc.report(&names);
    std::fs::write(args.run_dir.join("graph_eval.txt"), &report)?;
    println!("{report}");
    println!("checkpoint: {}", ckpt_dir.display());
    Ok(ExitCode::SUCCESS)
}

fn eval(checkpoint: &Path, episodes: usize, seed: u64) -> Result<ExitCode> {
    let meta_path = checkpoint.join("meta.json");
    let meta: DynamicsCheckpointMeta = serde_json::from_str(
        &std::fs::read_to_string(&meta_path)
            .with_context(|| format!("reading {}", meta_path.display()))?,
    )
    .with_context(|| format!("{}: not a dynamics checkpoint", meta_path.display()))?;
    let spec = spec_of(&meta.env)?;
    let mut trainer = DynamicsTrainer::from_spec(spec, meta.config.clone(), meta.seed)?;
    let weights = checkpoint.join("dynamics.safetensors");
    trainer
        .load_weights(&weights)
        .with_context(|| format!("loading {}", weights.display()))?;
    let data = collect(&meta.env, episodes * spec.horizon as usize, seed)?;
    let acc = evaluate(&trainer, &data, spec)?;
    println!(
        "{} after {} env steps ({} updates); {episodes} random episodes",
        meta.env, meta.env_steps, meta.updates
    );
    println!("{}", acc.report(&spec.factor_names()));
    Ok(ExitCode::SUCCESS)
}
