//! A real bus's faults on SocketCAN: CAN error frames written to vcan0 (as a controller's
//! driver reports them, with `hil-can error`) reach the controller, which logs each by class,
//! warns on error-passive and stops on bus-off; `hil report` shows the history. Real vcan
//! only: ignored by a plain `cargo test`, run by `run-tests.sh` on an interface of their own.

use bus::log::{read_log, BusErrorRecord, EventRecord, ERRORS_TOPIC, EVENTS_TOPIC};
use bus::socketcan::SocketCanBus;
use bus::{BusEvent, CanBus};
use hil_tests::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// The SocketCAN interface under test, if the bus under test is one.
fn vcan() -> Option<String> {
    testkit::vcan_under_test()
}

/// The emulator and a lock-step controller (case 2 for `seconds` of simulated time, logged),
/// once the first SYNC is on the bus.
fn start(dir: &Path, iface: &str, seconds: &str) -> (Spawned, Spawned, PathBuf) {
    let bus = format!("socketcan:{iface}");
    let mut sync = SocketCanBus::open(iface, &[protocol::id::SYNC]).unwrap();
    let plant = spawn_role("plant-emulator", &["--bus", &bus], &dir.join("plant.err"));
    let log = dir.join("ctl.mcap");
    let ctl = spawn_role(
        "controller",
        &[
            "--bus",
            &bus,
            "--scenario",
            "case2",
            "--duration",
            seconds,
            "--log",
            log.to_str().unwrap(),
        ],
        &dir.join("ctl.err"),
    );
    loop {
        match sync.recv(Some(Duration::from_secs(20))).unwrap() {
            Some(BusEvent::Frame(_)) => break,
            Some(BusEvent::Error(_)) => continue,
            None => panic!("no SYNC on {iface} within 20 s"),
        }
    }
    (plant, ctl, log)
}

fn inject(iface: &str, classes: &[&str]) {
    let out = Command::new(binary("hil-can"))
        .args(["error", "--bus", &format!("socketcan:{iface}")])
        .args(classes)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "hil-can error: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn logged_errors(log: &bus::log::LogContents, iface: &str) -> Vec<Vec<String>> {
    // The errors topic is the same for every bus; the channel says which bus it recorded.
    let recorded: Vec<Option<&str>> = log
        .summary
        .channels
        .values()
        .filter(|c| c.topic == ERRORS_TOPIC)
        .map(|c| c.interface())
        .collect();
    assert_eq!(recorded, [Some(iface)]);
    log.decode::<BusErrorRecord>(ERRORS_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, e)| e.classes)
        .collect()
}

fn events(log: &bus::log::LogContents) -> Vec<EventRecord> {
    log.decode::<EventRecord>(EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, e)| e)
        .collect()
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn each_error_class_is_logged_and_reported_and_error_passive_is_a_warning() {
    let Some(iface) = vcan() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (mut plant, mut ctl, log_path) = start(dir.path(), &iface, "15");
    let first = [
        "error-warning",
        "error-passive",
        "no-ack",
        "lost-arbitration",
        "controller",
        "protocol",
    ];
    let second = ["error-active", "restarted"];
    inject(&iface, &first);
    inject(&iface, &second);
    let status = ctl.wait().unwrap();
    sigterm(&mut plant);
    let err = std::fs::read_to_string(dir.path().join("ctl.err")).unwrap();
    assert!(
        status.success(),
        "error frames alone do not stop a run: {err}"
    );
    let log = read_log(&log_path).unwrap();
    // One record per injected frame, each decoded into the class it was written as.
    let logged = logged_errors(&log, &iface);
    let want: Vec<Vec<String>> = first
        .iter()
        .chain(&second)
        .map(|c| vec![c.to_string()])
        .collect();
    assert_eq!(logged, want);
    let kinds: Vec<String> = events(&log)
        .into_iter()
        .map(|e| e.kind)
        .filter(|k| k.starts_with("bus_"))
        .collect();
    assert_eq!(kinds, ["bus_error_passive", "bus_error_active"]);
    let report = hil(&["report", log_path.to_str().unwrap(), "--json"]);
    assert!(report.status.success());
    let m: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    let b = &m["bus_errors"];
    assert_eq!(b["frames"], 8);
    for c in first.iter().chain(&second) {
        assert_eq!(b["by_class"][c], 1, "{c}: {b}");
    }
    // Passive from the first injection to the second: some time, less than the whole log.
    let passive = b["error_passive_s"].as_f64().unwrap();
    let span = log
        .summary
        .time_span_ns
        .map(|(a, z)| (z - a) as f64 / 1e9)
        .unwrap();
    assert!(passive > 0.0 && passive < span, "{passive} of {span} s");
    let text = hil(&["report", log_path.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("bus errors: 8 error frames"), "{text}");
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn a_bus_off_stops_the_run_and_says_the_daq_watchdog_stops_the_motors() {
    let Some(iface) = vcan() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (mut plant, mut ctl, log_path) = start(dir.path(), &iface, "15");
    inject(&iface, &["bus-off"]);
    let status = ctl.wait().unwrap();
    sigterm(&mut plant);
    let err = std::fs::read_to_string(dir.path().join("ctl.err")).unwrap();
    assert_eq!(status.code(), Some(1), "{err}");
    let line = last_line(err.as_bytes());
    assert!(
        line.contains("bus-off")
            && line.contains("the DAQ's watchdog is now what stops the motors"),
        "{line}"
    );
    let log = read_log(&log_path).unwrap();
    assert_eq!(logged_errors(&log, &iface), [["bus-off"]]);
    let stopped = events(&log)
        .into_iter()
        .find(|e| e.kind == "stopped")
        .expect("a stopped event");
    assert!(stopped.detail.contains("bus-off"), "{}", stopped.detail);
    // It stopped on the bus-off, long before its 15 000 cycles.
    assert!(cycles(&log).len() < 15_000);
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn error_frames_are_refused_on_a_bus_without_them() {
    // Natively too: the user-space bus has no error frames, and says so.
    let out = Command::new(binary("hil-can"))
        .args(["error", "--bus", "local:nothing-here", "bus-off"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("only on SocketCAN"));
    let out = Command::new(binary("hil-can"))
        .args(["error", "--bus", "socketcan:vcan0", "bus-of"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown error class 'bus-of'"));
}
