//! `hil campaign` results that cannot mix or mislead, and input that cannot crash it: counts
//! beyond the limit, a changed scenario under existing rows, the worst logs across shards, what
//! `--dry-run` says, and the words of the progress line and the summary.

use hil_tests::{hil, hil_ok, last_line};
use serde_json::Value;
use std::path::Path;

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_owned()
}

fn rows(path: &Path) -> Vec<Value> {
    hil_tests::campaign_rows(path)
}

/// One line on stderr, status 2.
fn refused(out: &std::process::Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    err
}

const LIMIT: &str = "above the limit of 10000000";

#[test]
fn counts_beyond_the_limit_are_refused_before_anything_is_sized_by_them() {
    let dir = tempfile::tempdir().unwrap();
    let huge = 1u64 << 50;
    let draw = format!(
        "scenario = \"case3\"\n[[axes]]\nname = \"plant.axis1.km\"\ndraw = \"uniform\"\nlow = 1.2\nhigh = 1.8\nsamples = {huge}\n"
    );
    let file = write(dir.path(), "draw.toml", &draw);
    for args in [
        vec!["campaign", file.as_str(), "--dry-run"],
        vec!["campaign", file.as_str(), "--out", "never"],
    ] {
        let err = refused(&hil(&args));
        assert!(
            err.contains(&format!("samples = {huge} of axis 'plant.axis1.km'"))
                && err.contains(LIMIT),
            "{err}"
        );
    }
    // Three grids of 2^32 steps: 2^96 runs, beyond what a u64 counts.
    let mut grids = "scenario = \"case3\"\n".to_owned();
    for name in ["plant.axis1.km", "plant.axis2.km", "plant.axis1.tm"] {
        grids +=
            &format!("[[axes]]\nname = \"{name}\"\nfrom = 1.0\nto = 2.0\nsteps = 4294967296\n");
    }
    let file = write(dir.path(), "grids.toml", &grids);
    let err = refused(&hil(&["campaign", &file, "--dry-run"]));
    assert!(
        err.contains("more than 2^64 runs")
            && err.contains("steps = 4294967296 of axis 'plant.axis1.tm'")
            && err.contains(LIMIT),
        "{err}"
    );
    // A manifest claiming 2^50 runs: collect refuses it instead of sizing its table by it.
    let c = dir.path().join("claims");
    std::fs::create_dir(&c).unwrap();
    std::fs::write(
        c.join("campaign.json"),
        format!("{{\"name\": \"x\", \"axes\": [], \"total_runs\": {huge}}}"),
    )
    .unwrap();
    let err = refused(&hil(&["campaign", "collect", c.to_str().unwrap()]));
    assert!(
        err.contains(&format!("total_runs = {huge}")) && err.contains(LIMIT),
        "{err}"
    );
}

/// A scenario file of one short case whose plant's axis-1 Tm is `tm`.
fn scenario(tm: &str) -> String {
    format!(
        r#"
name = "tm-study"
laws = ["smc"]
[[cases]]
name = "circle"
duration_s = 1.0
trajectory = {{ kind = "circle", center_in = [5.0, 5.5], radius_in = 0.5, period_s = 4.0 }}
[plant.axis1]
tm = {tm}
"#
    )
}

const ON_SCENARIO: &str = r#"
name = "on-file"
scenario = "s.toml"
t0_s = 0.5
[[axes]]
name = "plant.axis1.km"
values = [1.3, 1.8]
"#;

#[test]
fn rows_of_another_scenario_or_way_of_running_are_refused_and_force_starts_over() {
    let dir = tempfile::tempdir().unwrap();
    let s = write(dir.path(), "s.toml", &scenario("0.0254"));
    let file = write(dir.path(), "c.toml", ON_SCENARIO);
    let out_dir = dir.path().join("c");
    let out = out_dir.to_str().unwrap();
    hil_ok(&["campaign", &file, "--out", out, "--no-progress"]);
    let first = rows(&out_dir.join("rows.jsonl"));
    assert_eq!(first.len(), 2);
    // Each row carries the hash of its resolved configuration, and the two points differ.
    let hashes: Vec<&str> = first
        .iter()
        .map(|r| r["config_hash"].as_str().expect("a config hash"))
        .collect();
    assert_ne!(hashes[0], hashes[1], "Km differs between the points");
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("campaign.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["execution"]["runs"], "in-process");
    assert_eq!(
        manifest["base"][0]["config"]["plant"]["axis1"]["tm"],
        0.0254
    );

    // Unchanged: accepted, nothing left to run.
    let again = hil_ok(&["campaign", &file, "--out", out, "--no-progress"]);
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("0 of 2 runs to go (2 done before)"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    // The same rows two processes each would not be the same figures: refused.
    let err = refused(&hil(&["campaign", &file, "--out", out, "--two-process"]));
    assert!(
        err.contains("how the runs run changed")
            && err.contains("\"in-process\" -> \"two-process\""),
        "{err}"
    );

    // The scenario file changed under the rows: refused, naming the setting.
    std::fs::write(&s, scenario("0.03")).unwrap();
    let err = refused(&hil(&["campaign", &file, "--out", out]));
    assert!(
        err.contains("campaign on-file: the base scenario changed since the rows were written: plant.axis1.tm 0.0254 -> 0.03;")
            && err.contains("--force to start over"),
        "{err}"
    );
    assert_eq!(rows(&out_dir.join("rows.jsonl")), first, "nothing lost");
    // --force: the rows are those of the new scenario.
    hil_ok(&["campaign", &file, "--out", out, "--force", "--no-progress"]);
    let forced = rows(&out_dir.join("rows.jsonl"));
    assert_eq!(forced.len(), 2);
    for (a, b) in first.iter().zip(&forced) {
        assert_ne!(a["config_hash"], b["config_hash"], "Tm changed");
    }

    // Shards: each records what it ran; collect refuses a shard whose record differs.
    let sharded = dir.path().join("sharded");
    let sh = sharded.to_str().unwrap();
    for k in ["0/2", "1/2"] {
        hil_ok(&[
            "campaign",
            &file,
            "--out",
            sh,
            "--shard",
            k,
            "--no-progress",
        ]);
    }
    let record = sharded.join("rows-shard-1-of-2.json");
    let text = std::fs::read_to_string(&record).unwrap();
    assert!(text.contains("0.03"), "{text}");
    // As a shard run on a node whose scenario file still said 0.0254 would have written it.
    std::fs::write(&record, text.replace("0.03", "0.0254")).unwrap();
    let err = refused(&hil(&["campaign", "collect", sh]));
    assert!(
        err.contains("rows-shard-1-of-2.jsonl") && err.contains("plant.axis1.tm 0.0254 -> 0.03"),
        "{err}"
    );
    std::fs::write(&record, text).unwrap();
    hil_ok(&["campaign", "collect", sh]);
    assert_eq!(rows(&sharded.join("rows.jsonl")).len(), 2);
}

/// sqrt(e1² + e2²) of a row's RMS errors after t0: what "worst" ranks by (the spec's combined
/// RMS of both joints).
fn combined_rms(row: &Value) -> f64 {
    let j = row["metrics_after_t0"]["joints"].as_array().unwrap();
    let e: Vec<f64> = j.iter().map(|j| j["rms_rad"].as_f64().unwrap()).collect();
    (e[0] * e[0] + e[1] * e[1]).sqrt()
}

#[test]
fn keep_logs_worst_keeps_one_log_per_law_across_shards() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(
        dir.path(),
        "w.toml",
        r#"
name = "worst"
scenario = "case2"
laws = ["smc", "hsf-smc"]
duration_s = 1.0
t0_s = 0.5
keep_logs = "worst"
[[axes]]
name = "plant.axis1.km"
values = [0.9, 1.53, 2.6]
"#,
    );
    let out_dir = dir.path().join("w");
    let out = out_dir.to_str().unwrap();
    // Three shards of 6 runs: each holds one run of each law, so each keeps two logs.
    for k in 0..3 {
        hil_ok(&[
            "campaign",
            &file,
            "--out",
            out,
            "--shard",
            &format!("{k}/3"),
            "--no-progress",
        ]);
    }
    let logs = || -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(out_dir.join("logs"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(logs().len(), 6, "each shard kept its own worst per law");
    hil_ok(&["campaign", "collect", out]);
    let all = rows(&out_dir.join("rows.jsonl"));
    assert_eq!(all.len(), 6);
    let mut want: Vec<String> = vec![];
    for law in ["SMC", "HSF-SMC"] {
        let worst = all
            .iter()
            .filter(|r| r["law"] == law)
            .max_by(|a, b| combined_rms(a).total_cmp(&combined_rms(b)))
            .unwrap();
        let index = worst["index"].as_u64().unwrap();
        assert_eq!(
            worst["log"].as_str(),
            Some(format!("logs/run-{index}/controller.mcap").as_str()),
            "{law}"
        );
        assert!(out_dir.join(worst["log"].as_str().unwrap()).exists());
        want.push(format!("run-{index}"));
    }
    want.sort();
    assert_eq!(
        logs(),
        want,
        "exactly the worst run of each law keeps its log"
    );
    let with_log = all.iter().filter(|r| !r["log"].is_null()).count();
    assert_eq!(with_log, 2, "the other rows no longer point at a log");
}

#[test]
fn dry_run_names_the_directory_the_also_settings_and_rounds_values_for_display() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(
        dir.path(),
        "pulse-vs-km.toml",
        r#"
name = "pulse-vs-km"
scenario = "case3"
laws = ["smc"]
[[axes]]
name = "plant.axis1.km"
also = ["plant.axis2.km"]
from = 0.765
to = 3.06
steps = 7
"#,
    );
    let out = hil_ok(&["campaign", &file, "--dry-run"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "campaign pulse-vs-km: rows into campaigns/pulse-vs-km (campaigns/<name> under the current directory, not beside the campaign file; --out DIR elsewhere)"
    );
    assert_eq!(
        lines.next().unwrap(),
        "axis plant.axis1.km also sets plant.axis2.km"
    );
    // The sixth of 7 values from 0.765 to 3.06 is 0.765 + 5 × 0.3825 = 2.6775.
    let sixth = text
        .lines()
        .find(|l| l.trim_start().starts_with("5 "))
        .unwrap();
    assert!(sixth.ends_with("plant.axis1.km=2.6775"), "{sixth}");
    assert_eq!(
        last_line(&out.stdout),
        "7 run(s): 7 point(s) x 1 case(s) x 1 law(s)"
    );
    // --out is named as given.
    let out = hil_ok(&["campaign", &file, "--dry-run", "--out", "elsewhere"]);
    assert!(String::from_utf8_lossy(&out.stdout)
        .starts_with("campaign pulse-vs-km: rows into elsewhere\n"));
}

/// The counts in "N converged, N not converged, N safety stop, N failed (...)".
fn counts_in(line: &str) -> Vec<u64> {
    ["converged", "not converged", "safety stop", "failed"]
        .iter()
        .map(|w| {
            let at = line
                .find(&format!(" {w}"))
                .unwrap_or_else(|| panic!("no '{w}' in: {line}"));
            let before = line[..at].rsplit([' ', '(']).next().unwrap();
            before
                .parse()
                .unwrap_or_else(|_| panic!("'{before}' in: {line}"))
        })
        .collect()
}

#[test]
fn the_progress_line_and_the_summary_count_outcomes_in_the_same_words() {
    let dir = tempfile::tempdir().unwrap();
    // 0.3 s is too short for some runs to converge: both outcomes appear.
    let file = write(
        dir.path(),
        "p.toml",
        r#"
scenario = "case2"
laws = ["smc", "hsf-smc"]
duration_s = 0.3
[[axes]]
name = "plant.axis1.km"
values = [0.9, 1.53, 2.6]
"#,
    );
    let out_dir = dir.path().join("p");
    let out = hil_ok(&["campaign", &file, "--out", out_dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    let progress = err
        .lines()
        .find(|l| l.starts_with("hil campaign: 6/6 runs"))
        .unwrap_or_else(|| panic!("no final progress line: {err}"));
    let summary = last_line(&out.stderr);
    let mut want = vec![0u64; 4];
    for r in rows(&out_dir.join("rows.jsonl")) {
        let slot = ["converged", "not_converged", "safety_stop", "error"]
            .iter()
            .position(|o| r["outcome"] == *o)
            .unwrap();
        want[slot] += 1;
    }
    assert!(want[0] > 0 && want[1] > 0, "both outcomes: {want:?}");
    assert_eq!(counts_in(progress), want, "{progress}");
    assert_eq!(counts_in(&summary), want, "{summary}");
}
