//! A checkpoint's small metadata (`state.json`) and the config comparison done on resume.
//!
//! state.json holds the checkpoint's env step and update counters (the learner's own state,
//! RNG streams included, is in its files beside it), the names of those files, the format
//! version and a hash of the config the run was trained with. The config itself is copied beside it (`config.toml`) so a mismatch
//! can name the differing key.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use skild_core::config::SkildConfig;

use super::error::{Result, RunDirError};

/// The checkpoint layout this code writes and reads; bump it when the layout changes.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 2;

/// The run's position at the checkpoint.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingState {
    /// Env steps taken when the checkpoint was written (names the folder).
    pub env_step: u64,
    /// Update counters by name (e.g. `dynamics_updates`, `rainbow_updates/printer`, `ppo_updates`).
    #[serde(default)]
    pub counters: BTreeMap<String, u64>,
}

/// The full state.json document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct StateFile {
    /// [`CHECKPOINT_FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// [`config_hash`] of the run's config.
    pub config_hash: String,
    /// Seconds since the Unix epoch when written.
    pub wall_time: f64,
    /// Names of the files of the run's parts in the folder.
    pub extras: Vec<String>,
    /// Whether the folder has a `digests.txt` (false in checkpoints of earlier builds).
    #[serde(default)]
    pub digests: bool,
    /// The trainer's state.
    pub training: TrainingState,
}

impl StateFile {
    /// Parse state.json: the format version is checked before the rest, so a checkpoint of
    /// another version gives a version error rather than a confusing field error.
    pub(crate) fn parse(text: &str, path: &Path) -> Result<Self> {
        let json_err = |msg: String| RunDirError::Json {
            path: path.to_path_buf(),
            msg,
        };
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| json_err(e.to_string()))?;
        let found = value
            .get("format_version")
            .and_then(serde_json::Value::as_u64)
            .ok_or_else(|| json_err("`format_version` is missing or not an integer".into()))?;
        if found != u64::from(CHECKPOINT_FORMAT_VERSION) {
            return Err(RunDirError::FormatVersion {
                path: path.to_path_buf(),
                found: found.min(u64::from(u32::MAX)) as u32,
                expected: CHECKPOINT_FORMAT_VERSION,
            });
        }
        serde_path_to_error::deserialize(value)
            .map_err(|e| json_err(format!("`{}`: {}", e.path(), e.inner())))
    }
}

/// A stable 64-bit FNV-1a hash of a config's TOML text, as 16 hex digits.
pub fn config_hash(config_toml: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in config_toml.bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// One key whose value differs between two configs.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigChange {
    /// Dotted key, e.g. `lower.gamma`.
    pub key: String,
    /// Value in the checkpoint's config (`<absent>` if the key is new).
    pub saved: String,
    /// Value in the current config (`<absent>` if the key was removed).
    pub current: String,
}

/// Every key whose value differs between two TOML configs, sorted by key. `label` names the
/// saved document in parse errors.
///
/// When both documents are valid run configs, both are first completed with this build's
/// defaults, so a key added since the run was saved is not a change: a new key's default keeps
/// the old behaviour. Otherwise the texts are compared as written.
pub fn config_changes(
    saved_toml: &str,
    current_toml: &str,
    label: &Path,
) -> Result<Vec<ConfigChange>> {
    let complete = |text: &str| SkildConfig::from_toml_str(text, "").map(|c| c.to_toml());
    if let (Ok(saved), Ok(current)) = (complete(saved_toml), complete(current_toml)) {
        return changes_as_written(&saved, &current, label);
    }
    changes_as_written(saved_toml, current_toml, label)
}

fn changes_as_written(
    saved_toml: &str,
    current_toml: &str,
    label: &Path,
) -> Result<Vec<ConfigChange>> {
    let parse = |text: &str| {
        text.parse::<toml::Table>().map_err(|e| RunDirError::Toml {
            path: label.to_path_buf(),
            msg: e.to_string(),
        })
    };
    let (mut saved, mut current) = (BTreeMap::new(), BTreeMap::new());
    flatten("", &toml::Value::Table(parse(saved_toml)?), &mut saved);
    flatten("", &toml::Value::Table(parse(current_toml)?), &mut current);
    let absent = || "<absent>".to_string();
    let keys: std::collections::BTreeSet<&String> = saved.keys().chain(current.keys()).collect();
    Ok(keys
        .into_iter()
        .filter(|k| saved.get(*k) != current.get(*k))
        .map(|k| ConfigChange {
            key: k.clone(),
            saved: saved.get(k).cloned().unwrap_or_else(absent),
            current: current.get(k).cloned().unwrap_or_else(absent),
        })
        .collect())
}

/// The error for resuming with `changes` against the config saved at `path` (`None` if there are
/// no changes): it names the first differing key with both values, and lists the others.
pub fn config_mismatch(path: &Path, changes: &[ConfigChange]) -> Option<RunDirError> {
    let (first, others) = changes.split_first()?;
    let more = match others {
        [] => String::new(),
        _ => {
            let keys: Vec<&str> = others.iter().map(|c| c.key.as_str()).collect();
            format!(" (also differing: {})", keys.join(", "))
        }
    };
    Some(RunDirError::ConfigMismatch {
        path: path.to_path_buf(),
        key: first.key.clone(),
        saved: first.saved.clone(),
        current: first.current.clone(),
        more,
    })
}

/// Dotted key → rendered leaf value.
fn flatten(prefix: &str, value: &toml::Value, out: &mut BTreeMap<String, String>) {
    match value {
        toml::Value::Table(table) => {
            for (k, v) in table {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        leaf => {
            out.insert(prefix.to_string(), leaf.to_string());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_changes_name_the_keys() {
        let saved = "[lower]\ngamma = 0.9\nlr = 0.0003\n[train]\nseed = 0\n";
        let current = "[lower]\ngamma = 0.95\nlr = 0.0003\n[train]\nseed = 0\nextra = 1\n";
        let changes = config_changes(saved, current, Path::new("c.toml")).unwrap();
        let keys: Vec<&str> = changes.iter().map(|c| c.key.as_str()).collect();
        assert_eq!(keys, ["lower.gamma", "train.extra"]);
        assert_eq!(
            (changes[0].saved.as_str(), changes[0].current.as_str()),
            ("0.9", "0.95")
        );
        assert_eq!(changes[1].saved, "<absent>");
        assert!(config_changes(saved, saved, Path::new("c.toml"))
            .unwrap()
            .is_empty());
        assert_ne!(config_hash(saved), config_hash(current));
    }

    #[test]
    fn a_key_added_since_the_run_was_saved_is_no_change_at_its_default() {
        let full = SkildConfig::default().to_toml();
        let without: String = full
            .lines()
            .filter(|l| !l.starts_with("history_min_count"))
            .map(|l| format!("{l}\n"))
            .collect();
        assert_ne!(without, full, "the test removes a real key");
        let label = Path::new("c.toml");
        assert!(config_changes(&without, &full, label).unwrap().is_empty());
        let changed = full.replace("history_min_count = 0", "history_min_count = 20");
        let changes = config_changes(&without, &changed, label).unwrap();
        assert_eq!(changes.len(), 1);
        assert_eq!(
            (
                changes[0].key.as_str(),
                changes[0].saved.as_str(),
                changes[0].current.as_str()
            ),
            ("upper.history_min_count", "0", "20")
        );
    }

    #[test]
    fn state_file_version_is_checked_first_and_fields_are_named() {
        let err = StateFile::parse(r#"{"format_version": 99, "other": 1}"#, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("format version 99")
                && err.contains(&format!("reads version {CHECKPOINT_FORMAT_VERSION}")),
            "{err}"
        );
        let text = format!(
            r#"{{"format_version":{CHECKPOINT_FORMAT_VERSION},"config_hash":"x","wall_time":1.0,
                "extras":[],"training":{{"env_step":"ten"}}}}"#
        );
        let err = StateFile::parse(&text, Path::new("s.json"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("training.env_step"), "{err}");
    }
}
