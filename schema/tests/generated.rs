//! The code and descriptor sets in `src/generated/` are what protox and prost-build make of
//! `proto/*.proto` now, byte for byte: the `.proto` files stay the one source of the schemas,
//! and a build compiles no protobuf compiler. After an edit of them,
//! `PANTOGRAPH_REGENERATE=1 cargo test -p hil-schema --test generated` rewrites the files.

use prost::Message;
use prost_types::FileDescriptorSet;
use std::path::Path;

/// The logged messages; its descriptor is every log channel's schema.
const LOGGED: &str = "pantograph.proto";
/// Partial views of logged messages, for faster decoding; never logged.
const VIEWS: &str = "views.proto";
/// What the crate includes from `src/generated/`.
const FILES: [&str; 4] = [
    "pantograph.rs",
    "pantograph.views.rs",
    "pantograph.fds",
    "views.fds",
];

/// Compile the schemas into `out`: the prost types and each file's descriptor set.
fn generate(out: &Path) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    // With source info, so the generated types carry the .proto comments as docs.
    let compiled = protox::compile([LOGGED, VIEWS], [dir.join("proto")]).unwrap();
    for (file, written) in [(LOGGED, "pantograph.fds"), (VIEWS, "views.fds")] {
        let mut descriptor = compiled
            .file
            .iter()
            .find(|f| f.name() == file)
            .cloned()
            .unwrap_or_else(|| panic!("{file} is not in the compiled set"));
        // Comments and spans are of no use to a log reader.
        descriptor.source_code_info = None;
        let set = FileDescriptorSet {
            file: vec![descriptor],
        };
        std::fs::write(out.join(written), set.encode_to_vec()).unwrap();
    }
    prost_build::Config::new()
        .out_dir(out)
        .compile_fds(compiled)
        .unwrap();
}

#[test]
fn the_kept_code_is_what_the_proto_files_compile_to() {
    let out = tempfile::tempdir().unwrap();
    generate(out.path());
    let kept = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/generated");
    let regenerate = std::env::var_os("PANTOGRAPH_REGENERATE").is_some_and(|v| v == "1");
    for file in FILES {
        let now = std::fs::read(out.path().join(file)).unwrap();
        if regenerate {
            std::fs::write(kept.join(file), &now).unwrap();
            continue;
        }
        let was = std::fs::read(kept.join(file)).unwrap_or_default();
        assert!(
            was == now,
            "src/generated/{file} is not what proto/ compiles to now: run \
             PANTOGRAPH_REGENERATE=1 cargo test -p hil-schema --test generated"
        );
    }
}
