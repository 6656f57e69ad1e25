//! The pure cores stay pure: the protocol, CANopen, the schemas, the controller's node and laws,
//! the plant model and the analysis (metrics, statistics, identification) depend on no command-line, async, live-view, log-file or OS crate. Their
//! I/O edges live in `bus`, `hil-log`, `controller-io` and `plant-emulator-io`. Read from
//! cargo's own resolution of the workspace, so a dependency added anywhere in a core's tree, not
//! only in its manifest, fails here.

use std::collections::BTreeSet;
use std::process::Command;

/// The crates of the harness that take frames, time and files as values.
const PURE: &[&str] = &[
    "protocol",
    "canopen",
    "hil-schema",
    "controller",
    "plant-emulator",
    "hil-analysis",
];

/// What none of them may pull in, however indirectly: command lines, async runtimes, the live
/// view's server, the MCAP writer and its C compressor, the OS (sockets, signals, entropy) and
/// the harness's own I/O edges.
const FORBIDDEN: &[&str] = &[
    "clap",
    "tokio",
    "foxglove",
    "tracing-subscriber",
    "mcap",
    "zstd-sys",
    "libc",
    "getrandom",
    "socketcan",
    "socket2",
    "bus",
    "hil-log",
    "controller-io",
    "plant-emulator-io",
];

/// The crates a package's normal (non-dev, non-build) dependencies resolve to.
fn normal_tree(package: &str) -> BTreeSet<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "--quiet", "--edges", "normal"])
        .args(["--prefix", "none", "--format", "{p}", "--package", package])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree -p {package} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .expect("cargo tree prints UTF-8")
        .lines()
        .filter_map(|line| line.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn the_pure_cores_depend_on_no_io_crate() {
    let mut offences = vec![];
    for package in PURE {
        let tree = normal_tree(package);
        // The package itself heads its tree: an empty or foreign listing proves nothing.
        assert!(
            tree.contains(*package),
            "{package} is not in its own tree: {tree:?}"
        );
        for crate_name in FORBIDDEN {
            if tree.contains(*crate_name) {
                offences.push(format!("{package} depends on {crate_name}"));
            }
        }
    }
    assert!(offences.is_empty(), "{}", offences.join("\n"));
}

#[test]
fn the_io_edges_are_where_the_forbidden_crates_are() {
    // The check above can only fail if the names it looks for are the names cargo prints: the
    // edges hold the very crates the cores must not.
    let controller_io = normal_tree("controller-io");
    for crate_name in ["clap", "foxglove", "libc", "bus", "hil-log", "controller"] {
        assert!(
            controller_io.contains(crate_name),
            "controller-io has no {crate_name}: {controller_io:?}"
        );
    }
    let emulator_io = normal_tree("plant-emulator-io");
    for crate_name in ["clap", "libc", "bus", "plant-emulator"] {
        assert!(
            emulator_io.contains(crate_name),
            "plant-emulator-io has no {crate_name}: {emulator_io:?}"
        );
    }
}
