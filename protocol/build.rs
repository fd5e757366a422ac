//! Compiles `proto/**/*.proto` with protox (no system `protoc`) and prost.
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "proto/foxglove/geometry.proto",
        "proto/foxglove/sensors.proto",
        "proto/foxglove/scene.proto",
        "proto/mineloop/v1/common.proto",
        "proto/mineloop/v1/sim_to_policy.proto",
        "proto/mineloop/v1/policy_to_sim.proto",
        "proto/mineloop/v1/episode.proto",
        "proto/mineloop/v1/ground_truth.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={f}");
    }
    let fds = protox::compile(files, ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let mut bytes = Vec::new();
    prost::Message::encode(&fds, &mut bytes)?;
    std::fs::write(out.join("file_descriptor_set.bin"), &bytes)?;
    prost_build::Config::new()
        .enable_type_names()
        .compile_well_known_types()
        .extern_path(".google.protobuf", "::prost_types")
        .compile_fds(fds)?;
    Ok(())
}
