//! A mini-behavior env as a [`FactoredEnv`]: [`MiniBehavior`] holds the shared [`Core`] and
//! follows the [`Rules`] of one env; everything but those rules is written once, here.

use super::engine::Core;
use super::grid::World;
use super::render::render_world;
use crate::env::{EnvError, FactoredEnv, RngDraw, StepInfo};
use crate::render::RenderGrid;
use crate::spec::EnvSpec;
use std::marker::PhantomData;

/// What one mini-behavior env adds to the shared [`Core`].
pub trait Rules: Send {
    /// The env's static spec.
    const SPEC: &'static EnvSpec;
    /// Does the reference env report a variable-level graph (cleaning_car does not)?
    const VARIABLE_GRAPH: bool;

    /// The paper's start layout (`reset` returns to it).
    fn paper_layout() -> World;

    /// One step with a valid action id.
    fn step(c: &mut Core, action: usize) -> Result<StepInfo, EnvError>;

    /// Write the compact observation (length `SPEC.num_vars()`) into `out`.
    fn observe(c: &Core, out: &mut [u8]);

    /// Lines shown under the rendered grid besides the object captions (env variables).
    fn render_notes(_c: &Core) -> Vec<String> {
        Vec::new()
    }
}

/// A mini-behavior env: the shared core, played by the rules `R`.
#[derive(Debug, Clone)]
pub struct MiniBehavior<R> {
    core: Core,
    rules: PhantomData<R>,
}

impl<R: Rules> MiniBehavior<R> {
    /// A new env at the paper layout, its drop-layer RNG seeded from `seed`.
    pub fn new(seed: u64) -> Self {
        MiniBehavior {
            core: Core::new(R::SPEC, R::paper_layout(), seed),
            rules: PhantomData,
        }
    }
}

impl<R: Rules> FactoredEnv for MiniBehavior<R> {
    fn spec(&self) -> &'static EnvSpec {
        R::SPEC
    }

    fn reset(&mut self, seed: u64) {
        self.core.reset(seed);
    }

    /// An invalid action id is an error that changes nothing; with forced (replay) draws
    /// queued, the state is snapshotted first so that a forced draw that does not fit undoes
    /// the whole step.
    fn step(&mut self, action: usize) -> Result<StepInfo, EnvError> {
        if action >= R::SPEC.num_actions() {
            return Err(EnvError::InvalidAction {
                env: R::SPEC.id,
                action,
                num_actions: R::SPEC.num_actions(),
            });
        }
        if !self.core.has_forced() {
            return R::step(&mut self.core, action);
        }
        let saved = self.core.snapshot();
        let out = R::step(&mut self.core, action);
        if out.is_err() {
            self.core.restore(&saved);
        }
        self.core.end_step();
        out
    }

    fn observe(&self, out: &mut [u8]) {
        R::observe(&self.core, out);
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
        R::VARIABLE_GRAPH.then(|| self.core.variable_graph())
    }

    fn force_draws(&mut self, results: &[u8]) {
        self.core.draws.force_draws(results);
    }

    fn last_draws(&self) -> &[RngDraw] {
        self.core.draws.last_draws()
    }

    fn render(&self) -> RenderGrid {
        render_world(&self.core.world, &R::render_notes(&self.core))
    }
}
