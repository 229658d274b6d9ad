//! Writing a run's checkpoint: the learner's files plus any role files (the local actor's state
//! and acting weights), staged in the run dir and then written atomically by the checkpoint
//! store (`latest` moves only once the folder is complete).

use crate::run_dir::{Extra, RunDir, TrainingState};
use crate::skill_learner::SkillLearner;
use anyhow::{Context, Result};
use skild_core::config::SkildConfig;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Save `learner` and the `extra` (file name, bytes) into a new checkpoint of `run`.
pub fn save_run_checkpoint(
    run: &RunDir,
    learner: &SkillLearner,
    extra: &[(&str, Vec<u8>)],
    cfg: &SkildConfig,
) -> Result<PathBuf> {
    let stage = run.root().join(".checkpoint-stage");
    if stage.exists() {
        std::fs::remove_dir_all(&stage).with_context(|| format!("clearing {}", stage.display()))?;
    }
    std::fs::create_dir_all(&stage).with_context(|| format!("creating {}", stage.display()))?;
    learner.save(&stage)?;
    for (name, bytes) in extra {
        std::fs::write(stage.join(name), bytes)?;
    }
    let c = learner.counters();
    let counters: BTreeMap<String, u64> = [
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
        rng: BTreeMap::new(),
    };
    let mut names: Vec<String> = std::fs::read_dir(&stage)?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .collect();
    names.sort();
    let extras: Vec<Extra<'_>> = names
        .iter()
        .map(|name| {
            let path = stage.join(name);
            Extra::streamed(name.clone(), move |w| {
                std::io::copy(&mut std::fs::File::open(&path)?, w).map(|_| ())
            })
        })
        .collect();
    let folder = run
        .checkpoints()
        .save(&state, &std::collections::HashMap::new(), extras, cfg)?;
    std::fs::remove_dir_all(&stage).ok();
    tracing::info!(env_steps = c.env_steps, folder = %folder.display(), "checkpoint");
    Ok(folder)
}
