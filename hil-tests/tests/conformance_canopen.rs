//! `hil conformance --daq canopen` against the emulator as the CANopen plant, and `--daq
//! cia402` against it as two CiA 402 drives: each passes; one whose outputs keep driving after
//! the master falls silent fails the error-value rule. A test binary of its own, so that its
//! real-time runs do not share the machine with those of the native protocol's conformance
//! tests.

use hil_tests::*;
use std::process::{Command, Stdio};

/// The stock device map but for the I/O module's consumer time for the master's heartbeat:
/// 1 s, not 50 ms, so that a stall of this shared machine cannot trip it while the last rule
/// drives, which would then see no motion (10–130 ms stalls are seen; beside a CPU hog,
/// `tools/soak.sh`, the guest's processes were starved past 250 ms). The rule's subject, the
/// outputs going to their error value once the master is silent, is unchanged.
const PATIENT_MAP: &str = "[io_module]\nmaster_timeout_ms = 1000\n";
/// The stock drive map, as patient.
const PATIENT_DRIVES: &str = "[[drives]]\nnode = 0x21\nmaster_timeout_ms = 1000\n\
    [[drives]]\nnode = 0x22\nmaster_timeout_ms = 1000\n";

/// `hil conformance --daq canopen` against the emulator as the CANopen plant, with `faults`.
fn check_canopen(faults: &[&str]) -> (bool, String) {
    check_profile("canopen", PATIENT_MAP, faults)
}

/// `hil conformance --daq PROFILE:MAP` against the emulator as that plant, with `faults`.
fn check_profile(profile: &str, map_text: &str, faults: &[&str]) -> (bool, String) {
    let bus = test_bus("conf-canopen");
    let dir = tempfile::tempdir().unwrap();
    let map = dir.path().join("map.toml");
    std::fs::write(&map, map_text).unwrap();
    let daq = format!("{profile}:{}", map.display());
    let mut plant = Command::new(binary("hil"))
        .args([
            "plant-emulator",
            "--bus",
            &bus,
            "--daq",
            &daq,
            "--mode",
            "realtime",
            // The command watchdog at 500 ms, not 20: beside a CPU hog (tools/soak.sh) the
            // tester is starved past 20 ms while the last rule drives, and a tripped output
            // shows no motion. The rule's subject is the heartbeat consumer, not this watchdog.
            "--watchdog-ms",
            "500",
        ])
        .args(faults)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    // Under UML's 10 ms tick two TPDOs within 0.8 ms are too often late: 5 ms periods there.
    let (bound, period) = if on_socketcan() {
        ("20000", "5")
    } else {
        ("1000", "1")
    };
    let out = Command::new(binary("hil"))
        .args(["conformance", "--bus", &bus, "--daq", &daq])
        .args(["--latency-bound-us", bound, "--period-ms", period])
        .output()
        .unwrap();
    plant.kill().unwrap();
    plant.wait().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("{profile} {faults:?}:\n{text}");
    (out.status.success(), text)
}

/// The SYNC-timing rule, whose figure is the machine's as much as the emulator's (as in the
/// native protocol's conformance tests): not held against the emulator on a shared machine.
const TIMING_RULE: &str = "TPDOs answer each SYNC in time";

/// The lines of the rules that failed, but for the timing rule.
fn failed_rules(text: &str) -> Vec<&str> {
    text.lines()
        .filter(|l| l.starts_with("FAIL") && !l.contains(TIMING_RULE))
        .collect()
}

#[test]
fn the_emulated_canopen_plant_passes_and_one_that_keeps_driving_fails_the_error_value_rule() {
    let (ok, text) = check_canopen(&[]);
    assert!(failed_rules(&text).is_empty(), "{text}");
    // The exit status is the rules' verdict: it fails only with a failed rule.
    let timing_failed = text
        .lines()
        .any(|l| l.starts_with("FAIL") && l.contains(TIMING_RULE));
    assert_eq!(ok, !timing_failed, "{text}");
    assert_eq!(
        text.lines()
            .filter(|l| l.starts_with("PASS") || l.starts_with("FAIL"))
            .count(),
        4,
        "{text}"
    );
    // Its consumer trips (EMCY and all) but the outputs keep their volts: only the motion
    // tells.
    let (ok, text) = check_canopen(&["--flag-but-keep-driving"]);
    assert!(!ok, "{text}");
    let failed = failed_rules(&text);
    assert_eq!(failed.len(), 1, "{text}");
    assert!(
        failed[0].contains("outputs to the error value when the master's heartbeat stops"),
        "{text}"
    );
}

#[test]
fn a_canopen_plant_that_answers_late_fails_the_timing_rule() {
    // Half the TPDOs held back 5 ms: far more SYNCs unanswered in time than allowed,
    // whatever the machine adds.
    let (ok, text) = check_canopen(&["--delay-probability", "0.5", "--delay-ms", "5"]);
    assert!(!ok, "{text}");
    let line = text
        .lines()
        .find(|l| l.contains(TIMING_RULE))
        .unwrap_or_else(|| panic!("no timing rule: {text}"));
    assert!(line.starts_with("FAIL"), "{line}");
}

#[test]
fn the_emulated_drives_pass_and_drives_that_keep_driving_fail_the_error_value_rule() {
    let (ok, text) = check_profile("cia402", PATIENT_DRIVES, &[]);
    assert!(failed_rules(&text).is_empty(), "{text}");
    let timing_failed = text
        .lines()
        .any(|l| l.starts_with("FAIL") && l.contains(TIMING_RULE));
    assert_eq!(ok, !timing_failed, "{text}");
    // Identity, the walk to operation enabled, timing, heartbeats, the stop.
    let rules: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("PASS") || l.starts_with("FAIL"))
        .collect();
    assert_eq!(rules.len(), 5, "{text}");
    assert!(
        rules[1].contains("the power state machine walked to operation enabled"),
        "{text}"
    );
    let (ok, text) = check_profile("cia402", PATIENT_DRIVES, &["--flag-but-keep-driving"]);
    assert!(!ok, "{text}");
    let failed = failed_rules(&text);
    assert_eq!(failed.len(), 1, "{text}");
    assert!(
        failed[0].contains("outputs to the error value when the master's heartbeat stops"),
        "{text}"
    );
}
