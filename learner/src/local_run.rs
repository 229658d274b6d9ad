//! `skild train --local`: the learner [`Round`] with one actor in the same process, joined by the
//! in-process transport (design.md "Local mode is the same system"). This file adds only the
//! actor: each round it collects one vector step and ships it; the round stores, learns,
//! publishes, tests and checkpoints.
//!
//! Checkpoints are taken where every env starts a new episode (all episodes of a vector env end
//! together: fixed horizon, same start), so a resumed run continues the very same episodes; a
//! Ctrl-C checkpoint restarts the interrupted episodes instead.

use std::path::PathBuf;

use skild_actor::{ActorSettings, ActorState, SkillActor};
use skild_core::config::SkildConfig;
use skild_core::transport::{in_process, SenderConfig, TransitionSender};
use skild_core::weights::WeightsBundle;

use crate::error::RunError;
use crate::round::RunOptions;
use crate::round::{read_json, GraphEvalOptions, Inbox, Placement, Round, RoundOptions};
use crate::run_dir::ShutdownSignal;
use crate::skill_learner::SkillLearner;

pub use crate::round::{task_index, PhaseSpeed, RoundSummary as LocalRunSummary};

/// The actor's state inside a checkpoint.
pub const ACTOR_STATE_FILE: &str = "actor.json";

/// How to run.
#[derive(Debug, Clone)]
pub struct LocalRunOptions {
    /// The run.
    pub run: RunOptions,
    /// Task phase: the skill-phase checkpoint folder whose skills are frozen.
    pub skills: Option<PathBuf>,
    /// Progress bar (true) or periodic log lines (false); `None` = bar on a terminal.
    pub progress_bar: Option<bool>,
    /// Held-out graph evaluation during the dynamics warm-up (`dynamics train`).
    pub graph_eval: Option<GraphEvalOptions>,
}

/// The in-process actor: the placement of `train --local`.
struct LocalActor {
    actor: SkillActor,
}

impl Placement for LocalActor {
    fn hand_over(&mut self, bundle: &WeightsBundle, _: &SkillLearner) -> Result<(), RunError> {
        Ok(self.actor.load_weights(bundle)?)
    }

    fn at_checkpoint_point(&self) -> bool {
        self.actor.at_episode_boundary()
    }

    fn role_files(&self) -> Result<Vec<(&'static str, Vec<u8>)>, RunError> {
        let state = serde_json::to_vec(&self.actor.state()).expect("actor state serialises");
        Ok(vec![(ACTOR_STATE_FILE, state)])
    }
}

/// Train one run in this process until `cfg.train.env_steps` (rounded up to the next episode
/// boundary) or a stop request.
pub fn run_local(
    cfg: &SkildConfig,
    opts: &LocalRunOptions,
    shutdown: &ShutdownSignal,
) -> Result<LocalRunSummary, RunError> {
    let num_envs = cfg.env.num_envs;
    let mut round = Round::open(
        cfg,
        &RoundOptions {
            run: opts.run.clone(),
            resume_may_start_fresh: false,
            skills: opts.skills.clone(),
            max_streams: num_envs,
            progress_bar: opts.progress_bar,
            publish_on_mode_change: false,
            graph_eval: opts.graph_eval,
        },
    )?;
    let actor = SkillActor::new(
        cfg,
        ActorSettings {
            actor_id: 0,
            num_envs,
            seed: cfg.train.seed,
        },
    )?;
    let mut local = LocalActor { actor };
    if let Some(folder) = round.resumed_from() {
        let state: ActorState = read_json(&folder.join(ACTOR_STATE_FILE))?;
        local.actor.restore(&state)?;
    }
    round.start(&mut local, false)?;
    let (connector, receiver) = in_process(4);
    let mut inboxes = [Inbox::InProcess(receiver)];
    let mut sender = connector.sender(
        0,
        SenderConfig {
            epoch: 1,
            ..SenderConfig::default()
        },
    );
    loop {
        if let Some(summary) = round.begin(&mut local, shutdown)? {
            return Ok(summary);
        }
        let mode = round.learner().collect_mode();
        let mut batch = local.actor.new_batch();
        local.actor.step(mode, false, &mut batch)?;
        sender.send(batch)?;
        round.drain(&mut inboxes, &mut local)?;
        sender.poll_acks()?;
        round.learn(&mut local)?;
    }
}
