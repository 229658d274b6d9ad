//! Minecraft state ↔ JSON in the trace `initial_state` form (`shared/spec/trace-format.md` §10).
//!
//! `set_state` needs `agent`, `inventory` and `entities`; the other fields are optional but must
//! agree with the env when present (`walls`, `cells`, the cookbook tables, grid size). Besides
//! positions and overlaps it checks that no inventory count can ever grow past 3 (the observation
//! holds 0..=3): a count plus everything that could still be collected/crafted into it is ≤ 3.
//! Every state reachable from the reset layout passes.

use super::world::*;
use super::{Minecraft2d, EMPTY, SPEC};
use crate::env::EnvError;
use serde_json::{json, Map, Value};

fn bad(field: impl Into<String>, why: impl Into<String>) -> EnvError {
    EnvError::InvalidState {
        env: SPEC.id,
        field: field.into(),
        why: why.into(),
    }
}

/// The state as JSON (`initial_state` form; after a reset it equals the traces' `initial_state`).
pub(super) fn to_json(env: &Minecraft2d) -> Value {
    let inventory: Map<String, Value> = (0..NUM_INVENTORY)
        .map(|s| (inventory_name(s).to_string(), json!(env.inventory[s])))
        .collect();
    let entities: Map<String, Value> = ENTITY_NAMES
        .iter()
        .zip(env.entities)
        .map(|(n, p)| (n.to_string(), json!(p)))
        .collect();
    let mut walls = Vec::new();
    let mut cells = Vec::new();
    // Row by row (y, then x), as the reference lists them.
    for y in 0..SIZE {
        for x in 0..SIZE {
            if is_boundary(x, y) {
                walls.push(json!([x, y]));
            } else if (env.cell(x, y) as usize) < NUM_ENTITIES {
                let e = env.cell(x, y) as usize;
                cells.push(json!({"x": x, "y": y, "kind": KIND_NAMES[ENTITY_KINDS[e] as usize], "name": ENTITY_NAMES[e]}));
            }
        }
    }
    let mut state = json!({
        "width": SIZE,
        "height": SIZE,
        "step_count": env.step_count,
        "agent": {"pos": env.agent, "dir": env.dir},
        "inventory": inventory,
        "entities": entities,
        "walls": walls,
        "cells": cells,
        "env_vars": {},
        "stage_completion_tracker": env.stage_completion,
    });
    if let (Value::Object(s), Value::Object(book)) = (&mut state, cookbook_json()) {
        s.extend(book);
    }
    state
}

/// The constant cookbook tables (`kinds`, `environment`, `primitives`, `recipes`, `craft_actions`).
fn cookbook_json() -> Value {
    let kind_name = |k: Kind| KIND_NAMES[k as usize];
    let mut primitives = Map::new();
    for kind in [GOLD, GRASS, WOOD, STONE] {
        let num = ENTITY_KINDS.iter().filter(|&&k| k == kind).count();
        let surround = (kind == GOLD).then(|| kind_name(ROCK));
        primitives.insert(
            kind_name(kind).into(),
            json!({"num": num, "require": required_tool(kind).map(kind_name), "surround": surround}),
        );
    }
    let mut recipes = Map::new();
    for r in &RECIPES {
        let ingredients: Map<String, Value> = r
            .ingredients
            .iter()
            .map(|&(k, n)| (kind_name(k).into(), json!(n)))
            .collect();
        recipes.insert(
            kind_name(r.output).into(),
            json!({"ingredients": ingredients, "at": "workshop", "yield": 1}),
        );
    }
    json!({
        "kinds": KIND_NAMES,
        "environment": {"rock": {"require": required_tool(ROCK).map(kind_name), "consume": false}},
        "primitives": primitives,
        "recipes": recipes,
        "craft_actions": RECIPES.iter().map(|r| kind_name(r.output)).collect::<Vec<_>>(),
    })
}

fn get<'a>(obj: &'a Map<String, Value>, key: &str, path: &str) -> Result<&'a Value, EnvError> {
    obj.get(key).ok_or_else(|| bad(path, "missing"))
}

fn as_object<'a>(v: &'a Value, path: &str) -> Result<&'a Map<String, Value>, EnvError> {
    v.as_object()
        .ok_or_else(|| bad(path, format!("expected an object, got {v}")))
}

/// A non-negative integer ≤ `max`.
fn as_int(v: &Value, path: &str, max: u64) -> Result<u64, EnvError> {
    match v.as_u64() {
        Some(n) if n <= max => Ok(n),
        _ => Err(bad(
            path,
            format!("expected an integer in 0..={max}, got {v}"),
        )),
    }
}

/// `[x, y]` inside the 10×10 grid.
fn as_pos(v: &Value, path: &str) -> Result<[u8; 2], EnvError> {
    match v.as_array().map(Vec::as_slice) {
        Some([x, y]) => Ok([
            as_int(x, path, SIZE as u64 - 1)? as u8,
            as_int(y, path, SIZE as u64 - 1)? as u8,
        ]),
        _ => Err(bad(path, format!("expected [x, y], got {v}"))),
    }
}

/// Reject keys not in `known`.
fn no_unknown_keys(obj: &Map<String, Value>, known: &[&str], path: &str) -> Result<(), EnvError> {
    match obj.keys().find(|k| !known.contains(&k.as_str())) {
        Some(k) => Err(bad(
            format!("{path}.{k}"),
            format!("unknown name; expected one of {}", known.join(", ")),
        )),
        None => Ok(()),
    }
}

/// Parse and validate a state (see the module doc).
pub(super) fn from_json(state: &Value) -> Result<Minecraft2d, EnvError> {
    let root = as_object(state, "state")?;
    for key in ["width", "height"] {
        if let Some(v) = root.get(key) {
            if v.as_u64() != Some(SIZE as u64) {
                return Err(bad(key, format!("this env is {SIZE}×{SIZE}, got {v}")));
            }
        }
    }
    let mut env = Minecraft2d::new(0);
    if let Some(v) = root.get("step_count") {
        // Any count: stepping past the horizon is allowed (truncated stays true).
        env.step_count = as_int(v, "step_count", u32::MAX as u64)? as u32;
    }
    if let Some(v) = root.get("stage_completion_tracker") {
        env.stage_completion = as_int(v, "stage_completion_tracker", 5)? as u8;
    }

    let entities = as_object(get(root, "entities", "entities")?, "entities")?;
    no_unknown_keys(entities, &ENTITY_NAMES, "entities")?;
    for (e, name) in ENTITY_NAMES.iter().enumerate() {
        let path = format!("entities.{name}");
        let pos = as_pos(get(entities, name, &path)?, &path)?;
        if pos != [0, 0] && is_boundary(pos[0], pos[1]) {
            return Err(bad(
                path,
                format!("{pos:?} is a boundary cell ([0, 0] means gone)"),
            ));
        }
        if let Some(other) = env.entities[..e]
            .iter()
            .position(|&p| p == pos && pos != [0, 0])
        {
            return Err(bad(
                path,
                format!("{pos:?} is already taken by {}", ENTITY_NAMES[other]),
            ));
        }
        env.entities[e] = pos;
    }
    env.rebuild_grid();

    let agent = as_object(get(root, "agent", "agent")?, "agent")?;
    no_unknown_keys(agent, &["pos", "dir"], "agent")?;
    env.agent = as_pos(get(agent, "pos", "agent.pos")?, "agent.pos")?;
    let [ax, ay] = env.agent;
    match env.cell(ax, ay) {
        EMPTY => {}
        e if (e as usize) < NUM_ENTITIES => {
            return Err(bad(
                "agent.pos",
                format!(
                    "{:?} is occupied by {}",
                    env.agent, ENTITY_NAMES[e as usize]
                ),
            ))
        }
        _ => {
            return Err(bad(
                "agent.pos",
                format!("{:?} is a boundary cell", env.agent),
            ))
        }
    }
    env.dir = as_int(get(agent, "dir", "agent.dir")?, "agent.dir", 3)? as u8;

    let inventory = as_object(get(root, "inventory", "inventory")?, "inventory")?;
    let slot_names: Vec<&str> = (0..NUM_INVENTORY).map(inventory_name).collect();
    no_unknown_keys(inventory, &slot_names, "inventory")?;
    for (s, name) in slot_names.iter().enumerate() {
        let path = format!("inventory.{name}");
        env.inventory[s] = as_int(get(inventory, name, &path)?, &path, MAX_COUNT as u64)? as u8;
    }
    check_counts_stay_observable(&env)?;

    if let Some(v) = root.get("walls") {
        check_walls(v)?;
    }
    if let Some(v) = root.get("cells") {
        check_cells(&env, v)?;
    }
    let book = cookbook_json();
    for key in [
        "kinds",
        "environment",
        "primitives",
        "recipes",
        "craft_actions",
    ] {
        if let Some(v) = root.get(key) {
            if Some(v) != book.get(key) {
                return Err(bad(
                    key,
                    format!(
                        "does not match the gold recipe: expected {}, got {v}",
                        book[key]
                    ),
                ));
            }
        }
    }
    if let Some(v) = root.get("env_vars") {
        if as_object(v, "env_vars")?.keys().next().is_some() {
            return Err(bad(
                "env_vars",
                format!("minecraft2d has no env variables, got {v}"),
            ));
        }
    }
    Ok(env)
}

/// Each count plus what could still flow into it (collecting, crafting) must stay ≤ 3.
fn check_counts_stay_observable(env: &Minecraft2d) -> Result<(), EnvError> {
    let on_grid = |kind: Kind| {
        ENTITY_KINDS
            .iter()
            .zip(env.entities)
            .filter(|&(&k, p)| k == kind && p != [0, 0])
            .count() as u8
    };
    let held = |kind: Kind| env.inventory[inventory_slot(kind)];
    let obtainable = |kind: Kind| held(kind) + on_grid(kind);
    for kind in GOLD..=ROPE {
        let more = match kind {
            STICK | WOODAXE => obtainable(WOOD), // every stick / woodaxe consumes a wood
            STONEAXE => obtainable(STONE),
            ROPE => obtainable(GRASS),
            _ => on_grid(kind),
        };
        if held(kind) + more > MAX_COUNT {
            return Err(bad(
                format!("inventory.{}", KIND_NAMES[kind as usize]),
                format!("{} held + up to {more} more obtainable exceeds the observable maximum {MAX_COUNT}", held(kind)),
            ));
        }
    }
    Ok(())
}

/// `walls` must be exactly the border cells.
fn check_walls(v: &Value) -> Result<(), EnvError> {
    let list = v
        .as_array()
        .ok_or_else(|| bad("walls", format!("expected a list of [x, y], got {v}")))?;
    let mut seen = [false; (SIZE as usize) * (SIZE as usize)];
    for (i, w) in list.iter().enumerate() {
        let [x, y] = as_pos(w, &format!("walls[{i}]"))?;
        if !is_boundary(x, y) {
            return Err(bad(
                format!("walls[{i}]"),
                format!("[{x}, {y}] is not a border cell"),
            ));
        }
        seen[x as usize * SIZE as usize + y as usize] = true;
    }
    let border = (0..SIZE)
        .flat_map(|x| (0..SIZE).map(move |y| (x, y)))
        .filter(|&(x, y)| is_boundary(x, y));
    if let Some((x, y)) = border
        .clone()
        .find(|&(x, y)| !seen[x as usize * SIZE as usize + y as usize])
    {
        return Err(bad("walls", format!("border cell [{x}, {y}] is missing")));
    }
    Ok(())
}

/// `cells` must list exactly the entities still on the grid, with their kind and position.
fn check_cells(env: &Minecraft2d, v: &Value) -> Result<(), EnvError> {
    let list = v
        .as_array()
        .ok_or_else(|| bad("cells", format!("expected a list of cells, got {v}")))?;
    let mut listed = [false; NUM_ENTITIES];
    for (i, c) in list.iter().enumerate() {
        let path = format!("cells[{i}]");
        let cell = as_object(c, &path)?;
        let name = get(cell, "name", &format!("{path}.name"))?;
        let e = ENTITY_NAMES
            .iter()
            .position(|n| name.as_str() == Some(n))
            .ok_or_else(|| bad(format!("{path}.name"), format!("unknown entity {name}")))?;
        let kind = get(cell, "kind", &format!("{path}.kind"))?;
        let expected_kind = KIND_NAMES[ENTITY_KINDS[e] as usize];
        if kind.as_str() != Some(expected_kind) {
            return Err(bad(
                format!("{path}.kind"),
                format!("{} is a {expected_kind}, got {kind}", ENTITY_NAMES[e]),
            ));
        }
        let x = as_int(
            get(cell, "x", &format!("{path}.x"))?,
            &format!("{path}.x"),
            SIZE as u64 - 1,
        )? as u8;
        let y = as_int(
            get(cell, "y", &format!("{path}.y"))?,
            &format!("{path}.y"),
            SIZE as u64 - 1,
        )? as u8;
        if env.entities[e] != [x, y] || [x, y] == [0, 0] {
            return Err(bad(
                path,
                format!(
                    "{} at [{x}, {y}] but entities says {:?}",
                    ENTITY_NAMES[e], env.entities[e]
                ),
            ));
        }
        if std::mem::replace(&mut listed[e], true) {
            return Err(bad(path, format!("{} listed twice", ENTITY_NAMES[e])));
        }
    }
    if let Some(e) = (0..NUM_ENTITIES).find(|&e| !listed[e] && env.entities[e] != [0, 0]) {
        return Err(bad(
            "cells",
            format!("{} at {:?} is missing", ENTITY_NAMES[e], env.entities[e]),
        ));
    }
    Ok(())
}
