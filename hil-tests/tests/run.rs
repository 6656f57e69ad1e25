//! `hil run` itself: every scenario file runs, each option has its effect, and a failed
//! process or analysis fails the run with one line. Short lock-step runs on the bus under test.

use bus::log::{read_log, TOPIC_SCHEMAS};
use hil_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Simulated seconds of each run: long enough for a few hundred cycles, short for CI.
const SHORT_S: f64 = 0.5;

/// `hil run SCENARIO --bus B --out OUT EXTRA...` in `cwd`; the run directory and the output.
fn hil_run(cwd: &Path, scenario: &str, out: &Path, extra: &[&str]) -> (PathBuf, Output) {
    let bus = test_bus("run");
    let mut args = vec![
        "run",
        scenario,
        "--bus",
        &bus,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(extra);
    let output = hil_in(cwd, &args);
    let name = Path::new(scenario).file_stem().unwrap().to_str().unwrap();
    (run_dir(out, name, &output), output)
}

fn assert_success(what: &str, out: &Output) {
    assert!(
        out.status.success(),
        "{what}: {:?}\n{}{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The run directories (`CASE-LAW`) of a scenario's run directory, sorted.
fn runs_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Cycles a run of `duration_s` logs at `period_ms`.
fn expected_cycles(duration_s: f64, period_ms: f64) -> usize {
    (duration_s / (period_ms / 1e3)).round() as usize
}

#[test]
fn every_scenario_file_runs_every_case_and_law_for_the_given_duration() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(workspace_dir().join("scenarios"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no scenario files");
    let tmp = tempfile::tempdir().unwrap();
    let duration = SHORT_S.to_string();
    for file in &files {
        let scenario: toml::Value =
            toml::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        // The defaults of a scenario file (scenarios/ and the README): HSF-SMC and SMC, 1 ms.
        let laws: Vec<String> = scenario.get("laws").map_or_else(
            || vec!["hsf-smc".into(), "smc".into()],
            |l| {
                l.as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_str().unwrap().to_owned())
                    .collect()
            },
        );
        let period_ms = scenario
            .get("period_ms")
            .and_then(|v| v.as_float())
            .unwrap_or(1.0);
        let cases: Vec<String> = scenario["cases"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["name"].as_str().unwrap().to_owned())
            .collect();
        let out = tmp.path().join(file.file_stem().unwrap());
        let (dir, output) = hil_run(
            tmp.path(),
            file.to_str().unwrap(),
            &out,
            &["--duration", &duration],
        );
        assert_success(&file.display().to_string(), &output);
        let mut want: Vec<String> = cases
            .iter()
            .flat_map(|c| laws.iter().map(move |l| format!("{c}-{l}")))
            .collect();
        want.sort();
        assert_eq!(runs_in(&dir), want, "{}", file.display());
        for run in &want {
            let log = log_of(&dir, run, "controller");
            assert_eq!(
                cycles(&log).len(),
                expected_cycles(SHORT_S, period_ms),
                "{}: {run}",
                file.display()
            );
        }
        assert_fixed_topics(&dir, &want[0]);
        println!("{}: {} runs of {SHORT_S} s", file.display(), want.len());
    }
}

/// A run's two logs have the fixed topics (one layout fits every run), each with its schema,
/// and their CAN channels name the bus they recorded.
fn assert_fixed_topics(dir: &Path, run: &str) {
    for (which, topics) in [
        (
            "controller",
            ["/can", "/can/errors", "/controller/cycle", "/events"],
        ),
        ("plant", ["/can", "/can/errors", "/events", "/plant/truth"]),
    ] {
        let log = log_of(dir, run, which);
        assert_eq!(log.topics(), topics, "{run}/{which}");
        for c in log.summary.channels.values() {
            let (_, schema) = TOPIC_SCHEMAS.iter().find(|(t, _)| *t == c.topic).unwrap();
            assert_eq!(c.schema_name, *schema, "{run}/{which}: {}", c.topic);
            if c.topic.starts_with("/can") {
                let bus = c.interface().unwrap_or_default();
                assert!(!bus.is_empty(), "{run}/{which}: {} names no bus", c.topic);
            }
        }
    }
}

#[test]
fn laws_and_duration_override_a_scenario_whose_waypoints_stay_beside_it() {
    // Exactly the README's command, from the workspace directory, shortened.
    let tmp = tempfile::tempdir().unwrap();
    let duration = SHORT_S.to_string();
    let (dir, out) = hil_run(
        &workspace_dir(),
        "scenarios/waypoints-with-faults.toml",
        tmp.path(),
        &["--laws", "smc", "--duration", &duration],
    );
    assert_success(
        "hil run scenarios/waypoints-with-faults.toml --laws smc",
        &out,
    );
    // The file compares hsf-smc and smc; --laws leaves smc alone.
    assert_eq!(runs_in(&dir), vec!["waypoints-smc".to_owned()]);
    let log = log_of(&dir, "waypoints-smc", "controller");
    let cfg = stored_config(&log);
    assert_eq!(cfg["law"], "smc");
    assert_eq!(cfg["duration_s"], SHORT_S);
    let c = cycles(&log);
    assert_eq!(c.len(), expected_cycles(SHORT_S, 1.0));
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        report.contains("SMC") && !report.contains("HSF-SMC"),
        "{report}"
    );
    // The motion is the CSV's: its first waypoint (t 0, 5.0 in, 5.0 in) is the desired point
    // of the first cycle.
    let inch = 0.0254;
    let first = &c[0].xy_desired_m;
    assert!(
        (first[0] - 5.0 * inch).abs() < 1e-9 && (first[1] - 5.0 * inch).abs() < 1e-9,
        "{first:?}"
    );
    // And the file's faults stay in: its 2 % of feedback dropped.
    let plant = log_of(&dir, "waypoints-smc", "plant");
    let dropped = summary(&plant, "plant-emulator-summary")["injected"]["drop"]
        .as_u64()
        .unwrap_or(0);
    assert!(dropped > 0, "no feedback dropped in {} cycles", c.len());
}

#[test]
fn mode_overrides_the_scenarios_mode() {
    let tmp = tempfile::tempdir().unwrap();
    // A patient supervisor and DAQ watchdog: a loaded machine may stall for tens of ms.
    let file = tmp.path().join("moded.toml");
    std::fs::write(
        &file,
        "name = \"moded\"\nlaws = [\"smc\"]\nmode = \"lockstep\"\nperiod_ms = 2.0\n[safety]\nstale_cycles = 100\nheartbeat_timeout_ms = 2000.0\ndaq_watchdog_ms = 1000\n[[cases]]\nname = \"case2\"\n",
    )
    .unwrap();
    let duration = SHORT_S.to_string();
    for (mode, extra) in [
        ("lockstep", vec!["--duration", &duration]),
        (
            "realtime",
            vec!["--duration", &duration, "--mode", "realtime"],
        ),
    ] {
        let out_dir = tmp.path().join(mode);
        let (dir, out) = hil_run(tmp.path(), file.to_str().unwrap(), &out_dir, &extra);
        assert_success(mode, &out);
        let log = log_of(&dir, "case2-smc", "controller");
        assert_eq!(stored_config(&log)["mode"], mode);
        let plant: toml::Value =
            toml::from_str(&std::fs::read_to_string(dir.join("case2-smc/plant.toml")).unwrap())
                .unwrap();
        assert_eq!(plant["mode"].as_str(), Some(mode), "the emulator's mode");
        // In real time a stall of the loaded machine may skip slots (`--overrun skip`), the
        // last ones too (a skip past the end finishes the run; UML's 10 ms tick did, at 2 ms
        // periods): the cycles run and those skipped are every slot of the run.
        let records = cycles(&log);
        let counts = summary(&log, "controller-summary");
        let (run, skipped) = (
            counts["cycles"].as_u64().unwrap() as usize,
            counts["cycles_skipped"].as_u64().unwrap() as usize,
        );
        assert_eq!(records.len(), run, "{mode}: a record per cycle run");
        assert_eq!(run + skipped, expected_cycles(SHORT_S, 2.0), "{mode}");
        if mode == "lockstep" {
            assert_eq!(skipped, 0, "lock-step skips nothing");
        }
    }
}

/// The pid of the process whose command line has every one of `words`.
fn find_process(words: &[&str]) -> Option<i32> {
    std::fs::read_dir("/proc").ok()?.find_map(|e| {
        let e = e.ok()?;
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        words
            .iter()
            .all(|w| args.iter().any(|a| a.contains(w)))
            .then_some(pid)
    })
}

#[test]
fn a_killed_plant_emulator_fails_the_run_with_one_line_naming_the_signal() {
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("runs");
    let bus = test_bus("kill-plant-run");
    let run = Command::new(binary("hil"))
        .args([
            "run",
            "case2",
            "--laws",
            "smc",
            "--duration",
            "600",
            "--bus",
            &bus,
            "--out",
            out_dir.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn_owned()
        .unwrap();
    // The emulator `hil run` started for this run: its configuration is under our directory.
    let out_arg = out_dir.to_str().unwrap();
    let end = Instant::now() + Duration::from_secs(30);
    let plant = loop {
        let log = std::fs::read_dir(&out_dir)
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|e| e.ok())
            .map(|e| e.path().join("case2-smc/controller.mcap"));
        let running = log.is_some_and(|l| read_log(&l).is_ok_and(|l| cycles(&l).len() >= 100));
        if let Some(pid) = find_process(&["plant-emulator", out_arg]).filter(|_| running) {
            break pid;
        }
        assert!(Instant::now() < end, "the run never got going");
        std::thread::sleep(Duration::from_millis(20));
    };
    // SAFETY: kill(2) on a process of this test's own run.
    unsafe { libc::kill(plant, libc::SIGKILL) };
    let out = run.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let line = last_line(&out.stderr);
    assert!(
        line.starts_with("hil run: case2 SMC: the plant emulator failed (killed by SIGKILL)"),
        "{line}"
    );
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        report.contains("the plant emulator failed (killed by SIGKILL)"),
        "{report}"
    );
    let dir = run_dir(&out_dir, "case2", &out);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary[0]["plant"]["signal"], "SIGKILL");
    println!("{line}");
}

#[test]
fn a_failed_analysis_fails_the_run_with_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    // 0.4 ms is no whole 1 ms cycle: both processes finish cleanly, and the controller's log
    // has no cycle to analyse.
    let (_, out) = hil_run(
        tmp.path(),
        "case2",
        tmp.path(),
        &["--laws", "smc", "--duration", "0.0004"],
    );
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let line = last_line(&out.stderr);
    assert!(
        line.starts_with("hil run: case2 SMC: the analysis of its controller log failed")
            && line.contains("no control cycles"),
        "{line}"
    );
    assert!(
        !String::from_utf8_lossy(&out.stdout).contains("did not finish"),
        "both processes finished"
    );
}
