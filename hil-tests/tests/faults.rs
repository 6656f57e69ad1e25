//! Faults, each with its figure printed: processes killed, frames lost, corrupted, duplicated,
//! replayed, foreign traffic, a writer killed. On the bus under test.

use bus::log::read_log;
use controller::metrics::rms;
use hil_tests::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let end = Instant::now() + limit;
    while !ok() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The number of controller cycles logged so far (the log may be unfinished).
fn cycles_so_far(path: &Path) -> usize {
    read_log(path).map(|l| cycles(&l).len()).unwrap_or(0)
}

#[test]
fn controller_killed_the_emulator_is_at_zero_volts_within_the_watchdog_time() {
    let dir = tempfile::tempdir().unwrap();
    let bus = test_bus("kill-ctl");
    let plant_log = dir.path().join("plant.mcap");
    let ctl_log = dir.path().join("ctl.mcap");
    // Real time; 2 ms periods and a patient supervisor keep it running on a loaded machine
    // (and under UML's 10 ms tick).
    let ctl_cfg = dir.path().join("ctl.toml");
    std::fs::write(
        &ctl_cfg,
        "[safety]\nstale_cycles = 100\nheartbeat_timeout_ms = 2000.0\n",
    )
    .unwrap();
    let mut plant = spawn_role(
        "plant-emulator",
        &[
            "--bus",
            &bus,
            "--mode",
            "realtime",
            "--period-ms",
            "2",
            "--log",
            plant_log.to_str().unwrap(),
        ],
        &dir.path().join("plant.err"),
    );
    let mut ctl = spawn_role(
        "controller",
        &[
            "--bus",
            &bus,
            "--config",
            ctl_cfg.to_str().unwrap(),
            "--mode",
            "realtime",
            "--period-ms",
            "2",
            "--duration",
            "60",
            "--log",
            ctl_log.to_str().unwrap(),
        ],
        &dir.path().join("ctl.err"),
    );
    wait_for(
        "the controller to run 200 cycles",
        Duration::from_secs(30),
        || cycles_so_far(&ctl_log) >= 200,
    );
    ctl.kill().unwrap();
    ctl.wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    sigterm(&mut plant);
    let log = read_log(&plant_log).unwrap();
    let t = truth(&log);
    let trip = t
        .iter()
        .find(|s| s.watchdog_tripped)
        .expect("the watchdog tripped");
    let node_ms = (trip.time_s - trip.last_command_s) * 1e3;
    println!("controller killed: outputs at 0 V {node_ms:.2} ms after the last command (emulator time; watchdog 20 ms)");
    // The trip is checked every 0.1 ms sub-step.
    assert!(
        (20.0 - 1e-9..=20.0 + 0.1 + 1e-9).contains(&node_ms),
        "{node_ms}"
    );
    assert!(t
        .iter()
        .filter(|s| s.time_s >= trip.time_s)
        .all(|s| s.applied_v == vec![0.0, 0.0] && !s.output_enabled));
    assert!(log.summary.complete, "the emulator's log was finished");
}

#[test]
fn emulator_killed_the_controller_stops_safely_within_five_cycles() {
    let dir = tempfile::tempdir().unwrap();
    let bus = test_bus("kill-plant");
    let ctl_log = dir.path().join("ctl.mcap");
    let mut plant = spawn_role(
        "plant-emulator",
        &["--bus", &bus],
        &dir.path().join("plant.err"),
    );
    let err = dir.path().join("ctl.err");
    let mut ctl = spawn_role(
        "controller",
        &[
            "--bus",
            &bus,
            "--duration",
            "600",
            "--log",
            ctl_log.to_str().unwrap(),
        ],
        &err,
    );
    wait_for(
        "the controller to run 500 cycles",
        Duration::from_secs(30),
        || cycles_so_far(&ctl_log) >= 500,
    );
    plant.kill().unwrap();
    plant.wait().unwrap();
    let status = ctl.wait().unwrap();
    let message = std::fs::read_to_string(&err).unwrap();
    assert_eq!(status.code(), Some(1), "{message}");
    assert!(
        message.contains("safety stop") && message.contains("no valid feedback for 5 cycles"),
        "{message}"
    );
    let log = read_log(&ctl_log).unwrap();
    assert!(log.summary.complete, "the controller's log is complete");
    let c = cycles(&log);
    let last_good = c.iter().rposition(|r| r.feedback_valid).unwrap();
    let after = c.len() - 1 - last_good;
    println!("emulator killed: the controller stopped {after} cycles after the last feedback");
    assert_eq!(after, 5);
    // On the bus: its last frames were 0 V, then the e-stop.
    let sent: Vec<_> = frames(&log).into_iter().filter(|f| f.0).collect();
    let tail: Vec<u32> = sent[sent.len() - 2..].iter().map(|f| f.1).collect();
    assert_eq!(
        tail,
        vec![
            u32::from(protocol::id::COMMAND),
            u32::from(protocol::id::ESTOP)
        ]
    );
    assert_eq!(
        sent[sent.len() - 2].2[2..],
        [0, 0, 0, 0],
        "0 V on both axes"
    );
}

/// RMS of joint 2's error in the case 2 HSF-SMC run of a run directory.
fn rms_e2(run: &Path) -> f64 {
    rms(&joint(
        &cycles(&log_of(run, "case2-hsf-smc", "controller")),
        1,
        |r| &r.e,
    ))
}

fn faulted_run(dir: &Path, name: &str, faults: &str) -> (std::path::PathBuf, std::process::Output) {
    let scenario = format!(
        "name = \"{name}\"\nlaws = [\"hsf-smc\"]\nduration_s = 3.0\n[safety]\nlockstep_feedback_timeout_ms = 20.0\n[[cases]]\nname = \"case2\"\n[plant.faults]\n{faults}\n"
    );
    run_scenario(dir, name, &scenario, &test_bus(name))
}

#[test]
fn dropped_feedback_is_counted_exactly_and_the_run_ends_safely() {
    let dir = tempfile::tempdir().unwrap();
    for (p, name) in [(0.01, "drop1"), (0.05, "drop5"), (0.20, "drop20")] {
        let (run, out) = faulted_run(
            dir.path(),
            name,
            &format!("seed = 7\ndrop_probability = {p}"),
        );
        let ctl = log_of(&run, "case2-hsf-smc", "controller");
        let plant = log_of(&run, "case2-hsf-smc", "plant");
        let injected = summary(&plant, "plant-emulator-summary")["injected"]["drop"]
            .as_u64()
            .unwrap_or(0);
        let cs = summary(&ctl, "controller-summary");
        // Frames that never came, as the controller tells them: cycles without feedback less
        // late arrivals (a stalled machine makes some), independent of timing.
        let lost = cs["feedback_lost"].as_u64().unwrap();
        let missing = cs["feedback_missing"].as_u64().unwrap();
        // The alive counters see every loss but a leading or trailing one.
        let by_counter = cs["lost_by_id"]["384"].as_u64().unwrap_or(0);
        assert!(
            by_counter <= injected && injected - by_counter <= 6,
            "{name}: {by_counter} by counter of {injected}"
        );
        let c = cycles(&ctl);
        let e2: Vec<f64> = joint(&c, 1, |r| &r.e);
        let completed = out.status.success();
        println!(
            "{:>4.0} % dropped: {injected} injected, {lost} counted lost, {missing} cycles without feedback, {} cycles, RMS e2 {:.5} rad (after 1 s: {:.3e}), {}",
            p * 100.0,
            c.len(),
            rms(&e2),
            rms(e2.get(1000..).unwrap_or(&[])),
            if completed { "completed" } else { "stopped safely" }
        );
        assert_eq!(lost, injected, "{name}");
        if !completed {
            let msg = String::from_utf8_lossy(&out.stdout);
            assert!(msg.contains("no valid feedback for 5 cycles"), "{msg}");
        }
        assert!(missing >= injected);
        // The emulator lost nothing: nothing was injected on its way in.
        assert_eq!(
            summary(&plant, "plant-emulator-summary")["lost_by_id"]
                .as_object()
                .map_or(0, |m| m.len()),
            0
        );
    }
}

#[test]
fn corrupted_duplicated_and_replayed_frames_are_all_rejected_by_reason() {
    let dir = tempfile::tempdir().unwrap();
    let (clean, out) = faulted_run(dir.path(), "clean", "seed = 3");
    assert!(out.status.success());
    let (run, out) = faulted_run(
        dir.path(),
        "mangled",
        "seed = 3\ncorrupt_probability = 0.02\nduplicate_probability = 0.02\nreplay_probability = 0.02",
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plant = log_of(&run, "case2-hsf-smc", "plant");
    let injected = summary(&plant, "plant-emulator-summary")["injected"].clone();
    let ctl = log_of(&run, "case2-hsf-smc", "controller");
    let cs = summary(&ctl, "controller-summary");
    let n = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap_or(0);
    println!(
        "injected {injected}; controller rejected {}",
        cs["rejected"]
    );
    assert!(
        n(&injected, "corrupt") > 0 && n(&injected, "duplicate") > 0 && n(&injected, "replay") > 0
    );
    assert_eq!(n(&cs["rejected"], "bad_crc"), n(&injected, "corrupt"));
    assert_eq!(
        n(&cs["rejected"], "repeated_counter"),
        n(&injected, "duplicate")
    );
    assert_eq!(n(&cs["rejected"], "replayed"), n(&injected, "replay"));
    // Only the corrupted frames are lost to the loop.
    assert_eq!(
        cs["lost_by_id"]["384"].as_u64().unwrap_or(0),
        n(&injected, "corrupt")
    );
    let (a, b) = (rms_e2(&clean), rms_e2(&run));
    println!("RMS e2 clean {a:.5} rad, with the faults {b:.5} rad");
    // 2 % of feedback lost costs the observer a prediction step now and then: within 10 %.
    assert!((b - a).abs() <= 0.1 * a, "{a} vs {b}");
}

#[test]
fn foreign_traffic_is_ignored_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let bus = test_bus("foreign");
    let (clean, out) = run_scenario(
        dir.path(),
        "quiet",
        "name = \"quiet\"\nlaws = [\"hsf-smc\"]\nduration_s = 4.0\n[[cases]]\nname = \"case2\"\n",
        &bus,
    );
    assert!(out.status.success());
    // `hil run` gives each run of a scenario its own user-space bus: NAME-0 for the first.
    let flood_bus = if bus.starts_with("local:") {
        format!("{bus}-0")
    } else {
        bus.clone()
    };
    // 5000 frames/s; 1000 on vcan in a UML guest, whose slow system calls let the emulator's
    // socket queue overflow at 5000 and drop the SYNCs among the flood (a stale-feedback stop
    // seen there): foreign traffic is the test, not the guest's throughput.
    let rate: u64 = if on_socketcan() { 1000 } else { 5000 };
    let rate_arg = rate.to_string();
    let mut flood = Command::new(binary("hil-can"))
        .args([
            "flood",
            "--bus",
            &flood_bus,
            "--rate",
            &rate_arg,
            "--seconds",
            "60",
            "--seed",
            "11",
        ])
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    let (noisy, out) = run_scenario(
        dir.path(),
        "noisy",
        "name = \"noisy\"\nlaws = [\"hsf-smc\"]\nduration_s = 4.0\n[[cases]]\nname = \"case2\"\n",
        &bus,
    );
    flood.kill().unwrap();
    flood.wait().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plant = log_of(&noisy, "case2-hsf-smc", "plant");
    // Every frame the emulator received that does not decode was rejected and counted.
    let undecodable = frames(&plant)
        .into_iter()
        .filter(|(tx, id, data)| {
            !tx && protocol::CanFrame::new(*id as u16, data)
                .and_then(|f| protocol::decode(&f).ok())
                .is_none()
        })
        .count() as u64;
    let ps = summary(&plant, "plant-emulator-summary");
    let rejected: u64 = ps["rejected"]
        .as_object()
        .unwrap()
        .values()
        .filter_map(|v| v.as_u64())
        .sum();
    println!("foreign traffic: the emulator received {undecodable} undecodable frames and rejected {rejected} ({})", ps["rejected"]);
    // At least 40 ms of overlap (200 frames at 5000 frames/s); a 4 s lock-step run lasts a few
    // tenths of a second here, so the count says how long the flood and the run overlapped,
    // not the run.
    assert!(undecodable > rate / 25, "the flood did not overlap the run");
    assert!(rejected >= undecodable);
    let (a, b) = (rms_e2(&clean), rms_e2(&noisy));
    println!("RMS e2 quiet {a:.6} rad, under foreign traffic {b:.6} rad");
    // Lock-step: rejected frames change nothing; allow 1 % for the record.
    assert!((a - b).abs() <= 0.01 * a, "{a} vs {b}");
}

#[test]
fn a_killed_writer_loses_at_most_the_flush_period() {
    let dir = tempfile::tempdir().unwrap();
    let bus = test_bus("kill-writer");
    let ctl_log = dir.path().join("ctl.mcap");
    let mut plant = spawn_role(
        "plant-emulator",
        &["--bus", &bus],
        &dir.path().join("plant.err"),
    );
    let mut ctl = spawn_role(
        "controller",
        &[
            "--bus",
            &bus,
            "--duration",
            "600",
            "--log",
            ctl_log.to_str().unwrap(),
        ],
        &dir.path().join("ctl.err"),
    );
    wait_for(
        "the controller to run 2000 cycles",
        Duration::from_secs(30),
        || cycles_so_far(&ctl_log) >= 2000,
    );
    std::thread::sleep(Duration::from_millis(250));
    let killed_at = bus::clock::wall_ns();
    ctl.kill().unwrap();
    ctl.wait().unwrap();
    sigterm(&mut plant);
    let log = read_log(&ctl_log).unwrap();
    assert!(!log.summary.complete, "a killed writer leaves no footer");
    let last = log.messages.iter().map(|m| m.log_time_ns).max().unwrap();
    let lost_ms = (killed_at.saturating_sub(last)) as f64 / 1e6;
    println!(
        "writer killed: {} cycles recovered, the last logged {lost_ms:.1} ms before the kill (flush period {} ms)",
        cycles(&log).len(),
        bus::log::FLUSH_PERIOD_NS / 1_000_000
    );
    // The bound is the flush period; the rest is scheduling of a loaded machine.
    assert!(lost_ms <= 100.0 + 150.0, "{lost_ms} ms");
}

#[test]
fn ctrl_c_during_hil_run_stops_both_processes_safely_and_keeps_the_logs() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("runs");
    let file = dir.path().join("long.toml");
    std::fs::write(&file, "name = \"long\"\nlaws = [\"hsf-smc\", \"smc\"]\nduration_s = 600.0\n[[cases]]\nname = \"case2\"\n").unwrap();
    let bus = test_bus("ctrl-c");
    let mut hil_run = Command::new(binary("hil"))
        .args([
            "run",
            file.to_str().unwrap(),
            "--bus",
            &bus,
            "--out",
            out_dir.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    let log_path = || {
        std::fs::read_dir(&out_dir)
            .ok()?
            .filter_map(|e| e.ok())
            .map(|e| e.path().join("case2-hsf-smc/controller.mcap"))
            .find(|p| p.exists())
    };
    wait_for(
        "the first run to log 1000 cycles",
        Duration::from_secs(30),
        || log_path().is_some_and(|p| cycles_so_far(&p) >= 1000),
    );
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(hil_run.id() as i32, libc::SIGINT) };
    let status = hil_run.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let log = read_log(&log_path().unwrap()).unwrap();
    assert!(log.summary.complete, "the controller finished its log");
    let sent: Vec<_> = frames(&log).into_iter().filter(|f| f.0).collect();
    let tail: Vec<u32> = sent[sent.len() - 2..].iter().map(|f| f.1).collect();
    assert_eq!(
        tail,
        vec![
            u32::from(protocol::id::COMMAND),
            u32::from(protocol::id::ESTOP)
        ],
        "0 V, then the e-stop"
    );
    let run_dir = log_path()
        .unwrap()
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    assert!(
        run_dir.join("case2-hsf-smc/plant.mcap").exists(),
        "the emulator's log is kept"
    );
    assert!(
        !run_dir.join("case2-smc").exists(),
        "no further run started after Ctrl-C"
    );
    println!(
        "Ctrl-C after {} cycles: exit 130, 0 V and e-stop sent, both logs kept",
        cycles(&log).len()
    );
}

#[test]
fn the_same_seed_injects_the_same_faults() {
    let dir = tempfile::tempdir().unwrap();
    // Every kind of fault at 1 %: about 10 of each in 1000 feedback frames, none missing but
    // with odds of e^-10.
    let faults = "seed = 5\ndrop_probability = 0.01\ncorrupt_probability = 0.01\nduplicate_probability = 0.01\nreplay_probability = 0.01";
    let scenario = |name: &str| {
        format!(
            "name = \"{name}\"\nlaws = [\"hsf-smc\"]\nduration_s = 1.0\n[safety]\nlockstep_feedback_timeout_ms = 20.0\n[[cases]]\nname = \"case2\"\n[plant.faults]\n{faults}\n"
        )
    };
    let mut seen = vec![];
    for name in ["seeded-a", "seeded-b"] {
        let (run, out) = run_scenario(dir.path(), name, &scenario(name), &test_bus(name));
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let plant = log_of(&run, "case2-hsf-smc", "plant");
        let injected = summary(&plant, "plant-emulator-summary")["injected"].clone();
        seen.push((injected, loop_frames(&plant)));
    }
    let (a, b) = (&seen[0], &seen[1]);
    println!("seed 5, twice: injected {} and {}", a.0, b.0);
    for kind in ["drop", "corrupt", "duplicate", "replay"] {
        assert!(
            a.0[kind].as_u64().unwrap_or(0) > 0,
            "no {kind} injected: {}",
            a.0
        );
    }
    assert_eq!(a.0, b.0, "the injected counts differ");
    assert_same_frames("the emulator's frames", &a.1, &b.1);
}
