//! Compiles the `.proto` files of this folder, the one source of the wire contract, with the
//! vendored protoc (no system install needed), and writes the descriptor set that gRPC
//! reflection serves.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut config = prost_build::Config::new();
    config.protoc_executable(protoc_bin_vendored::protoc_bin_path()?);
    // Large payloads decode as `Bytes` slices of the received buffer: no copies.
    config.bytes(["."]);
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let protos = [
        "fa_ddqn/replay/v1/replay.proto",
        "fa_ddqn/replay/v1/encoded.proto",
        "fa_ddqn/replay/v1/checkpoint.proto",
        "fa_ddqn/learner/v1/weights.proto",
        "fa_ddqn/policy/v1/policy.proto",
    ];
    tonic_prost_build::configure()
        // prost's codec, but a request the server cannot decode is INVALID_ARGUMENT.
        .codec_path("crate::codec::Codec")
        .file_descriptor_set_path(out.join("fa_ddqn_descriptor.bin"))
        .compile_with_config(config, &protos, &["."])?;
    for proto in protos {
        println!("cargo:rerun-if-changed={proto}");
    }
    Ok(())
}
