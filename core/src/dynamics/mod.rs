//! Learned local-dependency inference (`shared/spec/skild.md` §2.1, §2.6, §4A.1): the
//! per-factor-head attention dynamics model, its training step, and point-wise CMI graph
//! inference by masking each input.
//!
//! # Layout
//! - [`config`]: hyperparameters with the reference defaults.
//! - [`evaluation`]: the model's inferred graphs against the env's ground truth on held-out
//!   random play (precision / recall, the per-transition CSV).
//! - [`encoding`]: compact `u8` observations → input tokens and per-variable targets.
//! - [`mask`]: keep factors of the input tokens for several passes at once.
//! - [`model`]: [`DynamicsModel`] (`new(vb, cfg, layout)`, `forward(tokens, mask)`).
//! - [`loss`]: cross-entropy, training masks and mixup.
//! - [`pcmi`]: graph inference from N+2 masked passes in one batched forward.
//! - [`trainer`]: Adam + clipping, one `update(batch)` per dynamics step (the learner step over
//!   the replay is [`crate::updates::dynamics`]).
//! - [`init`]: seeded weight initialisation behind candle's `VarBuilder`.
//! - [`synthetic`]: pseudo-random transitions of an env's dimensions (tests, benchmarks).

pub mod config;
pub mod encoding;
pub mod evaluation;
pub mod init;
pub mod loss;
pub mod mask;
pub mod model;
pub mod pcmi;
pub mod synthetic;
pub mod trainer;

pub use config::DynamicsConfig;
pub use encoding::TokenLayout;
pub use mask::TokenMask;
pub use model::DynamicsModel;
pub use pcmi::{infer_graphs, GraphInference};
pub use trainer::{DynamicsTrainer, UpdateStats};

/// A batch of transitions in compact form: `obs`/`next_obs` hold V `u8` values per transition
/// (see `EnvSpec::var_range`), `actions` one primitive action id per transition.
#[derive(Debug, Clone, Copy)]
pub struct DynamicsBatch<'a> {
    /// Current observations, `(batch, V)` row-major.
    pub obs: &'a [u8],
    /// Actions, `(batch,)`.
    pub actions: &'a [u8],
    /// Next observations, `(batch, V)` row-major.
    pub next_obs: &'a [u8],
}

impl DynamicsBatch<'_> {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True when the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// Errors of the dynamics model, its config, its inputs and its checkpoints.
#[derive(Debug, thiserror::Error)]
pub enum DynamicsError {
    /// A tensor operation failed (shapes, missing weights, I/O inside candle).
    #[error("dynamics tensor op: {0}")]
    Candle(#[from] candle_core::Error),
    /// The config TOML could not be parsed (unknown key, wrong type).
    #[error("dynamics config: {0}")]
    ConfigParse(String),
    /// A config value breaks a constraint.
    #[error("dynamics config field `{field}` = {value}: {why}")]
    Config {
        field: &'static str,
        value: String,
        why: String,
    },
    /// A batch slice has the wrong length.
    #[error("dynamics batch field `{field}` has {len} values; expected {expected}")]
    BatchShape {
        field: &'static str,
        len: usize,
        expected: usize,
    },
    /// A batch value is out of range.
    #[error("dynamics batch field `{field}`[{index}] = {value}; must be < {limit}")]
    BatchValue {
        field: &'static str,
        index: usize,
        value: usize,
        limit: usize,
    },
    /// A saved trainer state that cannot be restored.
    #[error("dynamics state {path}: {msg}")]
    State { path: String, msg: String },
    /// The env has no factors or more than the graph type holds.
    #[error("dynamics for {factors} factors: need 1..={max}")]
    FactorCount { factors: usize, max: usize },
}
