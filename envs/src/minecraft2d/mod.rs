//! 2D Minecraft (SkiLD's `CraftWorld`, goal gold, 10×10, `must_craft_at_workspace = false`,
//! horizon 500): rules `shared/spec/envs.md` §5, trace format `shared/spec/trace-format.md` §10.
//!
//! # Layout
//! - [`world`]: kinds, entities, recipes, tools and the fixed reset layout.
//! - `variables`: [`SPEC`], variable indices and the variable → factor map of the graphs.
//! - this file: the env type, `step` (moves, USE, crafting), reward and ground-truth graphs.
//! - `state`: `get_state` / `set_state` in the trace `initial_state` JSON form.
//! - `picture`: [`RenderGrid`] of a state.
//!
//! Coordinates: x = column, y = row, DOWN = y−1. The agent is not in the grid; it stands on an
//! empty cell. A collected or removed entity sits at (0, 0), a boundary cell no entity occupies.

mod picture;
mod state;
mod variables;
pub mod world;

pub use variables::{NUM_FACTORS, NUM_VARS, SPEC};

use crate::env::{EnvError, FactoredEnv, StepInfo, TaskOutcome, MAX_TASKS};
use crate::graph::Graph;
use crate::render::RenderGrid;
use crate::spec::EnvSpec;
use variables::*;

/// Action id of USE; 5..=8 craft [`RECIPES`] in order.
const USE: usize = 4;
/// Empty grid cell; other values are an entity index, or [`WALL`].
const EMPTY: u8 = u8::MAX;
/// Grid cell holding `boundary`.
const WALL: u8 = u8::MAX - 1;

use world::*;

/// 2D Minecraft with the gold recipe (`envs.md` §5). `Clone` is a cheap plain copy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Minecraft2d {
    /// Agent cell (x, y).
    agent: [u8; 2],
    /// Facing direction 0 DOWN, 1 UP, 2 LEFT, 3 RIGHT.
    dir: u8,
    /// Entity positions, [`ENTITY_NAMES`] order; (0, 0) = gone.
    entities: [[u8; 2]; NUM_ENTITIES],
    /// Counts of kinds `gold..=rope`.
    inventory: [u8; NUM_INVENTORY],
    /// `grid[x * SIZE + y]`: [`EMPTY`], [`WALL`] or an entity index.
    grid: [u8; (SIZE as usize) * (SIZE as usize)],
    /// Steps taken in this episode (the reference `cur_step`).
    step_count: u32,
    /// `stage_completion_tracker` of the last step (0 at reset).
    stage_completion: u8,
    /// Variable graph of the last step: row = child variable, bit = parent (bit V = action).
    variable_graph: [u64; NUM_VARS],
    /// Bit v set ⇔ row v of `variable_graph` has a parent besides itself (≤ 2 rows per step),
    /// so clearing and OR-reducing the graph touches only those rows.
    touched: u64,
}

impl Minecraft2d {
    /// A fresh env at the fixed reset layout. No randomness exists in this env, so `seed` has no
    /// effect (kept for a uniform constructor).
    pub fn new(seed: u64) -> Self {
        let mut env = Minecraft2d {
            agent: RESET_AGENT,
            dir: RESET_DIR,
            entities: RESET_ENTITIES,
            inventory: [0; NUM_INVENTORY],
            grid: [EMPTY; (SIZE as usize) * (SIZE as usize)],
            step_count: 0,
            stage_completion: 0,
            variable_graph: identity_variable_graph(),
            touched: 0,
        };
        env.reset(seed);
        env
    }

    fn cell(&self, x: u8, y: u8) -> u8 {
        self.grid[x as usize * SIZE as usize + y as usize]
    }

    fn set_cell(&mut self, x: u8, y: u8, v: u8) {
        self.grid[x as usize * SIZE as usize + y as usize] = v;
    }

    /// Rebuild the grid from the entity positions (after reset / set_state).
    fn rebuild_grid(&mut self) {
        for x in 0..SIZE {
            for y in 0..SIZE {
                self.set_cell(x, y, if is_boundary(x, y) { WALL } else { EMPTY });
            }
        }
        for (e, [x, y]) in self.entities.into_iter().enumerate() {
            if [x, y] != [0, 0] {
                self.set_cell(x, y, e as u8);
            }
        }
    }

    fn count(&self, kind: Kind) -> u8 {
        self.inventory[inventory_slot(kind)]
    }

    /// The cell the agent faces, if inside the grid (always, since the agent stands inside).
    fn facing(&self) -> Option<[u8; 2]> {
        let [dx, dy] = DIR_VEC[self.dir as usize];
        let x = self.agent[0].checked_add_signed(dx)?;
        let y = self.agent[1].checked_add_signed(dy)?;
        (x < SIZE && y < SIZE).then_some([x, y])
    }

    /// Move actions: set the direction, step if the target cell is inside and empty.
    fn apply_move(&mut self, action: usize) {
        let [dx, dy] = DIR_VEC[action];
        let prev_dir = self.dir;
        self.dir = action as u8;
        if prev_dir != self.dir {
            self.add_parents(2, 1 << ACTION_COL);
        }
        let target = self.agent[0]
            .checked_add_signed(dx)
            .zip(self.agent[1].checked_add_signed(dy));
        if let Some((x, y)) = target.filter(|&(x, y)| x < SIZE && y < SIZE) {
            if self.cell(x, y) == EMPTY {
                self.agent = [x, y];
                // DOWN/UP change y (variable 1), LEFT/RIGHT change x (variable 0).
                self.add_parents((action < 2) as usize, 1 << ACTION_COL);
            }
        }
    }

    /// USE: collect a primitive / remove a rock in the facing cell if the required tool is held.
    fn apply_use(&mut self) {
        let Some([x, y]) = self.facing() else { return };
        let e = self.cell(x, y) as usize;
        if e >= NUM_ENTITIES || ENTITY_KINDS[e] == WORKSHOP {
            return; // empty, boundary, or the workshop
        }
        let kind = ENTITY_KINDS[e];
        let tool = required_tool(kind);
        if tool.is_some_and(|t| self.count(t) == 0) {
            return;
        }
        self.set_cell(x, y, EMPTY);
        self.entities[e] = [0, 0];
        if is_primitive(kind) {
            // The collected inventory gets no graph edge (reference quirk, envs.md §5.6).
            self.inventory[inventory_slot(kind)] += 1;
        }
        let (ex, ey) = (entity_var(e), entity_var(e) + 1);
        let mut parents = AGENT_BITS | 1 << ex | 1 << ey | 1 << ACTION_COL;
        if let Some(t) = tool {
            parents |= 1 << inventory_var(inventory_slot(t));
        }
        self.add_parents(ex, parents);
        self.add_parents(ey, parents);
    }

    /// Craft actions: need any non-boundary thing in the facing cell and all ingredients.
    fn apply_craft(&mut self, recipe: &Recipe) {
        let Some([x, y]) = self.facing() else { return };
        if self.cell(x, y) as usize >= NUM_ENTITIES {
            return;
        }
        if recipe.ingredients.iter().any(|&(k, n)| self.count(k) < n) {
            return;
        }
        // The workshop position is the parent even when another thing was faced (quirk, §5.6);
        // consumed ingredients get no row of their own.
        let w = entity_var(WORKSHOP_ENTITY);
        let mut parents = AGENT_BITS | 1 << w | 1 << (w + 1) | 1 << ACTION_COL;
        for &(k, n) in recipe.ingredients {
            self.inventory[inventory_slot(k)] -= n;
            parents |= 1 << inventory_var(inventory_slot(k));
        }
        self.inventory[inventory_slot(recipe.output)] += 1;
        self.add_parents(inventory_var(inventory_slot(recipe.output)), parents);
    }

    /// Staged reward and `stage_completion_tracker` (`envs.md` §5.5), recomputed every step.
    fn stage(&self) -> (f32, u8) {
        // Required tools: craft tools {woodaxe, stoneaxe} plus intermediate {woodaxe} = 3 entries.
        const NUM_REQUIRED_TOOLS: u8 = 3;
        if self.count(GOLD) > 0 {
            return (1.0, NUM_REQUIRED_TOOLS + 2);
        }
        let has_woodaxe = self.count(WOODAXE) > 0;
        let has_stoneaxe = self.count(STONEAXE) > 0;
        // "Path" = some in-bounds 4-neighbour of the gold's stored position is empty; only
        // looked at when it can matter (stoneaxe held, no woodaxe).
        let has_path = || {
            let [gx, gy] = self.entities[0];
            DIR_VEC.iter().any(|&[dx, dy]| {
                let n = gx.checked_add_signed(dx).zip(gy.checked_add_signed(dy));
                n.is_some_and(|(x, y)| x < SIZE && y < SIZE && self.cell(x, y) == EMPTY)
            })
        };
        let collectable = has_stoneaxe && (has_woodaxe || has_path());
        if collectable {
            return (0.75, NUM_REQUIRED_TOOLS + 1);
        }
        let k = has_woodaxe as u8 + has_stoneaxe as u8;
        (0.5 * k as f32 / NUM_REQUIRED_TOOLS as f32, k)
    }

    /// Add parents to variable `row` of this step's graph.
    fn add_parents(&mut self, row: usize, bits: u64) {
        self.variable_graph[row] |= bits;
        self.touched |= 1 << row;
    }

    /// Back to the identity graph (only the rows the last step touched).
    fn clear_graph(&mut self) {
        let mut rows = std::mem::take(&mut self.touched);
        while rows != 0 {
            let v = rows.trailing_zeros() as usize;
            self.variable_graph[v] = 1 << v;
            rows &= rows - 1;
        }
    }

    /// OR-reduce the variable graph to the factor graph (`envs.md` §0.3).
    fn factor_graph(&self) -> Graph {
        let mut g = Graph::identity(NUM_FACTORS);
        let mut rows = self.touched;
        while rows != 0 {
            let v = rows.trailing_zeros() as usize;
            rows &= rows - 1;
            let mut bits = self.variable_graph[v] & !(1u64 << v);
            while bits != 0 {
                let parent = bits.trailing_zeros() as usize;
                g.set(VAR_FACTOR[v] as usize, VAR_FACTOR[parent] as usize);
                bits &= bits - 1;
            }
        }
        g
    }
}

/// `eye(V, V+1)`: every variable depends on itself.
fn identity_variable_graph() -> [u64; NUM_VARS] {
    std::array::from_fn(|v| 1u64 << v)
}

impl FactoredEnv for Minecraft2d {
    fn spec(&self) -> &'static EnvSpec {
        &SPEC
    }

    fn reset(&mut self, _seed: u64) {
        self.agent = RESET_AGENT;
        self.dir = RESET_DIR;
        self.entities = RESET_ENTITIES;
        self.inventory = [0; NUM_INVENTORY];
        self.step_count = 0;
        self.stage_completion = 0;
        self.variable_graph = identity_variable_graph();
        self.touched = 0;
        self.rebuild_grid();
    }

    fn step(&mut self, action: usize) -> Result<StepInfo, EnvError> {
        if action >= SPEC.num_actions() {
            return Err(EnvError::InvalidAction {
                env: SPEC.id,
                action,
                num_actions: SPEC.num_actions(),
            });
        }
        self.clear_graph();
        match action {
            0..=3 => self.apply_move(action),
            USE => self.apply_use(),
            _ => self.apply_craft(&RECIPES[action - USE - 1]),
        }
        self.step_count += 1;
        let (stage_reward, stage_completion) = self.stage();
        self.stage_completion = stage_completion;
        let success = self.count(GOLD) > 0;
        let mut tasks = [TaskOutcome::default(); MAX_TASKS];
        tasks[0] = TaskOutcome {
            reward: success as u8 as f32,
            success,
            stage_reward,
            stage_completion,
        };
        Ok(StepInfo {
            graph: self.factor_graph(),
            terminated: false,
            truncated: self.step_count >= SPEC.horizon,
            tasks,
        })
    }

    fn observe(&self, out: &mut [u8]) {
        // Assemble in a fixed-size array so the copy out is one constant-length move.
        let mut vars = [0u8; NUM_VARS];
        vars[0] = self.agent[0];
        vars[1] = self.agent[1];
        vars[2] = self.dir;
        for (e, pos) in self.entities.iter().enumerate() {
            vars[entity_var(e)..entity_var(e) + 2].copy_from_slice(pos);
        }
        vars[inventory_var(0)..].copy_from_slice(&self.inventory);
        out[..NUM_VARS].copy_from_slice(&vars);
    }

    fn step_count(&self) -> u32 {
        self.step_count
    }

    fn get_state(&self) -> serde_json::Value {
        state::to_json(self)
    }

    fn set_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        *self = state::from_json(state)?;
        Ok(())
    }

    fn variable_graph(&self) -> Option<Vec<u64>> {
        Some(self.variable_graph.to_vec())
    }

    fn render(&self) -> RenderGrid {
        picture::render(self)
    }
}

#[cfg(test)]
mod tests;
