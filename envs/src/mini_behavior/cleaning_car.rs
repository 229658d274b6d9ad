//! Cleaning a Car (`cleaning_car`, `shared/spec/envs.md` §4): soak the rag in the sink, wipe the
//! car, then clean the rag again in the soaped bucket.

use super::engine::Core;
use super::factored::{MiniBehavior, Rules};
use super::grid::{cell, World, NONE, WALL};
use super::schema::{boolean, level, small_object, EnvSchema, ObjSchema, StateSpec, CARRY_ACTIONS};
use crate::env::{EnvError, StepInfo};
use crate::spec::{EnvSpec, FactorSpec};

/// Static spec: factors agent, car, bucket, soap, sink, rag; 7 actions; horizon 300.
pub static SPEC: EnvSpec = EnvSpec {
    id: "cleaning_car",
    factors: &[
        FactorSpec::new("agent", &[10, 10, 4]),
        FactorSpec::new("car", &[10, 10, 2]),
        FactorSpec::new("bucket", &[10, 10, 2]),
        FactorSpec::new("soap", &[10, 10]),
        FactorSpec::new("sink", &[10, 10, 2]),
        FactorSpec::new("rag", &[10, 10, 6, 6]),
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
            properties: &["cleaningTool"],
            ..small_object(
                "rag_0",
                "rag",
                &[
                    boolean("onfloor"),
                    level("soakable"),
                    boolean("stainable"),
                    level("cleanness"),
                ],
                CARRY_ACTIONS,
            )
        },
        ObjSchema {
            can_seebehind: false,
            ..furniture("shelf_0", "shelf", (2, 3), &[0, 1], &[0, 1])
        },
        small_object("soap_0", "soap", &[boolean("onfloor")], CARRY_ACTIONS),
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

/// The rules of Cleaning a Car (the env itself is [`CleaningCar`]).
#[derive(Debug, Clone, Copy)]
pub struct CleaningCarRules;

/// The Cleaning-a-Car env at the paper layout (room 10, horizon 300).
pub type CleaningCar = MiniBehavior<CleaningCarRules>;

impl Rules for CleaningCarRules {
    const SPEC: &'static EnvSpec = &SPEC;
    const VARIABLE_GRAPH: bool = false;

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

    fn step(c: &mut Core, action: usize) -> Result<StepInfo, EnvError> {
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
        match action {
            0 | 1 => c.turn(action == 0),
            2 => {
                let f = c.forward(obstacle_bits);
                for o in [RAG, SOAP] {
                    if c.world.held(o) {
                        let s = var_start(o);
                        c.vgraph[s + f.axis] |= f.carried | (0b11 << s);
                    }
                }
            }
            3 => {
                c.pickup_first(&[RAG, SOAP], var_start);
            }
            4 => c.toggle(SINK, SINK_ON, 13, SINK_POS),
            _ => {
                let o = if action == 5 { SOAP } else { RAG };
                c.drop_held(o, var_start(o))?;
            }
        }
        let w = &c.world;
        let g = &mut c.vgraph;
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
        Ok(c.finish_step(&STARTS, |t, ckpt| {
            // succeed: clean_rag reads the world, soak_rag / clean_car an earlier flag (§4.4)
            let succeed = match t {
                0 => car_and_rag_clean,
                1 => ckpt.get(t, 0),
                _ => ckpt.get(t, 1),
            };
            ckpt.outcome(t, 3, false, world_conds | (succeed as u16) << 2)
        }))
    }

    fn observe(c: &Core, out: &mut [u8]) {
        let w = &c.world;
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
}
