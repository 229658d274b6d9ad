//! The learner role: ingests transitions into replay, schedules the SkiLD updates, publishes weights, serves stats, checkpoints.
//!
//! # Layout
//! - [`run_dir`]: the run directory around a training run — config.toml and run.json, metrics
//!   (metrics.csv + TensorBoard event files) under one metric namespace, atomic checkpoints with a
//!   `latest` pointer, learning-curve plots, the progress view and the Ctrl-C shutdown flag.
//! - [`round`]: one learner round, the same in every placement — store what the transports
//!   deliver, the owed updates, publication, checkpoints, test episodes, the metric set.
//! - [`local_run`]: `skild train --local` — the round plus one in-process actor.
//! - flat methods (`train.method` `ppo`, `elden`): the same round, actor and learner, see
//!   [`skill_learner`] and `docs/methods-flat.md`.
//! - [`evaluation`]: test episodes (§6.1) and the graph-visitation table (§6.3).
//! - [`graph_selection`]: what π_G chooses from at a checkpoint (history rows, their replay
//!   counts and executions, π_G's probability of each).
//! - [`experiment`]: experiment plans (envs × methods × seeds × tasks) and their report.
//! - [`service`]: `skild learner` — the round plus the process's servers (gRPC + iceoryx2
//!   ingest, Stats, weights to the model server) and its ingest log.
//! - [`error`]: the error of a run in any placement.
//! - [`ingest_log`]: the learner process's log of batches stored since its last checkpoint
//!   (a batch is acknowledged once logged; a resumed learner stores them again).
//! - [`stream_tally`]: what the learner process stored from each actor process, across restarts.
//! - [`skill_learner`]: the learner of a run — ingest into replay, the update schedule at the
//!   spec's ratios, history/gate refresh, upper updates, weight publication, checkpoints.
//! - [`method_parts`]: what a method adds to the learner beside the shared learners (CSD's φ,
//!   COInS's chain, ELDEN's ensemble), behind one trait.
//! - [`schedule`]: phases (pre-fill, warm-ups, skills, task) and the update debt per learner.
//! - [`upper_records`]: skill-level records rebuilt from the lower stream (spec §4.2).

// Errors carry the failing file/tensor/config names; they are cold paths, so their size does
// not matter and boxing every variant would only obscure them.
#![allow(clippy::result_large_err)]

pub mod episode_recorder;
pub mod error;
pub mod evaluation;
pub mod experiment;
pub mod graph_selection;
pub mod ingest_log;
pub mod local_run;
pub mod method_parts;
pub mod round;
pub mod run_dir;
pub mod schedule;
pub mod service;
pub mod skill_learner;
pub mod skill_set;
pub mod stream_tally;
pub mod upper_records;

#[cfg(test)]
mod decoder_props;
