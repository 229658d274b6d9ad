//! Checkpoint round trips and the failures a resume must report clearly.

use std::collections::BTreeMap;

use skild_core::config::SkildConfig;

use super::checkpoint::{
    checkpoint_folder_name, CheckpointStore, Extra, CONFIG_FILE, LATEST_FILE, STATE_FILE,
};
use super::checkpoint_state::{config_hash, TrainingState, CHECKPOINT_FORMAT_VERSION};
use super::digests::DIGESTS_FILE;
use super::test_dir::TestDir;

fn state(env_step: u64) -> TrainingState {
    TrainingState {
        env_step,
        counters: BTreeMap::from([("dynamics_updates".to_string(), env_step / 5)]),
    }
}

#[test]
fn save_then_load_restores_state_and_files() {
    let dir = TestDir::new("ckpt_round_trip");
    let config = SkildConfig::default();
    let store = CheckpointStore::new(dir.path().join("checkpoints"), 3);
    let history = br#"{"rows": [[0, 1]]}"#;
    let folder = store
        .save(
            &state(50_000),
            vec![
                Extra::bytes("graph_history.json", history),
                Extra::streamed("replay.bin", |w| w.write_all(&[7u8; 1000])),
            ],
            &config,
        )
        .unwrap();
    assert_eq!(folder.file_name().unwrap(), "000000050000");
    assert_eq!(store.latest().unwrap().unwrap(), folder);

    let loaded = store.load_latest(&config, false).unwrap().unwrap();
    assert_eq!(loaded.state, state(50_000));
    assert!(loaded.config_changes.is_empty());
    assert_eq!(
        loaded.read_extra("graph_history.json").unwrap().unwrap(),
        history
    );
    assert_eq!(
        loaded.read_extra("replay.bin").unwrap().unwrap(),
        vec![7u8; 1000]
    );
    assert_eq!(loaded.read_extra("nope").unwrap(), None);

    // Nothing but the listed files, state.json and config.toml: no placeholder files.
    let mut names: Vec<String> = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "config.toml",
            "digests.txt",
            "graph_history.json",
            "replay.bin",
            "state.json"
        ]
    );
}

#[test]
fn another_format_version_is_refused() {
    let dir = TestDir::new("ckpt_version");
    let config = SkildConfig::default();
    let store = CheckpointStore::new(dir.path(), 2);
    let folder = store.save(&state(10), vec![], &config).unwrap();
    let path = folder.join(STATE_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    let bumped = text.replace(
        &format!("\"format_version\": {CHECKPOINT_FORMAT_VERSION}"),
        &format!("\"format_version\": {}", CHECKPOINT_FORMAT_VERSION + 1),
    );
    assert_ne!(bumped, text);
    std::fs::write(&path, bumped).unwrap();
    // As another build would have written it: its own digests, which this one does not read.
    std::fs::remove_file(folder.join(DIGESTS_FILE)).unwrap();
    let err = store.load_latest(&config, false).unwrap_err().to_string();
    assert!(
        err.contains(&format!("format version {}", CHECKPOINT_FORMAT_VERSION + 1))
            && err.contains("state.json"),
        "{err}"
    );
}

#[test]
fn a_different_config_is_named_unless_overridden() {
    let dir = TestDir::new("ckpt_config");
    let config = SkildConfig::default();
    let store = CheckpointStore::new(dir.path(), 2);
    store.save(&state(10), vec![], &config).unwrap();

    let mut changed = config.clone();
    changed.lower.gamma = 0.95;
    changed.train.seed = 7;
    let err = store.load_latest(&changed, false).unwrap_err().to_string();
    assert!(
        err.contains("`lower.gamma` is 0.9 there but 0.95 now"),
        "{err}"
    );
    assert!(
        err.contains("also differing: train.seed") && err.contains("--allow-config-change"),
        "{err}"
    );

    let loaded = store.load_latest(&changed, true).unwrap().unwrap();
    let keys: Vec<&str> = loaded
        .config_changes
        .iter()
        .map(|c| c.key.as_str())
        .collect();
    assert_eq!(keys, ["lower.gamma", "train.seed"]);
}

/// A checkpoint an older build wrote, before `upper.history_min_count` existed, loads without
/// the override: the key's default keeps the old behaviour, so it is no change.
#[test]
fn a_checkpoint_from_before_a_key_existed_loads_without_the_override() {
    let dir = TestDir::new("ckpt_old_key");
    let config = SkildConfig::default();
    let store = CheckpointStore::new(dir.path(), 2);
    let folder = store.save(&state(10), vec![], &config).unwrap();
    // Rewrite it as the older build would have: no such line, and the hash of that text.
    let old_toml: String = config
        .to_toml()
        .lines()
        .filter(|l| !l.starts_with("history_min_count"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(old_toml, config.to_toml());
    std::fs::write(folder.join(CONFIG_FILE), &old_toml).unwrap();
    let state_path = folder.join(STATE_FILE);
    let mut state_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state_path).unwrap()).unwrap();
    state_json["config_hash"] = config_hash(&old_toml).into();
    state_json.as_object_mut().unwrap().remove("digests");
    std::fs::write(&state_path, state_json.to_string()).unwrap();
    std::fs::remove_file(folder.join(DIGESTS_FILE)).unwrap();

    let loaded = store.load_latest(&config, false).unwrap();
    assert!(loaded.unwrap().config_changes.is_empty());
    // A real change is still refused.
    let mut changed = config.clone();
    changed.upper.history_min_count = 20;
    let err = store.load_latest(&changed, false).unwrap_err().to_string();
    assert!(err.contains("upper.history_min_count"), "{err}");
}

#[test]
fn latest_never_names_a_half_written_checkpoint() {
    let dir = TestDir::new("ckpt_atomic");
    let config = SkildConfig::default();
    let store = CheckpointStore::new(dir.path(), 5);
    let good = store.save(&state(100), vec![], &config).unwrap();

    // A crash mid-save leaves a hidden temp folder, or (copied by hand) a numbered one without
    // state.json; neither is a checkpoint.
    let tmp = dir
        .path()
        .join(format!(".tmp-{}-999", checkpoint_folder_name(200)));
    std::fs::create_dir_all(&tmp).unwrap();
    std::fs::write(tmp.join("replay.bin"), b"partial").unwrap();
    let half = dir.path().join(checkpoint_folder_name(300));
    std::fs::create_dir_all(&half).unwrap();
    std::fs::write(half.join("replay.bin"), b"partial").unwrap();
    assert_eq!(store.latest().unwrap().unwrap(), good);
    assert_eq!(store.numbered().unwrap(), vec![(100, good.clone())]);

    // Without the pointer (crash between rename and pointer) the newest finished folder is used.
    std::fs::remove_file(dir.path().join(LATEST_FILE)).unwrap();
    assert_eq!(store.latest().unwrap().unwrap(), good);

    // A pointer at an unfinished folder is an error naming it, not a silent pick.
    std::fs::write(
        dir.path().join(LATEST_FILE),
        format!("{}\n", checkpoint_folder_name(300)),
    )
    .unwrap();
    let err = store.latest().unwrap_err().to_string();
    assert!(
        err.contains("000000000300") && err.contains("not a complete checkpoint"),
        "{err}"
    );
    std::fs::write(dir.path().join(LATEST_FILE), "../etc\n").unwrap();
    let err = store.latest().unwrap_err().to_string();
    assert!(err.contains("not a checkpoint folder name"), "{err}");

    // The next save cleans the temp folder up.
    store.save(&state(400), vec![], &config).unwrap();
    assert!(!tmp.exists());
    assert_eq!(
        store.latest().unwrap().unwrap().file_name().unwrap(),
        "000000000400"
    );
}

#[test]
fn only_the_newest_k_are_kept_and_a_repeated_step_replaces() {
    let dir = TestDir::new("ckpt_prune");
    let config = SkildConfig::default();
    let store = CheckpointStore::new(dir.path(), 2);
    for step in [10, 20, 30, 40] {
        store.save(&state(step), vec![], &config).unwrap();
    }
    let steps: Vec<u64> = store
        .numbered()
        .unwrap()
        .into_iter()
        .map(|(s, _)| s)
        .collect();
    assert_eq!(steps, [30, 40]);

    let mut later = state(40);
    later.counters.insert("ppo_updates".into(), 3);
    store.save(&later, vec![], &config).unwrap();
    let loaded = store.load_latest(&config, false).unwrap().unwrap();
    assert_eq!(loaded.state, later);
    assert_eq!(store.numbered().unwrap().len(), 2);
    let hidden = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with('.')
        })
        .count();
    assert_eq!(hidden, 0);
}

#[test]
fn bad_extra_names_are_refused() {
    let dir = TestDir::new("ckpt_extra");
    let store = CheckpointStore::new(dir.path(), 2);
    for name in ["state.json", "../x", ".hidden", ""] {
        let err = store
            .save(
                &state(1),
                vec![Extra::bytes(name, b"x")],
                &SkildConfig::default(),
            )
            .unwrap_err()
            .to_string();
        assert!(err.contains("checkpoint extra"), "{err}");
    }
}
