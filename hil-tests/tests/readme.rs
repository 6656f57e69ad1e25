//! The README's commands are run as written: every line of every ```sh block of README.md,
//! with `hil` (and `controller`, `plant-emulator`) the built binaries, in a scratch directory
//! holding copies of the files the commands name. Each must exit 0. The lines a test cannot run
//! here (vcan, root, real hardware, Slurm, long campaigns) are skipped by the list below, each
//! with its reason, printed; a line the README itself makes slow (30 s of real time) is
//! shortened by the other list, printed too.

use hil_tests::*;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

/// Lines not run, as the README writes them (after `cargo run --release -p hil --` became
/// `hil`, without the comment), and why.
const SKIPPED: &[(&str, &str)] = &[
    (
        "./run-tests.sh",
        "runs every test of the workspace, this one among them",
    ),
    (
        "cargo install --locked cargo-fuzz",
        "installs a tool (.ci/run does, then runs the fuzz targets)",
    ),
    (
        "controller --bus local:daq --mode realtime --overrun catch-up --log run.mcap",
        "needs a DAQ (or `hil plant-emulator --bus local:daq --mode realtime`) on local:daq",
    ),
    (
        "fuzz/run.sh",
        "builds every fuzz target (.ci/run builds them beside the tests, then runs them)",
    ),
    (
        "fuzz/run.sh --seconds 300 sdo_server",
        "five minutes of one fuzz target",
    ),
    (
        "fuzz/run.sh --cmin",
        "builds and runs every fuzz target, then rewrites the committed corpora",
    ),
    (
        "hil campaign campaigns/pulse-vs-km.toml",
        "a 126-run campaign (its --dry-run line runs)",
    ),
    (
        "hil campaign report campaigns/pulse-vs-km",
        "needs the 126-run campaign above",
    ),
    (
        "hil campaign submit campaigns/pulse-vs-km.toml --slurm --array-size 16 --time 30 [--partition P] [--wait]",
        "needs a Slurm cluster",
    ),
    (
        "hil tune tuning/tune-paper.toml",
        "a 300-evaluation tuning, minutes in a debug build",
    ),
    ("sudo ./vcan-setup.sh", "needs root"),
    (
        "./vcan-setup.sh --uml -- CMD",
        "boots a User-Mode Linux guest, and CMD is a placeholder",
    ),
    (
        "controller --bus socketcan:can0 --mode realtime --config runs/*-ident-chirp/chirp-axis1-hsf-smc/controller.toml --log rig-chirp-axis1.mcap",
        "drives a real DAQ on can0",
    ),
    (
        "controller --bus socketcan:can0 --mode realtime --config runs/*-ident-chirp/chirp-axis2-hsf-smc/controller.toml --log rig-chirp-axis2.mcap",
        "drives a real DAQ on can0",
    ),
];

/// Lines shortened: the README's line, what part of it is replaced by what, and why.
const SHORTENED: &[(&str, &str, &str, &str)] = &[(
    "hil run case2 --laws hsf-smc --mode realtime --duration 30 --live",
    "case2 --laws hsf-smc --mode realtime --duration 30",
    "patient-case2.toml --laws hsf-smc --mode realtime --duration 0.5",
    "30 s of wall clock in real time; half a second shows the live view starts and stops, with \
     case 2 under a patient supervisor (patient_case2): on a loaded machine a real-time run may \
     miss feedback, which is not what this line shows (CI saw a stale-feedback stop)",
)];

/// Case 2 with a supervisor and a DAQ watchdog that a loaded machine cannot trip, for the
/// shortened real-time line.
fn patient_case2() -> String {
    format!("name = \"patient-case2\"\n{PATIENT_SAFETY}[[cases]]\nname = \"case2\"\n")
}

/// The ```sh blocks of a Markdown text, each as its lines.
fn sh_blocks(text: &str) -> Vec<Vec<String>> {
    let mut blocks = vec![];
    let mut current: Option<Vec<String>> = None;
    for line in text.lines() {
        let t = line.trim();
        match &mut current {
            None if t == "```sh" => current = Some(vec![]),
            Some(block) if t == "```" => {
                blocks.push(std::mem::take(block));
                current = None;
            }
            Some(block) => block.push(t.to_owned()),
            None => {}
        }
    }
    blocks
}

/// The command a user would paste, as this test runs it: the `cargo run` prefix is the built
/// `hil`, and the comment is dropped.
fn as_run(line: &str) -> String {
    let command = line.split(" #").next().unwrap_or(line).trim();
    command
        .strip_prefix("cargo run --release -p hil --")
        .map_or_else(|| command.to_owned(), |rest| format!("hil{rest}"))
        .trim()
        .to_owned()
}

/// Copy what the README's commands read (scenario, campaign, tuning and plant files) into `to`.
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let p = entry.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

#[test]
fn every_readme_command_runs_as_written() {
    let root = workspace_dir();
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let blocks = sh_blocks(&readme);
    assert!(blocks.len() >= 5, "README's sh blocks not found");
    let scratch = tempfile::tempdir().unwrap();
    let cwd = scratch.path();
    for dir in ["scenarios", "campaigns", "tuning", "plants"] {
        copy_tree(&root.join(dir), &cwd.join(dir));
    }
    std::fs::write(cwd.join("patient-case2.toml"), patient_case2()).unwrap();
    // The built binaries first on PATH, so `hil ...` is the one under test.
    let bin = binary("hil").parent().unwrap().to_owned();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let started = Instant::now();
    let (mut ran, mut skipped) = (0, vec![]);
    for line in blocks.iter().flatten() {
        let mut command = as_run(line);
        if command.is_empty() || command.starts_with('#') {
            continue;
        }
        if let Some((_, why)) = SKIPPED.iter().find(|(p, _)| command == *p) {
            println!("skipped: {command}\n  ({why})");
            skipped.push(command);
            continue;
        }
        if let Some((_, from, to, why)) = SHORTENED.iter().find(|(l, ..)| command == *l) {
            command = command.replace(from, to);
            println!("shortened, {from} as {to}: {command}\n  ({why})");
        }
        let t = Instant::now();
        let out = Command::new("sh")
            .arg("-c")
            .arg(&command)
            .current_dir(cwd)
            .env("PATH", &path)
            .output()
            .unwrap();
        println!("ran in {:.1} s: {command}", t.elapsed().as_secs_f64());
        assert!(
            out.status.success(),
            "README command failed ({}): {command}\n{}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        ran += 1;
    }
    println!(
        "{ran} README commands ran, {} skipped, in {:.1} s",
        skipped.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(ran >= 5, "only {ran} README commands ran");
    // A skip that matches no line any more is a README change this list missed.
    for (p, _) in SKIPPED {
        assert!(
            skipped.iter().any(|s| s == p),
            "the skip list names a line the README no longer has: {p}"
        );
    }
}

#[test]
fn the_readme_blocks_are_found_and_the_cargo_prefix_becomes_hil() {
    let text = "a\n```sh\ncargo run --release -p hil -- run    # case 2\n./x.sh  # y\n```\n```\nnot sh\n```\n";
    let blocks = sh_blocks(text);
    assert_eq!(blocks.len(), 1);
    assert_eq!(as_run(&blocks[0][0]), "hil run");
    assert_eq!(as_run(&blocks[0][1]), "./x.sh");
}
