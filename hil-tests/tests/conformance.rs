//! `hil conformance` against the emulator: it passes; a deliberately wrong emulator fails the
//! matching rule (and only rules that depend on it).

use hil_tests::*;
use std::process::{Command, Stdio};

/// Timing is not what these tests check (a shared machine stalls now and then; benchmarks
/// measure latency): the latency bound is loose, 1 ms natively and 20 ms under UML's 10 ms
/// tick. (Longer periods under UML would make the SYNC rule surer, but the watchdog rule's
/// motion window then finds too few answers: left for later.)
fn loose_timing() -> Vec<&'static str> {
    if on_socketcan() {
        vec!["--latency-bound-us", "20000"]
    } else {
        vec!["--latency-bound-us", "1000"]
    }
}

fn check(faults: &[&str]) -> (bool, String) {
    let bus = test_bus("conf");
    let mut plant = Command::new(binary("hil"))
        .args(["plant-emulator", "--bus", &bus, "--mode", "realtime"])
        .args(faults)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    let out = Command::new(binary("hil"))
        .args(["conformance", "--bus", &bus])
        .args(loose_timing())
        .output()
        .unwrap();
    plant.kill().unwrap();
    plant.wait().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    println!("{faults:?}:\n{text}");
    (out.status.success(), text)
}

/// The SYNC-timing rule, whose figure is the machine's as much as the emulator's: under UML
/// (every system call a ptrace round trip, a 10 ms tick) a few SYNCs in 1000 go unanswered
/// within 0.8 ms now and then (11 seen, 10 allowed), and natively a loaded CI machine saw 21.
/// These tests hold every other rule; that this one fails a DAQ that answers late is
/// [`a_daq_that_answers_late_fails_the_timing_rule`]'s, and the latency itself is
/// `hil bench`'s.
const TIMING_RULE: &str = "feedback answers SYNC in time";

/// The rules that failed, but for the timing rule.
fn failed_rules(text: &str) -> Vec<String> {
    text.lines()
        .filter(|l| l.starts_with("FAIL"))
        .map(|l| l[5..49].trim().to_owned())
        .filter(|r| r != TIMING_RULE)
        .collect()
}

#[test]
fn the_emulator_passes_every_rule() {
    let (ok, text) = check(&[]);
    assert_eq!(failed_rules(&text), Vec::<String>::new(), "{text}");
    // The exit status is the rules' verdict: it fails only with a failed rule.
    let timing_failed = text
        .lines()
        .any(|l| l.starts_with("FAIL") && l.contains(TIMING_RULE));
    assert_eq!(ok, !timing_failed, "{text}");
    let rules = text
        .lines()
        .filter(|l| l.starts_with("PASS") || l.starts_with("FAIL"));
    assert_eq!(rules.count(), 8, "{text}");
}

#[test]
fn a_daq_that_answers_late_fails_the_timing_rule() {
    // Half the answers held back 5 periods: about 500 of 1000 SYNCs unanswered in time, far
    // above the 10 allowed, whatever the machine adds.
    let (ok, text) = check(&["--delay-probability", "0.5", "--delay-ms", "5"]);
    assert!(!ok, "{text}");
    let line = text
        .lines()
        .find(|l| l.contains(TIMING_RULE))
        .unwrap_or_else(|| panic!("no timing rule: {text}"));
    assert!(line.starts_with("FAIL"), "{line}");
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

/// Ctrl-C while a rule drives the DAQ at ±0.5 V: `hil conformance` stops at once (exit 130,
/// one line) and leaves the DAQ at 0 V, disabled and e-stopped, as the emulator's own log
/// shows; a process without a handler would die leaving that to the DAQ's watchdog.
#[test]
fn sigint_mid_rule_leaves_the_daq_at_0_v_disabled_and_e_stopped() {
    use bus::log::{read_log, EventRecord, EVENTS_TOPIC};
    use bus::{BusEvent, BusSpec};
    let bus = test_bus("conf-sigint");
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("plant.mcap");
    let mut plant = Command::new(binary("hil"))
        .args(["plant-emulator", "--bus", &bus, "--mode", "realtime"])
        .args(["--log", log.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    let mut watch = BusSpec::parse(&bus)
        .unwrap()
        .open(&[protocol::id::COMMAND])
        .unwrap();
    let conformance = Command::new(binary("hil"))
        .args(["conformance", "--bus", &bus])
        .args(loose_timing())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn_owned()
        .unwrap();
    // The first command of a nonzero voltage: a ±0.5 V rule is driving.
    let start = std::time::Instant::now();
    loop {
        assert!(
            start.elapsed().as_secs() < 60,
            "no driving command within 60 s"
        );
        if let Some(BusEvent::Frame(f)) = watch
            .recv(Some(std::time::Duration::from_millis(100)))
            .unwrap()
        {
            if let Ok(protocol::Message::Command(c)) = protocol::decode(&f.frame).map(|d| d.message)
            {
                if c.millivolts != [0, 0] {
                    break;
                }
            }
        }
    }
    conformance.signal(libc::SIGINT);
    let out = conformance.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("stopped by signal"), "{stderr}");
    plant.terminate().unwrap();
    let events: Vec<EventRecord> = read_log(&log)
        .unwrap()
        .decode::<EventRecord>(EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, e)| e)
        .collect();
    let last_enable = events
        .iter()
        .rposition(|e| e.kind == "enabled")
        .expect("the rules enabled the DAQ");
    let after = &events[last_enable + 1..];
    assert!(
        after.iter().any(|e| e.kind == "disabled")
            && after
                .iter()
                .any(|e| e.kind == "estop_latched" && e.detail.contains("Shutdown")),
        "the DAQ's events after the last enable: {after:?}"
    );
}
