//! A plant from an FMU built by another tool: `pythonfmu` builds an FMI 2.0 co-simulation FMU
//! at test time from a two-servo model written in Python from the spec's equations
//! (fmu/twoservo.py), `pythonfmu3` an FMI 3.0 one from the same model, and the emulator runs
//! each in place of its own servos. Through the whole
//! closed loop it must give the built-in plant's encoder counts, with the nominal parameters
//! and with others; bad FMUs and maps are refused with one line before anything moves, and an
//! FMU whose step fails stops the run with the FMU's own words.

use hil_tests::*;
use std::path::{Path, PathBuf};

const MODEL: &str = include_str!("fmu/twoservo.py");

/// The FMI 2.0 FMU built from the model in `dir`, and the shared libpython a pythonfmu FMU's
/// binary needs loaded first (it names none of its own).
fn build_fmu(dir: &Path) -> Option<(PathBuf, String)> {
    build_fmu_of(dir, 2)
}

/// As [`build_fmu`], of FMI `version` 2 (pythonfmu) or 3 (pythonfmu3, the same model in its
/// API's names), in a directory of its own under `dir`.
fn build_fmu_of(dir: &Path, version: u8) -> Option<(PathBuf, String)> {
    let (tool, model) = match version {
        2 => ("pythonfmu", MODEL.to_owned()),
        _ => (
            "pythonfmu3",
            MODEL
                .replace("from pythonfmu import", "from pythonfmu3 import")
                .replace("Fmi2", "Fmi3")
                .replace("Real", "Float64"),
        ),
    };
    if !testkit::require_python(&[tool]) {
        return None;
    }
    let dir = dir.join(format!("fmi{version}"));
    std::fs::create_dir_all(&dir).unwrap();
    let src = dir.join("twoservo.py");
    std::fs::write(&src, model).unwrap();
    let out = std::process::Command::new(tool)
        .args([
            "build",
            "-f",
            src.to_str().unwrap(),
            "-d",
            dir.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{tool} build: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let libpython = python(
        "import os, sysconfig; print(os.path.join(sysconfig.get_config_var('LIBDIR'), sysconfig.get_config_var('INSTSONAME')))",
        &[],
    );
    Some((dir.join("TwoServo.fmu"), libpython.trim().to_owned()))
}

/// A map of the FMU: the defaults (u1/u2 in, theta1/theta2 out), libpython preloaded, and
/// `extra` TOML.
fn map(dir: &Path, name: &str, libpython: &str, extra: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("preload = [{libpython:?}]\n{extra}")).unwrap();
    path
}

/// Case 2 with SMC for 2 s on `plant` (a scenario's [plant] table): each cycle's counts.
fn case2_counts(dir: &Path, name: &str, plant: &str) -> Vec<Vec<i32>> {
    case_counts(dir, name, "case2", 2.0, plant).0
}

/// `case` with SMC for `seconds` on `plant`: each cycle's counts, and the run's directory.
fn case_counts(
    dir: &Path,
    name: &str,
    case: &str,
    seconds: f64,
    plant: &str,
) -> (Vec<Vec<i32>>, PathBuf) {
    case_counts_with(dir, name, case, seconds, plant, &[])
}

/// [`case_counts`] with `extra` arguments to `hil run`.
fn case_counts_with(
    dir: &Path,
    name: &str,
    case: &str,
    seconds: f64,
    plant: &str,
    extra: &[&str],
) -> (Vec<Vec<i32>>, PathBuf) {
    let text = format!(
        "name = \"{name}\"\nlaws = [\"smc\"]\nduration_s = {seconds:?}\n[[cases]]\nname = \"{case}\"\n{plant}"
    );
    let (run, out) = run_scenario_with(dir, name, &text, &test_bus(name), extra);
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = run.join(format!("{case}-smc"));
    let log = bus::log::read_log(&run.join("controller.mcap")).unwrap();
    (cycles(&log).into_iter().map(|c| c.counts).collect(), run)
}

/// Both plants integrate the same linear servo exactly (zero-order hold) with the same held
/// volts: their angles differ by rounding, about 1e-15 rad, against the half count of
/// 2π/4096/2 = 7.7e-4 rad that would change a reading. So every count of every cycle is the
/// same, and so is every command the controller computed from them.
#[test]
fn an_fmu_written_from_the_spec_is_the_built_in_plant_through_the_whole_loop() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for version in [2, 3] {
        let Some((fmu, libpython)) = build_fmu_of(d, version) else {
            return;
        };
        through_the_loop(d, version, &fmu, &libpython);
    }
}

/// Found by a review: the scenario's input disturbances reach an FMU plant as they reach the
/// built-in one. Case 3's 0.2 V pulse from 4 s to 4.1 s, through the FMU and through the
/// built-in plant: the same counts every cycle, and the FMU's truth log shows the pulse.
#[test]
fn the_scenarios_disturbances_reach_an_fmu_plant() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let Some((fmu, libpython)) = build_fmu(d) else {
        return;
    };
    let m = map(d, "disturbed-map", &libpython, "");
    let (through_fmu, run) = case_counts(
        d,
        "disturbed-fmu",
        "case3",
        5.0,
        &format!(
            "[plant]\nfmu = {:?}\nfmu_map = {:?}\n",
            fmu.display().to_string(),
            m.display().to_string()
        ),
    );
    let (built_in, _) = case_counts(
        d,
        "disturbed-built-in",
        "case3",
        5.0,
        "[plant]\nprofile = \"nominal\"\n",
    );
    assert_eq!(through_fmu.len(), 5000);
    let first = through_fmu.iter().zip(&built_in).position(|(a, b)| a != b);
    assert_eq!(first, None, "the counts part at cycle {first:?}");
    let truth = truth(&bus::log::read_log(&run.join("plant.mcap")).unwrap());
    let pulse: Vec<f64> = truth
        .iter()
        .filter(|t| t.time_s > 4.01 && t.time_s < 4.09)
        .flat_map(|t| t.disturbance_v.clone())
        .collect();
    assert!(
        !pulse.is_empty() && pulse.iter().all(|&v| v == 0.2),
        "{pulse:?}"
    );
}

/// Behind the emulated CiA 402 drives (their current loops, max torque as saturation) the FMU
/// is the built-in servos still: the same counts every cycle of a case-2 second.
#[test]
fn an_fmu_plant_behind_the_drives_is_the_built_in_plant_behind_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let Some((fmu, libpython)) = build_fmu(d) else {
        return;
    };
    let m = map(d, "drives-map", &libpython, "");
    let drives = ["--daq", "cia402"];
    let (through_fmu, _) = case_counts_with(
        d,
        "drives-fmu",
        "case2",
        1.0,
        &format!(
            "[plant]\nfmu = {:?}\nfmu_map = {:?}\n",
            fmu.display().to_string(),
            m.display().to_string()
        ),
        &drives,
    );
    let (built_in, _) = case_counts_with(
        d,
        "drives-built-in",
        "case2",
        1.0,
        "[plant]\nprofile = \"nominal\"\n",
        &drives,
    );
    assert_eq!(through_fmu.len(), 1000);
    let first = through_fmu.iter().zip(&built_in).position(|(a, b)| a != b);
    assert_eq!(first, None, "the counts part at cycle {first:?}");
}

fn through_the_loop(d: &Path, version: u8, fmu: &Path, libpython: &str) {
    for (name, params, axes) in [
        ("nominal", "", ""),
        (
            "other",
            "[parameters]\nkm = 1.75\ntm = 0.046\n",
            "[plant.axis1]\nkm = 1.75\ntm = 0.046\n[plant.axis2]\nkm = 1.75\ntm = 0.046\n",
        ),
    ] {
        let name = &format!("fmi{version}-{name}");
        let m = map(d, &format!("{name}-map"), libpython, params);
        let through_fmu = case2_counts(
            d,
            &format!("{name}-fmu"),
            &format!(
                "[plant]\nfmu = {:?}\nfmu_map = {:?}\n",
                fmu.display().to_string(),
                m.display().to_string()
            ),
        );
        let built_in = case2_counts(
            d,
            &format!("{name}-built-in"),
            &format!("[plant]\nprofile = \"nominal\"\n{axes}"),
        );
        assert_eq!(through_fmu.len(), 2000, "{name}");
        let moved = built_in.iter().filter(|c| c != &&built_in[0]).count();
        assert!(moved > 1000, "{name}: the servos hardly moved");
        let first = through_fmu.iter().zip(&built_in).position(|(a, b)| a != b);
        assert_eq!(first, None, "{name}: the counts part at cycle {first:?}");
    }
}

/// The emulator given `args`: exit code and stderr.
fn emulator(args: &[&str], log: &Path) -> (Option<i32>, String) {
    let bus = test_bus("fmu-bad");
    let mut all = vec![
        "plant-emulator",
        "--bus",
        &bus,
        "--log",
        log.to_str().unwrap(),
    ];
    all.extend(args);
    let out = hil(&all);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `fmu` rewritten by Python's zipfile: `edit(name, data)` returns the new data of an entry,
/// or None to leave it out.
fn rewrite(fmu: &Path, to: &Path, edit: &str) {
    python(
        &format!(
            "import sys, zipfile\n\
             src, dst = sys.argv[1], sys.argv[2]\n\
             def edit(name, data):\n    {edit}\n\
             with zipfile.ZipFile(src) as a, zipfile.ZipFile(dst, 'w') as b:\n\
             \x20   for i in a.infolist():\n\
             \x20       d = edit(i.filename, a.read(i))\n\
             \x20       if d is not None: b.writestr(i, d)\n"
        ),
        &[fmu.to_str().unwrap(), to.to_str().unwrap()],
    );
}

#[test]
fn bad_fmus_and_maps_are_refused_with_one_line_before_anything_moves() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let Some((fmu, libpython)) = build_fmu(d) else {
        return;
    };
    let log = d.join("p.mcap");
    let text = d.join("text.fmu");
    std::fs::write(&text, "not a zip").unwrap();
    let v1 = d.join("v1.fmu");
    rewrite(
        &fmu,
        &v1,
        "return data.replace(b'fmiVersion=\"2.0\"', b'fmiVersion=\"1.0\"') if name == 'modelDescription.xml' else data",
    );
    let no_binary = d.join("nobinary.fmu");
    rewrite(
        &fmu,
        &no_binary,
        "return None if name.startswith('binaries/linux64') else data",
    );
    let missing = map(d, "missing", &libpython, "inputs = [\"volts1\", \"u2\"]\n");
    let causality = map(
        d,
        "causality",
        &libpython,
        "inputs = [\"theta1\", \"theta2\"]\n",
    );
    let parameter = map(d, "parameter", &libpython, "[parameters]\nu1 = 1.0\n");
    let (fmu, v1, no_binary) = (
        fmu.to_str().unwrap(),
        v1.to_str().unwrap(),
        no_binary.to_str().unwrap(),
    );
    for (args, expect) in [
        (vec!["--plant-fmu", text.to_str().unwrap()], "not an FMU"),
        (vec!["--plant-fmu", v1], "FMI version \"1.0\""),
        (
            vec!["--plant-fmu", no_binary],
            "no binary for this platform",
        ),
        (
            vec!["--plant-fmu", fmu, "--fmu-map", missing.to_str().unwrap()],
            "variable 'volts1': not in the FMU",
        ),
        (
            vec!["--plant-fmu", fmu, "--fmu-map", causality.to_str().unwrap()],
            "variable 'theta1': has causality Output, expected [Input]",
        ),
        (
            vec!["--plant-fmu", fmu, "--fmu-map", parameter.to_str().unwrap()],
            "variable 'u1': has causality Input, expected [Parameter]",
        ),
        (
            vec!["--fmu-map", missing.to_str().unwrap()],
            "--fmu-map maps an FMU's variables",
        ),
    ] {
        let (code, err) = emulator(&args, &log);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(
            err.trim().lines().count() == 1 && err.contains(expect),
            "{args:?}: {err}"
        );
        assert!(!log.exists(), "{args:?}: a log was left");
    }
}

#[test]
fn an_fmu_whose_step_fails_stops_the_run_with_its_own_words() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let Some((fmu, libpython)) = build_fmu(d) else {
        return;
    };
    let m = map(
        d,
        "failing-map",
        &libpython,
        "[parameters]\nfail_after_s = 0.5\n",
    );
    let text = format!(
        "name = \"failing\"\nlaws = [\"smc\"]\nduration_s = 2.0\n[[cases]]\nname = \"case2\"\n\
         [plant]\nfmu = {:?}\nfmu_map = {:?}\n",
        fmu.display().to_string(),
        m.display().to_string()
    );
    let (run, out) = run_scenario_with(d, "failing", &text, &test_bus("fmu-fail"), &[]);
    assert!(!out.status.success());
    let plant = std::fs::read_to_string(run.join("case2-smc").join("plant.stderr.txt")).unwrap();
    let line = plant
        .lines()
        .find(|l| l.contains("fmi2DoStep failed"))
        .unwrap_or_else(|| panic!("no line naming the failed step: {plant}"));
    assert!(
        line.contains("the model broke down at t = 0.5") && line.contains("stopped at t = 0.5"),
        "{line}"
    );
    // The controller saw its plant go and stopped the run; its log is whole.
    let log = bus::log::read_log(&run.join("case2-smc").join("controller.mcap")).unwrap();
    let n = cycles(&log).len();
    assert!(
        (400..1000).contains(&n),
        "{n} cycles: the run went on past the plant's end"
    );
}

/// The rows of a campaign's rows file, by index: the axis's value and the metrics.
fn axis_rows(dir: &Path) -> Vec<(f64, serde_json::Value)> {
    campaign_rows(&dir.join("rows.jsonl"))
        .into_iter()
        .map(|r| {
            let value = r["params"]
                .as_object()
                .unwrap()
                .values()
                .next()
                .unwrap()
                .as_f64()
                .unwrap();
            (value, r["metrics"].clone())
        })
        .collect()
}

/// A campaign runs in-process through the FMU, one instance a run, an axis over one of the
/// FMU's parameters: its rows are the built-in plant's with the same Km, metric for metric
/// (the same exact solution, as above).
#[test]
fn a_campaign_over_an_fmu_parameter_runs_in_process_as_the_built_in_plant() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let Some((fmu, libpython)) = build_fmu(d) else {
        return;
    };
    let m = map(d, "campaign-map", &libpython, "");
    let scenario = |name: &str, plant: &str| {
        let p = d.join(format!("{name}.toml"));
        std::fs::write(
            &p,
            format!("name = \"{name}\"\nlaws = [\"smc\"]\nduration_s = 1.0\n[[cases]]\nname = \"case2\"\n{plant}"),
        )
        .unwrap();
        p
    };
    let through_fmu = scenario(
        "fmu-base",
        &format!(
            "[plant]\nfmu = {:?}\nfmu_map = {:?}\n[plant.fmu_params]\nkm = 1.53\n",
            fmu.display().to_string(),
            m.display().to_string()
        ),
    );
    let built_in = scenario("built-in-base", "[plant]\nprofile = \"nominal\"\n");
    let run = |name: &str, scenario: &Path, axis: &str, also: &str| {
        let file = d.join(format!("{name}.toml"));
        std::fs::write(
            &file,
            format!(
                "name = \"{name}\"\nscenario = {:?}\n[[axes]]\nname = \"{axis}\"\n{also}values = [1.3, 1.53, 1.75]\n",
                scenario.display().to_string()
            ),
        )
        .unwrap();
        let out = d.join(name);
        hil_ok(&[
            "campaign",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--jobs",
            "2",
        ]);
        axis_rows(&out)
    };
    let a = run("over-fmu", &through_fmu, "plant.fmu_params.km", "");
    let b = run(
        "over-built-in",
        &built_in,
        "plant.axis1.km",
        "also = [\"plant.axis2.km\"]\n",
    );
    assert_eq!(a.len(), 3);
    for ((ka, ma), (kb, mb)) in a.iter().zip(&b) {
        assert_eq!(ka, kb);
        assert_eq!(ma["joints"], mb["joints"], "Km {ka}");
    }
    // The axis moved the plant: the rows differ from one Km to the next.
    assert_ne!(a[0].1["joints"], a[2].1["joints"]);

    // Found by a review: an FMU whose step fails in-process is a failed row with the FMU's
    // words, not metrics over a plant that stood still.
    let failing_map = map(
        d,
        "failing-campaign-map",
        &libpython,
        "[parameters]\nfail_after_s = 0.5\n",
    );
    let failing = scenario(
        "failing-base",
        &format!(
            "[plant]\nfmu = {:?}\nfmu_map = {:?}\n[plant.fmu_params]\nkm = 1.53\n",
            fmu.display().to_string(),
            failing_map.display().to_string()
        ),
    );
    let file = d.join("over-failing.toml");
    std::fs::write(
        &file,
        format!(
            "name = \"over-failing\"\nscenario = {:?}\n[[axes]]\nname = \"plant.fmu_params.km\"\nvalues = [1.3, 1.53]\n",
            failing.display().to_string()
        ),
    )
    .unwrap();
    let out = d.join("over-failing");
    hil_ok(&[
        "campaign",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(out.join("rows.jsonl")).unwrap();
    let rows: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 2);
    for r in rows {
        assert_eq!(r["outcome"], "error", "{r}");
        let reason = r["reason"].as_str().unwrap();
        assert!(
            reason.contains("fmi2DoStep failed") && reason.contains("the model broke down"),
            "{reason}"
        );
    }
}
