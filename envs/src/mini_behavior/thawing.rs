//! Thawing Frozen Food (`thawing`, `shared/spec/envs.md` §3): take olive, fish and date out of
//! the fridge and thaw them in the running sink.

use super::engine::{Core, AGENT};
use super::factored::{MiniBehavior, Rules};
use super::grid::{cell, World, NONE, WALL};
use super::schema::{boolean, level, small_object, EnvSchema, ObjSchema, StateSpec};
use crate::env::{EnvError, StepInfo};
use crate::spec::{EnvSpec, FactorSpec};

/// Static spec: factors agent, frig, sink, olive, fish, date; 10 actions; horizon 300.
pub static SPEC: EnvSpec = EnvSpec {
    id: "thawing",
    factors: &[
        FactorSpec::new("agent", &[10, 10, 4]),
        FactorSpec::new("frig", &[10, 10, 2]),
        FactorSpec::new("sink", &[10, 10, 2]),
        FactorSpec::new("olive", &[10, 10, 6]),
        FactorSpec::new("fish", &[10, 10, 6]),
        FactorSpec::new("date", &[10, 10, 6]),
    ],
    action_names: &[
        "left",
        "right",
        "forward",
        "open",
        "close",
        "toggle",
        "pickup",
        "drop_olive",
        "drop_fish",
        "drop_date",
    ],
    horizon: 300,
    tasks: &[
        "thaw_all",
        "thaw_fish",
        "thaw_olive",
        "thaw_date",
        "thaw_any_two",
    ],
};

const FOOD_STATES: &[StateSpec] = &[boolean("onfloor"), boolean("cookable"), level("freezable")];

const fn food(name: &'static str, ty: &'static str) -> ObjSchema {
    small_object(
        name,
        ty,
        FOOD_STATES,
        &["pickup", "drop", "drop_in", "cook"],
    )
}

/// Objects in update order: sink, fridge, olive, fish, date.
pub static SCHEMA: EnvSchema = EnvSchema {
    env: "thawing",
    objs: &[
        ObjSchema {
            name: "sink_0",
            ty: "sink",
            furniture: true,
            width: 2,
            height: 2,
            dims: &[0],
            can_contain: &[0],
            can_seebehind: true,
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("stainable"),
                boolean("toggleable"),
            ],
            open_state: None,
            properties: &[],
            actions: &["toggle"],
        },
        ObjSchema {
            name: "electric_refrigerator_0",
            ty: "electric_refrigerator",
            furniture: true,
            width: 2,
            height: 2,
            dims: &[0, 1, 2],
            can_contain: &[0, 1, 2],
            can_seebehind: false,
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("openable"),
                boolean("stainable"),
            ],
            open_state: Some(2),
            properties: &["coldSource"],
            actions: &["open", "close"],
        },
        food("olive_0", "olive"),
        food("fish_0", "fish"),
        food("date_0", "date"),
    ],
    checkpoints: &[
        "frig_open",
        "sink_toggled",
        "olive_pickup",
        "olive_thaw",
        "fish_pickup",
        "fish_thaw",
        "date_pickup",
        "date_thaw",
        "succeed",
    ],
    env_vars: &[],
};

const SINK: u8 = 0;
const FRIG: u8 = 1;
/// Foods in pickup / checkpoint order: olive, fish, date.
const FOODS: [u8; 3] = [2, 3, 4];
const SINK_ON: usize = 3;
const FRIG_OPEN: usize = 2;
const FROZEN: usize = 2;
const STARTS: [u8; 7] = [0, 3, 6, 9, 12, 15, 18];
const ACT: u64 = 1 << 18;
const FRIG_POS: u64 = 0b11 << 3;
const SINK_POS: u64 = 0b11 << 6;
const SINK_ON_VAR: u64 = 1 << 8;

/// First variable of food `f` (object id 2..=4).
#[inline]
fn food_var(f: u8) -> usize {
    9 + 3 * (f as usize - 2)
}

/// Position-variable bits of the graph's obstacle (none for walls).
#[inline]
fn obstacle_bits(o: u8) -> u64 {
    match o {
        FRIG => FRIG_POS,
        SINK => SINK_POS,
        NONE | WALL => 0,
        f => 0b11 << food_var(f),
    }
}

/// The rules of Thawing Frozen Food (the env itself is [`Thawing`]).
#[derive(Debug, Clone, Copy)]
pub struct ThawingRules;

/// The Thawing-Frozen-Food env at the paper layout (room 10, horizon 300).
pub type Thawing = MiniBehavior<ThawingRules>;

impl Rules for ThawingRules {
    const SPEC: &'static EnvSpec = &SPEC;
    const VARIABLE_GRAPH: bool = true;

    fn paper_layout() -> World {
        let mut w = World::empty(&SCHEMA, 10, 10);
        w.place_furniture(FRIG, 3, 3);
        w.place_furniture(SINK, 6, 6);
        // foods on the fridge's first all_pos cells, layer 1, inside; `contains` ends as the last
        for (f, (x, y)) in FOODS.into_iter().zip([(3, 3), (3, 4), (4, 3)]) {
            w.slot[cell(x, y)][1] = f;
            let o = &mut w.objs[f as usize];
            (o.x, o.y, o.dim, o.inside) = (x, y, 1, FRIG);
            o.states[FROZEN] = 5;
            w.objs[FRIG as usize].contains = f;
        }
        (w.agent_x, w.agent_y, w.agent_dir) = (3, 6, 0);
        w
    }

    fn step(c: &mut Core, action: usize) -> Result<StepInfo, EnvError> {
        c.begin_step::<18>();
        let w = &mut c.world;
        let mut prev = [0u8; 3];
        for (k, &f) in FOODS.iter().enumerate() {
            prev[k] = w.objs[f as usize].states[FROZEN];
        }
        // update_states in object order: sink, fridge, then each food
        w.update_onfloor();
        let sink_on = w.objs[SINK as usize].states[SINK_ON] != 0;
        for f in FOODS {
            let o = &mut w.objs[f as usize];
            if o.inside == FRIG {
                o.states[FROZEN] = (o.states[FROZEN] + 1).min(5);
            }
            if o.inside == SINK && sink_on {
                o.states[FROZEN] = o.states[FROZEN].saturating_sub(1);
            }
        }
        w.step_count += 1;
        let mut dropped = NONE;
        match action {
            0 | 1 => c.turn(action == 0),
            2 => {
                let fw = c.forward(obstacle_bits);
                for f in FOODS {
                    if c.world.held(f) {
                        c.vgraph[food_var(f) + fw.axis] |= fw.carried;
                    }
                }
            }
            3 | 4 => {
                let open = c.world.objs[FRIG as usize].states[FRIG_OPEN] != 0;
                if open == (action == 4) {
                    c.toggle(FRIG, FRIG_OPEN, 5, FRIG_POS);
                }
            }
            5 => c.toggle(SINK, SINK_ON, 8, SINK_POS),
            6 => {
                c.pickup_first(&FOODS, food_var);
            }
            _ => {
                let f = FOODS[action - 7];
                if c.drop_held(f, food_var(f))? {
                    dropped = f;
                }
            }
        }
        let w = &c.world;
        let g = &mut c.vgraph;
        for (k, &f) in FOODS.iter().enumerate() {
            let s = food_var(f);
            let now = w.objs[f as usize].states[FROZEN];
            if now > prev[k] {
                g[s + 2] |= (0b11 << s) | FRIG_POS;
            } else if now < prev[k] {
                g[s + 2] |= (0b11 << s) | SINK_POS | SINK_ON_VAR;
            }
            if dropped == f {
                g[s + 2] |= AGENT | ACT;
            }
        }

        let frozen = FOODS.map(|f| w.objs[f as usize].states[FROZEN]);
        let held = FOODS.map(|f| w.held(f));
        let mut world_conds = (w.objs[FRIG as usize].states[FRIG_OPEN] != 0) as u16
            | ((w.objs[SINK as usize].states[SINK_ON] != 0) as u16) << 1;
        for k in 0..3 {
            world_conds |=
                (held[k] as u16) << (2 + 2 * k) | ((frozen[k] < 5) as u16) << (3 + 2 * k);
        }
        let all_thawed = frozen == [0; 3];
        Ok(c.finish_step(&STARTS, |t, ckpt| {
            // thaw flags: olive 3, fish 5, date 7 (read before this call's update)
            let fl = ckpt.flags[t];
            let thawed = |k: u16| fl >> k & 1;
            let succeed = match t {
                0 => all_thawed,
                1 => thawed(5) == 1,
                2 => thawed(3) == 1,
                3 => thawed(7) == 1,
                _ => thawed(3) + thawed(5) + thawed(7) >= 2,
            };
            ckpt.outcome(t, 9, false, world_conds | (succeed as u16) << 8)
        }))
    }

    fn observe(c: &Core, out: &mut [u8]) {
        let w = &c.world;
        let frig = &w.objs[FRIG as usize];
        let sink = &w.objs[SINK as usize];
        out[..9].copy_from_slice(&[
            w.agent_x,
            w.agent_y,
            w.agent_dir,
            frig.x,
            frig.y,
            frig.states[FRIG_OPEN],
            sink.x,
            sink.y,
            sink.states[SINK_ON],
        ]);
        for f in FOODS {
            let (x, y) = w.observed_pos(f);
            let s = food_var(f);
            out[s..s + 3].copy_from_slice(&[x, y, w.objs[f as usize].states[FROZEN]]);
        }
    }
}
