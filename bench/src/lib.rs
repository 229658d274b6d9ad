//! Benchmarks of skild's parts, each measured in-process on this machine; `skild bench …` (and
//! `skild env bench`) print their tables. The product crates carry no benchmark code: what a
//! benchmark needs from them is their public API.
//!
//! # Layout
//! - [`env`]: env stepping throughput with random actions (`skild env bench`).
//! - [`dynamics`]: dynamics updates/s and pCMI graphs/s (`skild bench dynamics`).
//! - [`transport`]: one sender → one receiver over every transport, next to memcpy
//!   (`skild bench transport`).
//! - [`durability`]: acknowledged transitions/s at `train.durability = process` and `host`
//!   (`skild bench durability`).
//! - [`weights`]: weight-broadcast latency to N subscribers over loopback (`skild bench weights`).
//! - [`learner`]: every learner's update speed, matmul FLOPs per env step against the measured
//!   matmul peak (`skild bench learner`).
//! - [`flops`]: matmul FLOP counts of every model, the learner benchmark's arithmetic budget.
//! - Criterion benches (`cargo bench -p skild-bench`): `env_step` (every env through `VecEnv`)
//!   and `replay` (ingest and sampling of the lower replay at Cleaning Car's dimensions).

pub mod durability;
pub mod dynamics;
pub mod env;
pub mod flops;
pub mod learner;
pub mod transport;
pub mod weights;

/// Held by the tests that run matmuls, so that a matmul census in one test (a process-wide
/// recording) sees only that test's products.
#[cfg(test)]
pub(crate) static MATMUL_TESTS: std::sync::Mutex<()> = std::sync::Mutex::new(());
