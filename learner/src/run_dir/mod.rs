//! The run directory of a training run: what a user of an RL training system expects around the
//! algorithm — resolved config, run facts, metrics (CSV + TensorBoard), checkpoints with a
//! `latest` pointer, learning-curve plots, a progress view and a clean Ctrl-C.
//!
//! The schedule that drives these (log, test and checkpoint intervals, checkpoints kept) is the
//! config's `[train]` table (`shared/spec/skild.md` §1.1, §5); the logged test metrics are §6.1's.
//! See [`directory`] for the on-disk layout.

pub mod checkpoint;
pub mod checkpoint_state;
pub mod digests;
pub mod directory;
pub mod error;
pub mod metrics;
pub mod metrics_csv;
pub mod plot;
pub mod progress;
pub mod run_info;
pub mod shutdown;
pub mod tensorboard;

#[cfg(test)]
mod checkpoint_damage_tests;
#[cfg(test)]
mod checkpoint_tests;
#[cfg(test)]
mod directory_tests;
#[cfg(test)]
pub(crate) mod test_dir;

pub use checkpoint::{load_checkpoint, CheckpointStore, Extra, LoadedCheckpoint};
pub use checkpoint_state::{ConfigChange, TrainingState, CHECKPOINT_FORMAT_VERSION};
pub use directory::{OpenMode, RunDir, RUN_CONFIG_FILE};
pub use error::{Result, RunDirError};
pub use metrics::MetricsWriter;
pub use metrics_csv::{read_metrics_csv, MetricPoint, MetricsTable};
pub use plot::{plot_metrics, plot_run};
pub use progress::{Phase, ProgressSnapshot, ProgressView};
pub use run_info::RunInfo;
pub use shutdown::ShutdownSignal;
