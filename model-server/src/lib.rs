//! The model-server role: keeps the last weight versions and broadcasts them to actors.
//!
//! # Layout
//! - [`weights`]: one version ([`Weights`]) and the checks every receiver applies to it.
//! - [`store`]: the last K versions, strictly increasing, newest on a watch channel.
//! - [`service`]: the tonic `skild.v1.ModelServer` service over the store.
//! - [`server`]: the whole process: the service plus Stats, health, reflection, `/metrics`.
//! - [`client`]: [`WeightsPublisher`] (learner) and [`WeightsSubscriber`] (actors).

pub mod client;
pub mod server;
pub mod service;
pub mod store;
pub mod weights;

pub use client::{Backoff, SubscriberConfig, WeightsPublisher, WeightsSubscriber};
pub use server::{ModelServerConfig, RunningModelServer};
pub use service::ModelService;
pub use store::{Published, StoreError, WeightStore};
pub use weights::{synthetic_safetensors, Weights, WeightsError, DEFAULT_MAX_WEIGHTS_BYTES};

#[cfg(test)]
mod tests;
