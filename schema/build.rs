//! Compiles the log schemas, `proto/*.proto`, with protox (a protobuf compiler written in Rust:
//! no protoc) into prost types and into the descriptor sets the crate embeds.

use prost::Message;
use prost_types::FileDescriptorSet;
use std::path::PathBuf;

/// The logged messages; its descriptor is every log channel's schema.
const LOGGED: &str = "pantograph.proto";
/// Partial views of logged messages, for faster decoding; never logged.
const VIEWS: &str = "views.proto";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let out = PathBuf::from(std::env::var_os("OUT_DIR").ok_or("OUT_DIR is not set")?);
    // With source info, so the generated types carry the .proto comments as docs.
    let compiled = protox::compile([LOGGED, VIEWS], ["proto"])?;
    for (file, written) in [(LOGGED, "pantograph.fds"), (VIEWS, "views.fds")] {
        let mut descriptor = compiled
            .file
            .iter()
            .find(|f| f.name() == file)
            .cloned()
            .ok_or_else(|| format!("{file} is not in the compiled set"))?;
        // Comments and spans are of no use to a log reader.
        descriptor.source_code_info = None;
        let set = FileDescriptorSet {
            file: vec![descriptor],
        };
        std::fs::write(out.join(written), set.encode_to_vec())?;
    }
    prost_build::Config::new().compile_fds(compiled)?;
    Ok(())
}
