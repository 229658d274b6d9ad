//! Factored environments of SkiLD and their ground-truth local-dependency graphs.
//!
//! # Layout
//! - [`graph`]: the N×(N+1) dependency bit matrix shared with learned graph inference.
//! - [`spec`]: static description of an env (factors, variables, actions, tasks).
//! - [`env`]: the [`FactoredEnv`] trait and what a step returns.
//! - [`mini_behavior`]: Installing a Printer, Thawing Frozen Food, Cleaning a Car.
//! - [`minecraft2d`]: 2D Minecraft (CraftWorld, goal gold).
//! - [`vec_env`]: N envs stepped together in flat structure-of-arrays buffers (what actors use).
//! - [`trace`], [`replay`]: the reference trace format and conformance replay.
//! - [`render`]: ASCII and image frames of a state.
//!
//! Rules: `shared/spec/envs.md`; trace format: `shared/spec/trace-format.md`.

pub mod env;
pub mod graph;
pub mod minecraft2d;
pub mod mini_behavior;
pub mod record;
pub mod registry;
pub mod render;
pub mod replay;
pub mod shared_data;
pub mod spec;
pub mod trace;
pub mod vec_env;

pub use env::{EnvError, FactoredEnv, RngDraw, StepInfo, TaskOutcome, MAX_TASKS};
pub use graph::{Graph, GraphError, GraphRow, MAX_FACTORS};
pub use registry::{make_env, spec_of, ENV_IDS};
pub use render::{RenderCell, RenderGrid};
pub use shared_data::find_shared_dir;
pub use spec::{EnvSpec, FactorSpec};
