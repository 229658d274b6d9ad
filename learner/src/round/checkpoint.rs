//! Writing a round's checkpoint: the learner's files are staged in the run dir, then the
//! checkpoint store writes the folder atomically (`latest` moves only once it is complete).

use std::path::PathBuf;

use skild_core::config::SkildConfig;

use crate::error::RunError;
use crate::run_dir::{CheckpointStore, Extra, RunDir, TrainingState};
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
    learner.save(&stage)?;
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
    let folder = store.save(&state, extras, cfg)?;
    std::fs::remove_dir_all(&stage).ok();
    tracing::info!(env_steps = c.env_steps, folder = %folder.display(), "checkpoint");
    Ok(folder)
}
