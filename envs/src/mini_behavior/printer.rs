//! Installing a Printer (`installing_printer`, `shared/spec/envs.md` §2): pick up the printer,
//! put it on the table and switch it on.

use super::engine::{Core, AGENT};
use super::factored::{MiniBehavior, Rules};
use super::grid::{cell, World};
use super::schema::{boolean, small_object, EnvSchema, ObjSchema};
use crate::env::{EnvError, StepInfo};
use crate::spec::{EnvSpec, FactorSpec};

/// Static spec: factors agent, printer, table; 7 actions; horizon 150.
pub static SPEC: EnvSpec = EnvSpec {
    id: "installing_printer",
    factors: &[
        FactorSpec::new("agent", &[8, 8, 4]),
        FactorSpec::new("printer", &[8, 8, 2, 2]),
        FactorSpec::new("table", &[8, 8, 2]),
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
        small_object(
            "printer_0",
            "printer",
            &[
                boolean("onfloor"),
                boolean("dustyable"),
                boolean("toggleable"),
            ],
            &["pickup", "drop", "drop_in", "toggle"],
        ),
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
const P: u64 = 0b11 << 3;
const ON: u64 = 1 << 5;
const T: u64 = 0b11 << 7;
const CL: u64 = 1 << 9;

/// The rules of Installing a Printer (the env itself is [`InstallingPrinter`]).
#[derive(Debug, Clone, Copy)]
pub struct PrinterRules;

/// The Installing-a-Printer env at the paper layout (room 8, horizon 150).
pub type InstallingPrinter = MiniBehavior<PrinterRules>;

/// Position-variable bits of the graph's obstacle (none for walls).
fn obstacle_bits(o: u8) -> u64 {
    match o {
        PRINTER => P,
        TABLE => T,
        _ => 0,
    }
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

impl Rules for PrinterRules {
    const SPEC: &'static EnvSpec = &SPEC;
    const VARIABLE_GRAPH: bool = true;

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

    fn step(c: &mut Core, action: usize) -> Result<StepInfo, EnvError> {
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
        match action {
            0 | 1 => c.turn(action == 0),
            2 => {
                let f = c.forward(obstacle_bits);
                if held {
                    // quirk: blocked by the table, the carried printer also depends on the action
                    c.vgraph[3 + f.axis] |= AGENT
                        | P
                        | if f.moved {
                            ACT
                        } else if f.obstacle == TABLE {
                            T | ACT
                        } else {
                            0
                        };
                }
            }
            3 => {
                c.pickup_first(&[PRINTER], |_| 3);
            }
            4 => {
                // quirk: always layer 2; the valid layers only decide whether dropping is allowed
                if held && !c.world.plain_drop_layers().is_empty() {
                    c.world.put_front(PRINTER, 2);
                    c.carry_edges(3);
                }
            }
            5 => c.toggle(PRINTER, TOGGLED, 5, P),
            _ => {
                if c.world.furn[cell(fx, fy)][1] == TABLE && !c.env_vars[CLEANED] {
                    c.env_vars[CLEANED] = true;
                    c.vgraph[9] |= AGENT | T | ACT;
                }
            }
        }
        let w = &c.world;
        let toggled = w.objs[PRINTER as usize].states[TOGGLED] != 0;
        let conds =
            toggled as u16 | (w.held(PRINTER) as u16) << 1 | ((toggled && on_table(w)) as u16) << 2;
        Ok(c.finish_step(&STARTS, |t, ckpt| ckpt.outcome(t, 3, true, conds)))
    }

    fn observe(c: &Core, out: &mut [u8]) {
        let w = &c.world;
        let (px, py) = w.observed_pos(PRINTER);
        let t = &w.objs[TABLE as usize];
        let v = [
            w.agent_x,
            w.agent_y,
            w.agent_dir,
            px,
            py,
            w.objs[PRINTER as usize].states[TOGGLED],
            c.env_vars[READY] as u8,
            t.x,
            t.y,
            c.env_vars[CLEANED] as u8,
        ];
        out[..10].copy_from_slice(&v);
    }

    fn render_notes(c: &Core) -> Vec<String> {
        let vars = &c.env_vars;
        vec![format!(
            "table cleaned: {}, printer ready: {}",
            vars[CLEANED], vars[READY]
        )]
    }
}
