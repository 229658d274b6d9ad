//! The one trait every factored env implements, and what a step returns.

use crate::graph::Graph;
use crate::render::RenderGrid;
use crate::spec::EnvSpec;

/// Most downstream tasks any env reports per step (thawing has 5).
pub const MAX_TASKS: usize = 5;

/// Errors of env construction, stepping and state restoring. Every variant names what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("unknown env {name:?}; known envs: {}", known.join(", "))]
    UnknownEnv {
        name: String,
        known: Vec<&'static str>,
    },
    #[error("unknown task {task:?} for env {env}; its tasks: {}", known.join(", "))]
    UnknownTask {
        env: &'static str,
        task: String,
        known: Vec<&'static str>,
    },
    #[error("invalid action {action} for env {env}: actions are 0..{num_actions}")]
    InvalidAction {
        env: &'static str,
        action: usize,
        num_actions: usize,
    },
    /// A state (from `set_state`, a trace or a checkpoint) that breaks the env's rules.
    #[error("invalid {env} state: field `{field}`: {why}")]
    InvalidState {
        env: &'static str,
        field: String,
        why: String,
    },
    /// A forced random draw (trace replay) that does not fit the draw the env makes.
    #[error("forced random draw {result} is not among the options {options:?}")]
    BadForcedDraw { options: Vec<u8>, result: u8 },
}

/// Reward bookkeeping of one downstream task for one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TaskOutcome {
    /// Sparse reward returned by the reference `step()` for this task (−1/0 mini-behavior, 0/1 minecraft).
    pub reward: f32,
    /// `info["success"]` (note the printer's one-step lag, envs.md §2.4).
    pub success: bool,
    /// The reference `update_stage_checkpoint()` return value (minecraft: the staged reward).
    pub stage_reward: f32,
    /// `info["stage_completion"]`.
    pub stage_completion: u8,
}

/// What one `step` returns besides the new observation (read with [`FactoredEnv::observe`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Ground-truth factor graph of this transition (N×(N+1)).
    pub graph: Graph,
    /// Always false in these envs (episodes end only by truncation).
    pub terminated: bool,
    /// `step_count >= max_steps`.
    pub truncated: bool,
    /// One entry per task of `spec().tasks` (the rest unused).
    pub tasks: [TaskOutcome; MAX_TASKS],
}

/// A random draw made inside `step` (only the drop-layer choice of thawing/cleaning_car).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RngDraw {
    /// Candidate layers, in the order the reference computes them (first `len` used).
    pub options: [u8; 3],
    /// Number of valid entries in `options`.
    pub len: u8,
    /// The chosen layer.
    pub result: u8,
}

impl RngDraw {
    /// The valid candidate layers.
    pub fn options(&self) -> &[u8] {
        &self.options[..self.len as usize]
    }
}

/// A factored environment (objects = factors). Object safe; hot loops use the concrete types.
///
/// The observation is *compact*: one `u8` per discrete variable (V values, factor order, then
/// component order), from which the flat one-hot vector of the reference is derived with
/// [`EnvSpec::one_hot_into`].
pub trait FactoredEnv: Send {
    /// Static description (factors, actions, horizon, tasks).
    fn spec(&self) -> &'static EnvSpec;

    /// Start a new episode from the paper's layout. `seed` seeds the env's own RNG (drop-layer
    /// choices); the paper layouts themselves are deterministic.
    fn reset(&mut self, seed: u64);

    /// Apply one primitive action. An action id outside `0..num_actions` is an error and leaves
    /// the env unchanged.
    fn step(&mut self, action: usize) -> Result<StepInfo, EnvError>;

    /// Write the current compact observation (length `spec().num_vars()`) into `out`.
    fn observe(&self, out: &mut [u8]);

    /// Steps taken in the current episode.
    fn step_count(&self) -> u32;

    /// Full simulator state as JSON, in the trace `initial_state` format
    /// (`shared/spec/trace-format.md` §3, minecraft §10), so that any episode can be restored.
    fn get_state(&self) -> serde_json::Value;

    /// Restore a state produced by [`FactoredEnv::get_state`] or read from a trace's
    /// `initial_state`. A state that breaks the rules (two objects in one slot, a position off
    /// the grid, unknown names…) is an [`EnvError::InvalidState`] naming the field.
    fn set_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError>;

    /// Variable-level ground-truth graph of the last step (V rows of V+1 bits, column V = action),
    /// where the reference env provides one (not cleaning_car).
    fn variable_graph(&self) -> Option<Vec<u64>> {
        None
    }

    /// Results to use, in order, for the random draws of the next `step` (trace replay).
    fn force_draws(&mut self, _results: &[u8]) {}

    /// The random draws the last `step` made.
    fn last_draws(&self) -> &[RngDraw] {
        &[]
    }

    /// Character/colour picture of the current state, for ASCII and PNG/GIF rendering.
    fn render(&self) -> RenderGrid;
}
