//! Thawing Frozen Food (`thawing`, `shared/spec/envs.md` §3): take olive, fish and date out of
//! the fridge and thaw them in the running sink.

use super::engine::{checked_step, Core, EngineStep};
use super::grid::{cell, World, NONE, WALL};
use super::render::render_world;
use super::schema::{boolean, level, EnvSchema, ObjSchema, StateSpec};
use crate::env::{EnvError, FactoredEnv, RngDraw, StepInfo, TaskOutcome, MAX_TASKS};
use crate::render::RenderGrid;
use crate::spec::{EnvSpec, FactorSpec};

/// Static spec: factors agent, frig, sink, olive, fish, date; 10 actions; horizon 300.
pub static SPEC: EnvSpec = EnvSpec {
    id: "thawing",
    factors: &[
        FactorSpec {
            name: "agent",
            nvec: &[10, 10, 4],
        },
        FactorSpec {
            name: "frig",
            nvec: &[10, 10, 2],
        },
        FactorSpec {
            name: "sink",
            nvec: &[10, 10, 2],
        },
        FactorSpec {
            name: "olive",
            nvec: &[10, 10, 6],
        },
        FactorSpec {
            name: "fish",
            nvec: &[10, 10, 6],
        },
        FactorSpec {
            name: "date",
            nvec: &[10, 10, 6],
        },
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
    ObjSchema {
        name,
        ty,
        furniture: false,
        width: 1,
        height: 1,
        dims: &[],
        can_contain: &[],
        can_seebehind: true,
        states: FOOD_STATES,
        open_state: None,
        properties: &[],
        actions: &["pickup", "drop", "drop_in", "cook"],
    }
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
const A: u64 = 0b11;
const DIR: u64 = 1 << 2;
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

/// The Thawing-Frozen-Food env.
#[derive(Debug, Clone)]
pub struct Thawing {
    core: Core,
}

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

impl Thawing {
    /// A new env at the paper layout (room 10, horizon 300).
    pub fn new(seed: u64) -> Self {
        Thawing {
            core: Core::new(&SPEC, paper_layout(), seed),
        }
    }
}

impl EngineStep for Thawing {
    fn engine_spec(&self) -> &'static EnvSpec {
        &SPEC
    }

    fn core_mut(&mut self) -> &mut Core {
        &mut self.core
    }

    fn step_inner(&mut self, action: usize) -> Result<StepInfo, EnvError> {
        let c = &mut self.core;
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
        let g = &mut c.vgraph;
        let mut dropped = NONE;
        match action {
            0 | 1 => {
                w.agent_dir = if action == 0 {
                    (w.agent_dir + 3) & 3
                } else {
                    (w.agent_dir + 1) & 3
                };
                g[2] |= ACT;
            }
            2 => {
                let p = (w.agent_dir & 1) as usize;
                let (fx, fy) = w.front();
                let obstacle = w.obstacle(cell(fx, fy));
                let moved = w.forward();
                if moved {
                    g[p] |= DIR | ACT;
                } else {
                    g[p] |= A | DIR | obstacle_bits(obstacle);
                }
                for f in FOODS {
                    if w.held(f) {
                        let r = food_var(f) + p;
                        g[r] |= A | DIR | if moved { ACT } else { obstacle_bits(obstacle) };
                    }
                }
            }
            3 | 4 => {
                let open = w.objs[FRIG as usize].states[FRIG_OPEN] != 0;
                if w.in_reach(FRIG) && open == (action == 4) {
                    w.objs[FRIG as usize].states[FRIG_OPEN] ^= 1;
                    g[5] |= ACT | A | DIR | FRIG_POS;
                }
            }
            5 => {
                if w.in_reach(SINK) {
                    w.objs[SINK as usize].states[SINK_ON] ^= 1;
                    g[8] |= ACT | A | DIR | SINK_POS;
                }
            }
            6 => {
                if let Some(f) = FOODS.into_iter().find(|&f| w.can_pickup(f)) {
                    w.pickup(f);
                    let s = food_var(f);
                    let bits = A | DIR | (0b11 << s) | ACT;
                    g[s] |= bits;
                    g[s + 1] |= bits;
                }
            }
            _ => {
                let f = FOODS[action - 7];
                if w.held(f) {
                    let inside = w.drop_in_layers();
                    let plain = if inside.is_empty() {
                        w.plain_drop_layers()
                    } else {
                        inside
                    };
                    if !plain.is_empty() {
                        let layer = c.draws.choose(plain)?;
                        if inside.is_empty() {
                            w.put_front(f, layer);
                        } else {
                            w.put_front_inside(f, layer);
                        }
                        dropped = f;
                        let s = food_var(f);
                        let bits = A | DIR | (0b11 << s) | ACT;
                        g[s] |= bits;
                        g[s + 1] |= bits;
                    }
                }
            }
        }
        for (k, &f) in FOODS.iter().enumerate() {
            let s = food_var(f);
            let now = w.objs[f as usize].states[FROZEN];
            if now > prev[k] {
                g[s + 2] |= (0b11 << s) | FRIG_POS;
            } else if now < prev[k] {
                g[s + 2] |= (0b11 << s) | SINK_POS | SINK_ON_VAR;
            }
            if dropped == f {
                g[s + 2] |= A | DIR | ACT;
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
        let truncated = w.step_count >= SPEC.horizon;
        let mut tasks = [TaskOutcome::default(); MAX_TASKS];
        for (t, out) in tasks.iter_mut().enumerate().take(SPEC.tasks.len()) {
            // thaw flags: olive 3, fish 5, date 7 (read before this call's update)
            let fl = c.ckpt.flags[t];
            let thawed = |k: u16| fl >> k & 1;
            let succeed = match t {
                0 => all_thawed,
                1 => thawed(5) == 1,
                2 => thawed(3) == 1,
                3 => thawed(7) == 1,
                _ => thawed(3) + thawed(5) + thawed(7) >= 2,
            };
            *out = c
                .ckpt
                .outcome(t, 9, false, world_conds | (succeed as u16) << 8);
        }
        Ok(StepInfo {
            graph: c.factor_graph(&STARTS),
            terminated: false,
            truncated,
            tasks,
        })
    }
}

impl FactoredEnv for Thawing {
    fn spec(&self) -> &'static EnvSpec {
        &SPEC
    }

    fn reset(&mut self, seed: u64) {
        self.core.reset(seed);
    }

    fn step(&mut self, action: usize) -> Result<StepInfo, EnvError> {
        checked_step(self, action)
    }

    fn observe(&self, out: &mut [u8]) {
        let w = &self.core.world;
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

    fn step_count(&self) -> u32 {
        self.core.world.step_count
    }

    fn get_state(&self) -> serde_json::Value {
        self.core.get_state()
    }

    fn set_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.core.set_state(state)
    }

    fn variable_graph(&self) -> Option<Vec<u64>> {
        Some(self.core.variable_graph())
    }

    fn force_draws(&mut self, results: &[u8]) {
        self.core.draws.force_draws(results);
    }

    fn last_draws(&self) -> &[RngDraw] {
        self.core.draws.last_draws()
    }

    fn render(&self) -> RenderGrid {
        render_world(&self.core.world, &[])
    }
}
