//! `hil play` on candump logs it must refuse or play with care: times that go backwards, gaps
//! too long to wait, and lines no classic 11-bit CAN bus carries. Every refusal is one line
//! naming the line, exit 2, before anything is sent; no run may hang (each `hil play` here is
//! killed after a bound, and the test then fails).

use bus::{BusEvent, BusSpec};
use hil_tests::*;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

struct Outcome {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// Run `hil play FILE --bus BUS EXTRA...`; it must end within `bound`.
fn play(candump: &str, bus: &str, extra: &[&str], bound: Duration) -> Outcome {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("frames.log");
    std::fs::write(&file, candump).unwrap();
    // Killed when dropped, a failing assertion included.
    let mut child = Command::new(binary("hil"))
        .args(["play", file.to_str().unwrap(), "--bus", bus])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn_owned()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < bound,
            "hil play still running after {bound:?} on {candump:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let (mut stdout, mut stderr) = (String::new(), String::new());
    child
        .child_mut()
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    child
        .child_mut()
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    Outcome {
        code: status.code(),
        stdout,
        stderr,
    }
}

/// `hil play` must refuse `candump` at once: exit 2, one line naming `line` and `what`.
fn refused(candump: &str, line: usize, what: &str) {
    let out = play(
        candump,
        &test_bus("play-refused"),
        &[],
        Duration::from_secs(20),
    );
    assert_eq!(out.code, Some(2), "{candump:?}: {}", out.stderr);
    assert_eq!(
        out.stderr.trim().lines().count(),
        1,
        "one line: {}",
        out.stderr
    );
    assert!(
        out.stderr.contains(&format!("line {line}")) && out.stderr.contains(what),
        "{candump:?}: {}",
        out.stderr
    );
    assert!(out.stdout.is_empty(), "nothing played: {}", out.stdout);
}

#[test]
fn a_time_that_jumps_backwards_is_refused_naming_the_line_and_both_times() {
    refused(
        "(100000.000000) vcan0 123#01\n(1.000000) vcan0 124#02\n",
        2,
        "its time 1.000000 s is before line 1's 100000.000000 s",
    );
}

#[test]
fn allowed_to_go_backwards_a_log_plays_in_file_order_at_once_with_a_warning() {
    let bus = test_bus("play-backwards");
    let mut rec = BusSpec::parse(&bus).unwrap().open(&[]).unwrap();
    // 50 s backwards: the old player sent the frame at once and called it 50 s late.
    let out = play(
        "(100.000000) vcan0 123#01\n(50.000000) vcan0 124#02\n",
        &bus,
        &["--allow-backwards"],
        Duration::from_secs(20),
    );
    assert_eq!(out.code, Some(0), "{}", out.stderr);
    assert!(
        out.stderr.contains("warning")
            && out.stderr.contains("go backwards")
            && out.stderr.contains("line 2"),
        "{}",
        out.stderr
    );
    let max_us: f64 = out
        .stdout
        .split("max ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no max timing error in {}", out.stdout));
    assert!(out.stdout.contains("played 2 frames"), "{}", out.stdout);
    // Due right after the first: a timing error far below the 50 s of the jump.
    assert!(max_us < 1e6, "{}", out.stdout);
    let mut ids = vec![];
    while let Some(ev) = rec.recv(Some(Duration::from_secs(2))).unwrap() {
        if let BusEvent::Frame(f) = ev {
            ids.push(f.frame.id());
        }
    }
    assert_eq!(ids, vec![0x123, 0x124], "file order");
}

#[test]
fn a_gap_longer_than_max_gap_is_refused_up_front() {
    let log = "(1.000000) vcan0 123#01\n(1.500000) vcan0 124#02\n";
    let out = play(
        log,
        &test_bus("play-gap"),
        &["--max-gap", "0.25"],
        Duration::from_secs(20),
    );
    assert_eq!(out.code, Some(2), "{}", out.stderr);
    assert!(
        out.stderr.contains("line 2") && out.stderr.contains("--max-gap 0.25"),
        "{}",
        out.stderr
    );
    // Within the default 10 s it plays.
    let out = play(log, &test_bus("play-gap"), &[], Duration::from_secs(20));
    assert_eq!(out.code, Some(0), "{}", out.stderr);
}

#[test]
fn a_non_ascii_byte_is_refused_not_a_panic() {
    refused(
        "(1.000000) vcan0 123#01\n(1.000100) vcan0 123#0é\n",
        2,
        "not hexadecimal",
    );
}

#[test]
fn odd_length_hex_is_refused_not_cut_to_a_byte() {
    refused(
        "(1.000000) vcan0 123#01020\n",
        1,
        "odd number of hex digits",
    );
}

#[test]
fn nine_data_bytes_are_refused() {
    refused(
        "(1.000000) vcan0 123#000102030405060708\n",
        1,
        "more than the 8",
    );
}

#[test]
fn an_extended_id_is_refused() {
    refused("(1.000000) vcan0 12345678#00\n", 1, "extended (29-bit) ID");
}

#[test]
fn a_remote_frame_is_refused() {
    refused("(1.000000) vcan0 123#R\n", 1, "remote frame");
}

#[test]
fn an_error_frame_is_refused() {
    refused(
        "(1.000000) vcan0 20000080#0000000000000000\n",
        1,
        "error frame",
    );
}

#[test]
fn a_can_fd_frame_is_refused() {
    refused("(1.000000) vcan0 123##1DEADBEEF\n", 1, "CAN FD");
}

#[test]
fn a_line_that_is_not_utf8_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bin.log");
    std::fs::write(&file, b"(1.000000) vcan0 123#01\n(1.0) vcan0 \xff\xfe#00\n").unwrap();
    let out = hil(&[
        "play",
        file.to_str().unwrap(),
        "--bus",
        &test_bus("play-bin"),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("line 2") && err.contains("UTF-8"), "{err}");
}
