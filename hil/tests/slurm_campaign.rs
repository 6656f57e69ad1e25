//! `hil campaign submit --slurm` on a real single-node Slurm (`tools/slurm/single-node.sh`,
//! which the test script starts when it runs as root): an array of shards and the collector
//! that depends on it give the same rows as the campaign run here, row for row.

use std::path::Path;
use std::process::Command;

fn hil(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hil"))
        .args(args)
        .output()
        .expect("run hil")
}

/// Whether a Slurm controller answers here; its absence fails the test unless skips were
/// allowed by hand.
fn slurm_here() -> bool {
    let up = Command::new("scontrol")
        .arg("ping")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains("is UP"));
    testkit::require(
        up,
        "a Slurm controller that answers `scontrol ping`",
        "run-tests.sh starts a single-node Slurm when it runs as root: tools/slurm/single-node.sh",
    )
}

/// The rows of a campaign directory by index, without what differs from run to run.
fn rows(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("rows.jsonl"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let mut rows: Vec<serde_json::Value> = text
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("wall_s");
            v
        })
        .collect();
    rows.sort_by_key(|r| r["index"].as_u64());
    rows
}

#[test]
fn a_campaign_submitted_as_a_slurm_array_gives_the_rows_of_a_local_run() {
    if !slurm_here() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // A space and a quote in the campaign file's path: the scripts' commands quote it.
    let file = tmp.path().join("it's km.toml");
    std::fs::write(
        &file,
        r#"
name = "km"
scenario = "case2"
laws = ["smc", "hsf-smc"]
duration_s = 1.0
[[axes]]
name = "plant.axis1.km"
values = [1.3, 1.53, 1.79]
"#,
    )
    .unwrap();
    let (local, cluster) = (tmp.path().join("local"), tmp.path().join("cluster"));
    let out = hil(&[
        "campaign",
        "run",
        file.to_str().unwrap(),
        "--out",
        local.to_str().unwrap(),
        "--no-progress",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = hil(&[
        "campaign",
        "submit",
        file.to_str().unwrap(),
        "--slurm",
        "--array-size",
        "3",
        "--out",
        cluster.to_str().unwrap(),
        "--wait",
    ]);
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // Three tasks ran, one shard each, and the collector merged them and wrote the report.
    for k in 0..3 {
        assert!(
            cluster.join(format!("rows-shard-{k}-of-3.jsonl")).exists(),
            "shard {k}"
        );
        assert!(
            cluster.join(format!("slurm/task-{k}.out")).exists(),
            "task {k}"
        );
    }
    let (a, b) = (rows(&local), rows(&cluster));
    assert_eq!(a.len(), 6, "3 points × 1 case × 2 laws");
    assert_eq!(a, b, "the cluster's rows differ from the local run's");
    let report = std::fs::read_to_string(cluster.join("slurm/collect.out")).unwrap();
    assert!(report.contains("SMC"), "the collector's report: {report}");
}

#[test]
fn a_tuning_whose_evaluations_run_as_slurm_arrays_ends_where_the_local_one_does() {
    if !slurm_here() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("t.toml");
    std::fs::write(
        &file,
        r#"
scenario = "case2"
laws = ["smc"]
duration_s = 1.0
t0_s = 0.5
max_evaluations = 4
variations = [{}, { "plant.axis1.km" = 1.79 }]
[gains."smc.k"]
low = 1
high = 40
log = true
"#,
    )
    .unwrap();
    let tune = |extra: &[&str], out: &str| {
        let out_file = tmp.path().join(out);
        let mut args = vec![
            "tune",
            file.to_str().unwrap(),
            "--json",
            "--out",
            out_file.to_str().unwrap(),
        ];
        args.extend(extra);
        let out = hil(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let local = tune(&[], "local.toml");
    let work = tmp.path().join("work");
    let cluster = tune(
        &[
            "--slurm",
            "--array-size",
            "2",
            "--work-dir",
            work.to_str().unwrap(),
        ],
        "cluster.toml",
    );
    assert_eq!(
        local, cluster,
        "the cluster's tuning differs from the local one"
    );
    // Every evaluation after the start went to the cluster (the start is one of them too).
    let evaluations = local[0]["evaluations"].as_u64().unwrap();
    let dirs = std::fs::read_dir(&work).unwrap().count() as u64;
    assert_eq!(dirs, evaluations, "one array per evaluation");
    assert!(
        work.join("eval-0/ends-1.json").exists(),
        "two tasks an evaluation"
    );
}

/// One line on stderr, status 2, and nothing written.
fn refused(args: &[&str], dir: &Path) -> String {
    let out = hil(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(!dir.exists(), "{} was created", dir.display());
    err
}

/// What sbatch reads itself (`#SBATCH` lines) takes no quoting in every Slurm version: a job
/// name, partition or time with anything but safe characters, or a campaign directory with a
/// space or a newline, is refused before anything is written (no Slurm needed).
#[test]
fn names_and_paths_that_would_break_an_sbatch_line_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let campaign = |name: &str| {
        let file = tmp.path().join(format!("c{}.toml", name.len()));
        std::fs::write(
            &file,
            format!("name = {name:?}\nscenario = \"case2\"\nlaws = [\"smc\"]\nduration_s = 1.0\n"),
        )
        .unwrap();
        file.to_str().unwrap().to_owned()
    };
    let good = campaign("km");
    let out = tmp.path().join("out");
    let o = out.to_str().unwrap();
    let submit = |file: &str, out: &str, extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = [
            "campaign",
            "submit",
            file,
            "--slurm",
            "--no-submit",
            "--out",
            out,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let run = |args: Vec<String>, dir: &Path| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(&a, dir)
    };
    let e = run(
        submit(&good, o, &["--partition", "batch\n#SBATCH --wrap=id"]),
        &out,
    );
    assert!(
        e.contains("--partition \"batch\\n#SBATCH --wrap=id\" cannot go into an #SBATCH line"),
        "{e}"
    );
    let e = run(submit(&good, o, &["--time", "10 --wrap=id"]), &out);
    assert!(e.contains("--time \"10 --wrap=id\""), "{e}");
    let injected = campaign("km\n#SBATCH --wrap=id");
    let e = run(submit(&injected, o, &[]), &out);
    assert!(
        e.contains("campaign name \"km\\n#SBATCH --wrap=id\""),
        "{e}"
    );
    let spaced = tmp.path().join("my runs");
    let e = run(submit(&good, spaced.to_str().unwrap(), &[]), &spaced);
    assert!(e.contains("my runs") && e.contains("' '"), "{e}");
    let newline = tmp.path().join("x\n#SBATCH --wrap=id");
    let e = run(submit(&good, newline.to_str().unwrap(), &[]), &newline);
    assert!(e.contains("'\\n'"), "{e}");
    // The same campaign into a plain directory is written.
    let ok = hil(&submit(&good, o, &[])
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let script = std::fs::read_to_string(out.join("slurm/array.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --job-name=hil-km\n"), "{script}");
}
