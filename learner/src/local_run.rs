//! `skild train --local`: the same actor, learner and weight hand-over as the service, joined in
//! one process by the in-process transport (design.md "Local mode is the same system"). The loop
//! is collect one vector step → ship → store → owed updates → publish weights when due, with the
//! run directory around it: metrics, progress, test episodes, checkpoints, resume, Ctrl-C.
//!
//! Determinism: one thread of control, seeded streams per component, so a run is reproducible
//! bit for bit. Checkpoints are taken where every env starts a new episode (all episodes of a
//! vector env end together: fixed horizon, same start), so a resumed run continues the very same
//! episodes; a Ctrl-C checkpoint restarts the interrupted episodes instead.

use crate::evaluation::{run_episodes, TestResult, EVAL_SEED_OFFSET};
use crate::run_checkpoint::save_run_checkpoint;
use crate::run_dir::metrics;
use crate::run_dir::progress::{Phase as ProgressPhase, ProgressSnapshot, ProgressView};
use crate::run_dir::{MetricsWriter, OpenMode, RunDir, ShutdownSignal};
use crate::schedule::Phase;
use crate::skill_learner::SkillLearner;
use anyhow::{bail, Context, Result};
use skild_actor::{ActorSettings, ActorState, CollectMode, SkillActor};
use skild_core::config::{Mode, SkildConfig};
use skild_core::transport::BatchId;
use skild_core::transport::{in_process, SenderConfig, TransitionReceiver, TransitionSender};
use skild_core::weights::WeightsBundle;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The actor's state inside a checkpoint.
pub const ACTOR_STATE_FILE: &str = "actor.json";
/// The weights the actor was acting with (a resumed actor reloads exactly these).
pub const ACTOR_WEIGHTS_FILE: &str = "actor_weights.safetensors";
/// The local loop's own schedule position.
pub const LOCAL_STATE_FILE: &str = "local.json";

/// Where the local loop is in its own schedule (checkpointed).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct LocalState {
    /// Env step of the last weight publication.
    last_publish: u64,
}

/// How to run.
#[derive(Debug, Clone)]
pub struct LocalRunOptions {
    /// Run directory.
    pub run_dir: PathBuf,
    /// Continue the run in `run_dir`.
    pub resume: bool,
    /// Accept config changes on resume (logged).
    pub allow_config_change: bool,
    /// Task phase: the skill-phase checkpoint folder whose skills are frozen.
    pub skills: Option<PathBuf>,
    /// The command line (run.json).
    pub command_line: Vec<String>,
    /// Progress bar (true) or periodic log lines (false); `None` = bar on a terminal.
    pub progress_bar: Option<bool>,
}

/// What a finished (or interrupted) run reports.
#[derive(Debug, Clone)]
pub struct LocalRunSummary {
    /// Counted env steps.
    pub env_steps: u64,
    /// Gradient steps of all learners.
    pub gradient_steps: u64,
    /// The last checkpoint written.
    pub checkpoint: PathBuf,
    /// The last test result.
    pub last_test: Option<TestResult>,
    /// Stopped by Ctrl-C / SIGTERM.
    pub interrupted: bool,
    /// Graph-history rows at the end.
    pub history_rows: usize,
    /// Collect-and-learn speed of each phase this invocation ran through, in phase order.
    pub phase_speeds: Vec<PhaseSpeed>,
}

/// Wall time spent in one phase on collecting, shipping, ingesting and learning (tests and
/// checkpoints excluded), with the env steps (pre-fill included) and gradient steps it made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseSpeed {
    /// The phase.
    pub phase: Phase,
    /// Env steps of every env (num_envs per vector step).
    pub env_steps: u64,
    /// Gradient steps of all learners.
    pub gradient_steps: u64,
    /// Wall seconds.
    pub seconds: f64,
}

impl PhaseSpeed {
    /// Env steps per second.
    pub fn env_steps_per_sec(&self) -> f64 {
        self.env_steps as f64 / self.seconds.max(1e-9)
    }
}

/// Adds one timed vector step to its phase's entry.
fn add_phase_time(speeds: &mut Vec<PhaseSpeed>, phase: Phase, env_steps: u64, grads: u64, dt: f64) {
    match speeds.iter_mut().find(|s| s.phase == phase) {
        Some(s) => {
            s.env_steps += env_steps;
            s.gradient_steps += grads;
            s.seconds += dt;
        }
        None => speeds.push(PhaseSpeed {
            phase,
            env_steps,
            gradient_steps: grads,
            seconds: dt,
        }),
    }
}

fn progress_phase(p: Phase) -> ProgressPhase {
    match p {
        Phase::PreFill => ProgressPhase::PreFill,
        Phase::DynamicsWarmup | Phase::LowerWarmup => ProgressPhase::WarmUp,
        Phase::Skills => ProgressPhase::Skills,
        Phase::Task => ProgressPhase::Task,
    }
}

/// Train one run in this process until `cfg.train.env_steps` (rounded up to the next episode
/// boundary) or a stop request.
pub fn run_local(
    cfg: &SkildConfig,
    opts: &LocalRunOptions,
    shutdown: &ShutdownSignal,
) -> Result<LocalRunSummary> {
    cfg.validate().context("invalid config")?;
    if cfg.train.mode == Mode::TaskLearning && opts.skills.is_none() && !opts.resume {
        bail!("task learning needs the frozen skills: pass --skills <skill-phase checkpoint>");
    }
    let run = RunDir::open(
        &opts.run_dir,
        cfg,
        OpenMode {
            resume: opts.resume,
            allow_config_change: opts.allow_config_change,
        },
        opts.command_line.clone(),
    )?;
    let num_envs = cfg.env.num_envs;
    let mut learner = SkillLearner::new(cfg, num_envs)?;
    let mut actor = SkillActor::new(
        cfg,
        ActorSettings {
            actor_id: 0,
            num_envs,
            seed: cfg.train.seed,
        },
    )?;
    let store = run.checkpoints();
    let mut next_checkpoint = cfg.train.checkpoint_every_env_steps;
    let mut next_test = cfg.train.test_every_env_steps;
    // The weights the actor acts with and when they were published.
    let mut resumed: Option<(WeightsBundle, LocalState)> = None;
    if opts.resume {
        let loaded = store
            .load_latest(cfg, opts.allow_config_change, &candle_core::Device::Cpu)?
            .with_context(|| format!("--resume: no checkpoint in {}", store.dir().display()))?;
        learner
            .load(&loaded.folder)
            .with_context(|| format!("loading the learner from {}", loaded.folder.display()))?;
        let state: ActorState = read_json(&loaded.folder.join(ACTOR_STATE_FILE))?;
        actor.restore(&state)?;
        let local: LocalState = read_json(&loaded.folder.join(LOCAL_STATE_FILE))?;
        let path = loaded.folder.join(ACTOR_WEIGHTS_FILE);
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let bundle = WeightsBundle::from_safetensors(&bytes)
            .with_context(|| format!("decoding {}", path.display()))?;
        resumed = Some((bundle, local));
        let at = learner.counters().env_steps;
        next_checkpoint = next_multiple(at, cfg.train.checkpoint_every_env_steps);
        next_test = next_multiple(at, cfg.train.test_every_env_steps);
        tracing::info!(env_steps = at, checkpoint = %loaded.folder.display(), "resumed");
    } else if let Some(skills) = &opts.skills {
        learner
            .load_skills(skills)
            .with_context(|| format!("loading frozen skills from {}", skills.display()))?;
        tracing::info!(rows = learner.history().len(), from = %skills.display(), "frozen skills loaded");
    }
    let mut metrics = run.metrics_writer()?;
    let (connector, mut receiver) = in_process(4);
    let mut sender = connector.sender(
        0,
        SenderConfig {
            epoch: 1,
            ..SenderConfig::default()
        },
    );
    let (mut last_bundle, mut last_publish) = match resumed {
        Some((bundle, local)) => (bundle, local.last_publish),
        None => (learner.publish()?, learner.counters().env_steps),
    };
    actor.load_weights(&last_bundle)?;
    let total = cfg.train.env_steps;
    let mut progress = match opts.progress_bar {
        Some(true) => ProgressView::bar(total, indicatif::ProgressDrawTarget::stderr()),
        Some(false) => ProgressView::log_lines(total, std::time::Duration::from_secs(10)),
        None => ProgressView::auto(total),
    };
    let task_index = task_index(cfg);
    let mut window = TrainWindow::default();
    let mut last_test = None;
    let mut phase_speeds = Vec::new();
    let mut rate_clock = (
        Instant::now(),
        learner.counters().env_steps,
        learner.gradient_steps(),
    );
    let checkpoint =
        |learner: &SkillLearner, actor: &SkillActor, acting: &WeightsBundle, last_publish| {
            save_checkpoint(
                &run,
                learner,
                actor,
                acting,
                LocalState { last_publish },
                cfg,
            )
        };
    loop {
        let env_steps = learner.counters().env_steps;
        let boundary = actor.at_episode_boundary();
        if shutdown.is_requested() {
            let path = checkpoint(&learner, &actor, &last_bundle, last_publish)?;
            progress.finish("interrupted; checkpoint written");
            return Ok(summary(&learner, path, last_test, true, phase_speeds));
        }
        if boundary && learner.phase() != Phase::PreFill {
            if env_steps >= total {
                let path = checkpoint(&learner, &actor, &last_bundle, last_publish)?;
                progress.finish("done");
                return Ok(summary(&learner, path, last_test, false, phase_speeds));
            }
            if env_steps >= next_checkpoint {
                checkpoint(&learner, &actor, &last_bundle, last_publish)?;
                next_checkpoint = next_multiple(env_steps, cfg.train.checkpoint_every_env_steps);
            }
        }
        let phase = learner.phase();
        let (step_clock, grads_before) = (Instant::now(), learner.gradient_steps());
        // Collect one vector step and ship it through the transport.
        let mut batch = actor.new_batch();
        let report = actor.step(phase.collect_mode(), false, &mut batch)?;
        sender.send(batch)?;
        while let Some(stored) =
            receiver.try_recv_with(|b| learner.ingest(b).map(|()| BatchId::of(b.header())))?
        {
            receiver.ack(stored?)?;
        }
        sender.poll_acks()?;
        window.observe(&report, task_index);
        // Owed updates; new weights when the upper policy changed or the interval passed.
        let trained = learner.train()?;
        let env_steps = learner.counters().env_steps;
        if trained.upper_updated
            || trained.history_grew
            || env_steps >= last_publish + cfg.train.publish_weights_every_env_steps
        {
            last_bundle = learner.publish()?;
            actor.load_weights(&last_bundle)?;
            last_publish = env_steps;
        }
        add_phase_time(
            &mut phase_speeds,
            phase,
            num_envs as u64,
            learner.gradient_steps() - grads_before,
            step_clock.elapsed().as_secs_f64(),
        );
        if !report.finished.is_empty() && actor.at_episode_boundary() {
            log_train(&mut metrics, &learner, &mut window, &mut rate_clock)?;
        }
        let phase = learner.phase();
        if env_steps >= next_test
            && matches!(phase, Phase::Skills | Phase::Task)
            && cfg.env.test_episodes > 0
        {
            next_test = next_multiple(env_steps, cfg.train.test_every_env_steps);
            let test = progress.suspend(|| {
                run_episodes(
                    cfg,
                    &last_bundle,
                    cfg.env.test_episodes,
                    task_index,
                    CollectMode::Policy,
                    cfg.train.seed + EVAL_SEED_OFFSET,
                    |_, _| {},
                )
            })?;
            metrics.scalars(
                env_steps,
                &[
                    (metrics::TEST_SUCCESS, test.success),
                    (metrics::TEST_EPISODIC_RETURN, test.mean_return),
                    (metrics::TEST_REACHED_GRAPH, test.reached_graph),
                ],
            )?;
            last_test = Some(test);
        }
        progress.update(&ProgressSnapshot {
            env_steps,
            updates: learner.gradient_steps(),
            phase: progress_phase(phase),
            graph_coverage: Some((learner.history().len(), cfg.upper.action_space_n)),
            last_loss: learner
                .losses()
                .lower
                .map(|l| ("lower".to_string(), l))
                .or(learner
                    .losses()
                    .dynamics
                    .map(|l| ("dynamics".to_string(), l))),
        });
    }
}

fn summary(
    learner: &SkillLearner,
    checkpoint: PathBuf,
    last_test: Option<TestResult>,
    interrupted: bool,
    phase_speeds: Vec<PhaseSpeed>,
) -> LocalRunSummary {
    LocalRunSummary {
        env_steps: learner.counters().env_steps,
        gradient_steps: learner.gradient_steps(),
        checkpoint,
        last_test,
        interrupted,
        history_rows: learner.history().len(),
        phase_speeds,
    }
}

/// The task whose reward and success are reported (`env.task`, default the env's first).
pub fn task_index(cfg: &SkildConfig) -> usize {
    skild_envs::spec_of(&cfg.env.id)
        .ok()
        .and_then(|s| s.task_index(&cfg.env.task))
        .unwrap_or(0)
}

fn next_multiple(at: u64, every: u64) -> u64 {
    if every == 0 {
        return u64::MAX;
    }
    (at / every + 1) * every
}

/// Training-episode statistics between two log points.
#[derive(Debug, Default)]
struct TrainWindow {
    episodes: usize,
    returns: f64,
    successes: usize,
    skills: usize,
    reached: usize,
}

impl TrainWindow {
    fn observe(&mut self, report: &skild_actor::StepReport, task: usize) {
        for ep in &report.finished {
            self.episodes += 1;
            self.returns += ep.returns[task] as f64;
            self.successes += usize::from(ep.success[task]);
        }
        for s in &report.skills_ended {
            self.skills += 1;
            self.reached += usize::from(s.reached_once);
        }
    }
}

fn log_train(
    metrics: &mut MetricsWriter,
    learner: &SkillLearner,
    window: &mut TrainWindow,
    clock: &mut (Instant, u64, u64),
) -> Result<()> {
    let c = learner.counters();
    let step = c.env_steps;
    let now = Instant::now();
    let dt = now.duration_since(clock.0).as_secs_f64().max(1e-9);
    let sps = (step.saturating_sub(clock.1)) as f64 / dt;
    let ups = (learner.gradient_steps().saturating_sub(clock.2)) as f64 / dt;
    *clock = (now, step, learner.gradient_steps());
    let mut scalars: Vec<(String, f64)> = vec![
        (metrics::SPS.into(), sps),
        (metrics::UPDATES_PER_SECOND.into(), ups),
        (
            metrics::GRAPH_COVERAGE.into(),
            learner.history().len() as f64,
        ),
        (metrics::REPLAY_SIZE.into(), learner.replay().len() as f64),
        ("charts/phase".into(), learner.phase() as u8 as f64),
        ("charts/dynamics_updates".into(), c.dynamics_updates as f64),
        ("charts/lower_updates".into(), c.lower_updates as f64),
        ("charts/weights_version".into(), c.weights_version as f64),
    ];
    if window.episodes > 0 {
        let n = window.episodes as f64;
        scalars.push((metrics::EPISODIC_RETURN.into(), window.returns / n));
        scalars.push(("train/success".into(), window.successes as f64 / n));
    }
    if window.skills > 0 {
        scalars.push((
            "train/reached_graph".into(),
            window.reached as f64 / window.skills as f64,
        ));
    }
    let l = learner.losses();
    for (name, v) in [
        (metrics::LOSS_DYNAMICS, l.dynamics),
        (metrics::LOSS_DIAYN, l.discriminator),
        ("losses/diayn_accuracy", l.discriminator_accuracy),
        ("losses/rainbow", l.lower),
        ("charts/rainbow_mean_q", l.lower_q),
        (metrics::LOSS_PPO_POLICY, l.ppo_policy),
        (metrics::LOSS_PPO_VALUE, l.ppo_value),
        (metrics::LOSS_PPO_ENTROPY, l.ppo_entropy),
        ("charts/upper_reward", l.upper_reward),
    ] {
        if let Some(v) = v {
            scalars.push((name.into(), v));
        }
    }
    let gates = learner.gate().coefficients();
    if !gates.is_empty() {
        let mean = gates.iter().map(|(_, a)| a).sum::<f64>() / gates.len() as f64;
        scalars.push((metrics::ADAPTIVE_DIAYN_COEF.into(), mean));
    }
    let refs: Vec<(&str, f64)> = scalars.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    metrics.scalars(step, &refs)?;
    *window = TrainWindow::default();
    Ok(())
}

/// Write a checkpoint: the learner's files plus the actor's state and acting weights.
fn save_checkpoint(
    run: &RunDir,
    learner: &SkillLearner,
    actor: &SkillActor,
    acting: &WeightsBundle,
    local: LocalState,
    cfg: &SkildConfig,
) -> Result<PathBuf> {
    save_run_checkpoint(
        run,
        learner,
        &[
            (ACTOR_STATE_FILE, serde_json::to_vec(&actor.state())?),
            (ACTOR_WEIGHTS_FILE, acting.to_safetensors()?),
            (LOCAL_STATE_FILE, serde_json::to_vec(&local)?),
        ],
        cfg,
    )
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de)
        .map_err(|e| anyhow::anyhow!("{}: `{}`: {}", path.display(), e.path(), e.inner()))
}
