//! Damaged checkpoints: each file of the newest one truncated or bit-flipped in turn, a lost
//! digest manifest, a missing or dangling `latest`. Resume refuses the damaged one naming the
//! file and falls back to the newest intact one; it errs only when none is intact.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use skild_core::config::SkildConfig;

use super::checkpoint::{checkpoint_folder_name, CheckpointStore, Extra, LATEST_FILE};
use super::checkpoint::{load_checkpoint, CONFIG_FILE, STATE_FILE};
use super::checkpoint_state::TrainingState;
use super::digests::DIGESTS_FILE;
use super::error::RunDirError;
use super::test_dir::TestDir;

fn state(env_step: u64) -> TrainingState {
    TrainingState {
        env_step,
        counters: BTreeMap::from([("ppo_updates".to_string(), env_step / 10)]),
    }
}

/// Checkpoints at 100 and 200, each with a tensor file and a replay file.
fn two_checkpoints(dir: &Path) -> (CheckpointStore, PathBuf, PathBuf) {
    let store = CheckpointStore::new(dir, 3);
    let config = SkildConfig::default();
    let mut folders = Vec::new();
    for step in [100u64, 200] {
        let tensor: Vec<u8> = (0..4096u32).map(|i| (i * 7 + step as u32) as u8).collect();
        folders.push(
            store
                .save(
                    &state(step),
                    vec![
                        Extra::bytes("learner.safetensors", &tensor),
                        Extra::streamed("replay.bin", |w| w.write_all(&vec![3u8; 9000])),
                    ],
                    &config,
                )
                .unwrap(),
        );
    }
    let newest = folders.pop().unwrap();
    (store, folders.pop().unwrap(), newest)
}

const FILES: [&str; 5] = [
    CONFIG_FILE,
    "learner.safetensors",
    "replay.bin",
    STATE_FILE,
    DIGESTS_FILE,
];

#[test]
fn each_truncated_or_flipped_file_is_refused_by_name_and_the_older_checkpoint_is_loaded() {
    let config = SkildConfig::default();
    for name in FILES {
        for damage in ["truncated", "bit-flipped"] {
            let dir = TestDir::new("ckpt_damage");
            let (store, older, newest) = two_checkpoints(dir.path());
            let path = newest.join(name);
            let mut bytes = std::fs::read(&path).unwrap();
            match damage {
                "truncated" => bytes.truncate(bytes.len() / 2),
                _ => {
                    let at = bytes.len() / 3;
                    bytes[at] ^= 0x10;
                }
            }
            std::fs::write(&path, &bytes).unwrap();

            let err = load_checkpoint(&newest, &config, false).unwrap_err();
            assert!(err.is_damage(), "{name} {damage}: {err}");
            let msg = err.to_string();
            assert!(msg.contains(name), "{name} {damage}: names the file: {msg}");
            let loaded = store.load_latest(&config, false).unwrap().unwrap();
            assert_eq!(loaded.folder, older, "{name} {damage}");
            assert_eq!(loaded.state, state(100));
        }
    }
}

#[test]
fn a_missing_file_or_manifest_is_refused() {
    let config = SkildConfig::default();
    for name in ["learner.safetensors", DIGESTS_FILE] {
        let dir = TestDir::new("ckpt_missing");
        let (store, older, newest) = two_checkpoints(dir.path());
        std::fs::remove_file(newest.join(name)).unwrap();
        let msg = load_checkpoint(&newest, &config, false)
            .unwrap_err()
            .to_string();
        assert!(msg.contains(name) && msg.contains("missing"), "{msg}");
        assert_eq!(
            store.load_latest(&config, false).unwrap().unwrap().folder,
            older
        );
    }
}

#[test]
fn a_missing_or_dangling_latest_falls_back_to_the_newest_intact_checkpoint() {
    let config = SkildConfig::default();
    let dir = TestDir::new("ckpt_latest");
    let (store, older, newest) = two_checkpoints(dir.path());
    let latest = dir.path().join(LATEST_FILE);
    std::fs::remove_file(&latest).unwrap();
    assert_eq!(
        store.load_latest(&config, false).unwrap().unwrap().folder,
        newest
    );
    for dangling in [checkpoint_folder_name(999), "../etc".to_string()] {
        std::fs::write(&latest, format!("{dangling}\n")).unwrap();
        assert_eq!(
            store.load_latest(&config, false).unwrap().unwrap().folder,
            newest,
            "{dangling}"
        );
    }
    // `latest` at the older one is obeyed.
    std::fs::write(&latest, format!("{}\n", checkpoint_folder_name(100))).unwrap();
    assert_eq!(
        store.load_latest(&config, false).unwrap().unwrap().folder,
        older
    );
}

#[test]
fn no_intact_checkpoint_is_an_error_naming_every_damaged_file() {
    let config = SkildConfig::default();
    let dir = TestDir::new("ckpt_none");
    let (store, older, newest) = two_checkpoints(dir.path());
    for folder in [&older, &newest] {
        let path = folder.join("replay.bin");
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[17] ^= 1;
        std::fs::write(&path, bytes).unwrap();
    }
    let err = store.load_latest(&config, false).unwrap_err();
    assert!(
        matches!(err, RunDirError::NoIntactCheckpoint { .. }),
        "{err}"
    );
    let msg = err.to_string();
    for folder in [&older, &newest] {
        let path = folder.join("replay.bin").display().to_string();
        assert!(msg.contains(&path), "{msg}");
    }
}

#[test]
fn a_config_mismatch_is_not_damage_and_does_not_fall_back() {
    let dir = TestDir::new("ckpt_mismatch");
    let (store, _, _) = two_checkpoints(dir.path());
    let mut changed = SkildConfig::default();
    changed.train.seed += 1;
    let err = store.load_latest(&changed, false).unwrap_err();
    assert!(matches!(err, RunDirError::ConfigMismatch { .. }), "{err}");
}

#[test]
fn a_checkpoint_of_an_earlier_build_without_digests_still_loads() {
    let config = SkildConfig::default();
    let dir = TestDir::new("ckpt_old");
    let (store, _, newest) = two_checkpoints(dir.path());
    std::fs::remove_file(newest.join(DIGESTS_FILE)).unwrap();
    let path = newest.join(STATE_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    let old = text.replace("\"digests\": true,", "");
    assert_ne!(old, text);
    std::fs::write(&path, old).unwrap();
    assert_eq!(
        store.load_latest(&config, false).unwrap().unwrap().folder,
        newest
    );
}
