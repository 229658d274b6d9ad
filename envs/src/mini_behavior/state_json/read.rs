//! Parse and validate a trace `initial_state` (or a `get_state` result): walls, objects,
//! cells, agent, env variables and checkpoints, each checked against the env's schema.

use super::{join, name_or_null, Check, LoadedState};
use crate::env::EnvError;
use crate::mini_behavior::checkpoints::Checkpoints;
use crate::mini_behavior::grid::{cell, World, MAX_CELLS, MAX_OBJS, NONE};
use crate::mini_behavior::schema::{EnvSchema, StateKind};
use crate::spec::EnvSpec;
use serde_json::{json, Value};

/// Parse and validate a state written by [`write_state`] or a trace's `initial_state`.
pub fn read_state(
    spec: &EnvSpec,
    schema: &'static EnvSchema,
    v: &Value,
) -> Result<LoadedState, EnvError> {
    let ck = Check { env: spec.id };
    let max_x = spec.factors[0].nvec[0] as i64;
    let max_y = spec.factors[0].nvec[1] as i64;
    let width = ck.int(ck.get(v, "width", "")?, "width", max_x)?;
    let height = ck.int(ck.get(v, "height", "")?, "height", max_y)?;
    if width < 3 || height < 3 {
        return Err(ck.err("width", format!("grid {width}x{height} has no interior")));
    }
    let mut w = World::empty(schema, width as u8, height as u8);
    // past the horizon is allowed: the reference keeps stepping (truncated stays true)
    w.step_count = ck.int(ck.get(v, "step_count", "")?, "step_count", u32::MAX as i64)? as u32;

    // walls: exactly the border
    let walls = ck.array(ck.get(v, "walls", "")?, "walls")?;
    let mut seen = [false; MAX_CELLS];
    for (i, p) in walls.iter().enumerate() {
        let path = format!("walls[{i}]");
        let (x, y) = ck.pos(p, &path)?;
        if x as i64 >= width || y as i64 >= height || !w.is_border(x, y) {
            return Err(ck.err(
                path,
                format!("({x}, {y}) is not a border cell: only the border holds walls"),
            ));
        }
        if std::mem::replace(&mut seen[cell(x, y)], true) {
            return Err(ck.err(path, format!("wall ({x}, {y}) listed twice")));
        }
    }
    let border = 2 * (width + height) as usize - 4;
    if walls.len() != border {
        return Err(ck.err(
            "walls",
            format!("{} walls listed, the border has {border}", walls.len()),
        ));
    }

    read_objects(&ck, schema, v, &mut w)?;
    read_cells(&ck, schema, v, &mut w)?;
    read_agent(&ck, schema, v, &mut w)?;

    let mut env_vars = [false; 2];
    let vars = ck.object(ck.get(v, "env_vars", "")?, "env_vars")?;
    for key in vars.keys() {
        if !schema.env_vars.contains(&key.as_str()) {
            return Err(ck.err(format!("env_vars.{key}"), "unknown env variable"));
        }
    }
    for (k, name) in schema.env_vars.iter().enumerate() {
        env_vars[k] = ck.boolean(
            ck.get(&Value::Object(vars.clone()), name, "env_vars")?,
            &format!("env_vars.{name}"),
        )?;
    }

    let ckpt = read_checkpoints(&ck, spec, schema, v)?;
    Ok(LoadedState {
        world: w,
        ckpt,
        env_vars,
    })
}

fn read_objects(
    ck: &Check,
    schema: &'static EnvSchema,
    v: &Value,
    w: &mut World,
) -> Result<(), EnvError> {
    let objs = ck.array(ck.get(v, "objects", "")?, "objects")?;
    if objs.len() != schema.objs.len() {
        return Err(ck.err(
            "objects",
            format!(
                "{} objects, expected {} ({})",
                objs.len(),
                schema.objs.len(),
                schema
                    .objs
                    .iter()
                    .map(|o| o.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    for (i, (ov, s)) in objs.iter().zip(schema.objs).enumerate() {
        let path = format!("objects[{i}]");
        let name = ck.get(ov, "name", &path)?;
        match name.as_str() {
            Some(n) if n == s.name => {}
            Some(n) if schema.obj_id(n).is_some() => {
                return Err(ck.err(
                    join(&path, "name"),
                    format!("{n:?} out of order: expected {:?} at index {i}", s.name),
                ))
            }
            _ => {
                return Err(ck.err(
                    join(&path, "name"),
                    format!("unknown object {name}, expected {:?}", s.name),
                ))
            }
        }
        let path = format!("objects[{}]", s.name);
        let fixed: [(&str, Value); 9] = [
            ("type", json!(s.ty)),
            ("furniture", json!(s.furniture)),
            ("width", json!(s.width)),
            ("height", json!(s.height)),
            ("can_contain", json!(s.can_contain)),
            ("can_overlap", json!(false)),
            ("can_seebehind", json!(s.can_seebehind)),
            ("properties", json!(s.properties)),
            ("actions", json!(s.actions)),
        ];
        let own_keys: &[&str] = if s.furniture {
            &["all_pos", "dims"]
        } else {
            &["dim"]
        };
        for key in ck.object(ov, &path)?.keys() {
            let known = fixed.iter().any(|(k, _)| k == key)
                || own_keys.contains(&key.as_str())
                || ["name", "cur_pos", "inside_of", "contains", "states"].contains(&key.as_str());
            if !known {
                return Err(ck.err(join(&path, key), format!("unknown field for a {}", s.ty)));
            }
        }
        for (key, want) in fixed.iter() {
            if let Some(got) = ov.get(*key) {
                if got != want {
                    return Err(ck.err(
                        join(&path, key),
                        format!("{got} differs from this env's {want}"),
                    ));
                }
            }
        }
        let id = i as u8;
        let (x, y) = ck.pos(ck.get(ov, "cur_pos", &path)?, &join(&path, "cur_pos"))?;
        let in_grid = |x: u8, y: u8| {
            (x as i64) < w.width as i64 && (y as i64) < w.height as i64 && w.is_interior(x, y)
        };
        if s.furniture {
            if let Some(d) = ov.get("dims") {
                if *d != json!(s.dims) {
                    return Err(ck.err(
                        join(&path, "dims"),
                        format!("{d} differs from this env's {:?}", s.dims),
                    ));
                }
            }
            let (x1, y1) = (
                x as u16 + s.width as u16 - 1,
                y as u16 + s.height as u16 - 1,
            );
            if !in_grid(x, y) || x1 > 255 || y1 > 255 || !in_grid(x1 as u8, y1 as u8) {
                return Err(ck.err(
                    join(&path, "cur_pos"),
                    format!(
                        "footprint {}x{} at ({x}, {y}) leaves the grid interior",
                        s.width, s.height
                    ),
                ));
            }
            for dx in 0..s.width {
                for dy in 0..s.height {
                    for &l in s.dims {
                        let other = w.furn[cell(x + dx, y + dy)][l as usize];
                        if other != NONE {
                            return Err(ck.err(
                                join(&path, "cur_pos"),
                                format!(
                                    "overlaps {} at ({}, {}) layer {l}",
                                    schema.objs[other as usize].name,
                                    x + dx,
                                    y + dy
                                ),
                            ));
                        }
                    }
                }
            }
            w.place_furniture(id, x, y);
            if let Some(all) = ov.get("all_pos") {
                let want: Vec<[u8; 2]> = (0..s.width)
                    .flat_map(|dx| (0..s.height).map(move |dy| [x + dx, y + dy]))
                    .collect();
                if *all != json!(want) {
                    return Err(ck.err(
                        join(&path, "all_pos"),
                        format!("{all} does not match the footprint at ({x}, {y})"),
                    ));
                }
            }
        } else {
            let dim = ck.get(ov, "dim", &path)?;
            let held = x == 0 && y == 0;
            if held {
                if !dim.is_null() {
                    return Err(ck.err(
                        join(&path, "dim"),
                        format!("a carried object (cur_pos [0, 0]) has dim null, got {dim}"),
                    ));
                }
                w.objs[i].dim = NONE;
            } else {
                if !in_grid(x, y) {
                    return Err(ck.err(
                        join(&path, "cur_pos"),
                        format!("({x}, {y}) is not an interior cell (carried objects use [0, 0])"),
                    ));
                }
                w.objs[i].dim = ck.int(dim, &join(&path, "dim"), 2)? as u8;
            }
            w.objs[i].x = x;
            w.objs[i].y = y;
        }
        w.objs[i].inside = ck.name_ref(
            schema,
            ck.get(ov, "inside_of", &path)?,
            &join(&path, "inside_of"),
            true,
        )?;
        w.objs[i].contains = ck.name_ref(
            schema,
            ck.get(ov, "contains", &path)?,
            &join(&path, "contains"),
            false,
        )?;
        let states = ck.object(ck.get(ov, "states", &path)?, &join(&path, "states"))?;
        for key in states.keys() {
            if !s.states.iter().any(|st| st.name == key) {
                return Err(ck.err(
                    format!("{path}.states.{key}"),
                    format!("unknown state for {}", s.ty),
                ));
            }
        }
        for (k, st) in s.states.iter().enumerate() {
            let sp = format!("{path}.states.{}", st.name);
            let sv = states.get(st.name).ok_or_else(|| ck.err(&sp, "missing"))?;
            w.objs[i].states[k] = match st.kind {
                StateKind::Bool => ck.boolean(sv, &sp)? as u8,
                StateKind::Level => ck.int(sv, &sp, 5)? as u8,
            };
        }
    }
    Ok(())
}

fn read_cells(
    ck: &Check,
    schema: &'static EnvSchema,
    v: &Value,
    w: &mut World,
) -> Result<(), EnvError> {
    let cells = ck.array(ck.get(v, "cells", "")?, "cells")?;
    let mut listed = [false; MAX_CELLS];
    let mut placed = [false; MAX_OBJS];
    for (i, cv) in cells.iter().enumerate() {
        let path = format!("cells[{i}]");
        let x = ck.int(
            ck.get(cv, "x", &path)?,
            &join(&path, "x"),
            w.width as i64 - 1,
        )? as u8;
        let y = ck.int(
            ck.get(cv, "y", &path)?,
            &join(&path, "y"),
            w.height as i64 - 1,
        )? as u8;
        if !w.is_interior(x, y) {
            return Err(ck.err(&path, format!("({x}, {y}) is a wall cell")));
        }
        let c = cell(x, y);
        if std::mem::replace(&mut listed[c], true) {
            return Err(ck.err(&path, format!("cell ({x}, {y}) listed twice")));
        }
        let dims = ck.array(ck.get(cv, "dims", &path)?, &join(&path, "dims"))?;
        if dims.len() != 3 {
            return Err(ck.err(
                join(&path, "dims"),
                format!("{} layers, expected 3", dims.len()),
            ));
        }
        for (l, pair) in dims.iter().enumerate() {
            let lp = format!("{path}.dims[{l}]");
            let [f, o] = ck.array(pair, &lp)?.as_slice() else {
                return Err(ck.err(&lp, format!("expected [furniture, object], got {pair}")));
            };
            let f = ck.name_ref(schema, f, &format!("{lp}[0]"), true)?;
            if f != w.furn[c][l] {
                return Err(ck.err(
                    format!("{lp}[0]"),
                    format!(
                        "does not match the furniture footprints, which put {} here",
                        name_or_null(schema, w.furn[c][l])
                    ),
                ));
            }
            let o = ck.name_ref(schema, o, &format!("{lp}[1]"), false)?;
            if o != NONE {
                let ob = &w.objs[o as usize];
                if (ob.x, ob.y) != (x, y) {
                    return Err(ck.err(
                        format!("{lp}[1]"),
                        format!(
                            "{} has cur_pos ({}, {}), not ({x}, {y})",
                            schema.objs[o as usize].name, ob.x, ob.y
                        ),
                    ));
                }
                if ob.dim != l as u8 {
                    return Err(ck.err(
                        format!("{lp}[1]"),
                        format!(
                            "{} has dim {}, but this is layer {l}",
                            schema.objs[o as usize].name, ob.dim
                        ),
                    ));
                }
                if std::mem::replace(&mut placed[o as usize], true) {
                    return Err(ck.err(
                        format!("{lp}[1]"),
                        format!("{} is in two layer slots", schema.objs[o as usize].name),
                    ));
                }
                w.slot[c][l] = o;
            }
        }
    }
    for y in 1..w.height - 1 {
        for x in 1..w.width - 1 {
            let c = cell(x, y);
            if !listed[c] && w.furn[c] != [NONE; 3] {
                return Err(ck.err("cells", format!("furniture cell ({x}, {y}) is not listed")));
            }
        }
    }
    for (o, s) in schema.objs.iter().enumerate() {
        if !s.furniture && !w.held(o as u8) && !placed[o] {
            return Err(ck.err(
                "cells",
                format!(
                    "{} at ({}, {}) is in no layer slot",
                    s.name, w.objs[o].x, w.objs[o].y
                ),
            ));
        }
    }
    Ok(())
}

fn read_agent(
    ck: &Check,
    schema: &'static EnvSchema,
    v: &Value,
    w: &mut World,
) -> Result<(), EnvError> {
    let agent = ck.get(v, "agent", "")?;
    let (x, y) = ck.pos(ck.get(agent, "pos", "agent")?, "agent.pos")?;
    if x >= w.width || y >= w.height || !w.is_interior(x, y) {
        return Err(ck.err("agent.pos", format!("({x}, {y}) is not an interior cell")));
    }
    if !w.cell_empty(cell(x, y)) {
        return Err(ck.err(
            "agent.pos",
            format!("({x}, {y}) is occupied; the agent stands on empty cells only"),
        ));
    }
    w.agent_x = x;
    w.agent_y = y;
    w.agent_dir = ck.int(ck.get(agent, "dir", "agent")?, "agent.dir", 3)? as u8;
    let carrying = ck.array(ck.get(agent, "carrying", "agent")?, "agent.carrying")?;
    let mut listed = [false; MAX_OBJS];
    for (i, n) in carrying.iter().enumerate() {
        let path = format!("agent.carrying[{i}]");
        let o = ck.name_ref(schema, n, &path, false)?;
        if o == NONE {
            return Err(ck.err(path, "null is not an object name"));
        }
        if std::mem::replace(&mut listed[o as usize], true) {
            return Err(ck.err(path, format!("{n} listed twice")));
        }
        if !w.held(o) {
            return Err(ck.err(
                path,
                format!("{n} is carried but its cur_pos is not [0, 0]"),
            ));
        }
    }
    for (o, s) in schema.objs.iter().enumerate() {
        if !s.furniture && w.held(o as u8) && !listed[o] {
            return Err(ck.err(
                "agent.carrying",
                format!("{} has cur_pos [0, 0] (carried) but is not listed", s.name),
            ));
        }
    }
    Ok(())
}

fn read_checkpoints(
    ck: &Check,
    spec: &EnvSpec,
    schema: &EnvSchema,
    v: &Value,
) -> Result<Checkpoints, EnvError> {
    let mut c = Checkpoints::default();
    let flags = ck.object(ck.get(v, "stage_checkpoints", "")?, "stage_checkpoints")?;
    let tracker = ck.object(
        ck.get(v, "stage_completion_tracker", "")?,
        "stage_completion_tracker",
    )?;
    for (name, map) in [
        ("stage_checkpoints", flags),
        ("stage_completion_tracker", tracker),
    ] {
        for key in map.keys() {
            if spec.task_index(key).is_none() {
                return Err(ck.err(
                    format!("{name}.{key}"),
                    format!("unknown task; tasks: {}", spec.tasks.join(", ")),
                ));
            }
        }
    }
    for (t, task) in spec.tasks.iter().enumerate() {
        let path = format!("stage_checkpoints.{task}");
        let m = ck.object(
            flags.get(*task).ok_or_else(|| ck.err(&path, "missing"))?,
            &path,
        )?;
        for key in m.keys() {
            if !schema.checkpoints.contains(&key.as_str()) {
                return Err(ck.err(format!("{path}.{key}"), "unknown checkpoint"));
            }
        }
        for (k, name) in schema.checkpoints.iter().enumerate() {
            let p = format!("{path}.{name}");
            c.put(
                t,
                k,
                ck.boolean(m.get(*name).ok_or_else(|| ck.err(&p, "missing"))?, &p)?,
            );
        }
        let p = format!("stage_completion_tracker.{task}");
        c.tracker[t] = ck.int(
            tracker.get(*task).ok_or_else(|| ck.err(&p, "missing"))?,
            &p,
            schema.checkpoints.len() as i64,
        )? as u8;
    }
    Ok(c)
}
