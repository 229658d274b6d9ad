//! The learner role: ingests transitions into replay, schedules the SkiLD updates, publishes weights, serves stats, checkpoints.
//!
//! # Layout
//! - [`run_dir`]: the run directory around a training run — config.toml and run.json, metrics
//!   (metrics.csv + TensorBoard event files) under one metric namespace, atomic checkpoints with a
//!   `latest` pointer, learning-curve plots, the progress view and the Ctrl-C shutdown flag.

pub mod run_dir;
