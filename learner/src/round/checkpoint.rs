//! Writing a round's checkpoint: the learner and the placement's files are written straight into
//! the checkpoint store's temporary folder, which becomes the checkpoint atomically (`latest`
//! moves only once it is complete).

use std::path::PathBuf;

use skild_core::config::SkildConfig;

use crate::error::RunError;
use crate::run_dir::error::{io_err, is_no_space};
use crate::run_dir::{CheckpointStore, RunDir, RunDirError, TrainingState};
use crate::skill_learner::SkillLearner;

/// Save `learner` and the `files` (name, bytes) into a new checkpoint of `run`.
pub(super) fn save_learner_checkpoint(
    run: &RunDir,
    learner: &SkillLearner,
    files: &[(&str, Vec<u8>)],
    cfg: &SkildConfig,
) -> Result<PathBuf, RunError> {
    let c = learner.counters();
    let counters = [
        ("dynamics_updates", c.dynamics_updates),
        ("lower_updates", c.lower_updates),
        ("discriminator_updates", c.discriminator_updates),
        ("upper_updates", c.upper_updates),
        ("weights_version", c.weights_version),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let state = TrainingState {
        env_step: c.env_steps,
        counters,
    };
    let store: CheckpointStore = run.checkpoints();
    let folder = store.save_with(&state, cfg, |tmp| {
        if let Err(e) = learner.save(tmp) {
            // A full disk: say so plainly (the store removes what was written).
            if no_space(&e) {
                return Err(RunDirError::NoSpace {
                    op: "write",
                    path: tmp.to_path_buf(),
                }
                .into());
            }
            return Err(RunError::from(e));
        }
        for (name, bytes) in files {
            let path = tmp.join(name);
            std::fs::write(&path, bytes).map_err(io_err("write", &path))?;
        }
        Ok(())
    })?;
    tracing::info!(env_steps = c.env_steps, folder = %folder.display(), "checkpoint");
    Ok(folder)
}

/// Is an I/O error of a full device somewhere in `e`'s chain of sources? The tensor writer
/// keeps only the text of its I/O error, so the OS's words for ENOSPC and EDQUOT count too.
fn no_space(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut next = Some(e);
    while let Some(e) = next {
        if e.downcast_ref::<std::io::Error>().is_some_and(is_no_space) {
            return true;
        }
        next = e.source();
    }
    let text = e.to_string();
    ["No space left on device", "Disk quota exceeded"]
        .iter()
        .any(|w| text.contains(w))
}
