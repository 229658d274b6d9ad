//! The conformance trace format (`shared/spec/trace-format.md`, v2): one JSON episode per line.
//!
//! Reading names the line and the JSON path of any malformed field. The same types are written
//! by evaluation commands (`--record FILE`), so recorded episodes can be replayed and rendered.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// The trace format version this module reads and writes.
pub const FORMAT_VERSION: u32 = 2;

/// Errors of reading or writing a trace file.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    #[error("cannot read trace {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: field `{field}`: {msg}")]
    Malformed {
        path: PathBuf,
        line: usize,
        field: String,
        msg: String,
    },
    #[error("{path}:{line}: format_version {got} is not supported (expected {FORMAT_VERSION})")]
    Version {
        path: PathBuf,
        line: usize,
        got: u32,
    },
}

/// One factor of the flat observation as the trace describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceFactor {
    pub name: String,
    pub nvec: Vec<u32>,
    pub flat_offset: usize,
    pub flat_dim: usize,
}

/// A random draw recorded inside `step()` (drop-layer choice).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceDraw {
    /// Always `np.random.choice` in the reference traces.
    #[serde(rename = "fn")]
    pub func: String,
    pub options: Vec<i64>,
    pub result: i64,
}

/// One `step()` call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// Step index (0-based).
    pub t: usize,
    /// Action id taken.
    pub action: i64,
    /// Random draws made inside this step, in order.
    #[serde(default)]
    pub rng: Vec<TraceDraw>,
    /// Factor name → variable values after the step.
    pub obs: BTreeMap<String, Vec<i64>>,
    /// Flat one-hot observation after the step.
    pub flat_obs: Vec<i64>,
    /// Task → reward.
    pub rewards: BTreeMap<String, f64>,
    /// Task → `update_stage_checkpoint()` return (minecraft: staged reward).
    pub stage_rewards: BTreeMap<String, f64>,
    /// Task → `info["success"]`.
    pub success: BTreeMap<String, bool>,
    /// Task → `info["stage_completion"]`.
    pub stage_completion: BTreeMap<String, i64>,
    pub terminated: bool,
    pub truncated: bool,
    /// Ground-truth factor graph, N rows of N+1 0/1 entries.
    pub factor_graph: Vec<Vec<i64>>,
    /// Sparse variable graph: `[child, parent]` pairs off the identity (absent for cleaning_car).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variable_graph: Option<Vec<[i64; 2]>>,
    /// Compact state after the step (public traces only; for debugging).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<serde_json::Value>,
}

impl TraceStep {
    /// The step's recorded draw results (clamped into `u8`), to force on a replaying env
    /// ([`crate::FactoredEnv::force_draws`]).
    pub fn forced_draws(&self) -> Vec<u8> {
        self.rng
            .iter()
            .map(|d| d.result.clamp(0, 255) as u8)
            .collect()
    }
}

/// One recorded episode (one line of a trace file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceEpisode {
    pub format_version: u32,
    /// Env id (`installing_printer`, `thawing`, `cleaning_car`, `minecraft2d`).
    pub env: String,
    #[serde(default)]
    pub gym_id: Option<String>,
    /// Constructor kwargs (`room_size`, `max_steps`, `random_obj_pose`, …).
    pub settings: serde_json::Value,
    pub seed: i64,
    #[serde(default)]
    pub episode_index: usize,
    /// Tasks whose rewards are recorded; `tasks[0]` is the env's default.
    pub tasks: Vec<String>,
    pub action_names: Vec<String>,
    pub factors: Vec<TraceFactor>,
    pub flat_dim: usize,
    /// How actions were chosen (informational).
    #[serde(default)]
    pub policy: serde_json::Value,
    /// Description of the graph fields (informational).
    #[serde(default)]
    pub graph: serde_json::Value,
    /// Full simulator state after `reset()`, loadable with `FactoredEnv::set_state`.
    pub initial_state: serde_json::Value,
    /// Factor name → variable values returned by `reset()`.
    pub initial_obs: BTreeMap<String, Vec<i64>>,
    pub initial_flat_obs: Vec<i64>,
    pub steps: Vec<TraceStep>,
}

/// Parse one trace line; `path`/`line` only label errors.
pub fn parse_episode(text: &str, path: &Path, line: usize) -> Result<TraceEpisode, TraceError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let ep: TraceEpisode =
        serde_path_to_error::deserialize(de).map_err(|e| TraceError::Malformed {
            path: path.to_path_buf(),
            line,
            field: e.path().to_string(),
            msg: e.inner().to_string(),
        })?;
    if ep.format_version != FORMAT_VERSION {
        return Err(TraceError::Version {
            path: path.to_path_buf(),
            line,
            got: ep.format_version,
        });
    }
    Ok(ep)
}

/// Iterate over the episodes of a trace file, one parsed line at a time (bounded memory).
/// Blank lines are skipped; line numbers are 1-based.
pub fn read_episodes(
    path: &Path,
) -> Result<impl Iterator<Item = Result<TraceEpisode, TraceError>>, TraceError> {
    let file = std::fs::File::open(path).map_err(|source| TraceError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let path = path.to_path_buf();
    let lines = BufReader::new(file).lines().enumerate();
    Ok(lines.filter_map(move |(i, line)| match line {
        Err(source) => Some(Err(TraceError::Io {
            path: path.clone(),
            source,
        })),
        Ok(text) if text.trim().is_empty() => None,
        Ok(text) => Some(parse_episode(&text, &path, i + 1)),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_line_names_line_and_field() {
        let path = Path::new("t.jsonl");
        let err = parse_episode(r#"{"format_version":2,"env":3}"#, path, 7).unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with("t.jsonl:7: field `env`"), "{msg}");
        let err = parse_episode("not json", path, 2).unwrap_err();
        assert!(
            matches!(err, TraceError::Malformed { line: 2, .. }),
            "{err}"
        );
    }
}
