//! Compile `skild.proto` without a system `protoc`: protox parses it into a FileDescriptorSet,
//! tonic-prost-build generates messages, clients and servers from that set, and the set itself
//! is written to OUT_DIR for tonic-reflection.

use prost::Message;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "skild.proto";
    println!("cargo:rerun-if-changed={proto}");
    let fds = protox::compile([proto], ["."])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("skild_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        // Columns stay `bytes::Bytes`: a batch moves into and out of messages without copies.
        .bytes(".skild.v1")
        // Undecodable bytes are the peer's fault: INVALID_ARGUMENT (src/codec.rs), not INTERNAL.
        .codec_path("crate::codec::SkildCodec")
        .compile_fds(fds)?;
    Ok(())
}
