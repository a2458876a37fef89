//! Compiles `proto/vega/*.proto` with protox (no system `protoc`), generates the prost types, and writes the
//! FileDescriptorSet (with every dependency, without source info) that MCAP schemas carry.

use prost::Message;

const PROTO_FILES: &[&str] = &["vega/shard.proto"];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let manifest_dir = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?);
    let include = manifest_dir.join("proto");
    for file in PROTO_FILES {
        println!("cargo:rerun-if-changed={}", include.join(file).display());
    }
    println!("cargo:rerun-if-changed=build.rs");

    let mut compiler = protox::Compiler::new([&include])?;
    compiler.include_imports(true).include_source_info(true);
    compiler.open_files(PROTO_FILES)?;
    let fds = compiler.file_descriptor_set();

    // The schema bytes: the same set without comments and source spans (smaller, and independent of the
    // formatting of the .proto files).
    let mut schema_fds = fds.clone();
    for file in &mut schema_fds.file {
        file.source_code_info = None;
    }
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out_dir.join("vega_descriptor_set.bin"), schema_fds.encode_to_vec())?;

    prost_build::Config::new().enable_type_names().compile_fds(fds)?;
    Ok(())
}
