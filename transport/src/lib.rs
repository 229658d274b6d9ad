//! Where transitions are shipped: the iceoryx2 (same host) and gRPC (any host) implementations
//! of the `skild_core::transport` traits (`shared/spec/skild.md` §4; design.md).
//!
//! # Layout
//! - [`wire`]: the one mapping between `TransitionBatch` and the protobuf message.
//! - [`grpc`]: tonic client ([`GrpcSender`]) and ingest service / server ([`GrpcIngest`]); the
//!   plumbing every role's server shares ([`grpc::serve`]: health, reflection, Stats, `/metrics`).
//! - [`iceoryx`]: shared-memory publish–subscribe ([`ShmSender`], [`ShmReceiver`]).
//!
//! Both transports keep the delivery contract of `skild_core::transport`: sequenced, bounded
//! window with backpressure, cumulative acks, resend of exactly the unacknowledged batches after
//! a reconnect, idempotent receiver.

pub mod grpc;
pub mod iceoryx;
pub mod wire;

pub use grpc::{
    ingest_service, GrpcIngest, GrpcSender, IngestConfig, IngestReceiver, IngestService,
};
pub use iceoryx::{ShmConfig, ShmReceiver, ShmSender};
