//! The controller and the built-in plant as FMUs (`hil fmu export`), checked by fmpy, another
//! tool's FMI implementation: its model-description validation of every FMU, FMI 3.0 and 2.0,
//! then, against a two-process harness run of case 2 (its logs read by the official MCAP
//! reader):
//! - the controller FMU on the run's measurements gives the run's commands, bit for bit, with
//!   a gain set as the FMU's parameter (the run had it in its scenario);
//! - the controller FMU in a loop with the plant FMU, in fmpy, gives the run's commands;
//! - the plant FMU driven by the run's commands gives the emulator's angles;
//! - a wrong step, a wrong token and a measurement past the joint's range are refused or stop
//!   the controller at 0 V, each with its line.
//!
//! And through this harness's own FMU import, the exported plant is the built-in plant: the
//! same counts every cycle.

use hil_tests::*;
use std::path::Path;

const CHECK: &str = include_str!("fmu/export_check.py");

/// The gain the run and the FMU's parameter share, away from Table 1 (C1 6.5) so that the
/// parameter must take effect for the commands to agree.
const C1: f64 = 3.0;

fn export(dir: &Path, what: &str, fmi: u8, scenario: &Path) -> std::path::PathBuf {
    let out = dir.join(format!("{what}-fmi{fmi}.fmu"));
    let printed = hil_ok(&[
        "fmu",
        "export",
        what,
        "-o",
        out.to_str().unwrap(),
        "--fmi",
        &fmi.to_string(),
        "--scenario",
        scenario.to_str().unwrap(),
    ]);
    let line = String::from_utf8_lossy(&printed.stdout).into_owned();
    assert!(
        line.starts_with(&format!(
            "wrote {}: FMI {fmi}.0 co-simulation",
            out.display()
        )),
        "{line}"
    );
    out
}

#[test]
fn fmpy_runs_the_exported_controller_and_plant_as_the_harness_ran_them() {
    if !python_with(&["fmpy", "mcap", "mcap_protobuf"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let name = "export-case2";
    let text = format!(
        "name = \"{name}\"\nlaws = [\"hsf-smc\"]\nduration_s = 2.0\n[gains]\n\"hsf.c1\" = {C1:?}\n[[cases]]\nname = \"case2\"\n"
    );
    let (runs, out) = run_scenario(d, name, &text, &test_bus(name));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = runs.join("case2-hsf-smc");
    // The FMUs carry the same scenario with Table 1's C1: the parameter sets the run's.
    let exported = d.join("exported.toml");
    std::fs::write(&exported, text.replace(&format!("= {C1:?}"), "= 6.5")).unwrap();
    for fmi in [3, 2] {
        let controller = export(d, "controller", fmi, &exported);
        let plant = export(d, "plant", fmi, &exported);
        let printed = python(
            CHECK,
            &[
                run.join("controller.mcap").to_str().unwrap(),
                run.join("plant.mcap").to_str().unwrap(),
                controller.to_str().unwrap(),
                plant.to_str().unwrap(),
                &format!("{{\"hsf.c1\": {C1:?}}}"),
            ],
        );
        let result: serde_json::Value = serde_json::from_str(
            printed
                .lines()
                .find_map(|l| l.strip_prefix("RESULT "))
                .unwrap_or_else(|| panic!("no result: {printed}")),
        )
        .unwrap();
        let fmi = format!("FMI {fmi}.0");
        for (fmu, problems) in result["problems"].as_object().unwrap() {
            assert_eq!(problems, &serde_json::json!([]), "{fmi}: fmpy on {fmu}");
        }
        // What the issue asks of the interface.
        let causality = |which: &str, var: &str| result[which][var].as_str().map(str::to_owned);
        for (var, c) in [
            ("theta1", "input"),
            ("theta2", "input"),
            ("u1", "output"),
            ("u2", "output"),
            ("hsf.c1", "parameter"),
            ("hsf.k", "parameter"),
            ("hsf.lambda", "parameter"),
        ] {
            assert_eq!(
                causality("controller_variables", var).as_deref(),
                Some(c),
                "{fmi}: {var}"
            );
        }
        for (var, c) in [
            ("u1", "input"),
            ("theta1", "output"),
            ("omega2", "output"),
            ("km1", "parameter"),
        ] {
            assert_eq!(
                causality("plant_variables", var).as_deref(),
                Some(c),
                "{fmi}: {var}"
            );
        }
        assert_eq!(
            result["controller_step"], 0.001,
            "{fmi}: the control period"
        );
        assert_eq!(result["controller_fixed_step"], true, "{fmi}");
        assert_eq!(result["cycles"], 2000, "{fmi}: 2 s of 1 ms cycles");
        assert_eq!(
            result["replay_first_mismatch"],
            serde_json::Value::Null,
            "{fmi}: the controller FMU on the logged measurements"
        );
        assert_eq!(
            result["replay_after_reset_equal"], true,
            "{fmi}: a reset instance runs as a fresh one"
        );
        // The loop quantises the plant FMU's angles inside the controller FMU: the emulator's
        // and the FMU's angles differ by rounding (below), far from the half count of
        // 2π/4096/2 = 7.7e-4 rad that would change a reading, so every command is the same.
        assert_eq!(
            result["loop_first_mismatch"],
            serde_json::Value::Null,
            "{fmi}: controller and plant FMUs in a loop"
        );
        assert!(
            result["loop_max_abs_u"].as_f64().unwrap() > 0.5,
            "{fmi}: the loop moved"
        );
        // The same exact zero-order-hold steps, split where the emulator splits them (at its
        // heartbeats) or not: rounding only, a few ulps of angles of about 3 rad.
        assert!(result["plant_compared"].as_u64().unwrap() >= 1999, "{fmi}");
        let worst = result["plant_max_theta_error"].as_f64().unwrap();
        assert!(
            worst < 1e-12,
            "{fmi}: the plant FMU's angles are off by {worst} rad"
        );
        let double = result["double_step"].as_str().unwrap();
        assert!(double.starts_with("refused"), "{fmi}: {double}");
        assert!(
            printed.contains("a step of 0.002 s: the controller steps by its period, 0.001 s"),
            "{fmi}: {printed}"
        );
        assert!(
            result["wrong_token"]
                .as_str()
                .unwrap()
                .starts_with("refused"),
            "{fmi}"
        );
        assert!(
            printed.contains("belongs to another export"),
            "{fmi}: {printed}"
        );
        // The stop at cycle 0 ends the simulation at its start, the commands at 0 V, with the
        // stop's line; fmpy's own master ends its run without an error: at the last successful
        // time (FMI 2.0's Discard), or after the step that asked (FMI 3.0's flag).
        assert_eq!(
            result["guard"],
            serde_json::json!({"step": 0, "last_successful_time": 0.0}),
            "{fmi}"
        );
        assert!(
            printed.contains("the controller stopped: safety stop at cycle 0: joint 1"),
            "{fmi}: {printed}"
        );
        assert_eq!(
            result["guard_u"],
            serde_json::json!([0.0, 0.0]),
            "{fmi}: 0 V once stopped"
        );
        assert_eq!(
            result["after_reset_ended"], false,
            "{fmi}: a reset clears the stop"
        );
        let master = &result["master_guard"];
        assert_eq!(
            master["u"],
            serde_json::json!([0.0, 0.0]),
            "{fmi}: {master}"
        );
        let end = if fmi == "FMI 2.0" { 0.0 } else { 0.001 };
        assert_eq!(master["end"], end, "{fmi}: {master}");
    }
}

/// The exported plant through this harness's FMU import: the built-in plant's counts in every
/// cycle (the same exact steps; rounding apart, as above).
#[test]
fn the_exported_plant_imported_again_is_the_built_in_plant() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let base = "laws = [\"smc\"]\nduration_s = 2.0\n[[cases]]\nname = \"case2\"\n";
    let fmu = exported_plant(d);
    let counts = |name: &str, plant: &str| {
        let text = format!("name = \"{name}\"\n{base}{plant}");
        let (runs, out) = run_scenario(d, name, &text, &test_bus(name));
        assert!(
            out.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let log = bus::log::read_log(&runs.join("case2-smc").join("controller.mcap")).unwrap();
        cycles(&log)
            .into_iter()
            .map(|c| c.counts)
            .collect::<Vec<_>>()
    };
    let through_fmu = counts(
        "reimported",
        &format!("[plant]\nfmu = {:?}\n", fmu.display().to_string()),
    );
    let built_in = counts("built-in", "");
    assert_eq!(through_fmu.len(), 2000);
    let first = through_fmu.iter().zip(&built_in).position(|(a, b)| a != b);
    assert_eq!(first, None, "the counts part at cycle {first:?}");
}

/// The built-in plant of case 2's nominal servos, exported as an FMI 3.0 FMU into `dir`.
fn exported_plant(dir: &Path) -> std::path::PathBuf {
    let source = dir.join("plant-source.toml");
    std::fs::write(
        &source,
        "name = \"plant-source\"\n[[cases]]\nname = \"case2\"\n",
    )
    .unwrap();
    export(dir, "plant", 3, &source)
}

/// A copy of the plant FMU `shared` that says it can be instantiated only once per process.
fn flagged_once(dir: &Path, shared: &Path) -> std::path::PathBuf {
    let once = dir.join("once.fmu");
    python(
        r#"
import sys, zipfile
src, dst = sys.argv[1:3]
with zipfile.ZipFile(src) as a, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as b:
    for item in a.infolist():
        data = a.read(item.filename)
        if item.filename == "modelDescription.xml":
            old = b'canBeInstantiatedOnlyOncePerProcess="false"'
            assert old in data
            data = data.replace(old, b'canBeInstantiatedOnlyOncePerProcess="true"')
        b.writestr(item, data)
"#,
        &[shared.to_str().unwrap(), once.to_str().unwrap()],
    );
    once
}

/// A campaign `name` over the servos' Km on the plant FMU `fmu`: case 2 with SMC for
/// `seconds` a run, one run a value.
fn campaign_file(
    dir: &Path,
    name: &str,
    fmu: &Path,
    seconds: f64,
    km: &[f64],
) -> std::path::PathBuf {
    let scenario = dir.join(format!("{name}-scenario.toml"));
    std::fs::write(
        &scenario,
        format!(
            "name = \"{name}-scenario\"\nlaws = [\"smc\"]\nduration_s = {seconds:?}\n[[cases]]\nname = \"case2\"\n[plant]\nfmu = {:?}\n[plant.fmu_params]\nkm1 = 1.53\nkm2 = 1.53\n",
            fmu.display().to_string()
        ),
    )
    .unwrap();
    let file = dir.join(format!("{name}.toml"));
    std::fs::write(
        &file,
        format!(
            "name = \"{name}\"\nscenario = {:?}\n[[axes]]\nname = \"plant.fmu_params.km1\"\nalso = [\"plant.fmu_params.km2\"]\nvalues = {km:?}\n",
            scenario.display().to_string()
        ),
    )
    .unwrap();
    file
}

/// The rows of a campaign directory by run index: each run's parameters and metrics.
fn rows(dir: &Path) -> Vec<(serde_json::Value, serde_json::Value)> {
    campaign_rows(&dir.join("rows.jsonl"))
        .into_iter()
        .map(|r| (r["params"].clone(), r["metrics"].clone()))
        .collect()
}

/// An FMU that can be instantiated only once per process cannot share a campaign's process:
/// the campaign runs one process a worker, each one run at a time, and merges their rows,
/// which are those of the same FMU free to share (the exported plant, flag set or not). In one
/// process the importer would refuse the flagged FMU a second live instance: two runs at once
/// would give a failed row.
#[test]
fn a_campaign_over_a_once_per_process_fmu_runs_one_process_a_worker() {
    if !python_with(&["zipfile"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let shared = exported_plant(d);
    let once = flagged_once(d, &shared);
    let campaign = |name: &str, fmu: &Path| {
        let file = campaign_file(d, name, fmu, 0.5, &[1.3, 1.53, 1.75]);
        let out = d.join(name);
        let printed = hil_ok(&[
            "campaign",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--jobs",
            "2",
            "--no-progress",
        ]);
        (
            rows(&out),
            String::from_utf8_lossy(&printed.stderr).into_owned(),
        )
    };
    let (apart, said) = campaign("once", &once);
    assert!(
        said.contains("can be instantiated only once per process: 2 processes"),
        "{said}"
    );
    assert!(
        said.contains("shard 0/2") && said.contains("shard 1/2"),
        "{said}"
    );
    let (together, said) = campaign("shared", &shared);
    assert!(!said.contains("processes of one run"), "{said}");
    assert_eq!(apart.len(), 3);
    assert_eq!(apart, together);
    // The axis moved the plant.
    assert_ne!(apart[0].1["joints"], apart[2].1["joints"]);
}

/// A signal to the campaign alone (as a scheduler sends it) stops its worker processes too:
/// status 130, no worker left running, and the same command runs the rest.
#[test]
fn a_signal_to_a_campaign_of_worker_processes_stops_them_all() {
    use hil_tests::SpawnOwned;
    if !python_with(&["zipfile"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let once = flagged_once(d, &exported_plant(d));
    let km = [1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 1.9, 2.0];
    let file = campaign_file(d, "stopped", &once, 120.0, &km);
    let out = d.join("stopped");
    let args = [
        "campaign",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "2",
        "--no-progress",
    ];
    let child = std::process::Command::new(binary("hil"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn_owned()
        .unwrap();
    let shard_rows = |k: u32| {
        std::fs::read_to_string(out.join(format!("rows-shard-{k}-of-2.jsonl")))
            .map_or(0, |t| t.lines().count())
    };
    let started = std::time::Instant::now();
    while shard_rows(0) + shard_rows(1) == 0 {
        assert!(started.elapsed().as_secs() < 120, "no row within 2 minutes");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // SAFETY: kill(2) on our own child, the campaign's parent process alone.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let ended = child.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&ended.stderr);
    assert_eq!(ended.status.code(), Some(130), "{said}");
    assert!(
        shard_rows(0) + shard_rows(1) < km.len(),
        "the signal came after the end"
    );
    // No worker outlives the parent: none of this campaign's processes is left.
    let workers: Vec<String> = std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| std::fs::read(e.ok()?.path().join("cmdline")).ok())
        .map(|c| String::from_utf8_lossy(&c).replace('\0', " "))
        .filter(|c| c.contains(out.to_str().unwrap()) && c.contains("--shard"))
        .collect();
    assert!(workers.is_empty(), "workers left running: {workers:?}");
    hil_ok(&args);
    let rows = rows(&out);
    assert_eq!(rows.len(), km.len());
}
