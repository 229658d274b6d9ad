//! Cleaning a Car (`cleaning_car`, `shared/spec/envs.md` §4): soak the rag in the sink, wipe the
//! car, then clean the rag again in the soaped bucket.

use super::engine::{checked_step, Core, EngineStep};
use super::grid::{cell, World, NONE, WALL};
use super::render::render_world;
use super::schema::{boolean, level, EnvSchema, ObjSchema, StateSpec, CARRY_ACTIONS};
use crate::env::{EnvError, FactoredEnv, RngDraw, StepInfo, TaskOutcome, MAX_TASKS};
use crate::render::RenderGrid;
use crate::spec::{EnvSpec, FactorSpec};

/// Static spec: factors agent, car, bucket, soap, sink, rag; 7 actions; horizon 300.
pub static SPEC: EnvSpec = EnvSpec {
    id: "cleaning_car",
    factors: &[
        FactorSpec {
            name: "agent",
            nvec: &[10, 10, 4],
        },
        FactorSpec {
            name: "car",
            nvec: &[10, 10, 2],
        },
        FactorSpec {
            name: "bucket",
            nvec: &[10, 10, 2],
        },
        FactorSpec {
            name: "soap",
            nvec: &[10, 10],
        },
        FactorSpec {
            name: "sink",
            nvec: &[10, 10, 2],
        },
        FactorSpec {
            name: "rag",
            nvec: &[10, 10, 6, 6],
        },
    ],
    action_names: &[
        "left",
        "right",
        "forward",
        "pickup",
        "toggle",
        "drop_soap",
        "drop_rag",
    ],
    horizon: 300,
    tasks: &["clean_rag", "soak_rag", "clean_car"],
};

const fn furniture(
    name: &'static str,
    ty: &'static str,
    size: (u8, u8),
    dims: &'static [u8],
    can_contain: &'static [u8],
) -> ObjSchema {
    ObjSchema {
        name,
        ty,
        furniture: true,
        width: size.0,
        height: size.1,
        dims,
        can_contain,
        can_seebehind: true,
        states: FURNITURE_STATES,
        open_state: None,
        properties: &[],
        actions: &[],
    }
}

const FURNITURE_STATES: &[StateSpec] = &[
    boolean("onfloor"),
    boolean("dustyable"),
    boolean("stainable"),
];

/// Objects in update order: car, rag, shelf, soap, bucket, sink.
pub static SCHEMA: EnvSchema = EnvSchema {
    env: "cleaning_car",
    objs: &[
        ObjSchema {
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("openable"),
                boolean("stainable"),
            ],
            open_state: Some(2),
            actions: &["open", "close"],
            ..furniture("car_0", "car", (3, 2), &[0, 1], &[0])
        },
        ObjSchema {
            name: "rag_0",
            ty: "rag",
            furniture: false,
            width: 1,
            height: 1,
            dims: &[],
            can_contain: &[],
            can_seebehind: true,
            states: &[
                boolean("onfloor"),
                level("soakable"),
                boolean("stainable"),
                level("cleanness"),
            ],
            open_state: None,
            properties: &["cleaningTool"],
            actions: CARRY_ACTIONS,
        },
        ObjSchema {
            can_seebehind: false,
            ..furniture("shelf_0", "shelf", (2, 3), &[0, 1], &[0, 1])
        },
        ObjSchema {
            name: "soap_0",
            ty: "soap",
            furniture: false,
            width: 1,
            height: 1,
            dims: &[],
            can_contain: &[],
            can_seebehind: true,
            states: &[boolean("onfloor")],
            open_state: None,
            properties: &[],
            actions: CARRY_ACTIONS,
        },
        ObjSchema {
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("stainable"),
                boolean("soapable"),
            ],
            ..furniture("bucket_0", "bucket", (1, 2), &[0], &[0])
        },
        ObjSchema {
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("stainable"),
                boolean("toggleable"),
            ],
            actions: &["toggle"],
            ..furniture("sink_0", "sink", (2, 2), &[0], &[0])
        },
    ],
    checkpoints: &["rag_soaked", "car_not_stain", "succeed"],
    env_vars: &[],
};

const CAR: u8 = 0;
const RAG: u8 = 1;
const SHELF: u8 = 2;
const SOAP: u8 = 3;
const BUCKET: u8 = 4;
const SINK: u8 = 5;
/// State indices.
const STAINED: usize = 3;
const SOAK: usize = 1;
const CLEAN: usize = 3;
const SOAPED: usize = 3;
const SINK_ON: usize = 3;
const STARTS: [u8; 7] = [0, 3, 6, 9, 11, 14, 18];
const ACT: u64 = 1 << 18;
const A: u64 = 0b11;
const DIR: u64 = 1 << 2;
const CAR_POS: u64 = 0b11 << 3;
const BUCKET_POS: u64 = 0b11 << 6;
const SOAPED_VAR: u64 = 1 << 8;
const SOAP_POS: u64 = 0b11 << 9;
const SINK_POS: u64 = 0b11 << 11;
const RAG_POS: u64 = 0b11 << 14;
const SOAK_VAR: u64 = 1 << 16;

/// First variable of a carriable object.
#[inline]
fn var_start(o: u8) -> usize {
    if o == RAG {
        14
    } else {
        9
    }
}

/// Position-variable bits of the graph's obstacle (none for the shelf and walls).
#[inline]
fn obstacle_bits(o: u8) -> u64 {
    match o {
        CAR => CAR_POS,
        BUCKET => BUCKET_POS,
        SOAP => SOAP_POS,
        SINK => SINK_POS,
        RAG => RAG_POS,
        SHELF | NONE | WALL => 0,
        _ => 0,
    }
}

/// The Cleaning-a-Car env.
#[derive(Debug, Clone)]
pub struct CleaningCar {
    core: Core,
}

fn paper_layout() -> World {
    let mut w = World::empty(&SCHEMA, 10, 10);
    w.place_furniture(CAR, 1, 1);
    w.place_furniture(SINK, 2, 6);
    w.place_furniture(SHELF, 6, 5);
    w.place_furniture(BUCKET, 7, 2);
    w.objs[CAR as usize].states[STAINED] = 1;
    for (o, (x, y)) in [(RAG, (6, 5)), (SOAP, (6, 6))] {
        w.slot[cell(x, y)][2] = o;
        let ob = &mut w.objs[o as usize];
        (ob.x, ob.y, ob.dim, ob.inside) = (x, y, 2, SHELF);
        w.objs[SHELF as usize].contains = o;
    }
    w.objs[RAG as usize].states[CLEAN] = 5;
    (w.agent_x, w.agent_y, w.agent_dir) = (4, 4, 0);
    w
}

impl CleaningCar {
    /// A new env at the paper layout (room 10, horizon 300).
    pub fn new(seed: u64) -> Self {
        CleaningCar {
            core: Core::new(&SPEC, paper_layout(), seed),
        }
    }
}

impl EngineStep for CleaningCar {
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
        let prev_stained = w.objs[CAR as usize].states[STAINED];
        let prev_soak = w.objs[RAG as usize].states[SOAK];
        let prev_clean = w.objs[RAG as usize].states[CLEAN];
        let prev_soaped = w.objs[BUCKET as usize].states[SOAPED];
        // update_states in object order: car, rag, shelf, soap, bucket, sink
        w.update_onfloor();
        if w.objs[CAR as usize].states[STAINED] != 0
            && w.objs[RAG as usize].states[SOAK] >= 1
            && w.same_location(RAG, CAR)
        {
            w.objs[CAR as usize].states[STAINED] = 0;
            w.objs[RAG as usize].states[CLEAN] = 0;
        }
        if w.objs[SINK as usize].states[SINK_ON] != 0 && w.same_location(RAG, SINK) {
            let s = &mut w.objs[RAG as usize].states[SOAK];
            *s = (*s + 1).min(5);
        }
        if w.objs[BUCKET as usize].states[SOAPED] != 0 && w.same_location(RAG, BUCKET) {
            let s = &mut w.objs[RAG as usize].states[CLEAN];
            *s = (*s + 1).min(5);
        }
        if w.same_location(SOAP, BUCKET) {
            w.objs[BUCKET as usize].states[SOAPED] = 1;
        }
        w.step_count += 1;
        let g = &mut c.vgraph;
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
                for o in [RAG, SOAP] {
                    if w.held(o) {
                        let s = var_start(o);
                        g[s + p] |= A
                            | DIR
                            | (0b11 << s)
                            | if moved { ACT } else { obstacle_bits(obstacle) };
                    }
                }
            }
            3 => {
                if let Some(o) = [RAG, SOAP].into_iter().find(|&o| w.can_pickup(o)) {
                    w.pickup(o);
                    let s = var_start(o);
                    let bits = A | DIR | (0b11 << s) | ACT;
                    g[s] |= bits;
                    g[s + 1] |= bits;
                }
            }
            4 => {
                if w.in_reach(SINK) {
                    w.objs[SINK as usize].states[SINK_ON] ^= 1;
                    g[13] |= ACT | A | DIR | SINK_POS;
                }
            }
            _ => {
                let o = if action == 5 { SOAP } else { RAG };
                if w.held(o) {
                    let inside = w.drop_in_layers();
                    let options = if inside.is_empty() {
                        w.plain_drop_layers()
                    } else {
                        inside
                    };
                    if !options.is_empty() {
                        let layer = c.draws.choose(options)?;
                        if inside.is_empty() {
                            w.put_front(o, layer);
                        } else {
                            w.put_front_inside(o, layer);
                        }
                        let s = var_start(o);
                        let bits = A | DIR | (0b11 << s) | ACT;
                        g[s] |= bits;
                        g[s + 1] |= bits;
                    }
                }
            }
        }
        let stained = w.objs[CAR as usize].states[STAINED];
        let soak = w.objs[RAG as usize].states[SOAK];
        let clean = w.objs[RAG as usize].states[CLEAN];
        if stained != prev_stained {
            g[5] |= CAR_POS | RAG_POS | SOAK_VAR;
            g[17] |= CAR_POS | RAG_POS | SOAK_VAR;
        }
        if soak != prev_soak {
            g[16] |= SINK_POS | RAG_POS;
        }
        if clean > prev_clean {
            g[17] |= BUCKET_POS | SOAPED_VAR | RAG_POS;
        }
        if prev_soaped == 0 && w.objs[BUCKET as usize].states[SOAPED] != 0 {
            g[8] |= BUCKET_POS | SOAP_POS;
        }

        let world_conds = (soak == 5) as u16 | ((stained == 0) as u16) << 1;
        let car_and_rag_clean = stained == 0 && clean == 5;
        let truncated = w.step_count >= SPEC.horizon;
        let mut tasks = [TaskOutcome::default(); MAX_TASKS];
        for (t, out) in tasks.iter_mut().enumerate().take(SPEC.tasks.len()) {
            // succeed: clean_rag reads the world, soak_rag / clean_car an earlier flag (§4.4)
            let succeed = match t {
                0 => car_and_rag_clean,
                1 => c.ckpt.get(t, 0),
                _ => c.ckpt.get(t, 1),
            };
            *out = c
                .ckpt
                .outcome(t, 3, false, world_conds | (succeed as u16) << 2);
        }
        Ok(StepInfo {
            graph: c.factor_graph(&STARTS),
            terminated: false,
            truncated,
            tasks,
        })
    }
}

impl FactoredEnv for CleaningCar {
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
        let car = &w.objs[CAR as usize];
        let bucket = &w.objs[BUCKET as usize];
        let sink = &w.objs[SINK as usize];
        let rag = &w.objs[RAG as usize];
        let (sx, sy) = w.observed_pos(SOAP);
        let (rx, ry) = w.observed_pos(RAG);
        out[..18].copy_from_slice(&[
            w.agent_x,
            w.agent_y,
            w.agent_dir,
            car.x,
            car.y,
            car.states[STAINED],
            bucket.x,
            bucket.y,
            bucket.states[SOAPED],
            sx,
            sy,
            sink.x,
            sink.y,
            sink.states[SINK_ON],
            rx,
            ry,
            rag.states[SOAK],
            rag.states[CLEAN],
        ]);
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
