//! `hil doctor` on the machine it runs on: inside the UML guest (the bus under test
//! socketcan:vcan0) the CAN checks pass and say vcan has no bit rate; natively on a kernel
//! without CAN they fail, each with a fix, and the rest of the checks still run.

use hil_tests::*;

const LINES: [&str; 11] = [
    "kernel CAN (can, can_raw)",
    "vcan driver",
    "vcan0: interface",
    "real-time priority (rtprio)",
    "locked memory (memlock)",
    "preemption model",
    "isolated CPUs",
    "CPU frequency governor",
    "timer wake-up latency",
    "cyclictest",
    "what follows",
];

fn have_vcan0() -> bool {
    bus::socketcan::kernel_has_can() && std::path::Path::new("/sys/class/net/vcan0").exists()
}

#[test]
fn the_doctor_checks_can_and_the_machine_and_fails_clearly_without_can() {
    let out = hil(&["doctor", "--bus", "socketcan:vcan0", "--seconds", "1"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let line = |name: &str| -> String {
        text.lines()
            .find(|l| l.get(5..).is_some_and(|r| r.starts_with(name)))
            .unwrap_or_else(|| panic!("no line for {name}:\n{text}"))
            .to_owned()
    };
    for name in LINES {
        let l = line(name);
        assert!(
            ["PASS ", "WARN ", "FAIL "].iter().any(|s| l.starts_with(s)),
            "{l}"
        );
        // Every line that is not a pass says what to do.
        assert_eq!(!l.starts_with("PASS"), l.contains("; fix: "), "{l}");
    }
    let can_lines = [LINES[0], LINES[1], LINES[2]];
    if have_vcan0() {
        for name in can_lines {
            assert!(line(name).starts_with("PASS"), "{}", line(name));
        }
        assert!(line("vcan0: bit rate").contains("vcan has no bit rate"));
    } else {
        for name in can_lines {
            assert!(line(name).starts_with("FAIL"), "{}", line(name));
        }
        assert!(line(LINES[0]).contains("--uml"), "the way out is named");
    }
    let failed = text.lines().filter(|l| l.starts_with("FAIL")).count();
    assert!(
        text.contains(&format!("warned, {failed} failed")),
        "the summary counts the lines:\n{text}"
    );
    // Exit 0 exactly when nothing failed.
    assert_eq!(
        out.status.code(),
        Some(if failed == 0 { 0 } else { 1 }),
        "{text}"
    );
    if failed > 0 {
        assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("{failed} check(s) failed")));
    }
}

#[test]
fn the_doctor_speaks_json_and_refuses_bad_input() {
    let out = hil(&[
        "doctor",
        "--bus",
        "socketcan:vcan0",
        "--seconds",
        "1",
        "--json",
    ]);
    let d: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let checks = d["checks"].as_array().unwrap();
    assert_eq!(
        checks.len() as u64,
        d["failed"].as_u64().unwrap()
            + d["warned"].as_u64().unwrap()
            + checks.iter().filter(|c| c["status"] == "pass").count() as u64
    );
    let failed = checks.iter().filter(|c| c["status"] == "fail").count() as u64;
    assert_eq!(d["failed"], failed);
    // About 1000 wake-ups in a second at 1 kHz: at least one, never more than the period allows.
    let n = d["wakeup"]["latency"]["samples"].as_u64().unwrap();
    assert!((1..=1001).contains(&n), "{n}");
    assert!(d["advice"]["controller_options"][0] == "--mode realtime");
    for bad in [
        &["--seconds", "0"][..],
        &["--cpu", "100000"],
        &["--bus", "can0"],
        &["--rt-priority", "100"],
    ] {
        let out = hil(&[&["doctor"][..], bad].concat());
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(err.lines().count(), 1, "one line: {err}");
        assert!(err.contains(bad[1]), "names the value: {err}");
    }
}
