//! `skild env …`: list the envs, replay reference traces, render episodes, benchmark stepping.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use rand::{Rng, SeedableRng};
use skild_envs::replay::replay_file;
use skild_envs::{make_env, spec_of, RenderGrid, ENV_IDS};
use std::path::PathBuf;
use std::process::ExitCode;

/// Subcommands of `skild env`.
#[derive(Subcommand)]
pub enum EnvCommand {
    /// List the envs with their factors, actions, horizon and tasks.
    List,
    /// Replay recorded reference episodes and compare every step; exit 1 on any mismatch.
    Replay {
        /// Trace files (JSON Lines, shared/spec/trace-format.md).
        #[arg(required = true)]
        traces: Vec<PathBuf>,
    },
    /// Render an episode to the terminal and to PNG / GIF files.
    Render(RenderArgs),
    /// Measure env steps/s on one core (random actions, resets and ground-truth graphs included).
    Bench {
        /// Env id (see `skild env list`).
        #[arg(long)]
        env: String,
        /// Envs stepped together in one vectorised batch.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Wall-clock seconds to measure.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

/// Flags of `skild env render`.
#[derive(Args)]
pub struct RenderArgs {
    /// Env id; the episode is played with uniformly random actions.
    #[arg(long, conflicts_with = "trace")]
    env: Option<String>,
    /// Render a recorded episode instead (a trace file, e.g. written by `--record`).
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Episode index within `--trace`.
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Steps to play (default: the whole episode).
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the last frame as PNG.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Write every frame as an animated GIF.
    #[arg(long)]
    gif: Option<PathBuf>,
    /// Print every frame to the terminal (default: only the last).
    #[arg(long)]
    all_frames: bool,
}

/// Run one `skild env` subcommand.
pub fn run(cmd: EnvCommand) -> Result<ExitCode> {
    match cmd {
        EnvCommand::List => list(),
        EnvCommand::Replay { traces } => replay(&traces),
        EnvCommand::Render(args) => render(args),
        EnvCommand::Bench {
            env,
            batch,
            seconds,
            seed,
        } => bench(&env, batch, seconds, seed),
    }
}

fn list() -> Result<ExitCode> {
    for id in ENV_IDS {
        let spec = spec_of(id)?;
        let factors: Vec<String> = spec
            .factors
            .iter()
            .map(|f| format!("{}{:?}", f.name, f.nvec))
            .collect();
        println!(
            "{id}: horizon {}, {} factors, {} vars, flat dim {}",
            spec.horizon,
            spec.num_factors(),
            spec.num_vars(),
            spec.flat_dim()
        );
        println!("  factors: {}", factors.join(" "));
        println!("  actions: {}", spec.action_names.join(", "));
        println!("  tasks:   {}", spec.tasks.join(", "));
    }
    Ok(ExitCode::SUCCESS)
}

fn replay(traces: &[PathBuf]) -> Result<ExitCode> {
    let mut all_match = true;
    for path in traces {
        let report = replay_file(path)?;
        println!(
            "{}: {}/{} episodes match",
            path.display(),
            report.matched(),
            report.episodes.len()
        );
        if let Some(bad) = report.first_mismatch() {
            all_match = false;
            let m = bad
                .mismatch
                .as_ref()
                .expect("first_mismatch has a mismatch");
            println!(
                "  first mismatch: episode {} (seed {}), {m}",
                bad.episode_index, bad.seed
            );
        }
    }
    Ok(if all_match {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn render(args: RenderArgs) -> Result<ExitCode> {
    let frames = match (&args.env, &args.trace) {
        (Some(id), None) => random_episode_frames(id, args.steps, args.seed)?,
        (None, Some(path)) => trace_episode_frames(path, args.episode, args.steps)?,
        _ => {
            bail!("give either --env <id> (random actions) or --trace <file> (a recorded episode)")
        }
    };
    if args.all_frames {
        for f in &frames {
            println!("{}", f.to_ascii());
        }
    } else if let Some(last) = frames.last() {
        println!("{}", last.to_ascii());
    }
    if let Some(path) = &args.png {
        let last = frames.last().context("no frame to write")?;
        skild_envs::render::write_png(last, path)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.gif {
        skild_envs::render::write_gif(&frames, path, std::time::Duration::from_millis(150))
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} ({} frames)", path.display(), frames.len());
    }
    Ok(ExitCode::SUCCESS)
}

fn random_episode_frames(id: &str, steps: Option<usize>, seed: u64) -> Result<Vec<RenderGrid>> {
    let mut env = make_env(id, seed)?;
    let spec = env.spec();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let steps = steps.unwrap_or(spec.horizon as usize);
    let mut frames = vec![env.render()];
    for _ in 0..steps {
        let info = env.step(rng.random_range(0..spec.num_actions()))?;
        frames.push(env.render());
        if info.truncated || info.terminated {
            break;
        }
    }
    Ok(frames)
}

fn trace_episode_frames(
    path: &std::path::Path,
    index: usize,
    steps: Option<usize>,
) -> Result<Vec<RenderGrid>> {
    let ep = skild_envs::trace::read_episodes(path)?
        .nth(index)
        .with_context(|| format!("{} has no episode {index}", path.display()))??;
    let mut env = make_env(&ep.env, 0)?;
    env.set_state(&ep.initial_state)
        .with_context(|| format!("{}: episode {index}: initial_state", path.display()))?;
    let mut frames = vec![env.render()];
    for step in ep.steps.iter().take(steps.unwrap_or(usize::MAX)) {
        env.force_draws(&step.forced_draws());
        let action = usize::try_from(step.action)
            .with_context(|| format!("step {}: action {}", step.t, step.action))?;
        env.step(action)?;
        frames.push(env.render());
    }
    Ok(frames)
}

fn bench(id: &str, batch: usize, seconds: f64, seed: u64) -> Result<ExitCode> {
    if batch == 0 || seconds.is_nan() || seconds <= 0.0 {
        bail!("--batch must be ≥ 1 and --seconds > 0 (got {batch}, {seconds})");
    }
    let r = skild_bench::env::bench_env(id, batch, seconds, seed)?;
    println!(
        "{}: {:.0} env steps/s on one core (batch {}, {} steps, {} episodes, {:.2} s; random actions, resets and ground-truth graphs included)",
        r.env, r.steps_per_sec, r.batch, r.steps, r.episodes, r.seconds
    );
    Ok(ExitCode::SUCCESS)
}
