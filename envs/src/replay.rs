//! Conformance replay: play recorded reference episodes through our envs and compare every
//! observation, every task's reward/success/stage fields, done flags, random draws and the
//! ground-truth graphs (`shared/spec/trace-format.md` §8, §10).

use crate::env::{EnvError, FactoredEnv};
use crate::graph::Graph;
use crate::registry::make_env;
use crate::spec::EnvSpec;
use crate::trace::{read_episodes, TraceEpisode, TraceError, TraceStep};
use std::fmt;
use std::path::Path;

/// Errors that stop a replay (as opposed to a [`Mismatch`], which is a finding).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Trace(#[from] TraceError),
    #[error("episode {episode}: {source}")]
    Env { episode: usize, source: EnvError },
    #[error("episode {episode}: trace field `{field}` does not describe env {env}: trace has {got}, env has {expected}")]
    SpecMismatch {
        episode: usize,
        env: &'static str,
        field: &'static str,
        expected: String,
        got: String,
    },
}

/// The first difference found in an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// Step index `t`, or `None` for the initial observation.
    pub step: Option<usize>,
    /// What differs, e.g. `obs[rag]`, `rewards[clean_car]`, `factor_graph row rag`.
    pub what: String,
    /// The trace's (reference) value.
    pub expected: String,
    /// Our value.
    pub got: String,
}

impl fmt::Display for Mismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.step {
            Some(t) => write!(f, "step {t}")?,
            None => write!(f, "initial state")?,
        }
        write!(
            f,
            ": {}: reference {} , ours {}",
            self.what, self.expected, self.got
        )
    }
}

/// Outcome of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    pub episode_index: usize,
    pub seed: i64,
    /// Steps compared before the first mismatch (all of them if none).
    pub steps_checked: usize,
    pub mismatch: Option<Mismatch>,
}

/// Outcome of a whole trace file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplayReport {
    pub episodes: Vec<EpisodeResult>,
}

impl ReplayReport {
    /// Number of episodes without mismatch.
    pub fn matched(&self) -> usize {
        self.episodes
            .iter()
            .filter(|e| e.mismatch.is_none())
            .count()
    }

    /// The first mismatching episode, if any.
    pub fn first_mismatch(&self) -> Option<&EpisodeResult> {
        self.episodes.iter().find(|e| e.mismatch.is_some())
    }
}

/// Replay every episode of a trace file.
pub fn replay_file(path: &Path) -> Result<ReplayReport, ReplayError> {
    let mut report = ReplayReport::default();
    for ep in read_episodes(path)? {
        report.episodes.push(replay_episode(&ep?)?);
    }
    Ok(report)
}

/// Replay one episode from its `initial_state`.
pub fn replay_episode(ep: &TraceEpisode) -> Result<EpisodeResult, ReplayError> {
    let episode = ep.episode_index;
    let env_err = |source| ReplayError::Env { episode, source };
    let mut env = make_env(&ep.env, 0).map_err(env_err)?;
    let spec = env.spec();
    check_spec(ep, spec)?;
    env.set_state(&ep.initial_state).map_err(env_err)?;
    let mut result = EpisodeResult {
        episode_index: episode,
        seed: ep.seed,
        steps_checked: 0,
        mismatch: None,
    };
    let mut vars = vec![0u8; spec.num_vars()];
    env.observe(&mut vars);
    if let Some(m) = compare_obs(spec, &vars, &ep.initial_obs, &ep.initial_flat_obs) {
        result.mismatch = Some(Mismatch { step: None, ..m });
        return Ok(result);
    }
    for step in &ep.steps {
        if let Some(m) = replay_step(env.as_mut(), spec, ep, step, &mut vars).map_err(env_err)? {
            result.mismatch = Some(Mismatch {
                step: Some(step.t),
                ..m
            });
            return Ok(result);
        }
        result.steps_checked += 1;
    }
    Ok(result)
}

fn check_spec(ep: &TraceEpisode, spec: &'static EnvSpec) -> Result<(), ReplayError> {
    let mismatch = |field, expected: String, got: String| ReplayError::SpecMismatch {
        episode: ep.episode_index,
        env: spec.id,
        field,
        expected,
        got,
    };
    let same_names = |field, ours: &[&str], theirs: &[String]| {
        let theirs: Vec<&str> = theirs.iter().map(String::as_str).collect();
        if theirs == ours {
            Ok(())
        } else {
            Err(mismatch(field, format!("{ours:?}"), format!("{theirs:?}")))
        }
    };
    same_names("tasks", spec.tasks, &ep.tasks)?;
    same_names("action_names", spec.action_names, &ep.action_names)?;
    let ours: Vec<(&str, Vec<u32>)> = spec
        .factors
        .iter()
        .map(|f| (f.name, f.nvec.iter().map(|&n| n as u32).collect()))
        .collect();
    let theirs: Vec<(&str, Vec<u32>)> = ep
        .factors
        .iter()
        .map(|f| (f.name.as_str(), f.nvec.clone()))
        .collect();
    if ours != theirs {
        return Err(mismatch(
            "factors",
            format!("{ours:?}"),
            format!("{theirs:?}"),
        ));
    }
    let max_steps = ep.settings.get("max_steps").and_then(|v| v.as_u64());
    if max_steps != Some(spec.horizon as u64) {
        return Err(mismatch(
            "settings.max_steps",
            spec.horizon.to_string(),
            format!("{max_steps:?}"),
        ));
    }
    Ok(())
}

/// Apply one trace step and compare; `Ok(Some(_))` is a finding, `Err` a replay failure.
fn replay_step(
    env: &mut dyn FactoredEnv,
    spec: &'static EnvSpec,
    ep: &TraceEpisode,
    step: &TraceStep,
    vars: &mut [u8],
) -> Result<Option<Mismatch>, EnvError> {
    let found = |what: String, expected: String, got: String| {
        Ok(Some(Mismatch {
            step: None,
            what,
            expected,
            got,
        }))
    };
    env.force_draws(&step.forced_draws());
    let action = usize::try_from(step.action).map_err(|_| EnvError::InvalidAction {
        env: spec.id,
        action: usize::MAX,
        num_actions: spec.num_actions(),
    })?;
    let info = env.step(action)?;

    let draws: Vec<(Vec<i64>, i64)> = env
        .last_draws()
        .iter()
        .map(|d| {
            (
                d.options().iter().map(|&o| o as i64).collect(),
                d.result as i64,
            )
        })
        .collect();
    let recorded: Vec<(Vec<i64>, i64)> = step
        .rng
        .iter()
        .map(|d| (d.options.clone(), d.result))
        .collect();
    if draws != recorded {
        return found(
            "rng draws (options, result)".into(),
            format!("{recorded:?}"),
            format!("{draws:?}"),
        );
    }

    env.observe(vars);
    if let Some(m) = compare_obs(spec, vars, &step.obs, &step.flat_obs) {
        return Ok(Some(m));
    }

    for (k, task) in ep.tasks.iter().enumerate() {
        let ours = info.tasks[k];
        let reward = step.rewards.get(task).copied();
        if reward != Some(ours.reward as f64) {
            return found(
                format!("rewards[{task}]"),
                format!("{reward:?}"),
                ours.reward.to_string(),
            );
        }
        let success = step.success.get(task).copied();
        if success != Some(ours.success) {
            return found(
                format!("success[{task}]"),
                format!("{success:?}"),
                ours.success.to_string(),
            );
        }
        let stage = step.stage_rewards.get(task).copied();
        if stage.is_none_or(|s| (s - ours.stage_reward as f64).abs() > 1e-6) {
            return found(
                format!("stage_rewards[{task}]"),
                format!("{stage:?}"),
                ours.stage_reward.to_string(),
            );
        }
        let completion = step.stage_completion.get(task).copied();
        if completion != Some(ours.stage_completion as i64) {
            return found(
                format!("stage_completion[{task}]"),
                format!("{completion:?}"),
                ours.stage_completion.to_string(),
            );
        }
    }
    if step.terminated != info.terminated {
        return found(
            "terminated".into(),
            step.terminated.to_string(),
            info.terminated.to_string(),
        );
    }
    if step.truncated != info.truncated {
        return found(
            "truncated".into(),
            step.truncated.to_string(),
            info.truncated.to_string(),
        );
    }

    let names = spec.factor_names();
    let expected = match Graph::from_matrix(&step.factor_graph) {
        Ok(g) if g.num_factors() == spec.num_factors() => g,
        _ => {
            return found(
                "factor_graph shape".into(),
                format!("{:?}", step.factor_graph),
                format!("{:?}", info.graph),
            )
        }
    };
    for i in 0..spec.num_factors() {
        if expected.row(i) != info.graph.row(i) {
            return found(
                format!("factor_graph row {}", names[i]),
                expected.graph_row(i).to_text(&names),
                info.graph.graph_row(i).to_text(&names),
            );
        }
    }

    if let (Some(pairs), Some(rows)) = (&step.variable_graph, env.variable_graph()) {
        let ours = variable_pairs(&rows);
        let mut theirs: Vec<[i64; 2]> = pairs.clone();
        theirs.sort_unstable();
        if ours != theirs {
            return found(
                "variable_graph [child, parent] pairs".into(),
                format!("{theirs:?}"),
                format!("{ours:?}"),
            );
        }
    } else if step.variable_graph.is_some() != env.variable_graph().is_some() {
        return found(
            "variable_graph presence".into(),
            step.variable_graph.is_some().to_string(),
            env.variable_graph().is_some().to_string(),
        );
    }
    Ok(None)
}

/// Off-identity `[child, parent]` pairs of a variable graph, sorted (the trace's sparse form).
pub(crate) fn variable_pairs(rows: &[u64]) -> Vec<[i64; 2]> {
    let mut pairs = Vec::new();
    for (child, &bits) in rows.iter().enumerate() {
        for parent in 0..64 {
            if bits >> parent & 1 == 1 && parent != child {
                pairs.push([child as i64, parent as i64]);
            }
        }
    }
    pairs
}

/// Compare our compact observation with the trace's per-factor dict and flat vector.
fn compare_obs(
    spec: &EnvSpec,
    vars: &[u8],
    obs: &std::collections::BTreeMap<String, Vec<i64>>,
    flat: &[i64],
) -> Option<Mismatch> {
    for (i, f) in spec.factors.iter().enumerate() {
        let ours: Vec<i64> = vars[spec.var_range(i)].iter().map(|&v| v as i64).collect();
        if obs.get(f.name) != Some(&ours) {
            return Some(Mismatch {
                step: None,
                what: format!("obs[{}]", f.name),
                expected: format!("{:?}", obs.get(f.name)),
                got: format!("{ours:?}"),
            });
        }
    }
    let mut one_hot = vec![0f32; spec.flat_dim()];
    spec.one_hot_into(vars, &mut one_hot);
    let ours: Vec<i64> = one_hot.iter().map(|&x| x as i64).collect();
    if ours != flat {
        let at = ours
            .iter()
            .zip(flat)
            .position(|(a, b)| a != b)
            .unwrap_or(ours.len().min(flat.len()));
        return Some(Mismatch {
            step: None,
            what: format!(
                "flat_obs (first difference at index {at}, lengths {} vs {})",
                flat.len(),
                ours.len()
            ),
            expected: format!("{:?}", flat.get(at)),
            got: format!("{:?}", ours.get(at)),
        });
    }
    None
}
