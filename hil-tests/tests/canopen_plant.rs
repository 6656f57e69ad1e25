//! The whole loop over CANopen: the controller as NMT master of the emulated CiA 401 I/O
//! module and CiA 406 encoders, and of the emulated CiA 402 drives, on the bus under test. A
//! case-2 run gives the native protocol's metrics within what the outputs' resolution
//! explains, its log re-simulates command for command and reports like any other; a
//! controller killed mid-run leaves the I/O module, or the drives, to drop the outputs to
//! 0 V on their heartbeat consumer time.

use bus::log::{read_log, CanFrameRecord, EventRecord, Topic, EVENTS_TOPIC};
use bus::{BusEvent, BusSpec};
use hil_tests::*;
use plant_emulator::truth::{TruthRecord, TRUTH_TOPIC};
use std::path::Path;
use std::time::Duration;

/// Simulated seconds of the case-2 runs.
const CASE2_S: f64 = 3.0;

fn case2(out: &Path, daq: &[&str]) -> serde_json::Value {
    let bus = test_bus("canopen-case2");
    let duration = CASE2_S.to_string();
    let mut args = vec![
        "run",
        "case2",
        "--laws",
        "smc",
        "--duration",
        &duration,
        "--bus",
        &bus,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(daq);
    let o = hil_ok(&args);
    let dir = run_dir(out, "case2", &o);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    summary[0].clone()
}

#[test]
fn a_case2_run_over_canopen_has_the_native_metrics_within_the_output_resolution() {
    let tmp = tempfile::tempdir().unwrap();
    let native = case2(&tmp.path().join("native"), &[]);
    let canopen = case2(&tmp.path().join("canopen"), &["--daq", "canopen"]);
    // The bound. The two runs differ only in how the commanded volts are quantised: the
    // native command to 1 mV, the CANopen output to 10/32767 V (±10 V over ±32767 counts).
    // Rounded to the nearest, each is off by at most half its quantum, so the plant's input
    // differs by at most q = 0.5 mV + 0.5 · 10/32767 V each cycle. The servo integrates its
    // input with gain Km = 1.75 rad/s/V (the emulator's default SRV02): over T seconds the
    // angles part by at most Km · q · T (open loop; the closed loop only pulls them back),
    // and the encoders may then read one count (2π/4096 rad) apart. The RMS and the maximum
    // of the tracking error, the same reference less each run's angle, differ by no more.
    let q = 0.5e-3 + 0.5 * 10.0 / 32767.0;
    let bound = 1.75 * q * CASE2_S + 2.0 * std::f64::consts::PI / 4096.0;
    for j in 0..2 {
        for metric in ["rms_rad", "max_rad"] {
            let a = native["metrics"]["joints"][j][metric].as_f64().unwrap();
            let b = canopen["metrics"]["joints"][j][metric].as_f64().unwrap();
            assert!(
                (a - b).abs() <= bound,
                "joint {}: {metric} native {a} vs canopen {b}, bound {bound}",
                j + 1
            );
        }
    }
    // The CANopen run's log works with the tools: re-simulated command for command, and
    // reported.
    resim_and_report(&canopen);
}

fn resim_and_report(run: &serde_json::Value) {
    let log = Path::new(run["dir"].as_str().unwrap()).join("controller.mcap");
    let resim = hil_ok(&["resim", log.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&resim.stdout);
    assert!(text.contains("every command identical"), "{text}");
    hil_ok(&["report", log.to_str().unwrap()]);
}

#[test]
fn a_case2_run_through_cia402_drives_has_the_native_metrics_within_the_torques_resolution() {
    let tmp = tempfile::tempdir().unwrap();
    let native = case2(&tmp.path().join("native"), &[]);
    let drives = case2(&tmp.path().join("cia402"), &["--daq", "cia402"]);
    // As over CANopen's outputs, but the torque's quantum: 1 per mille of rated torque, which
    // is 10 V (the drive map's default), so 10 mV against the native command's 1 mV. And the
    // drives' current loops (3 kHz by default, τ = 1/(2π·3000) s) lag the torque: the lagged
    // input u_l differs from the command u by d = −τ·u_l', so over any span ∫d is at most
    // τ·2·10 V, and the angle, Km times that integral weighted by 1 − e^(−(t−s)/Tm) (monotone,
    // within [0, 1]), by at most Km·τ·20 V.
    let q = 0.5e-3 + 0.5 * 10.0 / 1000.0;
    let tau = 1.0 / (2.0 * std::f64::consts::PI * 3000.0);
    let bound = 1.75 * q * CASE2_S + 1.75 * tau * 20.0 + 2.0 * std::f64::consts::PI / 4096.0;
    for j in 0..2 {
        for metric in ["rms_rad", "max_rad"] {
            let a = native["metrics"]["joints"][j][metric].as_f64().unwrap();
            let b = drives["metrics"]["joints"][j][metric].as_f64().unwrap();
            assert!(
                (a - b).abs() <= bound,
                "joint {}: {metric} native {a} vs cia402 {b}, bound {bound}",
                j + 1
            );
        }
    }
    resim_and_report(&drives);
    // The report names the drives' frames by the connection set and holds each drive's walk
    // as CiA 402 states it, from the statuswords: shutdown, switch on, enable operation.
    let log = Path::new(drives["dir"].as_str().unwrap()).join("controller.mcap");
    let out = hil_ok(&["report", "--json", log.to_str().unwrap()]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let frames = &report["frames"];
    let cycles = report["cycles"].as_u64().unwrap();
    assert!(frames.get("received.foreign").is_none(), "{frames}");
    assert!(
        frames["received.TPDO1"].as_u64().unwrap() >= 2 * cycles,
        "{frames}"
    );
    for (j, node) in [(0, 0x21), (1, 0x22)] {
        let d = &report["drives"][j];
        assert_eq!(d["node"], node, "{d}");
        let states: Vec<&str> = d["changes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["state"].as_str().unwrap())
            .collect();
        assert_eq!(
            states,
            [
                "switch on disabled",
                "ready to switch on",
                "switched on",
                "operation enabled"
            ],
            "{d}"
        );
        assert!(d["statuswords"].as_u64().unwrap() >= cycles, "{d}");
    }
}

/// The I/O module's and the drives' consumer time for the master's heartbeat (0x1016), the
/// maps' default.
const MASTER_TIMEOUT_MS: f64 = 50.0;
/// The emulator's command watchdog, its default.
const WATCHDOG_MS: f64 = 20.0;
/// How much later than its consumer time a trip may be seen in the log: the emulator's
/// timer wakes on a busy machine, in a debug build.
const SCHEDULING_ALLOWANCE_MS: f64 = 250.0;

#[test]
fn a_killed_controllers_outputs_fall_to_zero_volts_within_the_heartbeat_consumer_time() {
    // What the master sends: SYNC, RPDO1 to 0x10, its heartbeat (0x701), NMT.
    killed_controller("canopen", &[0x080, 0x210, 0x701, 0x000]);
}

#[test]
fn a_killed_controllers_drives_stop_within_their_heartbeat_consumer_time() {
    // SYNC, RPDO1 to each drive, the master's heartbeat, NMT.
    killed_controller("cia402", &[0x080, 0x221, 0x222, 0x701, 0x000]);
}

fn killed_controller(daq: &str, master_ids: &[u32]) {
    let tmp = tempfile::tempdir().unwrap();
    let bus = test_bus("canopen-kill");
    let plant_log = tmp.path().join("plant.mcap");
    let mut sync = BusSpec::parse(&bus).unwrap().open(&[0x080]).unwrap();
    let mut plant = spawn_role(
        "plant-emulator",
        &[
            "--bus",
            &bus,
            "--daq",
            daq,
            "--mode",
            "realtime",
            "--log",
            plant_log.to_str().unwrap(),
        ],
        &tmp.path().join("plant.err"),
    );
    let mut ctl = spawn_role(
        "controller",
        &[
            "--bus",
            &bus,
            "--daq",
            daq,
            "--scenario",
            "case2",
            "--mode",
            "realtime",
            "--duration",
            "20",
        ],
        &tmp.path().join("ctl.err"),
    );
    loop {
        match sync.recv(Some(Duration::from_secs(20))).unwrap() {
            Some(BusEvent::Frame(_)) => break,
            Some(BusEvent::Error(_)) => continue,
            None => panic!(
                "no SYNC within 20 s: {}",
                std::fs::read_to_string(tmp.path().join("ctl.err")).unwrap()
            ),
        }
    }
    // Half a second of cycles, then the controller dies without a word.
    std::thread::sleep(Duration::from_millis(500));
    ctl.kill().unwrap();
    ctl.wait().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    sigterm(&mut plant);

    let log = read_log(&plant_log).unwrap();
    let frames: Vec<(u64, CanFrameRecord)> = log
        .topics_of(Topic::Frames)
        .iter()
        .flat_map(|t| log.decode::<CanFrameRecord>(t).unwrap())
        .collect();
    // The outputs' fall: the emulator's command watchdog (20 ms without a command, RPDO1) or
    // the nodes' heartbeat consumer (50 ms without the master's heartbeat), whichever comes
    // first. The rule: never while the master speaks, and within its window plus the
    // allowance once it is silent, measured from what the emulator heard. After the kill,
    // or before it on a machine that stalled the controller that long: either way a trip.
    let (trip_ns, trip) = log
        .decode::<EventRecord>(EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .find(|(_, e)| {
            ["heartbeat_consumer_timeout", "watchdog_tripped"].contains(&e.kind.as_str())
        })
        .expect("the outputs were dropped");
    let (window_ms, watched): (f64, &dyn Fn(u32) -> bool) = match trip.kind.as_str() {
        "watchdog_tripped" => (WATCHDOG_MS, &|id| (0x200..0x280).contains(&id)),
        _ => (MASTER_TIMEOUT_MS, &|id| id == 0x701),
    };
    let last_heard_ns = frames
        .iter()
        .filter(|(t, f)| {
            !f.transmitted && master_ids.contains(&f.id) && watched(f.id) && *t < trip_ns
        })
        .map(|(t, _)| *t)
        .max()
        .expect("the master reached the emulator before the trip");
    let silent_ms = (trip_ns - last_heard_ns) as f64 / 1e6;
    eprintln!(
        "outputs to 0 V after {silent_ms:.1} ms of silence ({}: {})",
        trip.kind, trip.detail
    );
    // Slack: the node time of a trip and the log time of a frame are two clocks (1 ms), and a
    // drive's watchdog counts whole pairs of RPDOs, so the last lone one may be a period
    // (1 ms) after the last command it counted.
    assert!(
        silent_ms >= window_ms - 2.0,
        "tripped after {silent_ms} ms, inside its {window_ms} ms window: {}",
        trip.detail
    );
    assert!(
        silent_ms <= window_ms + SCHEDULING_ALLOWANCE_MS,
        "tripped {silent_ms} ms after the master fell silent"
    );
    let last_frame_ns = trip_ns;
    // The truth: the outputs drove the amplifiers while the loop ran, and are 0 V from the
    // trip on.
    let truth: Vec<(u64, TruthRecord)> = log.decode::<TruthRecord>(TRUTH_TOPIC).unwrap();
    assert!(truth
        .iter()
        .any(|(t, r)| *t < last_frame_ns && r.command_v.iter().any(|&v| v != 0.0)));
    let after: Vec<&TruthRecord> = truth
        .iter()
        .filter(|(t, _)| *t >= trip_ns)
        .map(|(_, r)| r)
        .collect();
    assert!(!after.is_empty(), "a truth record at the trip");
    for r in after {
        assert_eq!(r.command_v, [0.0, 0.0], "at {} s", r.time_s);
        assert_eq!(r.applied_v, [0.0, 0.0], "at {} s", r.time_s);
    }
}

/// A drive mapped with a software position limit that case 2 crosses, and with velocity in
/// TPDO2: drive 0x21 faults on the sample past its limit and says why by EMCY 0x8612
/// (reference limit), the controller stops the run with one line naming it, the emulator's
/// outputs are at 0 V from the fault on, and `hil report` lists the fault in the drive's
/// history. Case 2 moves joint 1 by more than 20 increments (0.031 rad: its maximum error
/// alone is 0.06 rad), so a limit of ±20 is crossed early. The velocity each drive reports is
/// the change of its position over the 1 ms between two SYNCs (lock-step), in increments per
/// second.
#[test]
fn a_drive_past_its_position_limit_stops_the_run_and_the_report_shows_its_fault() {
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("limited.toml");
    std::fs::write(
        &map,
        "[[drives]]\nnode = 0x21\nposition_limit_increments = [-20, 20]\nvelocity_in_tpdo = true\n\
         [[drives]]\nnode = 0x22\nvelocity_in_tpdo = true\n",
    )
    .unwrap();
    let bus = test_bus("cia402-limit");
    let out_dir = tmp.path().join("runs");
    let daq = format!("cia402:{}", map.display());
    let out = hil(&[
        "run",
        "case2",
        "--laws",
        "smc",
        "--duration",
        "3",
        "--bus",
        &bus,
        "--daq",
        &daq,
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(0), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("hil run:") && l.contains("did not finish"))
        .unwrap_or_else(|| panic!("no line naming the stop: {err}"));
    assert!(
        line.contains("node 0x21") && line.contains("EMCY 0x8612 (reference limit"),
        "{line}"
    );
    let run = run_dir(&out_dir, "case2", &out).join("case2-smc");

    // The emulator: the fault, then 0 V on both amplifiers.
    let plant = read_log(&run.join("plant.mcap")).unwrap();
    let (fault_ns, fault) = plant
        .decode::<EventRecord>(EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .find(|(_, e)| e.kind == "drive_fault")
        .expect("the emulator logged the drive's fault");
    assert!(fault.detail.contains("[-20, 20]"), "{}", fault.detail);
    let truth: Vec<(u64, TruthRecord)> = plant.decode::<TruthRecord>(TRUTH_TOPIC).unwrap();
    // At the fault's instant the sample that crossed the limit is recorded driven, then the
    // trip at 0 V; every record after it is at 0 V.
    assert!(truth
        .iter()
        .any(|(t, r)| *t == fault_ns && r.command_v == [0.0, 0.0] && !r.output_enabled));
    let after: Vec<&TruthRecord> = truth
        .iter()
        .filter(|(t, _)| *t > fault_ns)
        .map(|(_, r)| r)
        .collect();
    assert!(!after.is_empty());
    assert!(
        after.iter().all(|r| r.command_v == [0.0, 0.0]),
        "driven after the fault: {:?}",
        &after[..after.len().min(3)]
    );

    // The report: the walk, then the fault and its EMCY, on drive 0x21 only.
    let log = run.join("controller.mcap");
    let out = hil_ok(&["report", "--json", log.to_str().unwrap()]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let states = |j: usize| -> Vec<String> {
        report["drives"][j]["changes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["state"].as_str().unwrap().to_owned())
            .collect()
    };
    assert_eq!(
        states(0).last().map(String::as_str),
        Some("fault"),
        "{report}"
    );
    assert_eq!(
        states(1).last().map(String::as_str),
        Some("operation enabled"),
        "{report}"
    );
    let emcy = &report["drives"][0]["emergencies"];
    assert_eq!(emcy[0]["code"], 0x8612, "{emcy}");
    assert_eq!(emcy[0]["meaning"], "reference limit", "{emcy}");
    assert!(report["drives"][1]["emergencies"]
        .as_array()
        .unwrap()
        .is_empty());
    let text = String::from_utf8(hil_ok(&["report", log.to_str().unwrap()]).stdout).unwrap();
    assert!(
        text.contains("EMCY: error code 0x8612 (reference limit)"),
        "{text}"
    );

    // Velocity: each TPDO2 against the TPDO1 positions of the same drive around it.
    let ctl = read_log(&log).unwrap();
    let frames: Vec<CanFrameRecord> = ctl
        .topics_of(Topic::Frames)
        .iter()
        .flat_map(|t| ctl.decode::<CanFrameRecord>(t).unwrap())
        .map(|(_, f)| f)
        .filter(|f| !f.transmitted)
        .collect();
    let mut checked = 0;
    for node in [0x21u32, 0x22] {
        let positions: Vec<i32> = frames
            .iter()
            .filter(|f| f.id == 0x180 + node)
            .map(|f| i32::from_le_bytes(f.data[2..6].try_into().unwrap()))
            .collect();
        let velocities: Vec<i32> = frames
            .iter()
            .filter(|f| f.id == 0x280 + node)
            .map(|f| i32::from_le_bytes(f.data[..4].try_into().unwrap()))
            .collect();
        // A TPDO2 after each TPDO1; the controller may stop reading between the last two.
        assert!(
            (0..=1).contains(&(positions.len() - velocities.len())),
            "{} TPDO1s, {} TPDO2s",
            positions.len(),
            velocities.len()
        );
        for k in 1..velocities.len() {
            assert_eq!(
                velocities[k],
                (positions[k] - positions[k - 1]) * 1000,
                "node 0x{node:02X}, sample {k}"
            );
            checked += usize::from(velocities[k] != 0);
        }
    }
    assert!(checked > 10, "only {checked} moving samples");
}
