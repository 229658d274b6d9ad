//! The learner role: ingests transitions into replay, schedules the SkiLD updates, publishes weights, serves stats, checkpoints.
