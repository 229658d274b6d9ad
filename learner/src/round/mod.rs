//! One learner round, the same in every placement (design.md "Local mode is the same system"):
//! take what the transports deliver and store it, run the updates the schedule owes, publish new
//! acting weights when due, checkpoint when due, run the test episodes when due, and write the
//! one metric set ([`crate::run_dir::metrics`]). `train --local` ([`crate::local_run`]) adds
//! only the in-process actor stepping around it, the learner process ([`crate::service`]) only
//! its servers and its ingest log, and `dynamics train` is the same round stopped at the end of
//! the dynamics warm-up ([`RoundOptions::graph_eval`]).
//!
//! A placement calls, in a loop: [`Round::begin`] (stop, end and checkpoint checks; `Some`
//! ends the run), then delivers batches with [`Round::drain`], then [`Round::learn`]. What
//! differs between placements goes through the [`Placement`] hooks.
//!
//! Files: this one (the round), `placement.rs` (the hooks and the inboxes), `episodes.rs` (the
//! training-episode figures of the metric rows), `checkpoint.rs` (writing a checkpoint).
//!
//! Determinism: in one process with a seed the round is a fixed sequence of calls on seeded
//! state, so a run is reproducible bit for bit, and a resumed one continues it bit for bit
//! (checkpoints are taken where the placement says every env starts a new episode).

mod checkpoint;
mod episodes;
mod placement;

pub use placement::{Inbox, Placement};

use std::path::{Path, PathBuf};
use std::time::Instant;

use skild_actor::CollectMode;
use skild_core::config::{Mode, SkildConfig};
use skild_core::dynamics::evaluation::{evaluate, RandomPlaySet};
use skild_core::graph_eval::GraphAccuracy;
use skild_core::transition::BatchView;
use skild_core::transport::BatchId;
use skild_core::weights::WeightsBundle;

use crate::error::RunError;
use crate::evaluation::{run_episodes, TestResult, EVAL_SEED_OFFSET};
use crate::run_dir::progress::{Phase as ProgressPhase, ProgressSnapshot, ProgressView};
use crate::run_dir::{metrics, MetricsWriter, OpenMode, RunDir, ShutdownSignal};
use crate::schedule::Phase;
use crate::skill_learner::{SkillLearner, SkillsEnded};
use checkpoint::save_learner_checkpoint;
use episodes::EpisodeWindow;

/// The round's own schedule position in a checkpoint.
pub const ROUND_STATE_FILE: &str = "round.json";
pub use crate::skill_set::ACTING_WEIGHTS_FILE;

/// Ingestion pauses for training once this many gradient steps are owed (≈1 s of updates at
/// the spec's network sizes): the updates then follow the data closely (short rounds, fresh
/// stats, steady backpressure on the actors) instead of paying a long debt after a burst.
const MAX_UPDATES_OWED_PER_ROUND: f64 = 8.0;
/// Most passes over the inboxes in one [`Round::drain`].
const MAX_DRAIN_PASSES: usize = 64;

/// Which run a placement trains, as its command says (every placement's options embed it).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Run directory.
    pub run_dir: PathBuf,
    /// Continue the run in `run_dir` from its latest checkpoint.
    pub resume: bool,
    /// Accept config changes on resume (logged).
    pub allow_config_change: bool,
    /// The command line (run.json).
    pub command_line: Vec<String>,
}

/// How a round runs (the placement's choices; the algorithm's are the config's).
#[derive(Debug, Clone)]
pub struct RoundOptions {
    /// The run.
    pub run: RunOptions,
    /// On resume, a run without a checkpoint yet starts from scratch in its directory (a
    /// service restarted before its first checkpoint) instead of being an error.
    pub resume_may_start_fresh: bool,
    /// Task phase: the skill-phase checkpoint folder whose skills are frozen.
    pub skills: Option<PathBuf>,
    /// Env streams the replay keeps apart (actors × envs per actor).
    pub max_streams: usize,
    /// Progress bar (`Some(true)`), log lines (`Some(false)`) or a bar on a terminal (`None`).
    pub progress_bar: Option<bool>,
    /// Publish when the collect mode changes: actors in other processes learn it from the
    /// bundle (in-process actors are told each step).
    pub publish_on_mode_change: bool,
    /// Measure the dynamics model on held-out random play during its warm-up.
    pub graph_eval: Option<GraphEvalOptions>,
}

/// The held-out graph evaluation of a dynamics warm-up.
#[derive(Debug, Clone, Copy)]
pub struct GraphEvalOptions {
    /// Held-out random-play transitions.
    pub transitions: usize,
    /// Env steps between evaluations (and after the last step).
    pub every: u64,
    /// Seed of the held-out set's envs and actions.
    pub seed: u64,
}

/// Where the round is in its own schedule (checkpointed).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RoundState {
    /// Env step of the last weight publication.
    last_publish: u64,
    /// Collect mode of the last publication.
    last_mode: String,
}

/// Wall time spent in one phase on collecting, shipping, ingesting and learning (tests and
/// checkpoints excluded), with the env steps (pre-fill included) and gradient steps it made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseSpeed {
    /// The phase.
    pub phase: Phase,
    /// Env steps of every env.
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

/// What a finished (or stopped) run reports.
#[derive(Debug, Clone)]
pub struct RoundSummary {
    /// Counted env steps.
    pub env_steps: u64,
    /// Gradient steps of all learners.
    pub gradient_steps: u64,
    /// Published weight versions.
    pub weights_version: u64,
    /// The last checkpoint written.
    pub checkpoint: PathBuf,
    /// The last test result.
    pub last_test: Option<TestResult>,
    /// The last held-out graph accuracy (dynamics warm-up with [`RoundOptions::graph_eval`]).
    pub last_graph_eval: Option<GraphAccuracy>,
    /// Stopped by a signal.
    pub interrupted: bool,
    /// Graph-history rows at the end.
    pub history_rows: usize,
    /// Speed of each phase this invocation ran through, in phase order.
    pub phase_speeds: Vec<PhaseSpeed>,
}

/// Held-out graph evaluation state.
struct GraphEval {
    data: RandomPlaySet,
    every: u64,
    next: u64,
    last: Option<GraphAccuracy>,
}

/// The learner of a run with everything a round does around it.
pub struct Round {
    cfg: SkildConfig,
    run: RunDir,
    learner: SkillLearner,
    metrics: MetricsWriter,
    progress: ProgressView,
    publish_on_mode_change: bool,
    /// The newest published acting weights (test episodes act with them).
    acting: Option<WeightsBundle>,
    state: RoundState,
    resumed_from: Option<PathBuf>,
    next_checkpoint: u64,
    next_test: u64,
    next_log: u64,
    log_every: u64,
    task_index: usize,
    episodes: EpisodeWindow,
    rate_clock: (Instant, u64, u64),
    phase_clock: Option<(Instant, Phase, u64, u64)>,
    phase_speeds: Vec<PhaseSpeed>,
    last_test: Option<TestResult>,
    last_checkpoint: Option<PathBuf>,
    graph_eval: Option<GraphEval>,
}

impl Round {
    /// Open (or, with `resume`, continue) the run in `opts.run.run_dir`.
    pub fn open(cfg: &SkildConfig, opts: &RoundOptions) -> Result<Self, RunError> {
        cfg.validate()
            .map_err(|e| RunError::Config(format!("invalid config: {e}")))?;
        let flat = cfg.train.method.is_flat();
        if flat && opts.skills.is_some() {
            return Err(RunError::Config(format!(
                "train.method = {}: a flat method learns over primitive actions and has no skills; drop --skills",
                cfg.train.method.name()
            )));
        }
        if cfg.train.mode == Mode::TaskLearning
            && opts.skills.is_none()
            && !opts.run.resume
            && !flat
        {
            return Err(RunError::Config(
                "task learning needs the frozen skills: pass --skills <skill-phase checkpoint>"
                    .into(),
            ));
        }
        let run = RunDir::open(
            &opts.run.run_dir,
            cfg,
            OpenMode {
                resume: opts.run.resume,
                allow_config_change: opts.run.allow_config_change,
            },
            opts.run.command_line.clone(),
        )?;
        let mut learner = SkillLearner::new(cfg, opts.max_streams)?;
        let mut acting = None;
        let mut state = RoundState {
            last_publish: 0,
            last_mode: learner.collect_mode().name().to_string(),
        };
        let mut resumed_from = None;
        let store = run.checkpoints();
        let loaded = match opts.run.resume {
            true => store.load_latest(cfg, opts.run.allow_config_change)?,
            false => None,
        };
        if opts.run.resume && loaded.is_none() && !opts.resume_may_start_fresh {
            return Err(RunError::Config(format!(
                "--resume: no checkpoint in {}",
                store.dir().display()
            )));
        }
        if let Some(loaded) = loaded {
            learner.load(&loaded.folder)?;
            state = read_json(&loaded.folder.join(ROUND_STATE_FILE))?;
            let path = loaded.folder.join(ACTING_WEIGHTS_FILE);
            let bytes = std::fs::read(&path).map_err(|e| RunError::file(&path, e))?;
            acting = Some(WeightsBundle::from_safetensors(&bytes)?);
            tracing::info!(env_steps = learner.counters().env_steps, checkpoint = %loaded.folder.display(), "resumed");
            resumed_from = Some(loaded.folder);
        } else if let Some(skills) = &opts.skills {
            learner.load_skills(skills)?;
            tracing::info!(rows = learner.history().len(), from = %skills.display(), "frozen skills loaded");
        }
        let at = learner.counters().env_steps;
        let total = cfg.train.env_steps;
        let progress = match opts.progress_bar {
            Some(true) => ProgressView::bar(total, indicatif::ProgressDrawTarget::stderr()),
            Some(false) => ProgressView::log_lines(total, std::time::Duration::from_secs(10)),
            None => ProgressView::auto(total),
        };
        let graph_eval = match opts.graph_eval {
            Some(g) => Some(GraphEval {
                data: RandomPlaySet::collect(&cfg.env.id, g.transitions, g.seed)?,
                every: g.every.max(1),
                next: next_multiple(at, g.every.max(1)),
                last: None,
            }),
            None => None,
        };
        // One row per episode of every env of one actor (at an episode boundary in one process).
        let log_every = (u64::from(learner.spec().horizon) * cfg.env.num_envs as u64).max(1);
        let metrics = run.metrics_writer()?;
        Ok(Round {
            task_index: task_index(cfg),
            next_checkpoint: next_multiple(at, cfg.train.checkpoint_every_env_steps),
            next_test: next_multiple(at, cfg.train.test_every_env_steps),
            next_log: next_multiple(at, log_every),
            log_every,
            rate_clock: (Instant::now(), at, learner.gradient_steps()),
            cfg: cfg.clone(),
            run,
            learner,
            metrics,
            progress,
            publish_on_mode_change: opts.publish_on_mode_change,
            acting,
            state,
            resumed_from,
            episodes: EpisodeWindow::default(),
            phase_clock: None,
            phase_speeds: Vec::new(),
            last_test: None,
            last_checkpoint: None,
            graph_eval,
        })
    }

    /// The learner.
    pub fn learner(&self) -> &SkillLearner {
        &self.learner
    }

    /// The learner, to adjust before the first hand-over (e.g. its weight versions).
    pub fn learner_mut(&mut self) -> &mut SkillLearner {
        &mut self.learner
    }

    /// The run directory.
    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    /// The checkpoint folder this run resumed from.
    pub fn resumed_from(&self) -> Option<&Path> {
        self.resumed_from.as_deref()
    }

    /// The progress view (to print beside it).
    pub fn progress(&self) -> &ProgressView {
        &self.progress
    }

    /// Store one batch as if a transport had delivered it, without an ack (a log of batches
    /// acknowledged before a restart).
    pub fn store(&mut self, batch: BatchView<'_>) -> Result<(), RunError> {
        let ended = self.learner.ingest(batch)?;
        self.count_stored(batch, ended);
        Ok(())
    }

    /// The training figures of a stored batch, for the next metric row.
    fn count_stored(&mut self, batch: BatchView<'_>, ended: SkillsEnded) {
        self.episodes.observe(batch, self.task_index);
        self.episodes.skills += ended.executions;
        self.episodes.reached += ended.reached;
    }

    /// The first hand-over of acting weights: a resumed run's own ones unless `fresh`, else a
    /// new version.
    pub fn start(&mut self, placement: &mut dyn Placement, fresh: bool) -> Result<(), RunError> {
        match self.acting.take() {
            Some(saved) if !fresh => {
                placement.hand_over(&saved, &self.learner)?;
                self.acting = Some(saved);
                Ok(())
            }
            _ => self.publish(placement),
        }
    }

    /// Publish the learner's acting weights as a new version and hand them to the actors.
    fn publish(&mut self, placement: &mut dyn Placement) -> Result<(), RunError> {
        let bundle = self.learner.publish()?;
        placement.hand_over(&bundle, &self.learner)?;
        self.acting = Some(bundle);
        self.state.last_publish = self.learner.counters().env_steps;
        self.state.last_mode = self.learner.collect_mode().name().to_string();
        Ok(())
    }

    /// Before a round: on a stop request, or at the end of the budget, write the last
    /// checkpoint and end the run (`Some`); else checkpoint if due.
    pub fn begin(
        &mut self,
        placement: &mut dyn Placement,
        stop: &ShutdownSignal,
    ) -> Result<Option<RoundSummary>, RunError> {
        if stop.is_requested() {
            let path = self.checkpoint(placement)?;
            self.progress.finish("interrupted; checkpoint written");
            return Ok(Some(self.summary(path, true)));
        }
        let env_steps = self.learner.counters().env_steps;
        let phase = self.learner.phase();
        if placement.at_checkpoint_point() && phase != Phase::PreFill {
            if env_steps >= self.cfg.train.env_steps {
                let path = self.checkpoint(placement)?;
                self.progress.finish("done");
                return Ok(Some(self.summary(path, false)));
            }
            if env_steps >= self.next_checkpoint {
                self.checkpoint(placement)?;
                self.next_checkpoint =
                    next_multiple(env_steps, self.cfg.train.checkpoint_every_env_steps);
            }
        }
        self.phase_clock = Some((
            Instant::now(),
            phase,
            self.learner.counters().env_steps + self.learner.counters().prefill_left,
            self.learner.gradient_steps(),
        ));
        Ok(None)
    }

    /// Store what `inboxes` hold, in turn, until they are empty, a few gradient steps are owed
    /// or [`MAX_DRAIN_PASSES`] passes; each stored batch is acknowledged once the placement has
    /// seen it ([`Placement::stored`]). Under group commit ([`Placement::group_commit`]) the
    /// acks of the drain wait for one [`Placement::commit`] that covers all its batches.
    /// Returns the batches taken.
    pub fn drain(
        &mut self,
        inboxes: &mut [Inbox],
        placement: &mut dyn Placement,
    ) -> Result<usize, RunError> {
        let group = placement.group_commit();
        let mut held: Vec<(usize, BatchId, u64)> = Vec::new();
        let taken = self.drain_into(inboxes, placement, group.then_some(&mut held))?;
        if !held.is_empty() {
            placement.commit()?;
            for (i, id, transitions) in held {
                inboxes[i].ack(id)?;
                placement.acknowledged(id.actor_id, transitions);
            }
        }
        Ok(taken)
    }

    /// [`Round::drain`]'s passes; the acks go into `held` when given, else out at once.
    fn drain_into(
        &mut self,
        inboxes: &mut [Inbox],
        placement: &mut dyn Placement,
        mut held: Option<&mut Vec<(usize, BatchId, u64)>>,
    ) -> Result<usize, RunError> {
        let mut taken = 0;
        for _ in 0..MAX_DRAIN_PASSES {
            let mut any = false;
            for (i, inbox) in inboxes.iter_mut().enumerate() {
                if self.learner.updates_owed() >= MAX_UPDATES_OWED_PER_ROUND {
                    return Ok(taken);
                }
                let Some(outcome) = inbox.take(|b| self.take_one(b, placement))? else {
                    continue;
                };
                any = true;
                taken += 1;
                if let Some((id, transitions)) = outcome? {
                    match held.as_deref_mut() {
                        Some(held) => held.push((i, id, transitions)),
                        None => {
                            inbox.ack(id)?;
                            placement.acknowledged(id.actor_id, transitions);
                        }
                    }
                }
            }
            if !any {
                break;
            }
        }
        Ok(taken)
    }

    /// Store one delivered batch; `None` when the learner refused it (then it is not acked,
    /// but the transport counted it as delivered, so the actor's next ack covers it).
    fn take_one(
        &mut self,
        batch: BatchView<'_>,
        placement: &mut dyn Placement,
    ) -> Result<Option<(BatchId, u64)>, RunError> {
        let h = *batch.header();
        match self.learner.ingest(batch) {
            Ok(ended) => {
                self.count_stored(batch, ended);
                placement.stored(batch)?;
                Ok(Some((BatchId::of(&h), batch.len() as u64)))
            }
            Err(e) => {
                placement.refused(h.actor_id, e)?;
                Ok(None)
            }
        }
    }

    /// After the round's batches are stored: the owed updates, publication when due, the
    /// metric row, test episodes and graph evaluation when due, progress. Returns the gradient
    /// steps run.
    pub fn learn(&mut self, placement: &mut dyn Placement) -> Result<u64, RunError> {
        let trained = self.learner.train()?;
        let env_steps = self.learner.counters().env_steps;
        let mode = self.learner.collect_mode();
        if trained.upper_updated
            || trained.history_grew
            || (self.publish_on_mode_change && mode.name() != self.state.last_mode)
            || env_steps >= self.state.last_publish + self.cfg.train.publish_weights_every_env_steps
        {
            self.publish(placement)?;
        }
        self.stop_phase_clock();
        if env_steps >= self.next_log {
            self.next_log = next_multiple(env_steps, self.log_every);
            self.log_train()?;
        }
        self.test_if_due()?;
        self.graph_eval_if_due()?;
        let l = self.learner.losses();
        let last_loss = l
            .lower
            .map(|v| (metrics::LOSS_RAINBOW.to_string(), v))
            .or(l.dynamics.map(|v| (metrics::LOSS_DYNAMICS.to_string(), v)));
        self.progress.update(&ProgressSnapshot {
            env_steps,
            updates: self.learner.gradient_steps(),
            phase: progress_phase(self.learner.phase()),
            graph_coverage: Some((self.learner.history().len(), self.cfg.upper.action_space_n)),
            last_loss,
        });
        Ok(trained.gradient_steps)
    }

    fn stop_phase_clock(&mut self) {
        let Some((started, phase, steps_before, grads_before)) = self.phase_clock.take() else {
            return;
        };
        let c = self.learner.counters();
        let steps = (c.env_steps + c.prefill_left).abs_diff(steps_before);
        let grads = self.learner.gradient_steps() - grads_before;
        let dt = started.elapsed().as_secs_f64();
        match self.phase_speeds.iter_mut().find(|s| s.phase == phase) {
            Some(s) => {
                s.env_steps += steps;
                s.gradient_steps += grads;
                s.seconds += dt;
            }
            None => self.phase_speeds.push(PhaseSpeed {
                phase,
                env_steps: steps,
                gradient_steps: grads,
                seconds: dt,
            }),
        }
    }

    /// One metric row of the training state.
    fn log_train(&mut self) -> Result<(), RunError> {
        let learner = &self.learner;
        let c = learner.counters();
        let now = Instant::now();
        let dt = now
            .duration_since(self.rate_clock.0)
            .as_secs_f64()
            .max(1e-9);
        let sps = c.env_steps.saturating_sub(self.rate_clock.1) as f64 / dt;
        let ups = learner.gradient_steps().saturating_sub(self.rate_clock.2) as f64 / dt;
        self.rate_clock = (now, c.env_steps, learner.gradient_steps());
        let mut scalars: Vec<(String, f64)> = [
            (metrics::SPS, sps),
            (metrics::UPDATES_PER_SECOND, ups),
            (metrics::GRAPH_COVERAGE, learner.history().len() as f64),
            (metrics::REPLAY_SIZE, learner.replay().len() as f64),
            (metrics::PHASE, learner.phase() as u8 as f64),
            (metrics::DYNAMICS_UPDATES, c.dynamics_updates as f64),
            (metrics::LOWER_UPDATES, c.lower_updates as f64),
            (metrics::WEIGHTS_VERSION, c.weights_version as f64),
        ]
        .into_iter()
        .chain(self.episodes.take_scalars())
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let l = learner.losses();
        for (name, v) in [
            (metrics::LOSS_DYNAMICS, l.dynamics),
            (metrics::LOSS_DIAYN, l.discriminator),
            (metrics::DIAYN_ACCURACY, l.discriminator_accuracy),
            (metrics::CSD_REWARD, l.csd_reward),
            (metrics::CSD_LAMBDA, l.csd_lambda),
            (metrics::LOSS_RAINBOW, l.lower),
            (metrics::RAINBOW_MEAN_Q, l.lower_q),
            (metrics::LOSS_PPO_POLICY, l.ppo_policy),
            (metrics::LOSS_PPO_VALUE, l.ppo_value),
            (metrics::LOSS_PPO_ENTROPY, l.ppo_entropy),
            (metrics::UPPER_REWARD, l.upper_reward),
            (metrics::ELDEN_INTRINSIC_REWARD, l.elden_intrinsic),
        ] {
            if let Some(v) = v {
                scalars.push((name.to_string(), v));
            }
        }
        for (name, v) in learner.method_scalars() {
            scalars.push((name.to_string(), v));
        }
        let factors = learner.spec().factor_names();
        for (name, loss) in factors.iter().zip(&l.lower_per_factor) {
            if let Some(v) = loss {
                scalars.push((metrics::rainbow_loss(name), *v));
            }
        }
        let gates = learner.gate().coefficients();
        if !gates.is_empty() {
            let mean = gates.iter().map(|(_, a)| a).sum::<f64>() / gates.len() as f64;
            scalars.push((metrics::ADAPTIVE_DIAYN_COEF.to_string(), mean));
        }
        let refs: Vec<(&str, f64)> = scalars.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        self.metrics.scalars(c.env_steps, &refs)?;
        Ok(())
    }

    /// The §6.1 test episodes with the newest acting weights, in the skills and task phases.
    fn test_if_due(&mut self) -> Result<(), RunError> {
        let env_steps = self.learner.counters().env_steps;
        let phase = self.learner.phase();
        if env_steps < self.next_test
            || !matches!(phase, Phase::Skills | Phase::Task)
            || self.cfg.env.test_episodes == 0
        {
            return Ok(());
        }
        self.next_test = next_multiple(env_steps, self.cfg.train.test_every_env_steps);
        let Some(acting) = &self.acting else {
            return Ok(());
        };
        let (cfg, task) = (&self.cfg, self.task_index);
        let test = self.progress.suspend(|| {
            run_episodes(
                cfg,
                acting,
                cfg.env.test_episodes,
                task,
                CollectMode::Policy,
                cfg.train.seed + EVAL_SEED_OFFSET,
                |_, _| {},
            )
        })?;
        self.metrics.scalars(
            env_steps,
            &[
                (metrics::TEST_SUCCESS, test.success),
                (metrics::TEST_EPISODIC_RETURN, test.mean_return),
                (metrics::TEST_REACHED_GRAPH, test.reached_graph),
            ],
        )?;
        self.last_test = Some(test);
        Ok(())
    }

    /// Held-out graph accuracy of the dynamics model during its warm-up, when configured.
    fn graph_eval_if_due(&mut self) -> Result<(), RunError> {
        let env_steps = self.learner.counters().env_steps;
        let end = env_steps >= self.cfg.train.env_steps;
        let (Some(eval), Some(trainer)) = (self.graph_eval.as_mut(), self.learner.dynamics())
        else {
            return Ok(());
        };
        if self.learner.counters().prefill_left > 0 || (env_steps < eval.next && !end) {
            return Ok(());
        }
        eval.next = next_multiple(env_steps, eval.every);
        let spec = self.learner.spec();
        let acc = evaluate(trainer, &eval.data, spec)?;
        let all = acc.overall();
        let mut rows: Vec<(String, f64)> = vec![
            (metrics::GRAPH_PRECISION.into(), all.precision()),
            (metrics::GRAPH_RECALL.into(), all.recall()),
            (metrics::GRAPH_EXACT.into(), acc.exact_fraction()),
        ];
        for (i, name) in spec.factor_names().iter().enumerate() {
            let c = acc.factor(i);
            rows.push((metrics::graph_precision(name), c.precision()));
            rows.push((metrics::graph_recall(name), c.recall()));
        }
        let refs: Vec<(&str, f64)> = rows.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        self.metrics.scalars(env_steps, &refs)?;
        tracing::info!(
            env_steps,
            updates = trainer.updates(),
            precision = all.precision(),
            recall = all.recall(),
            exact = acc.exact_fraction(),
            "held-out graph accuracy"
        );
        eval.last = Some(acc);
        Ok(())
    }

    /// Write a checkpoint of the learner, the round and the placement's roles.
    fn checkpoint(&mut self, placement: &mut dyn Placement) -> Result<PathBuf, RunError> {
        let mut files = placement.role_files()?;
        files.push((ROUND_STATE_FILE, to_json(&self.state)));
        if let Some(acting) = &self.acting {
            files.push((ACTING_WEIGHTS_FILE, acting.to_safetensors()?));
        }
        let folder = save_learner_checkpoint(&self.run, &self.learner, &files, &self.cfg)?;
        self.metrics.flush()?;
        let env_steps = self.learner.counters().env_steps;
        placement.checkpointed(env_steps)?;
        self.last_checkpoint = Some(folder.clone());
        Ok(folder)
    }

    fn summary(&self, checkpoint: PathBuf, interrupted: bool) -> RoundSummary {
        let c = self.learner.counters();
        RoundSummary {
            env_steps: c.env_steps,
            gradient_steps: self.learner.gradient_steps(),
            weights_version: c.weights_version,
            checkpoint,
            last_test: self.last_test.clone(),
            last_graph_eval: self.graph_eval.as_ref().and_then(|g| g.last.clone()),
            interrupted,
            history_rows: self.learner.history().len(),
            phase_speeds: self.phase_speeds.clone(),
        }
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

/// The task whose reward and success are reported (`env.task`, default the env's first).
pub fn task_index(cfg: &SkildConfig) -> usize {
    skild_envs::spec_of(&cfg.env.id)
        .ok()
        .and_then(|s| s.task_index(&cfg.env.task))
        .unwrap_or(0)
}

/// The first multiple of `every` above `at` (never, for `every` 0).
fn next_multiple(at: u64, every: u64) -> u64 {
    if every == 0 {
        return u64::MAX;
    }
    (at / every + 1) * every
}

fn to_json<T: serde::Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec(value).expect("round state serialises")
}

/// Read a JSON file of a checkpoint; the error names the file and the field.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, RunError> {
    let text = std::fs::read_to_string(path).map_err(|e| RunError::file(path, e))?;
    let mut de = serde_json::Deserializer::from_str(&text);
    serde_path_to_error::deserialize(&mut de)
        .map_err(|e| RunError::file(path, format!("`{}`: {}", e.path(), e.inner())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn next_multiple_steps_past_the_current_point() {
        assert_eq!(next_multiple(0, 600), 600);
        assert_eq!(next_multiple(600, 600), 1200);
        assert_eq!(next_multiple(601, 600), 1200);
        assert_eq!(next_multiple(5, 0), u64::MAX);
    }
}
