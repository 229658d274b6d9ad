//! Minecraft state JSON against the public traces (trace-format.md §10): `get_state` after
//! `set_state(initial_state)` is the trace's `initial_state`, the per-step `state` matches ours,
//! and malformed states are rejected with an error naming the field.

use serde_json::{json, Value};
use skild_envs::minecraft2d::Minecraft2d;
use skild_envs::{EnvError, FactoredEnv};
use std::io::BufRead;

fn episodes() -> Vec<Value> {
    let shared = skild_envs::find_shared_dir(env!("CARGO_MANIFEST_DIR").as_ref())
        .expect("shared/ not found");
    let file =
        std::fs::File::open(shared.join("traces/minecraft2d.jsonl")).expect("minecraft2d trace");
    std::io::BufReader::new(file)
        .lines()
        .map(|l| serde_json::from_str(&l.expect("line")).expect("json"))
        .collect()
}

/// The fields of the per-step trace `state` (a subset of `get_state`).
fn compact(state: &Value) -> Value {
    let keys = [
        "step_count",
        "agent",
        "inventory",
        "entities",
        "stage_completion_tracker",
    ];
    Value::Object(
        keys.iter()
            .map(|k| (k.to_string(), state[*k].clone()))
            .collect(),
    )
}

#[test]
fn states_follow_the_public_traces() {
    let eps = episodes();
    assert_eq!(eps.len(), 20);
    for ep in &eps {
        let mut env = Minecraft2d::new(0);
        env.set_state(&ep["initial_state"]).unwrap();
        assert_eq!(
            env.get_state(),
            ep["initial_state"],
            "episode {}: initial_state",
            ep["episode_index"]
        );
        assert_eq!(
            Minecraft2d::new(5).get_state(),
            ep["initial_state"],
            "reset layout is the fixed one"
        );
        for step in ep["steps"].as_array().unwrap() {
            env.step(step["action"].as_u64().unwrap() as usize).unwrap();
            assert_eq!(
                compact(&env.get_state()),
                step["state"],
                "episode {} step {}",
                ep["episode_index"],
                step["t"]
            );
        }
    }
}

fn field_of(err: EnvError) -> String {
    match err {
        EnvError::InvalidState { field, .. } => field,
        other => panic!("expected InvalidState, got {other:?}"),
    }
}

/// Apply `edit` to the reset state and return the field named by the resulting error.
fn rejected(edit: impl FnOnce(&mut Value)) -> String {
    let mut state = Minecraft2d::new(0).get_state();
    edit(&mut state);
    field_of(
        Minecraft2d::new(0)
            .set_state(&state)
            .expect_err("state should be rejected"),
    )
}

#[test]
fn bad_states_name_the_field() {
    assert_eq!(
        rejected(|s| s["entities"]["rock9"] = json!([1, 1])),
        "entities.rock9"
    );
    assert_eq!(
        rejected(|s| s["entities"]
            .as_object_mut()
            .unwrap()
            .remove("wood2")
            .map(drop)
            .unwrap()),
        "entities.wood2"
    );
    assert_eq!(
        rejected(|s| s["entities"]["wood2"] = json!([10, 3])),
        "entities.wood2"
    );
    assert_eq!(
        rejected(|s| s["entities"]["wood2"] = json!([9, 3])),
        "entities.wood2",
        "boundary cell"
    );
    assert_eq!(
        rejected(|s| s["entities"]["wood2"] = json!([5, 2])),
        "entities.wood2",
        "overlaps the gold"
    );
    assert_eq!(
        rejected(|s| s["entities"]["stone0"] = json!("here")),
        "entities.stone0"
    );
    assert_eq!(
        rejected(|s| s["agent"]["pos"] = json!([3, 7])),
        "agent.pos",
        "agent on the stone"
    );
    assert_eq!(
        rejected(|s| s["agent"]["pos"] = json!([0, 7])),
        "agent.pos",
        "agent on the boundary"
    );
    assert_eq!(rejected(|s| s["agent"]["dir"] = json!(4)), "agent.dir");
    assert_eq!(
        rejected(|s| s["inventory"]["diamond"] = json!(1)),
        "inventory.diamond"
    );
    assert_eq!(
        rejected(|s| s["inventory"]["stick"] = json!(4)),
        "inventory.stick"
    );
    assert_eq!(
        rejected(|s| s["inventory"]["stick"] = json!(-1)),
        "inventory.stick"
    );
    // One stick held plus three woods still on the grid could make a fourth.
    assert_eq!(
        rejected(|s| s["inventory"]["stick"] = json!(1)),
        "inventory.stick"
    );
    assert_eq!(
        rejected(|s| s["cells"][0]["kind"] = json!("gold")),
        "cells[0].kind"
    );
    assert_eq!(rejected(|s| s["cells"][0]["x"] = json!(6)), "cells[0]");
    assert_eq!(
        rejected(|s| s["cells"].as_array_mut().unwrap().truncate(3)),
        "cells"
    );
    assert_eq!(
        rejected(|s| s["walls"].as_array_mut().unwrap().truncate(3)),
        "walls"
    );
    assert_eq!(
        rejected(|s| s["recipes"]["stick"]["ingredients"]["wood"] = json!(2)),
        "recipes"
    );
    assert_eq!(rejected(|s| s["width"] = json!(16)), "width");
    assert_eq!(rejected(|s| *s = json!([1, 2])), "state");
    assert_eq!(
        field_of(
            Minecraft2d::new(0)
                .set_state(&json!({"agent": {}}))
                .unwrap_err()
        ),
        "entities"
    );
}

#[test]
fn a_state_without_the_optional_tables_loads() {
    let mut env = Minecraft2d::new(0);
    let state = json!({
        "agent": {"pos": [5, 3], "dir": 0},
        "inventory": {"gold": 0, "grass": 0, "wood": 0, "stone": 0, "stick": 0, "woodaxe": 1, "stoneaxe": 1, "rope": 0},
        "entities": {"gold": [5, 2], "rock0": [4, 2], "rock1": [5, 1], "rock2": [6, 2], "rock3": [0, 0],
                     "grass0": [3, 3], "wood0": [0, 0], "wood1": [0, 0], "wood2": [0, 0], "stone0": [0, 0],
                     "workshop": [7, 3]},
    });
    env.set_state(&state).unwrap();
    let info = env.step(4).unwrap(); // facing the gold with a stoneaxe
    assert!(info.tasks[0].success);
    assert_eq!(env.get_state()["entities"]["gold"], json!([0, 0]));
}
