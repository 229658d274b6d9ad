//! Writing a round's checkpoint: the learner's files are staged in the run dir, then the
//! checkpoint store writes the folder atomically (`latest` moves only once it is complete).

use std::path::PathBuf;

use skild_core::config::SkildConfig;

use crate::error::RunError;
use crate::run_dir::error::is_no_space;
use crate::run_dir::{CheckpointStore, Extra, RunDir, RunDirError, TrainingState};
use crate::skill_learner::SkillLearner;

/// Save `learner` and the `files` (name, bytes) into a new checkpoint of `run`: the learner's
/// files are staged in the run dir, then the checkpoint store writes the folder atomically
/// (`latest` moves only once it is complete).
pub(super) fn save_learner_checkpoint(
    run: &RunDir,
    learner: &SkillLearner,
    files: &[(&str, Vec<u8>)],
    cfg: &SkildConfig,
) -> Result<PathBuf, RunError> {
    let stage = run.root().join(".checkpoint-stage");
    if stage.exists() {
        std::fs::remove_dir_all(&stage).map_err(|e| RunError::file(&stage, e))?;
    }
    std::fs::create_dir_all(&stage).map_err(|e| RunError::file(&stage, e))?;
    if let Err(e) = learner.save(&stage) {
        // A full disk: free what the stage took, and say so plainly.
        std::fs::remove_dir_all(&stage).ok();
        if no_space(&e) {
            return Err(RunDirError::NoSpace {
                op: "write",
                path: stage,
            }
            .into());
        }
        return Err(e.into());
    }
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
    let mut staged: Vec<String> = std::fs::read_dir(&stage)
        .map_err(|e| RunError::file(&stage, e))?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    staged.sort();
    let mut extras: Vec<Extra<'_>> = staged
        .iter()
        .map(|name| {
            let path = stage.join(name);
            Extra::streamed(name.clone(), move |w| {
                std::io::copy(&mut std::fs::File::open(&path)?, w).map(|_| ())
            })
        })
        .collect();
    extras.extend(files.iter().map(|(name, bytes)| Extra::bytes(*name, bytes)));
    let store: CheckpointStore = run.checkpoints();
    let saved = store.save(&state, extras, cfg);
    std::fs::remove_dir_all(&stage).ok();
    let folder = saved?;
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
