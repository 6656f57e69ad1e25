//! `hil conformance` against the emulator: it passes; a deliberately wrong emulator fails the
//! matching rule (and only rules that depend on it).

use hil_tests::*;
use std::process::{Command, Stdio};

fn check(faults: &[&str]) -> (bool, String) {
    let bus = test_bus("conf");
    let mut plant = Command::new(binary("hil"))
        .args(["plant-emulator", "--bus", &bus, "--mode", "realtime"])
        .args(faults)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    // Timing is not what these tests check (a shared machine stalls now and then; benchmarks
    // measure latency): the bound is loose, 1 ms natively and 20 ms under UML's 10 ms tick.
    let bound = if on_socketcan() { "20000" } else { "1000" };
    let out = Command::new(binary("hil"))
        .args(["conformance", "--bus", &bus, "--latency-bound-us", bound])
        .output()
        .unwrap();
    plant.kill().unwrap();
    plant.wait().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("{faults:?}:\n{text}");
    (out.status.success(), text)
}

fn failed_rules(text: &str) -> Vec<String> {
    text.lines()
        .filter(|l| l.starts_with("FAIL"))
        .map(|l| l[5..49].trim().to_owned())
        .collect()
}

#[test]
fn the_emulator_passes_every_rule() {
    let (ok, text) = check(&[]);
    assert!(ok, "{text}");
    assert_eq!(
        text.lines().filter(|l| l.starts_with("PASS")).count(),
        8,
        "{text}"
    );
}

#[test]
fn each_wrong_behaviour_fails_its_rule() {
    let watchdog = "the watchdog trips on silence and latches";
    let estop = "an e-stop latches 0 V";
    for (flag, rules) in [
        ("--ignore-watchdog", vec![watchdog]),
        ("--ignore-estop", vec![estop]),
        (
            "--accept-bad-crc",
            vec!["a frame with a bad CRC is not acted on"],
        ),
        ("--flag-but-keep-driving", vec![watchdog, estop]),
    ] {
        let (ok, text) = check(&[flag]);
        assert!(!ok, "{flag}: {text}");
        assert_eq!(failed_rules(&text), rules, "{flag}: {text}");
        if flag == "--flag-but-keep-driving" {
            // The flags and the state say off: only the motion fails these rules.
            for rule in rules {
                let line = text.lines().find(|l| l.contains(rule)).unwrap();
                assert!(line.contains("heartbeat flag: true"), "{line}");
            }
        }
    }
}
