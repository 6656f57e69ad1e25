//! The live view of `hil run --live`, seen by a WebSocket client written against the published
//! foxglove.websocket.v1 protocol (Python's `websockets`, the advertised protobuf schemas):
//! what it streams is what the log holds, a gain set from the client shows in the log and in
//! the law's signals, a stalled client does not stop the run, and a taken port is bad input.
//!
//! The live view is the controller's, not the bus's: on SocketCAN (the UML guest reruns every
//! end-to-end test there) these are skipped.

use bus::log::{EventRecord, CYCLE_TOPIC, EVENTS_TOPIC};
use controller::gain_change::{GainChange, GAIN_CHANGED};
use controller::laws::{hsf, Gains};
use hil_tests::{
    binary, cycles, log_of, python_with, run_dir, stored_config, test_bus, SpawnOwned,
};
use std::path::Path;
use std::process::{Command, Output, Stdio};

const CLIENT: &str = include_str!("live/foxglove_client.py");

/// A port nothing listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn skip() -> bool {
    !python_with(&["websockets", "google.protobuf"])
}

/// `hil run` of the scenario `toml_text` (named `live`) with `run_args`, and the client with
/// `client_args` at the same time; both outputs.
fn run_watched(
    dir: &Path,
    toml_text: &str,
    run_args: &[&str],
    client_args: &[&str],
) -> (Output, serde_json::Value) {
    let scenario = dir.join("live.toml");
    std::fs::write(&scenario, toml_text).unwrap();
    let port = free_port();
    let live = format!("--live=127.0.0.1:{port}");
    let bus = test_bus("live");
    let out_dir = dir.join("runs");
    let run = Command::new(binary("hil"))
        .args(["run", scenario.to_str().unwrap(), "--bus", &bus])
        .args(["--out", out_dir.to_str().unwrap(), &live])
        .args(run_args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn_owned()
        .unwrap();
    let url = format!("ws://127.0.0.1:{port}");
    let client = Command::new("python3")
        .args(["-c", CLIENT, &url])
        .args(client_args)
        .output()
        .unwrap();
    let run = run.wait_with_output().unwrap();
    assert!(
        client.status.success(),
        "client: {}\nhil run: {}",
        String::from_utf8_lossy(&client.stderr),
        String::from_utf8_lossy(&run.stderr)
    );
    (run, serde_json::from_slice(&client.stdout).unwrap())
}

fn assert_ok(out: &Output) {
    assert!(
        out.status.success(),
        "hil run: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_live_real_time_run_streams_what_it_logs_and_takes_a_gain_change_at_a_cycle() {
    if skip() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // Timing is not under test: a loaded machine must not stop the run for late feedback.
    let scenario = "name = \"live\"\nlaws = [\"hsf-smc\"]\nmode = \"realtime\"\nduration_s = 3.0\n\
        [safety]\nstale_cycles = 1000000\nheartbeat_timeout_ms = 600000.0\ndaq_watchdog_ms = 1000\n\
        [[cases]]\nname = \"case2\"\n";
    let (run, seen) = run_watched(
        tmp.path(),
        scenario,
        &[],
        &[
            "watch",
            CYCLE_TOPIC,
            EVENTS_TOPIC,
            "hsf.c1=10",
            "hsf.lambda=-1",
        ],
    );
    assert_ok(&run);
    let dir = run_dir(&tmp.path().join("runs"), "live", &run);
    let log = log_of(&dir, "case2-hsf-smc", "controller");
    let records = cycles(&log);
    let period_ms = stored_config(&log)["period_ms"].as_f64().unwrap();
    let gap = (10.0 / period_ms).round() as u64;

    // The channels: the log's records, the joints, every DBC message.
    let topics: Vec<&str> = seen["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    for t in [
        CYCLE_TOPIC,
        EVENTS_TOPIC,
        "/live/joints/desired",
        "/live/joints/measured",
    ] {
        assert!(topics.contains(&t), "{t} not advertised: {topics:?}");
    }
    for m in protocol::messages::CATALOGUE {
        assert!(topics.contains(&format!("/live/can/{}", m.name).as_str()));
    }
    // A decoded FEEDBACK: its signals under their DBC names.
    let fb = &seen["can"]["/live/can/FEEDBACK"];
    let spec = protocol::messages::spec_of(protocol::id::FEEDBACK).unwrap();
    for s in spec.signals {
        assert!(fb[s.name].is_number(), "{} missing in {fb}", s.name);
    }

    // The streamed angles are the logged ones at the same cycles; the joints channel carries
    // them at the cycle's log time.
    let streamed = seen["cycles"].as_array().unwrap();
    assert!(
        streamed.len() > 100,
        "only {} cycles streamed",
        streamed.len()
    );
    let mut last = None;
    for c in streamed {
        let k = c[0].as_u64().unwrap();
        let theta: Vec<f64> = c[2]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        // By cycle number: a real-time run may have skipped slots after a stall.
        let record = records
            .iter()
            .find(|r| r.cycle == k)
            .unwrap_or_else(|| panic!("no logged cycle {k}"));
        assert_eq!(theta, record.theta_hat, "cycle {k}");
        let joints = &seen["joints"][c[1].as_u64().unwrap().to_string()];
        if !joints.is_null() {
            assert_eq!(
                joints[0].as_f64().unwrap(),
                theta[0],
                "joint 1 at cycle {k}"
            );
        }
        // 100 Hz (the default rate): every (10 ms / T)th cycle at most; drops only widen
        // the gaps.
        if let Some(prev) = last {
            assert!(k >= prev + gap, "cycles {prev} and {k} both streamed");
        }
        last = Some(k);
    }

    // The parameters: the running law's gains; the good change answered with its value, the
    // bad one refused with the config's reason.
    let gains = seen["replies"]["get"].as_object().unwrap();
    let mut names: Vec<&String> = gains.keys().collect();
    names.sort();
    assert_eq!(names, ["hsf.c1", "hsf.k", "hsf.lambda"]);
    assert_eq!(seen["replies"]["set0"]["hsf.c1"], 10.0);
    assert_eq!(
        seen["replies"]["set1"]["hsf.lambda"],
        Gains::TABLE1.hsf.lambda
    );
    let errors = seen["errors"].to_string();
    assert!(
        errors.contains("hsf.lambda") && errors.contains("positive"),
        "{errors}"
    );

    // The log has the change with its cycle and exact value, and so has the stream.
    let changes: Vec<GainChange> = log
        .decode::<EventRecord>(EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .filter(|(_, e)| e.kind == GAIN_CHANGED)
        .map(|(_, e)| GainChange::parse(&e.detail).unwrap())
        .collect();
    assert_eq!(changes.len(), 1, "{changes:?}");
    let change = &changes[0];
    assert_eq!((change.name.as_str(), change.value), ("hsf.c1", 10.0));
    assert!(seen["events"].to_string().contains(GAIN_CHANGED));

    // Its effect: HSF-SMC's switching part is u_sw = (Tm/Km)·C1·K·hsf(S)
    // (pantograph-model.md §3), so u_sw / ((Tm/Km)·K·hsf(S)) is C1: 6.5 (table 1) before
    // the change's cycle, 10 from it on.
    let g = Gains::TABLE1;
    let b = g.tm / g.km;
    let c1_of = |r: &controller::record::CycleRecord| {
        let q = b * g.hsf.k * hsf(r.s[0]);
        (q.abs() > 1e-6).then(|| r.u_sw[0] / q)
    };
    let k0 = change.cycle;
    assert!(k0 > 0 && records.iter().any(|r| r.cycle > k0));
    for r in &records {
        if let Some(c1) = c1_of(r) {
            let want = if r.cycle < k0 { 6.5 } else { 10.0 };
            assert!((c1 - want).abs() < 1e-9, "C1 {c1} at cycle {}", r.cycle);
        }
    }

    // The log with its live change re-simulates bit for bit.
    let resim = hil_tests::hil(&[
        "resim",
        dir.join("case2-hsf-smc/controller.mcap").to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&resim.stdout);
    assert!(
        resim.status.success() && text.contains("identical"),
        "{text}"
    );
}

#[test]
fn a_stalled_client_neither_stops_nor_slows_a_lock_step_run_which_refuses_gain_changes() {
    if skip() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // Long enough in simulated time to last some seconds of wall time (lock-step runs
    // several times faster than real time).
    let scenario =
        "name = \"live\"\nlaws = [\"smc\"]\nduration_s = 40.0\n[[cases]]\nname = \"case2\"\n";
    let (run, seen) = run_watched(tmp.path(), scenario, &["--live-rate", "full"], &["stall"]);
    assert_ok(&run);
    let dir = run_dir(&tmp.path().join("runs"), "live", &run);
    let log = log_of(&dir, "case2-smc", "controller");
    let records = cycles(&log);
    // 40 s of the loop, every cycle logged in order.
    let period_ms = stored_config(&log)["period_ms"].as_f64().unwrap();
    assert_eq!(records.len() as f64, (40e3 / period_ms).round());
    assert!(records.iter().enumerate().all(|(k, r)| r.cycle == k as u64));
    // Lock-step: the simulated clock is broadcast, and gains are read-only.
    assert!(seen["capabilities"].to_string().contains("time"), "{seen}");
    assert!(seen["time_messages"].as_u64().unwrap() > 0, "{seen}");
    let errors = seen["errors"].to_string();
    assert!(errors.contains("lock-step"), "{errors}");
}

#[test]
fn a_taken_port_is_one_line_and_exit_2_before_anything_starts() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("runs");
    let out = hil_tests::hil(&[
        "run",
        "case2",
        "--bus",
        &test_bus("live-taken"),
        "--out",
        out_dir.to_str().unwrap(),
        "--live",
        &addr,
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains(&addr), "{err}");
    assert!(!out_dir.exists(), "nothing is started: no run directory");

    // The controller on its own listens before it opens the bus: nothing is sent.
    let out = hil_tests::hil(&[
        "controller",
        "--bus",
        &test_bus("live-taken"),
        "--duration",
        "1",
        "--live",
        &addr,
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains(&addr) && err.contains("live view"), "{err}");
}
