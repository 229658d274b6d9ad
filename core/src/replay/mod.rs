//! The learner's lower replay: where a transition is *stored* (spec §2.6, §2.2, §3.3, §3.4, §4.1).
//!
//! [`LowerReplay`] keeps the compact columns of [`crate::transition::TransitionBatch`] (u8
//! observation values, u32 graph bit rows — no float one-hots) in one circular sub-buffer per
//! env stream (actor id, env slot), so the skill segments of an env are contiguous (tianshou
//! `VectorReplayBuffer`). On top of the columns it keeps the graph counts (§2.2), one dynamics
//! priority tree (α 0.6) and N policy trees (α 0.4, PSER + graph-count weights), and samples:
//! - [`LowerReplay::sample_dynamics`]: PER batches of (s, a, s') for the dynamics model (§4A.1);
//! - [`LowerReplay::sample_policy`]: PER batches for factor policy i with HER relabelling,
//!   n-step windows and everything the lower reward needs per window step (§4A.2);
//! - [`LowerReplay::sample_uniform`]: uniform batches for the discriminator (§4A.3).
//!
//! Files: [`store`] (columns, streams, ingest), [`segments`] (the small ring copy around a
//! sample that HER and n-step run on), [`dynamics`], [`policy`], [`uniform`], [`checkpoint`].
//! Data structures: [`ring`] (slot arithmetic of the circular, segmented store), [`sum_tree`] and
//! [`per`] (prioritised sampling with IS weights), [`running_window`] (the windowed running mean / std
//! the priority updates normalise by). [`synthetic`]: deterministic pseudo-random replay contents
//! of a real env's shape for the update steps' tests and benchmarks.

pub mod checkpoint;
pub mod dynamics;
pub mod error;
pub mod per;
pub mod policy;
pub mod ring;
pub mod running_window;
pub mod segments;
pub mod settings;
pub mod store;
pub mod sum_tree;
pub mod synthetic;
pub mod uniform;

pub use dynamics::DynamicsBatch;
pub use error::ReplayError;
pub use policy::{PolicyBatch, PolicyStep};
pub use settings::ReplaySettings;
pub use store::{LowerReplay, SampledSlots, StreamKey};
pub use uniform::UniformBatch;
