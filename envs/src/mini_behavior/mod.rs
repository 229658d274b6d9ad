//! Mini-BEHAVIOR factored envs: Installing a Printer, Thawing Frozen Food, Cleaning a Car
//! (`shared/spec/envs.md` §1–§4, state format `shared/spec/trace-format.md` §3).
//!
//! # Layout
//! - [`grid`]: cells × 3 layers, furniture, small objects, reachability, drop targets (§1.1–§1.4).
//! - [`schema`]: the static object lists and checkpoint names of each env.
//! - [`state_json`]: the trace `initial_state` JSON, read with validation and written back.
//! - [`checkpoints`]: sticky stage checkpoints and the sparse reward (§1.7).
//! - [`engine`]: reset layout, drop-layer RNG / forced draws, variable → factor graph reduction,
//!   the step's result.
//! - [`moves`]: the agent's shared moves (turn, forward, toggle, pickup, drop) and their edges.
//! - [`factored`]: [`factored::MiniBehavior`], the [`crate::FactoredEnv`] every env is: the core
//!   played by that env's [`factored::Rules`].
//! - [`printer`], [`thawing`], [`cleaning_car`]: the three envs (§2, §3, §4).
//! - [`render`]: glyph/colour frames.
//!
//! The hot path (`reset`, `step`, `observe`) works on fixed-size `Copy` arrays and never
//! allocates; JSON is only touched by `get_state` / `set_state`.

pub mod checkpoints;
pub mod cleaning_car;
pub mod engine;
pub mod factored;
pub mod grid;
pub mod moves;
pub mod printer;
pub mod render;
pub mod schema;
pub mod state_json;
pub mod thawing;

pub use cleaning_car::CleaningCar;
pub use printer::InstallingPrinter;
pub use thawing::Thawing;
