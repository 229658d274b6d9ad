//! Installing a Printer (`installing_printer`, `shared/spec/envs.md` §2): pick up the printer,
//! put it on the table and switch it on.

use super::engine::{checked_step, Core, EngineStep};
use super::grid::{cell, World};
use super::render::render_world;
use super::schema::{boolean, EnvSchema, ObjSchema};
use crate::env::{EnvError, FactoredEnv, StepInfo, TaskOutcome, MAX_TASKS};
use crate::render::RenderGrid;
use crate::spec::{EnvSpec, FactorSpec};

/// Static spec: factors agent, printer, table; 7 actions; horizon 150.
pub static SPEC: EnvSpec = EnvSpec {
    id: "installing_printer",
    factors: &[
        FactorSpec {
            name: "agent",
            nvec: &[8, 8, 4],
        },
        FactorSpec {
            name: "printer",
            nvec: &[8, 8, 2, 2],
        },
        FactorSpec {
            name: "table",
            nvec: &[8, 8, 2],
        },
    ],
    action_names: &[
        "left", "right", "forward", "pickup", "drop", "toggle", "clean",
    ],
    horizon: 150,
    tasks: &["install_printer"],
};

/// Objects in update order: printer, table.
pub static SCHEMA: EnvSchema = EnvSchema {
    env: "installing_printer",
    objs: &[
        ObjSchema {
            name: "printer_0",
            ty: "printer",
            furniture: false,
            width: 1,
            height: 1,
            dims: &[],
            can_contain: &[],
            can_seebehind: true,
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("toggleable"),
            ],
            open_state: None,
            properties: &[],
            actions: &["pickup", "drop", "drop_in", "toggle"],
        },
        ObjSchema {
            name: "table_0",
            ty: "table",
            furniture: true,
            width: 3,
            height: 2,
            dims: &[1],
            can_contain: &[],
            can_seebehind: true,
            states: &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("stainable"),
            ],
            open_state: None,
            properties: &[],
            actions: &[],
        },
    ],
    checkpoints: &["printer_toggled", "printer_inhand", "succeed"],
    env_vars: &["table_cleaned", "printer_ready"],
};

const PRINTER: u8 = 0;
const TABLE: u8 = 1;
/// Index of `toggleable` in the printer's states.
const TOGGLED: usize = 2;
/// `env_vars` indices.
const CLEANED: usize = 0;
const READY: usize = 1;
/// First variable of each factor, then V (agent 0..3, printer 3..7, table 7..10).
const STARTS: [u8; 4] = [0, 3, 7, 10];
const ACT: u64 = 1 << 10;
const A: u64 = 0b11;
const DIR: u64 = 1 << 2;
const P: u64 = 0b11 << 3;
const ON: u64 = 1 << 5;
const T: u64 = 0b11 << 7;
const CL: u64 = 1 << 9;

/// The Installing-a-Printer env.
#[derive(Debug, Clone)]
pub struct InstallingPrinter {
    core: Core,
}

fn paper_layout() -> World {
    let mut w = World::empty(&SCHEMA, 8, 8);
    w.place_furniture(TABLE, 1, 2);
    w.slot[cell(6, 5)][0] = PRINTER;
    w.objs[PRINTER as usize].x = 6;
    w.objs[PRINTER as usize].y = 5;
    w.objs[PRINTER as usize].dim = 0;
    w.agent_x = 4;
    w.agent_y = 4;
    w.agent_dir = 0;
    w
}

/// `onTop(printer, table)` (§2.3, amended): both in the printer's cell and the printer's slot
/// at or above the table's top layer.
fn on_table(w: &World) -> bool {
    if w.held(PRINTER) {
        return false;
    }
    let p = &w.objs[PRINTER as usize];
    let c = cell(p.x, p.y);
    let (Some(lp), Some(lt)) = (
        w.slot[c].iter().position(|&o| o == PRINTER),
        w.furn[c].iter().rposition(|&f| f == TABLE),
    ) else {
        return false;
    };
    lp >= lt
}

impl InstallingPrinter {
    /// A new env at the paper layout (room 8, horizon 150).
    pub fn new(seed: u64) -> Self {
        InstallingPrinter {
            core: Core::new(&SPEC, paper_layout(), seed),
        }
    }
}

impl EngineStep for InstallingPrinter {
    fn engine_spec(&self) -> &'static EnvSpec {
        &SPEC
    }

    fn core_mut(&mut self) -> &mut Core {
        &mut self.core
    }

    fn step_inner(&mut self, action: usize) -> Result<StepInfo, EnvError> {
        let c = &mut self.core;
        c.begin_step::<10>();
        let w = &mut c.world;
        w.update_onfloor();
        // ready latch from the previous observation's flags (nothing changed since)
        let toggled = w.objs[PRINTER as usize].states[TOGGLED] != 0;
        if !c.env_vars[READY] && toggled && c.env_vars[CLEANED] && on_table(w) {
            c.env_vars[READY] = true;
            c.vgraph[6] |= P | ON | T | CL;
        }
        w.step_count += 1;
        let (fx, fy) = w.front();
        let held = w.held(PRINTER);
        let g = &mut c.vgraph;
        match action {
            0 => {
                w.agent_dir = (w.agent_dir + 3) & 3;
                g[2] |= ACT;
            }
            1 => {
                w.agent_dir = (w.agent_dir + 1) & 3;
                g[2] |= ACT;
            }
            2 => {
                let p = (w.agent_dir & 1) as usize;
                let obstacle = w.obstacle(cell(fx, fy));
                if w.forward() {
                    g[p] |= DIR | ACT;
                    if held {
                        g[3 + p] |= A | DIR | P | ACT;
                    }
                } else {
                    g[p] |= A | DIR;
                    match obstacle {
                        PRINTER => g[p] |= P,
                        TABLE => g[p] |= T,
                        _ => {}
                    }
                    if held {
                        g[3 + p] |= A | DIR | P;
                        if obstacle == TABLE {
                            g[3 + p] |= T | ACT;
                        }
                    }
                }
            }
            3 => {
                if w.can_pickup(PRINTER) {
                    w.pickup(PRINTER);
                    g[3] |= A | DIR | P | ACT;
                    g[4] |= A | DIR | P | ACT;
                }
            }
            4 => {
                // quirk: always layer 2; the valid layers only decide whether dropping is allowed
                if held && !w.plain_drop_layers().is_empty() {
                    w.put_front(PRINTER, 2);
                    g[3] |= A | DIR | P | ACT;
                    g[4] |= A | DIR | P | ACT;
                }
            }
            5 => {
                if w.in_reach(PRINTER) {
                    w.objs[PRINTER as usize].states[TOGGLED] ^= 1;
                    g[5] |= A | DIR | P | ACT;
                }
            }
            _ => {
                if w.furn[cell(fx, fy)][1] == TABLE && !c.env_vars[CLEANED] {
                    c.env_vars[CLEANED] = true;
                    g[9] |= A | DIR | T | ACT;
                }
            }
        }
        let toggled = w.objs[PRINTER as usize].states[TOGGLED] != 0;
        let conds =
            toggled as u16 | (w.held(PRINTER) as u16) << 1 | ((toggled && on_table(w)) as u16) << 2;
        let mut tasks = [TaskOutcome::default(); MAX_TASKS];
        let truncated = w.step_count >= SPEC.horizon;
        tasks[0] = c.ckpt.outcome(0, 3, true, conds);
        Ok(StepInfo {
            graph: c.factor_graph(&STARTS),
            terminated: false,
            truncated,
            tasks,
        })
    }
}

impl FactoredEnv for InstallingPrinter {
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
        let (px, py) = w.observed_pos(PRINTER);
        let t = &w.objs[TABLE as usize];
        let v = [
            w.agent_x,
            w.agent_y,
            w.agent_dir,
            px,
            py,
            w.objs[PRINTER as usize].states[TOGGLED],
            self.core.env_vars[READY] as u8,
            t.x,
            t.y,
            self.core.env_vars[CLEANED] as u8,
        ];
        out[..10].copy_from_slice(&v);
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

    fn render(&self) -> RenderGrid {
        let vars = &self.core.env_vars;
        let extra = format!(
            "table cleaned: {}, printer ready: {}",
            vars[CLEANED], vars[READY]
        );
        render_world(&self.core.world, &[extra])
    }
}
