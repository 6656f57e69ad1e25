//! What a new user trips over first: options the README promises, the line numbers and words
//! of error messages, run directories where a log is expected, help texts, and what an
//! interrupted run says. Short lock-step runs on the bus under test.

use hil_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).trim().to_owned()
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Bad input: exit 2 and one line holding `expect`.
fn assert_refused(args: &[&str], expect: &str) {
    let out = hil(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "hil {args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "hil {args:?}: not one line: {err}");
    assert!(err.contains(expect), "hil {args:?}: {err}");
}

/// A short case-2 scenario file with `extra` lines, run with `hil run ... OPTIONS`.
fn short_case2(dir: &Path, name: &str, extra: &str, options: &[&str]) -> PathBuf {
    let toml = format!(
        "name = \"{name}\"\nlaws = [\"hsf-smc\"]\nduration_s = 0.3\n{extra}\n[[cases]]\nname = \"case2\"\n"
    );
    let (run, out) = run_scenario_with(dir, name, &toml, &test_bus(name), options);
    assert!(out.status.success(), "{name}: {}", stderr(&out));
    run
}

/// The error angle in the configuration a run's controller was given.
fn error_angle_of(run: &Path) -> String {
    let cfg: toml::Value = toml::from_str(
        &std::fs::read_to_string(run.join("case2-hsf-smc/controller.toml")).unwrap(),
    )
    .unwrap();
    cfg["error_angle"].as_str().unwrap().to_owned()
}

#[test]
fn the_error_angle_is_a_hil_run_option_and_a_scenario_key() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let default = short_case2(d, "angle-default", "", &[]);
    assert_eq!(error_angle_of(&default), "measured");
    let option = short_case2(d, "angle-option", "", &["--error-angle", "estimated"]);
    assert_eq!(error_angle_of(&option), "estimated");
    let key = short_case2(d, "angle-key", "error_angle = \"estimated\"", &[]);
    assert_eq!(error_angle_of(&key), "estimated");
    // The option overrides the file, as --laws and --duration do.
    let both = short_case2(
        d,
        "angle-both",
        "error_angle = \"estimated\"",
        &["--error-angle", "measured"],
    );
    assert_eq!(error_angle_of(&both), "measured");
    // The log's stored configuration is what resim and report read: it has it too.
    let log = bus::log::read_log(&option.join("case2-hsf-smc/controller.mcap")).unwrap();
    assert_eq!(stored_config(&log)["error_angle"], "estimated");
    // clap's own refusal, with its usage hint under the line.
    let out = hil(&["run", "case2", "--error-angle", "filtered"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("unknown error angle 'filtered': expected measured or estimated"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn an_unknown_key_is_reported_on_its_own_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Line 3 at the top level; line 6 inside [estimator] (a table read through its `kind`).
    let top = d.join("top.toml");
    std::fs::write(
        &top,
        "name = \"x\"\nlaws = [\"smc\"]\nbogus_key = 1\n[[cases]]\nname = \"case2\"\n",
    )
    .unwrap();
    assert_refused(
        &["run", top.to_str().unwrap()],
        "line 3: unknown field `bogus_key`",
    );
    let nested = d.join("nested.toml");
    std::fs::write(
        &nested,
        "name = \"x\"\nlaws = [\"smc\"]\n\n[estimator]\nkind = \"observer\"\npoles_hzz = [25.0, 25.0]\n\n[[cases]]\nname = \"case2\"\n",
    )
    .unwrap();
    assert_refused(&["run", nested.to_str().unwrap()], "line 6:");
    // Campaign files share the helper: a bad key on line 4.
    let campaign = d.join("c.toml");
    std::fs::write(
        &campaign,
        "scenario = \"case2\"\nlaws = [\"smc\"]\nduration_s = 0.2\nbogus = 1\n[[axes]]\nname = \"gains.smc.k\"\nvalues = [1.0]\n",
    )
    .unwrap();
    assert_refused(
        &["campaign", campaign.to_str().unwrap(), "--dry-run"],
        "line 4: unknown field `bogus`",
    );
}

#[test]
fn negative_numbers_reach_the_range_checks() {
    assert_refused(
        &["run", "case2", "--duration", "-1"],
        "duration must be within (0, 86400] s, got -1",
    );
    let golden = workspace_dir().join("hil-tests/golden/case2-smc.mcap");
    let g = golden.to_str().unwrap();
    assert_refused(
        &["report", g, "--t0", "-1"],
        "--t0 must be zero or positive",
    );
    assert_refused(
        &["compare", g, "--t0", "-0.5"],
        "--t0 must be zero or positive, got -0.5",
    );
    let out = hil(&["controller", "--bus", "local", "--duration", "-2"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("duration must be within (0, 86400] s, got -2"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn files_and_run_directories_are_taken_where_a_user_gives_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let missing = d.join("nonexistent.toml");
    assert_refused(&["run", missing.to_str().unwrap()], "no such scenario file");
    assert_refused(&["run", "case9"], "unknown scenario 'case9'");
    let out = hil(&[
        "controller",
        "--bus",
        "local",
        "--scenario",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("no such file"), "{}", stderr(&out));

    let toml = "name = \"dirs\"\nlaws = [\"hsf-smc\", \"smc\"]\nduration_s = 0.3\n[[cases]]\nname = \"case2\"\n";
    let (run, out) = run_scenario(d, "dirs", toml, &test_bus("dirs"));
    assert!(out.status.success(), "{}", stderr(&out));
    let one = run.join("case2-smc");
    let csv = d.join("smc.csv");
    let out = hil(&[
        "export",
        one.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    // 0.3 s at 1 ms: 300 cycles, a row each under the header.
    assert_eq!(std::fs::read_to_string(&csv).unwrap().lines().count(), 301);
    let out = hil(&["resim", one.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("every command identical"),
        "{}",
        stdout(&out)
    );
    // The scenario's directory holds both runs: one line asking which.
    for args in [
        vec![
            "export",
            run.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
        ],
        vec!["resim", run.to_str().unwrap()],
    ] {
        assert_refused(&args, "holds 2 controller logs (case2-hsf-smc/controller.mcap, case2-smc/controller.mcap): which one?");
    }
}

#[test]
fn a_missing_can_interface_points_to_vcan_setup_and_uml() {
    let out = hil(&["run", "case2", "--bus", "socketcan:nosuchcan0"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("vcan-setup.sh") && err.contains("--uml"),
        "{err}"
    );
}

#[test]
fn help_texts_name_what_they_take() {
    let help = |args: &[&str]| stdout(&hil(args));
    let run = help(&["run", "--help"]);
    assert!(
        run.contains("ident-step") && run.contains("ident-chirp"),
        "{run}"
    );
    assert!(run.contains("--error-angle"), "{run}");
    let report = help(&["report", "--help"]);
    assert!(
        report.contains("Controller logs, or run directories"),
        "{report}"
    );
    let play = help(&["play", "--help"]);
    assert!(
        play.contains("a candump -L log") && play.contains("The bus to play onto"),
        "{play}"
    );
    let doctor = help(&["doctor", "--help"]);
    assert!(
        doctor.contains("cyclictest, when installed, runs as long again"),
        "{doctor}"
    );
    // --print-config needs no bus: it opens none.
    let out = hil(&["controller", "--print-config", "--law", "smc"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("law = \"smc\""), "{}", stdout(&out));
    let out = hil(&["controller", "--law", "smc"]);
    assert_eq!(out.status.code(), Some(2), "a run still needs its bus");
}

#[test]
fn an_interrupted_run_names_the_run_it_cut_off_and_those_it_never_ran() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("runs");
    let bus = test_bus("ctrl-c");
    // Case 2 with both laws, and a patient supervisor and DAQ watchdog: on a loaded machine a
    // real-time run must not end by itself for stale feedback before the Ctrl-C (CI saw the
    // first run stop early and the second cut off instead).
    let scenario = dir.path().join("patient.toml");
    std::fs::write(
        &scenario,
        format!(
            "name = \"patient\"\nlaws = [\"hsf-smc\", \"smc\"]\n{PATIENT_SAFETY}[[cases]]\nname = \"case2\"\n"
        ),
    )
    .unwrap();
    // Real time: the first run lasts its 20 s of wall clock, Ctrl-C comes 1.5 s into it.
    let mut child = Command::new(binary("hil"))
        .args([
            "run",
            scenario.to_str().unwrap(),
            "--mode",
            "realtime",
            "--duration",
            "20",
            "--bus",
            &bus,
        ])
        .arg("--out")
        .arg(&out_dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn_owned()
        .unwrap();
    let start = Instant::now();
    // Wait for the first run's log, so the interrupt comes while it runs.
    while !std::fs::read_dir(&out_dir).is_ok_and(|mut d| {
        d.any(|e| e.is_ok_and(|e| e.path().join("case2-hsf-smc/controller.mcap").exists()))
    }) {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the run never started"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    child.signal(libc::SIGINT);
    let mut out = String::new();
    let mut err = String::new();
    use std::io::Read;
    child
        .child_mut()
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    child
        .child_mut()
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{out}{err}");
    let line = out
        .lines()
        .find(|l| l.starts_with("interrupted (Ctrl-C):"))
        .unwrap_or_else(|| panic!("no interruption line in\n{out}"));
    assert!(line.contains("case2 HSF-SMC was cut off after"), "{line}");
    assert!(line.contains("of its 20 s"), "{line}");
    assert!(line.ends_with("not run: case2 SMC"), "{line}");
    // How much ran: more than the wait before the interrupt, less than the run.
    let ran: f64 = line
        .split("cut off after ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    assert!(ran > 1.0 && ran < 20.0, "{line}");
    assert!(err.contains("hil run: interrupted (Ctrl-C)"), "{err}");
}

#[test]
fn the_note_on_a_cut_log_counts_run_time_as_the_report_under_it() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // A lock-step run: its 2 s of run time take far less wall-clock time.
    let toml = "name = \"cut\"\nlaws = [\"smc\"]\nduration_s = 2.0\n[[cases]]\nname = \"case2\"\n";
    let (run, out) = run_scenario(d, "cut", toml, &test_bus("cut"));
    assert!(out.status.success(), "{}", stderr(&out));
    let log = run.join("case2-smc/controller.mcap");
    let bytes = std::fs::read(&log).unwrap();
    let cut = d.join("cut.mcap");
    // Drop the footer and the summary (the last tenth of the file): a killed writer's log.
    std::fs::write(&cut, &bytes[..bytes.len() * 9 / 10]).unwrap();
    let out = hil(&["report", cut.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let note = stderr(&out);
    let report = stdout(&out);
    // The report's own count of cycles, and the note's run time: cycles at 1 ms.
    let cycles: u64 = report
        .split(", ")
        .find_map(|p| p.strip_suffix(" cycles"))
        .and_then(|n| n.split(' ').next_back()?.parse().ok())
        .unwrap_or_else(|| panic!("{report}"));
    let expect = format!(
        "recovered {cycles} control cycles, {:.3} s of run time",
        cycles as f64 * 1e-3
    );
    assert!(note.contains(&expect), "{note}\n{report}");
    assert!(
        report.contains(&format!("the figures cover the {cycles} cycles it kept")),
        "{report}"
    );
}

#[test]
fn the_readmes_identification_example_recovers_the_committed_rig_profile() {
    // The README's commands, with the chirps cut to `seconds` each.
    let seconds: f64 = 3.0;
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("rig-runs");
    let profile = workspace_dir().join("plants/srv02-rig.toml");
    let bus = test_bus("ident-rig");
    let out = hil(&[
        "run",
        "ident-chirp",
        "--plant",
        profile.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--bus",
        &bus,
        "--duration",
        &seconds.to_string(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let run = run_dir(&out_dir, "ident-chirp", &out);
    let out = hil(&["identify", run.to_str().unwrap(), "--axis", "1", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let fit = &result["axes"][0]["fit"];
    let got = |k: &str| fit[k]["value"].as_f64().unwrap();
    // The profile's axis 1, read from the committed file itself.
    let p: toml::Value = toml::from_str(&std::fs::read_to_string(&profile).unwrap()).unwrap();
    let (km, tm) = (
        p["plant"]["axis1"]["km"].as_float().unwrap(),
        p["plant"]["axis1"]["tm"].as_float().unwrap(),
    );
    // The 1 % holds for a 6 s chirp (tests/identify.rs); an estimate's spread goes
    // as 1/√(samples), so a chirp of `seconds` gets 1 % · √(6 s / seconds).
    let tolerance = 0.01 * (6.0 / seconds).sqrt();
    let (ekm, etm) = (got("km") / km - 1.0, got("tm") / tm - 1.0);
    println!(
        "{seconds} s chirp: Km {} ({:+.3} %), Tm {} ({:+.3} %), tolerance {:.2} %",
        got("km"),
        ekm * 100.0,
        got("tm"),
        etm * 100.0,
        tolerance * 100.0
    );
    assert!(
        ekm.abs() < tolerance && etm.abs() < tolerance,
        "Km {} against {km}, Tm {} against {tm}: {fit}",
        got("km"),
        got("tm")
    );
}
