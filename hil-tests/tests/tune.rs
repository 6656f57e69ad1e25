//! `hil tune`: gains optimised for an objective over cases, written as a scenario that `hil run`
//! reproduces; Table 2's SMC gain (K = 0.14, which cannot converge) tuned into one that does.

use hil_tests::*;
use std::path::Path;

fn tune(dir: &Path, text: &str) -> (serde_json::Value, std::path::PathBuf) {
    let file = dir.join("t.toml");
    std::fs::write(&file, text).unwrap();
    let out = dir.join("tuned.toml");
    let r = hil(&[
        "tune",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        r.status.success(),
        "hil tune failed: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    (serde_json::from_slice(&r.stdout).unwrap(), out)
}

#[test]
fn table2_smc_gain_that_cannot_converge_is_tuned_into_one_that_does() {
    let dir = tempfile::tempdir().unwrap();
    // pantograph-model.md §3: with K = 0.14, S moves at only 0.14 rad/s², so neither joint
    // converges in a short run; Table 1's K = 14 converges in well under a second.
    let (results, _) = tune(
        dir.path(),
        r#"
scenario = "sim-4.2"
laws = ["smc"]
duration_s = 3.0
t0_s = 1.0
max_evaluations = 15
[gains."smc.k"]
low = 0.05
high = 50
log = true
"#,
    );
    let r = &results[0];
    assert_eq!(r["law"], "SMC");
    assert_eq!(
        r["start"]["gains"]["smc.k"], 0.14,
        "it starts at Table 2's K"
    );
    let runs = r["start"]["runs"].as_u64().unwrap();
    assert_eq!(runs, 2, "sim-4.2 has cases 2 and 3");
    assert_eq!(r["start"]["not_converged"].as_u64(), Some(runs));
    assert_eq!(r["best"]["not_converged"].as_u64(), Some(0));
    assert!(r["best"]["gains"]["smc.k"].as_f64().unwrap() > 1.0);
    let objective = |k: &str| {
        r[k]["objective"]
            .as_f64()
            .unwrap_or_else(|| panic!("no {k} objective: {r}"))
    };
    assert!(objective("best") < objective("start"));
}

#[test]
fn the_tuned_scenario_run_as_two_processes_reproduces_the_best_objective() {
    let dir = tempfile::tempdir().unwrap();
    let (rms_w, tv_w, nc_w) = (1.0, 2e-4, 0.5);
    let (results, tuned) = tune(
        dir.path(),
        &format!(
            r#"
scenario = "case2"
laws = ["hsf-smc"]
duration_s = 2.0
t0_s = 0.5
max_evaluations = 6
[gains."hsf.c1"]
low = 1
high = 40
[objective]
rms = {rms_w}
tv_u = {tv_w}
not_converged = {nc_w}
"#
        ),
    );
    let best = &results[0]["best"];
    // The tuned scenario, run the way every run goes: two processes on the bus under test.
    let runs = dir.path().join("runs");
    let out = hil(&[
        "run",
        tuned.to_str().unwrap(),
        "--bus",
        &test_bus("tune"),
        "--out",
        runs.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "hil run of the tuned scenario: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = run_dir(&runs, "tuned", &out);
    let logs: Vec<_> = walk(&run)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with("controller.mcap"))
        .collect();
    assert_eq!(logs.len(), 1, "one case, one law: {logs:?}");
    let report = hil(&["report", logs[0].to_str().unwrap(), "--t0", "0.5", "--json"]);
    assert!(report.status.success());
    let m: serde_json::Value = serde_json::from_slice(&report.stdout).unwrap();
    // The objective of the file, computed here from the report of the two-process run.
    let joints = m["joints"].as_array().unwrap();
    let rms = joints
        .iter()
        .map(|j| j["rms_rad"].as_f64().unwrap().powi(2))
        .sum::<f64>()
        .sqrt();
    let tv: f64 = joints
        .iter()
        .map(|j| j["tv_u_per_s"].as_f64().unwrap())
        .sum();
    let not_converged = joints.iter().any(|j| j["convergence_s"].is_null());
    let objective = rms_w * rms + tv_w * tv + if not_converged { nc_w } else { 0.0 };
    let reported = best["objective"].as_f64().unwrap();
    assert!(
        (objective - reported).abs() <= 1e-12 * reported.abs(),
        "two processes give {objective}, the tuner found {reported}"
    );
}

#[test]
fn bad_tuning_files_get_one_line_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("bad.toml");
    for (text, expect) in [
        (
            "scenario = \"case2\"\n[gains.\"smc.k\"]\nlow = 5\nhigh = 1\n",
            "gains.\"smc.k\": bounds must be finite with low < high, got 5 and 1",
        ),
        (
            "scenario = \"case2\"\n[gains.\"smc.q\"]\nlow = 1\nhigh = 5\n",
            "gains.\"smc.q\" names no gain of any law",
        ),
        (
            "scenario = \"case2\"\nlaws = [\"pid\"]\n[gains.\"smc.k\"]\nlow = 1\nhigh = 5\n",
            "law PID owns none of the gains to tune (smc.k)",
        ),
        (
            "scenario = \"case2\"\nlaws = [\"smc\"]\nvariations = [{\"plant.axis1.kmm\" = 1.0}]\n[gains.\"smc.k\"]\nlow = 1\nhigh = 5\n",
            "unknown field `kmm`",
        ),
        (
            "scenario = \"case2\"\nlaws = [\"smc\"]\nduration_s = 1.0\nt0_s = 1.5\n[gains.\"smc.k\"]\nlow = 1\nhigh = 5\n",
            "t0_s = 1.5 s is not before the end of case 'case2' (1 s)",
        ),
    ] {
        std::fs::write(&file, text).unwrap();
        let out = hil(&["tune", file.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(expect), "{text}: {err}");
    }
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
