//! What the three mini-behavior envs share besides the grid: the reset layout, checkpoints,
//! env variables, the drop-layer RNG with forced draws (`shared/spec/trace-format.md` §7), the
//! variable graph, its OR-reduction to the factor graph (`shared/spec/envs.md` §0.3) and the
//! step's result.

use super::checkpoints::Checkpoints;
use super::grid::{Layers, World};
use super::state_json::{read_state, write_state};
use crate::env::{EnvError, RngDraw, StepInfo, TaskOutcome, MAX_TASKS};
use crate::graph::Graph;
use crate::spec::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Most variables of a mini-behavior env (thawing and cleaning car have 18).
pub const MAX_VARS: usize = 18;
/// Graph bit of the agent's direction (variable 2 in every env).
pub const AGENT_DIR: u64 = 1 << 2;
/// Graph bits of all the agent's variables: x, y (0, 1) and direction.
pub const AGENT: u64 = 0b11 | AGENT_DIR;
/// The identity variable graph (rows beyond an env's V are never read).
const IDENTITY: [u64; MAX_VARS] = {
    let mut rows = [0u64; MAX_VARS];
    let mut r = 0;
    while r < MAX_VARS {
        rows[r] = 1 << r;
        r += 1;
    }
    rows
};
/// Capacity of the forced-draw queue (a step makes at most one draw).
const MAX_FORCED: usize = 4;

/// State and bookkeeping shared by the mini-behavior envs.
#[derive(Debug, Clone)]
pub struct Core {
    /// The env's static spec.
    pub spec: &'static EnvSpec,
    /// Current state.
    pub world: World,
    /// The paper layout `reset` returns to.
    pub paper: World,
    /// Stage checkpoints of every task.
    pub ckpt: Checkpoints,
    /// Printer: `[table_cleaned, printer_ready]`; unused otherwise.
    pub env_vars: [bool; 2],
    /// Variable graph of the last step: row r = bits over variables, bit V = action.
    pub vgraph: [u64; MAX_VARS],
    /// The action's bit in a variable-graph row (`1 << V`).
    pub action_bit: u64,
    /// Drop-layer randomness.
    pub draws: Draws,
}

/// The drop-layer RNG, the queue of forced results and the record of the last step's draws.
#[derive(Debug, Clone)]
pub struct Draws {
    rng: ChaCha8Rng,
    forced: [u8; MAX_FORCED],
    n_forced: u8,
    used_forced: u8,
    record: [RngDraw; 1],
    n_record: u8,
}

/// What a step must restore when a forced draw turns out invalid.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    world: World,
    ckpt: Checkpoints,
    env_vars: [bool; 2],
}

impl Core {
    /// A core reset to `paper` with the RNG seeded from `seed`.
    pub fn new(spec: &'static EnvSpec, paper: World, seed: u64) -> Self {
        let mut c = Core {
            spec,
            world: paper,
            paper,
            ckpt: Checkpoints::default(),
            env_vars: [false; 2],
            vgraph: [0; MAX_VARS],
            action_bit: 1 << spec.num_vars(),
            draws: Draws {
                rng: ChaCha8Rng::seed_from_u64(seed),
                forced: [0; MAX_FORCED],
                n_forced: 0,
                used_forced: 0,
                record: [RngDraw {
                    options: [0; 3],
                    len: 0,
                    result: 0,
                }],
                n_record: 0,
            },
        };
        c.reset(seed);
        c
    }

    /// Back to the paper layout, checkpoints cleared, RNG reseeded.
    pub fn reset(&mut self, seed: u64) {
        self.world = self.paper;
        self.ckpt = Checkpoints::default();
        self.env_vars = [false; 2];
        self.draws.rng = ChaCha8Rng::seed_from_u64(seed);
        self.draws.n_forced = 0;
        self.draws.used_forced = 0;
        self.draws.n_record = 0;
    }

    /// Start a step: clear the draw record and the variable graph (identity over the env's
    /// `V` variables; a compile-time count so the reset is a few register stores).
    #[inline]
    pub fn begin_step<const V: usize>(&mut self) {
        self.draws.n_record = 0;
        self.vgraph[..V].copy_from_slice(&IDENTITY[..V]);
    }

    /// End a step: forced draws only ever apply to the step right after `force_draws`.
    #[inline]
    pub fn end_step(&mut self) {
        self.draws.n_forced = 0;
        self.draws.used_forced = 0;
    }

    /// Are forced draws queued (then a step snapshots the state to undo a bad draw)?
    #[inline]
    pub fn has_forced(&self) -> bool {
        self.draws.n_forced > 0
    }

    /// Copy of everything a step changes.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            world: self.world,
            ckpt: self.ckpt,
            env_vars: self.env_vars,
        }
    }

    /// Undo a step.
    pub fn restore(&mut self, s: &Snapshot) {
        self.world = s.world;
        self.ckpt = s.ckpt;
        self.env_vars = s.env_vars;
    }

    /// Factor graph by OR-reducing the variable graph; `starts` = first variable of each
    /// factor plus V at the end.
    #[inline]
    pub fn factor_graph(&self, starts: &[u8]) -> Graph {
        let n = starts.len() - 1;
        let v = starts[n] as u32;
        let mut g = Graph::empty(n);
        for i in 0..n {
            let mut r = 0u64;
            for row in &self.vgraph[starts[i] as usize..starts[i + 1] as usize] {
                r |= row;
            }
            let mut bits = (((r >> v) & 1) as u32) << n;
            for j in 0..n {
                let mask = ((1u64 << (starts[j + 1] - starts[j])) - 1) << starts[j];
                bits |= ((r & mask != 0) as u32) << j;
            }
            g.set_row(i, bits);
        }
        g
    }

    /// The step's result: each task's outcome from `outcome(task, checkpoints)`, the factor graph
    /// over `starts` (see [`Core::factor_graph`]), truncation at the horizon.
    #[inline]
    pub fn finish_step(
        &mut self,
        starts: &[u8],
        outcome: impl Fn(usize, &mut Checkpoints) -> TaskOutcome,
    ) -> StepInfo {
        let mut tasks = [TaskOutcome::default(); MAX_TASKS];
        for (t, out) in tasks.iter_mut().enumerate().take(self.spec.tasks.len()) {
            *out = outcome(t, &mut self.ckpt);
        }
        StepInfo {
            graph: self.factor_graph(starts),
            terminated: false,
            truncated: self.world.step_count >= self.spec.horizon,
            tasks,
        }
    }

    /// Variable graph of the last step as V rows.
    pub fn variable_graph(&self) -> Vec<u64> {
        self.vgraph[..self.spec.num_vars()].to_vec()
    }

    /// `get_state` in the trace format.
    pub fn get_state(&self) -> serde_json::Value {
        write_state(self.spec, &self.world, &self.ckpt, &self.env_vars)
    }

    /// `set_state`: validate fully, then replace the state (nothing changes on error).
    pub fn set_state(&mut self, v: &serde_json::Value) -> Result<(), EnvError> {
        let s = read_state(self.spec, self.paper.schema, v)?;
        self.world = s.world;
        self.ckpt = s.ckpt;
        self.env_vars = s.env_vars;
        self.draws.n_record = 0;
        Ok(())
    }
}

impl Draws {
    /// Pick a drop layer uniformly among `options` (or take the next forced result) and record it.
    #[inline]
    pub fn choose(&mut self, options: Layers) -> Result<u8, EnvError> {
        let opts = &options.list[..options.len as usize];
        let result = if self.used_forced < self.n_forced {
            let r = self.forced[self.used_forced as usize];
            self.used_forced += 1;
            if !opts.contains(&r) {
                return Err(EnvError::BadForcedDraw {
                    options: opts.to_vec(),
                    result: r,
                });
            }
            r
        } else {
            opts[self.rng.random_range(0..opts.len())]
        };
        if (self.n_record as usize) < self.record.len() {
            self.record[self.n_record as usize] = RngDraw {
                options: options.list,
                len: options.len,
                result,
            };
            self.n_record += 1;
        }
        Ok(result)
    }

    /// Queue results for the next step's draws (extra results beyond the capacity are dropped).
    pub fn force_draws(&mut self, results: &[u8]) {
        let n = results.len().min(MAX_FORCED);
        self.forced[..n].copy_from_slice(&results[..n]);
        self.n_forced = n as u8;
        self.used_forced = 0;
    }

    /// Draws of the last step.
    pub fn last_draws(&self) -> &[RngDraw] {
        &self.record[..self.n_record as usize]
    }
}
