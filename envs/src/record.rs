//! Recording episodes in the trace format (`shared/spec/trace-format.md` v2), for the evaluation
//! commands' `--record FILE`: the written episodes replay with `skild env replay` and render
//! with `skild env render --trace`.
//!
//! An episode is recorded by playing it again: a fresh env reset with the episode's own reset
//! seed (envs are deterministic given it, draws included) steps through the same actions while
//! every trace field is read off it. So a recording needs only (reset seed, actions), which the
//! caller collects cheaply while the policy acts in the vectorised envs.

use std::collections::BTreeMap;

use crate::env::{EnvError, FactoredEnv, StepInfo};
use crate::registry::make_env;
use crate::spec::EnvSpec;
use crate::trace::{TraceDraw, TraceEpisode, TraceFactor, TraceStep, FORMAT_VERSION};

/// Play `actions` from a reset with `reset_seed` in a fresh `env_id` env and return the episode
/// as a trace. `policy` describes how the actions were chosen (informational, stored as is).
pub fn record_episode(
    env_id: &str,
    reset_seed: u64,
    actions: &[u32],
    episode_index: usize,
    policy: serde_json::Value,
) -> Result<TraceEpisode, EnvError> {
    let mut env = make_env(env_id, reset_seed)?;
    env.reset(reset_seed);
    let spec = env.spec();
    let initial_state = env.get_state();
    let mut vars = vec![0u8; spec.num_vars()];
    env.observe(&mut vars);
    let (initial_obs, initial_flat_obs) = observation(spec, &vars);
    let mut steps = Vec::with_capacity(actions.len());
    for (t, &action) in actions.iter().enumerate() {
        let info = env.step(action as usize)?;
        env.observe(&mut vars);
        steps.push(trace_step(env.as_ref(), spec, t, action, &info, &vars));
    }
    let room = initial_state.get("width").cloned();
    Ok(TraceEpisode {
        format_version: FORMAT_VERSION,
        env: spec.id.to_string(),
        gym_id: (spec.id != "minecraft2d").then(|| format!("MiniGrid-{}-v0", spec.id)),
        settings: serde_json::json!({
            "room_size": room,
            "max_steps": spec.horizon,
            "use_stage_reward": false,
            "discrete_obs": true,
            "random_obj_pose": false,
            "evaluate_graph": true,
        }),
        seed: reset_seed as i64,
        episode_index,
        tasks: spec.tasks.iter().map(|t| t.to_string()).collect(),
        action_names: spec.action_names.iter().map(|a| a.to_string()).collect(),
        factors: factors(spec),
        flat_dim: spec.flat_dim(),
        policy,
        graph: serde_json::json!({
            "factor_graph": "N rows (next-state factor) of N+1 0/1 entries (parent factors, then the action)",
            "num_variables": spec.num_vars(),
        }),
        initial_state,
        initial_obs,
        initial_flat_obs,
        steps,
    })
}

fn factors(spec: &EnvSpec) -> Vec<TraceFactor> {
    (0..spec.num_factors())
        .map(|i| {
            let f = &spec.factors[i];
            let flat = spec.flat_range(i);
            TraceFactor {
                name: f.name.to_string(),
                nvec: f.nvec.iter().map(|&n| n as u32).collect(),
                flat_offset: flat.start,
                flat_dim: flat.len(),
            }
        })
        .collect()
}

/// The per-factor dict and the flat one-hot vector of a compact observation.
fn observation(spec: &EnvSpec, vars: &[u8]) -> (BTreeMap<String, Vec<i64>>, Vec<i64>) {
    let dict = (0..spec.num_factors())
        .map(|i| {
            let values = vars[spec.var_range(i)].iter().map(|&v| v as i64).collect();
            (spec.factors[i].name.to_string(), values)
        })
        .collect();
    let mut flat = vec![0f32; spec.flat_dim()];
    spec.one_hot_into(vars, &mut flat);
    (dict, flat.iter().map(|&x| x as i64).collect())
}

fn trace_step(
    env: &dyn FactoredEnv,
    spec: &EnvSpec,
    t: usize,
    action: u32,
    info: &StepInfo,
    vars: &[u8],
) -> TraceStep {
    let (obs, flat_obs) = observation(spec, vars);
    let tasks = &info.tasks[..spec.tasks.len()];
    let names = || spec.tasks.iter().map(|t| t.to_string());
    TraceStep {
        t,
        action: action as i64,
        rng: env
            .last_draws()
            .iter()
            .map(|d| TraceDraw {
                func: "np.random.choice".into(),
                options: d.options().iter().map(|&o| o as i64).collect(),
                result: d.result as i64,
            })
            .collect(),
        obs,
        flat_obs,
        rewards: names().zip(tasks.iter().map(|o| o.reward as f64)).collect(),
        stage_rewards: names()
            .zip(tasks.iter().map(|o| o.stage_reward as f64))
            .collect(),
        success: names().zip(tasks.iter().map(|o| o.success)).collect(),
        stage_completion: names()
            .zip(tasks.iter().map(|o| o.stage_completion as i64))
            .collect(),
        terminated: info.terminated,
        truncated: info.truncated,
        factor_graph: info
            .graph
            .to_matrix()
            .into_iter()
            .map(|row| row.into_iter().map(i64::from).collect())
            .collect(),
        variable_graph: env
            .variable_graph()
            .map(|rows| crate::replay::variable_pairs(&rows)),
        state: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::replay_episode;
    use crate::vec_env::AnyVecEnv;
    use crate::ENV_IDS;

    /// Pseudo-random actions (splitmix64), so the episodes interact with objects.
    fn actions(n: usize, num_actions: usize, salt: u64) -> Vec<u32> {
        (0..n as u64)
            .map(|i| {
                let mut z = (i ^ salt << 32).wrapping_add(0x9E37_79B9_7F4A_7C15);
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                ((z ^ (z >> 31)) % num_actions as u64) as u32
            })
            .collect()
    }

    #[test]
    fn recorded_episodes_replay_without_a_mismatch_in_every_env() {
        for id in ENV_IDS {
            let spec = crate::spec_of(id).unwrap();
            let acts = actions(spec.horizon as usize, spec.num_actions(), 3);
            let ep = record_episode(id, 42, &acts, 0, serde_json::json!({"kind": "test"})).unwrap();
            assert_eq!(ep.steps.len(), spec.horizon as usize);
            assert!(ep.steps.last().unwrap().truncated, "{id}");
            // Through the JSON text, as a file would carry it.
            let text = serde_json::to_string(&ep).unwrap();
            let back = crate::trace::parse_episode(&text, std::path::Path::new("rec"), 1).unwrap();
            let result = replay_episode(&back).unwrap();
            assert!(result.mismatch.is_none(), "{id}: {:?}", result.mismatch);
        }
    }

    #[test]
    fn a_recording_is_the_episode_the_vectorised_env_played() {
        let id = "cleaning_car";
        let spec = crate::spec_of(id).unwrap();
        let mut venv = AnyVecEnv::new(id, 2, 7).unwrap();
        let seed = venv.current_episode_seed(1);
        let acts = actions(spec.horizon as usize, spec.num_actions(), 9);
        let mut seen = vec![];
        for &a in &acts {
            venv.step(&[0, a]).unwrap();
            let v = spec.num_vars();
            seen.push(venv.next_obs()[v..2 * v].to_vec());
        }
        let ep = record_episode(id, seed, &acts, 0, serde_json::Value::Null).unwrap();
        for (t, step) in ep.steps.iter().enumerate() {
            let ours: Vec<i64> = seen[t].iter().map(|&x| x as i64).collect();
            let recorded: Vec<i64> = spec
                .factor_names()
                .iter()
                .flat_map(|n| step.obs[*n].clone())
                .collect();
            assert_eq!(recorded, ours, "step {t}");
        }
    }
}
