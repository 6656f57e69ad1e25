//! Bad input: one line naming the problem and the value, exit status 2, nothing sent, nothing
//! left behind (no log, no run directory).

use bus::{BusEvent, BusSpec};
use hil_tests::*;
use std::process::Command;
use std::time::Duration;

fn run(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(binary("hil")).args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).trim().to_owned(),
    )
}

fn one_line(err: &str) -> bool {
    err.lines().count() == 1
}

#[test]
fn the_emulator_refuses_bad_input_without_leaving_a_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("p.mcap");
    let bad_config = dir.path().join("bad.toml");
    std::fs::write(&bad_config, "profile = \"nominal\"\n[axis1]\ntm = -0.02\n").unwrap();
    let bad_map = dir.path().join("map.toml");
    std::fs::write(&bad_map, "[io_module]\nnode = 0x11\n").unwrap();
    let bad_map_daq = format!("canopen:{}", bad_map.display());
    let bad_drives = dir.path().join("drives.toml");
    std::fs::write(&bad_drives, "[[cases]]\nname = \"case2\"\n").unwrap();
    let bad_drives_daq = format!("cia402:{}", bad_drives.display());
    let bus = test_bus("bad");
    for (args, expect) in [
        (vec!["--profile", "bogus"], "unknown profile 'bogus'"),
        (
            vec!["--config", bad_config.to_str().unwrap()],
            "axis 1: tm must be positive, got -0.02",
        ),
        (
            vec!["--config", "/nonexistent/plant.toml"],
            "cannot read config /nonexistent/plant.toml",
        ),
        (
            vec!["--drop-probability", "1.5"],
            "drop_probability must be within [0, 1], got 1.5",
        ),
        (
            vec!["--daq", &bad_map_daq],
            "node 0x11 is both io_module.node and encoders[0].node",
        ),
        (
            vec!["--daq", &bad_drives_daq],
            "drive map: unknown field `cases`",
        ),
        (
            vec!["--daq", "canopen:/nonexistent/map.toml"],
            "--daq canopen:/nonexistent/map.toml: cannot read the map",
        ),
        (
            vec!["--daq", "j1939"],
            "--daq j1939: expected native, canopen, canopen:MAP.toml, cia402 or cia402:MAP.toml",
        ),
    ] {
        let mut a = vec![
            "plant-emulator",
            "--bus",
            &bus,
            "--log",
            log.to_str().unwrap(),
        ];
        a.extend(args);
        let (code, err) = run(&a);
        assert_eq!(code, Some(2), "{err}");
        assert!(one_line(&err) && err.contains(expect), "{err}");
        assert_eq!(err.matches(expect).count(), 1, "said more than once: {err}");
        assert!(!log.exists(), "a log was left behind for {expect}");
    }
    let (code, err) = run(&[
        "plant-emulator",
        "--bus",
        "udp:1",
        "--log",
        log.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2));
    assert!(
        one_line(&err) && err.contains("unknown bus 'udp:1'"),
        "{err}"
    );
    assert!(!log.exists());
}

#[test]
fn the_controller_refuses_bad_input_sending_nothing_and_leaving_no_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("c.mcap");
    let bus = test_bus("bad-ctl");
    let mut listener = BusSpec::parse(&bus).unwrap().open(&[]).unwrap();
    let far = dir.path().join("far.toml");
    std::fs::write(&far, "[trajectory]\nkind = \"line\"\nfrom_in = [5.0, 5.0]\nto_in = [5.0, 14.0]\nduration_s = 2.0\n").unwrap();
    for (args, expect) in [
        (vec!["--law", "bang-bang"], "unknown law 'bang-bang'"),
        (vec!["--params", "table9"], "unknown parameter set 'table9'"),
        (
            vec!["--gain", "hsf.c1=-1"],
            "hsf.c1 must be zero or positive, got -1",
        ),
        (vec!["--period-ms", "50"], "period must be within"),
        (
            vec!["--rt-spin-us", "1500"],
            "the real-time spin must be within [0, period) = [0, 1000 us), got 1500 us",
        ),
        (vec!["--scenario", "case7"], "unknown scenario 'case7'"),
        (
            vec!["--scenario", far.to_str().unwrap()],
            "trajectory rejected by the kinematic guard",
        ),
        (
            vec!["--max-voltage=-3"],
            "max voltage must be within (0, 24] V, got -3",
        ),
    ] {
        let mut a = vec!["controller", "--bus", &bus, "--log", log.to_str().unwrap()];
        a.extend(args);
        let (code, err) = run(&a);
        assert_eq!(code, Some(2), "{err}");
        // clap's own usage errors come with a usage hint; ours are one line.
        assert!(err.contains(expect), "{err}");
        if !err.starts_with("error:") {
            assert!(one_line(&err), "{err}");
        }
        assert!(!log.exists(), "a log was left behind for {expect}");
    }
    // Where the guard refused, it said where and why.
    let (_, err) = run(&[
        "controller",
        "--bus",
        &bus,
        "--scenario",
        far.to_str().unwrap(),
    ]);
    assert!(err.contains("in:") && err.contains("reach"), "{err}");
    assert!(
        !matches!(
            listener.recv(Some(Duration::from_millis(200))).unwrap(),
            Some(BusEvent::Frame(_))
        ),
        "a refused controller sent a frame"
    );
}

#[test]
fn hil_run_refuses_bad_input_without_a_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("runs");
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "laws = [\"smc\"]\ncases = [ { name = \"case1\", trajectori = 1 } ]\n",
    )
    .unwrap();
    let far = dir.path().join("far.toml");
    std::fs::write(&far, "[[cases]]\nname = \"far\"\ntrajectory = { kind = \"circle\", center_in = [5.0, 5.0], radius_in = 9.0, period_s = 4.0 }\n").unwrap();
    for (scenario, bus, expect) in [
        ("case9", "local", "unknown scenario 'case9'"),
        (bad.to_str().unwrap(), "local", "unknown field `trajectori`"),
        (
            far.to_str().unwrap(),
            "local",
            "rejected by the kinematic guard",
        ),
        (
            "case2",
            "socketcan:nosuchcan0",
            "cannot open socketcan:nosuchcan0",
        ),
    ] {
        let (code, err) = run(&[
            "run",
            scenario,
            "--bus",
            bus,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(code, Some(2), "{err}");
        assert!(one_line(&err) && err.contains(expect), "{err}");
        assert!(!out.exists(), "a run directory was left for {expect}");
    }
}

#[test]
fn hil_fmu_export_refuses_bad_input_without_writing_an_fmu() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.fmu");
    let o = out.to_str().unwrap();
    for (args, expect) in [
        (
            vec!["controller", "-o", o, "--gain", "hsf.k=-1"],
            "hsf.k must be zero or positive, got -1",
        ),
        (
            vec!["controller", "-o", o, "--gain", "hsf.q=1"],
            "unknown gain 'hsf.q'",
        ),
        (
            vec!["controller", "-o", o, "--gain", "hsf.k"],
            "--gain \"hsf.k\": expected NAME=VALUE",
        ),
        (
            vec!["controller", "-o", o, "--case", "case9"],
            "--case \"case9\": scenario case2 has the cases [\"case2\"]",
        ),
        (
            vec!["plant", "-o", o, "--gain", "hsf.q=1"],
            "--gain: the plant FMU has no gains",
        ),
        (
            vec!["controller", "-o", o, "--scenario", "/nonexistent/s.toml"],
            "no such scenario file: /nonexistent/s.toml",
        ),
        (
            vec!["controller", "-o", "/nonexistent/dir/x.fmu"],
            "cannot write /nonexistent/dir/x.fmu",
        ),
    ] {
        let mut full = vec!["fmu", "export"];
        full.extend(&args);
        let (code, err) = run(&full);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(one_line(&err) && err.contains(expect), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} left {o}");
    }
}
