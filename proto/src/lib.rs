//! The skild wire contract: `skild.proto` compiled with tonic/prost (protox: no system protoc).
//!
//! # Layout
//! - [`v1`]: generated messages, clients (`*_client`) and servers (`*_server`) of package
//!   `skild.v1`: `TransitionIngest`, `ActorRegistry`, `ModelServer`, `Stats`.
//! - [`FILE_DESCRIPTOR_SET`]: the encoded descriptor set, for tonic-reflection.
//! - [`PROTOCOL_VERSION`] and [`check_version`]: the version every message carries.
//! - [`codec`]: the codec of every method; bytes that are not the message are INVALID_ARGUMENT.
//!
//! The mapping between [`v1::TransitionBatch`] and the in-memory
//! `skild_core::transition::TransitionBatch` lives in `skild-transport` (`wire.rs`), in one place.

pub mod codec;

/// Generated code of package `skild.v1` (see `skild.proto` for every field's units and guarantees).
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("skild.v1");
}

/// Encoded `FileDescriptorSet` of `skild.proto` (register with tonic-reflection).
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/skild_descriptor.bin"));

/// The protocol version this build speaks; every message carries it in `protocol_version`.
pub const PROTOCOL_VERSION: u32 = 1;

/// Reject a message whose `protocol_version` differs from ours, naming the message.
/// `FAILED_PRECONDITION`: the peer runs a different build and must be upgraded, not retried.
pub fn check_version(message: &'static str, got: u32) -> Result<(), tonic::Status> {
    if got == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(tonic::Status::failed_precondition(format!(
            "{message}.protocol_version = {got}; this server speaks protocol_version {PROTOCOL_VERSION}"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn descriptor_set_names_every_service() {
        let fds = prost_types::FileDescriptorSet::decode(FILE_DESCRIPTOR_SET)
            .expect("valid descriptor set");
        let file = fds
            .file
            .iter()
            .find(|f| f.name() == "skild.proto")
            .expect("skild.proto in the set");
        let services: Vec<&str> = file.service.iter().map(|s| s.name()).collect();
        assert_eq!(
            services,
            ["TransitionIngest", "ActorRegistry", "ModelServer", "Stats"]
        );
    }

    #[test]
    fn version_check_names_the_field() {
        assert!(check_version("ShipRequest", PROTOCOL_VERSION).is_ok());
        let err = check_version("ShipRequest", 7).unwrap_err();
        assert_eq!(err.code(), tonic::Code::FailedPrecondition);
        assert!(
            err.message().contains("ShipRequest.protocol_version = 7"),
            "{}",
            err.message()
        );
    }
}
