//! `hil campaign` end to end: bad files, the run list, in-process runs against two processes,
//! a killed and restarted campaign, and shards collected.

use bus::log::read_log;
use hil_tests::{
    assert_same_frames, frames, hil, hil_ok, last_line, run_dir, test_bus, SpawnOwned,
};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_owned()
}

/// The rows of a rows file by index, wall time left out (the only thing that may differ).
fn rows(path: &Path) -> Vec<Value> {
    let mut v = hil_tests::campaign_rows(path);
    for r in &mut v {
        r.as_object_mut().unwrap().remove("wall_s");
    }
    v
}

#[test]
fn bad_campaign_files_get_one_line_and_status_2() {
    let dir = tempfile::tempdir().unwrap();
    let axis = |body: &str| format!("scenario = \"case3\"\n[[axes]]\n{body}\n");
    let cases = [
        ("scenario = \"case3\"\nrepeats = 3\n".to_owned(), "unknown field `repeats`"),
        (
            axis("name = \"plant.axis1.km\"\ndraw = \"uniform\"\nlow = 1.8\nhigh = 1.2\nsamples = 10"),
            "low (1.8) must be below high (1.2)",
        ),
        (
            axis("name = \"plant.axis1.km\"\ndraw = \"log-uniform\"\nlow = 1.2\nhigh = 1.8\nsamples = 0"),
            "samples must be at least 1, got 0",
        ),
        (
            axis("name = \"plant.axis1.kmm\"\nvalues = [1.2, 1.5]"),
            "axis 'plant.axis1.kmm' names no configuration value",
        ),
        (
            axis("name = \"gains.hsf.c9\"\nfrom = 1.0\nto = 2.0\nsteps = 3"),
            "'gains.hsf' has no 'c9'",
        ),
        (
            // The first value fits; the second, a string for a number, does not.
            axis("name = \"plant.axis1.km\"\nvalues = [1.2, \"fast\"]"),
            "a value does not fit",
        ),
        (
            "scenario = \"case3\"\nduration_s = 2.0\nt0_s = 2.0\n".to_owned(),
            "t0_s = 2 s is not before the end of case 'case3' (2 s)",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let file = write(dir.path(), &format!("bad{i}.toml"), text);
        let out = hil(&["campaign", &file, "--dry-run"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
        assert!(err.contains(want), "{text}: expected '{want}' in: {err}");
    }
}

#[test]
fn dry_run_lists_the_product_of_axes_cases_and_laws() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(
        dir.path(),
        "c.toml",
        r#"
scenario = "sim-4.1"
laws = ["smc", "hsf-smc"]
[[axes]]
name = "plant.axis1.km"
values = [1.2, 1.53, 1.8]
[[axes]]
name = "plant.axis2.tm"
from = 0.02
to = 0.04
steps = 5
[[axes]]
name = "plant.axis2.coulomb_v"
draw = "uniform"
low = 0.0
high = 0.2
samples = 4
seed = 3
"#,
    );
    let out = hil_ok(&["campaign", "run", &file, "--dry-run"]);
    let text = String::from_utf8_lossy(&out.stdout);
    // 3 × 5 grid points, each with the 4 zipped samples; sim-4.1 has cases 2 and 3.
    let total = 3 * 5 * 4 * 2 * 2;
    // The directory line, a line per run, the count.
    assert_eq!(text.lines().count(), 1 + total + 1);
    assert_eq!(
        last_line(&out.stdout),
        format!("{total} run(s): 60 point(s) x 2 case(s) x 2 law(s)")
    );
    // Index (point · 2 + case) · 2 + law: run 7 is point 1, case3, HSF-SMC.
    let seventh = text.lines().nth(1 + 7).unwrap();
    assert!(
        seventh.trim_start().starts_with(
            "7  HSF-SMC    case3    plant.axis1.km=1.2 plant.axis2.tm=0.02 plant.axis2.coulomb_v="
        ),
        "{seventh}"
    );
}

/// A campaign's kept log and its row, against `hil run` of the same scenario as two processes
/// in lock-step: the same commands byte for byte, the same control metrics.
#[test]
fn an_in_process_run_equals_the_same_run_as_two_processes() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(
        dir.path(),
        "one.toml",
        "scenario = \"case3\"\nlaws = [\"smc\"]\nduration_s = 5.0\nt0_s = 3.0\nkeep_logs = \"all\"\n",
    );
    let out_dir = dir.path().join("c");
    hil_ok(&["campaign", &file, "--out", out_dir.to_str().unwrap()]);
    let row = &rows(&out_dir.join("rows.jsonl"))[0];
    let kept = out_dir.join(row["log"].as_str().expect("the log is kept"));

    let runs = dir.path().join("runs");
    let bus = test_bus("campaign-eq");
    let out = hil_ok(&[
        "run",
        "case3",
        "--laws",
        "smc",
        "--duration",
        "5",
        "--bus",
        &bus,
        "--out",
        runs.to_str().unwrap(),
    ]);
    let two = run_dir(&runs, "case3", &out).join("case3-smc/controller.mcap");

    let commands = |p: &Path| -> Vec<Vec<u8>> {
        frames(&read_log(p).unwrap())
            .into_iter()
            .filter(|(tx, id, _)| *tx && *id == u32::from(protocol::id::COMMAND))
            .map(|(_, _, data)| data)
            .collect()
    };
    let (a, b) = (commands(&kept), commands(&two));
    assert_eq!(a.len(), 5000 + 1, "a command per cycle and the closing 0 V");
    assert!(a == b, "the command frames differ");

    let report = |p: &Path, t0: &str| -> Value {
        let out = hil_ok(&["report", "--json", "--t0", t0, p.to_str().unwrap()]);
        serde_json::from_slice(&out.stdout).unwrap()
    };
    // The kept log reads back to the row's figures exactly.
    assert_eq!(report(&kept, "0"), row["metrics"]);
    assert_eq!(report(&kept, "3"), row["metrics_after_t0"]);
    // Against two processes, what the wall clock decides is left out: timing, and the
    // emulator's heartbeats while the processes start (and so the bus load).
    let control = |mut m: Value| -> Value {
        let o = m.as_object_mut().unwrap();
        o.remove("timing");
        o.remove("bus_load");
        let frames = o["frames"].as_object_mut().unwrap();
        frames.retain(|k, _| k != "received.HEARTBEAT_DAQ" && !k.starts_with("transport."));
        m
    };
    for (t0, key) in [("0", "metrics"), ("3", "metrics_after_t0")] {
        assert_eq!(
            control(report(&two, t0)),
            control(row[key].clone()),
            "{key}"
        );
    }
    assert_eq!(row["outcome"], "converged", "{row}");
}

/// A campaign on the CANopen plant runs in-process, both sides speaking CANopen, and its
/// controller sends what `hil run --daq canopen` sends over two processes in lock-step: every
/// frame, byte for byte, from the first SYNC to the end (before it the processes' start-up
/// follows the wall clock).
#[test]
fn a_canopen_in_process_run_sends_the_frames_of_the_two_process_run() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(
        dir.path(),
        "co.toml",
        "scenario = \"case3\"\nlaws = [\"hsf-smc\"]\nduration_s = 0.5\nkeep_logs = \"all\"\ndaq = \"canopen\"\n",
    );
    let out_dir = dir.path().join("c");
    hil_ok(&["campaign", &file, "--out", out_dir.to_str().unwrap()]);
    let row = &rows(&out_dir.join("rows.jsonl"))[0];
    assert_eq!(row["outcome"], "converged", "{row}");
    let kept = out_dir.join(row["log"].as_str().expect("the log is kept"));

    let runs = dir.path().join("runs");
    let bus = test_bus("campaign-co");
    let out = hil_ok(&[
        "run",
        "case3",
        "--laws",
        "hsf-smc",
        "--duration",
        "0.5",
        "--daq",
        "canopen",
        "--bus",
        &bus,
        "--out",
        runs.to_str().unwrap(),
    ]);
    let two = run_dir(&runs, "case3", &out).join("case3-hsf-smc/controller.mcap");

    // CANopen's SYNC, 0x080.
    let sent_from_first_sync = |p: &Path| -> Vec<(u32, Vec<u8>)> {
        let sent: Vec<(u32, Vec<u8>)> = frames(&read_log(p).unwrap())
            .into_iter()
            .filter(|(tx, _, _)| *tx)
            .map(|(_, id, data)| (id, data))
            .collect();
        let first = sent
            .iter()
            .position(|(id, _)| *id == 0x080)
            .unwrap_or_else(|| panic!("no SYNC in {}", p.display()));
        sent[first..].to_vec()
    };
    let (a, b) = (sent_from_first_sync(&kept), sent_from_first_sync(&two));
    let syncs = a.iter().filter(|(id, _)| *id == 0x080).count();
    assert_eq!(syncs, 500, "a SYNC per cycle of 0.5 s");
    assert_same_frames("in-process against two processes", &a, &b);
}

/// 2 laws × 3 Km values × 30 draws of the Coulomb friction, 2 s each.
const MONTE_CARLO: &str = r#"
name = "restart"
scenario = "case2"
duration_s = 2.0
t0_s = 1.0
[[axes]]
name = "plant.axis1.km"
values = [1.3, 1.53, 1.8]
[[axes]]
name = "plant.axis1.coulomb_v"
draw = "uniform"
low = 0.0
high = 0.3
samples = 30
seed = 11
"#;
const TOTAL: usize = 2 * 3 * 30;

fn campaign(file: &str, dir: &Path, extra: &[&str]) {
    let mut args = vec![
        "campaign",
        file,
        "--out",
        dir.to_str().unwrap(),
        "--jobs",
        "2",
    ];
    args.extend(extra);
    hil_ok(&args);
}

#[test]
fn a_killed_campaign_restarts_where_it_stopped_and_shards_collect_to_the_same_rows() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(dir.path(), "mc.toml", MONTE_CARLO);
    let whole = dir.path().join("whole");
    campaign(&file, &whole, &[]);
    let reference = rows(&whole.join("rows.jsonl"));
    assert_eq!(reference.len(), TOTAL);
    let indices: Vec<u64> = reference
        .iter()
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, (0..TOTAL as u64).collect::<Vec<_>>());
    assert_eq!(
        std::fs::read_to_string(whole.join("rows.csv"))
            .unwrap()
            .lines()
            .count(),
        TOTAL + 1
    );

    // Killed with SIGKILL once some rows are in, then run again.
    let killed = dir.path().join("killed");
    let mut child = Command::new(hil_tests::binary("hil"))
        .args([
            "campaign",
            &file,
            "--out",
            killed.to_str().unwrap(),
            "--jobs",
            "2",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn_owned()
        .unwrap();
    let rows_path = killed.join("rows.jsonl");
    loop {
        let n = std::fs::read_to_string(&rows_path).map_or(0, |t| t.lines().count());
        if n >= 10 {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the campaign ended before 10 rows"
        );
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = std::fs::read_to_string(&rows_path).unwrap().lines().count();
    assert!(
        before < TOTAL,
        "the kill came after the end: nothing was left to restart"
    );
    campaign(&file, &killed, &[]);
    assert_eq!(
        rows(&rows_path),
        reference,
        "complete, unique and the same rows"
    );

    // The same campaign in two shards, collected.
    let sharded = dir.path().join("sharded");
    campaign(&file, &sharded, &["--shard", "0/2"]);
    let out = hil(&["campaign", "collect", sharded.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "shard 1 is missing");
    let err = last_line(&out.stderr);
    assert!(
        err.contains(&format!("{} of {TOTAL} runs missing: 1, 3, 5", TOTAL / 2)),
        "{err}"
    );
    let out = Command::new(hil_tests::binary("hil"))
        .args([
            "campaign",
            &file,
            "--out",
            sharded.to_str().unwrap(),
            "--jobs",
            "2",
            "--shard",
            "2",
        ])
        .env("SLURM_ARRAY_TASK_ID", "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(sharded.join("rows-shard-1-of-2.jsonl").exists());
    hil_ok(&["campaign", "collect", sharded.to_str().unwrap()]);
    let collected = std::fs::read_to_string(sharded.join("rows.jsonl")).unwrap();
    let order: Vec<u64> = collected
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).unwrap()["index"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(
        order,
        (0..TOTAL as u64).collect::<Vec<_>>(),
        "sorted by index"
    );
    assert_eq!(rows(&sharded.join("rows.jsonl")), reference);

    // Another campaign into the same directory is refused.
    let other = write(
        dir.path(),
        "other.toml",
        &MONTE_CARLO.replace("seed = 11", "seed = 12"),
    );
    let out = hil(&["campaign", &other, "--out", whole.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(last_line(&out.stderr).contains("holds another campaign (restart)"));
}

#[test]
fn ctrl_c_stops_cleanly_with_status_130_and_the_rest_runs_later() {
    let dir = tempfile::tempdir().unwrap();
    let file = write(dir.path(), "mc.toml", MONTE_CARLO);
    let out_dir = dir.path().join("c");
    let child = Command::new(hil_tests::binary("hil"))
        .args([
            "campaign",
            &file,
            "--out",
            out_dir.to_str().unwrap(),
            "--jobs",
            "2",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn_owned()
        .unwrap();
    let rows_path = out_dir.join("rows.jsonl");
    while std::fs::read_to_string(&rows_path).map_or(0, |t| t.lines().count()) < 10 {
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    let text = std::fs::read_to_string(&rows_path).unwrap();
    let done = text.lines().count();
    assert!(done < TOTAL, "the interrupt came after the end");
    assert_eq!(out.status.code(), Some(130));
    assert_eq!(
        last_line(&out.stderr),
        format!(
            "hil campaign: interrupted: {} of {TOTAL} runs left; the same command runs them",
            TOTAL - done
        )
    );
    assert!(text.ends_with('\n'), "no torn row after a clean stop");
    campaign(&file, &out_dir, &[]);
    let all = rows(&rows_path);
    let indices: Vec<u64> = all.iter().map(|r| r["index"].as_u64().unwrap()).collect();
    assert_eq!(indices, (0..TOTAL as u64).collect::<Vec<_>>());
}
