//! Any-host transport over gRPC (tonic): the `TransitionIngest` Ship stream of `skild.proto`.
//!
//! - [`ingest`]: the learner-side service and receiver (mount on the learner's server).
//! - [`server`]: a stand-alone ingest server with its own runtime.
//! - [`sender`]: the actor-side client with its window, acks, reconnect and resend.

pub mod ingest;
pub mod sender;
pub mod server;

pub use ingest::{ingest_service, IngestConfig, IngestReceiver, IngestService, StreamCounters};
pub use sender::GrpcSender;
pub use server::GrpcIngest;

#[cfg(test)]
mod tests;
