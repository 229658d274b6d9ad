//! Any-host transport over gRPC (tonic): the `TransitionIngest` Ship stream of `skild.proto`.
//!
//! - [`ingest`]: the learner-side service and receiver (mount on the learner's server).
//! - [`server`]: a stand-alone ingest server with its own runtime.
//! - [`sender`]: the actor-side client with its window, acks, reconnect and resend.
//! - [`serve`]: how every role's server runs (health, reflection, Stats, `/metrics`, shutdown).
//! - [`shutdown`]: the shutdown signal servers, streams and role processes stop on.
//! - [`stats`]: the `Stats` service over a [`StatsHub`], and its client.
//! - [`metrics`]: Prometheus text of a stats snapshot and its HTTP endpoint.
//! - [`registry`]: actor ids handed out at connect time (leases), and the actor's lease keeper.
//! - [`tls`]: mutual TLS of every gRPC link between hosts (`--tls-cert/--tls-key/--tls-ca`).
//! - [`flow`]: the HTTP/2 flow-control windows of every server and client.
//! - [`probe`]: client probes of health, reflection and `/metrics` (readiness checks, tests).

pub mod flow;
pub mod ingest;
pub mod metrics;
pub mod probe;
pub mod registry;
pub mod sender;
pub mod serve;
pub mod server;
pub mod shutdown;
pub mod stats;
pub mod tls;

pub use ingest::{ingest_service, IngestConfig, IngestReceiver, IngestService, StreamCounters};
pub use sender::GrpcSender;
pub use serve::{serve, RunningServer, ServeConfig, ServeError, ServiceSet, Shutdown};
pub use server::GrpcIngest;
pub use stats::{ClientError, StatsClient, StatsHub};
pub use tls::{Tls, TlsError, TlsFiles};

#[cfg(test)]
mod bad_input_tests;
#[cfg(test)]
mod serve_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tls_tests;
