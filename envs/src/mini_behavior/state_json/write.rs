//! The state as trace `initial_state` JSON (plus the current step count and checkpoints).

use super::name_or_null;
use crate::mini_behavior::checkpoints::Checkpoints;
use crate::mini_behavior::grid::{cell, World, NONE};
use crate::mini_behavior::schema::StateKind;
use crate::spec::EnvSpec;
use serde_json::{json, Map, Value};

/// The state in trace `initial_state` form (plus the current step count and checkpoints).
pub fn write_state(spec: &EnvSpec, w: &World, ckpt: &Checkpoints, env_vars: &[bool; 2]) -> Value {
    let schema = w.schema;
    let mut carrying: Vec<&str> = (0..schema.objs.len())
        .filter(|&o| !schema.objs[o].furniture && w.held(o as u8))
        .map(|o| schema.objs[o].name)
        .collect();
    carrying.sort_unstable();
    let objects: Vec<Value> = schema
        .objs
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let o = &w.objs[i];
            let mut states = Map::new();
            for (k, st) in s.states.iter().enumerate() {
                let v = match st.kind {
                    StateKind::Bool => json!(o.states[k] != 0),
                    StateKind::Level => json!(o.states[k]),
                };
                states.insert(st.name.to_string(), v);
            }
            let mut m = json!({
                "name": s.name, "type": s.ty, "furniture": s.furniture, "width": s.width, "height": s.height,
                "cur_pos": [o.x, o.y], "can_contain": s.can_contain, "can_overlap": false,
                "can_seebehind": s.can_seebehind, "inside_of": name_or_null(schema, o.inside),
                "contains": name_or_null(schema, o.contains), "states": states,
                "properties": s.properties, "actions": s.actions,
            });
            if s.furniture {
                let all: Vec<[u8; 2]> = (0..s.width).flat_map(|dx| (0..s.height).map(move |dy| [o.x + dx, o.y + dy])).collect();
                m["all_pos"] = json!(all);
                m["dims"] = json!(s.dims);
            } else {
                m["dim"] = if o.dim == NONE { Value::Null } else { json!(o.dim) };
            }
            m
        })
        .collect();
    let mut walls = Vec::new();
    let mut cells = Vec::new();
    for y in 0..w.height {
        for x in 0..w.width {
            let c = cell(x, y);
            if w.is_border(x, y) {
                walls.push(json!([x, y]));
            } else if !w.cell_empty(c) {
                let dims: Vec<Value> = (0..3)
                    .map(|l| {
                        json!([
                            name_or_null(schema, w.furn[c][l]),
                            name_or_null(schema, w.slot[c][l])
                        ])
                    })
                    .collect();
                cells.push(json!({"x": x, "y": y, "dims": dims}));
            }
        }
    }
    let mut vars = Map::new();
    for (k, name) in schema.env_vars.iter().enumerate() {
        vars.insert(name.to_string(), json!(env_vars[k]));
    }
    let mut flags = Map::new();
    let mut tracker = Map::new();
    for (t, task) in spec.tasks.iter().enumerate() {
        let m: Map<String, Value> = schema
            .checkpoints
            .iter()
            .enumerate()
            .map(|(k, c)| (c.to_string(), json!(ckpt.get(t, k))))
            .collect();
        flags.insert(task.to_string(), Value::Object(m));
        tracker.insert(task.to_string(), json!(ckpt.tracker[t]));
    }
    json!({
        "width": w.width, "height": w.height, "step_count": w.step_count,
        "agent": {"pos": [w.agent_x, w.agent_y], "dir": w.agent_dir, "carrying": carrying},
        "objects": objects, "walls": walls, "cells": cells, "env_vars": vars,
        "stage_checkpoints": flags, "stage_completion_tracker": tracker,
    })
}
