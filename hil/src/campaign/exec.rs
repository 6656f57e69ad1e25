//! Running a campaign: the runs still missing from its directory, fanned out over worker
//! threads, each run in-process ([`crate::runs::sim`]) or as the two processes of `hil run`; rows
//! streamed as they finish; a progress bar; Ctrl-C stops cleanly.

use super::rows::{rewrite_rows, scan_rows, tally, CsvLayout, Row, RowWriter, RunOutcome};
use super::spec::{self, Campaign, KeepLogs, RunSpec};
use crate::runs::runner::{self, ProcessOptions};
use crate::runs::scenario::RunPlan;
use anyhow::{anyhow, bail, Context, Result};
use bus::BusSpec;
use controller::config::ControllerConfig;
use controller::node::Outcome;
use hil_analysis::metrics::{run_metrics, CycleSample, RunMetrics, RunSamples};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Bit rate of the bus-load figures, as `hil report` by default.
const BITRATE: f64 = 1e6;

#[derive(Debug, Clone)]
pub struct ExecOptions {
    pub dir: PathBuf,
    pub jobs: usize,
    pub two_process: bool,
    /// Run only the indices i with i % N == K: (K, N).
    pub shard: Option<(u64, u64)>,
    pub progress: bool,
}

/// The rows file of a shard, or of the whole campaign.
pub fn rows_file(dir: &Path, shard: Option<(u64, u64)>) -> PathBuf {
    match shard {
        Some((k, n)) => dir.join(format!("rows-shard-{k}-of-{n}.jsonl")),
        None => dir.join("rows.jsonl"),
    }
}

/// The CSV layout of a campaign's rows: its axes by name, and every numeric field of the
/// metrics (taken from the metrics of a one-cycle run, which has them all).
pub fn csv_layout_of(params: Vec<String>) -> CsvLayout {
    let mut one = RunSamples {
        cycles: 1,
        complete: true,
        ..Default::default()
    };
    one.columns.push(&CycleSample {
        t: 0.0,
        e: [0.0; 2],
        u: [0.0; 2],
        s: [0.0; 2],
        saturated: [false; 2],
        task_err: 0.0,
        period_ns: 0,
        sync_to_command_ns: 0,
        sync_to_feedback_ns: None,
        deadline_missed: false,
    });
    let m = run_metrics(&one, &ControllerConfig::default(), 0.0, BITRATE)
        .expect("one cycle has metrics");
    CsvLayout::new(params, &serde_json::to_value(m).expect("metrics serialise"))
}

/// How the runs of a campaign run: recorded in its manifest, and the same for every row of a
/// directory (in-process and two-process runs differ in their timing figures).
pub fn execution(two_process: bool) -> serde_json::Value {
    if two_process {
        serde_json::json!({
            "runs": "two-process",
            "daq": "native",
            "bus": "local: a user-space bus of its own per run",
        })
    } else {
        serde_json::json!({
            "runs": "in-process",
            "daq": "native",
            "bus": "none: the nodes hand each other frames in one thread",
        })
    }
}

/// The manifest of campaign `c` run as `two_process` says.
pub fn manifest_of(c: &Campaign, two_process: bool) -> serde_json::Value {
    let mut m = c.manifest();
    m["execution"] = execution(two_process);
    m
}

/// What changed in the base configurations between two manifests (matched by case and law),
/// each difference once.
fn base_changes(there: &serde_json::Value, here: &serde_json::Value) -> Vec<String> {
    let empty = vec![];
    let (old, new) = (
        there.as_array().unwrap_or(&empty),
        here.as_array().unwrap_or(&empty),
    );
    let mut out: Vec<String> = vec![];
    for h in new {
        let label = format!("{} {}", h["case"], h["law"]);
        let diffs = match old
            .iter()
            .find(|o| o["case"] == h["case"] && o["law"] == h["law"])
        {
            Some(o) => spec::differences(&o["config"], &h["config"], 5),
            None => vec![format!("{label}: (none) -> a run")],
        };
        for d in diffs {
            if !out.contains(&d) {
                out.push(d);
            }
        }
    }
    for o in old {
        if !new
            .iter()
            .any(|h| o["case"] == h["case"] && o["law"] == h["law"])
        {
            out.push(format!("{} {}: a run -> (none)", o["case"], o["law"]));
        }
    }
    out
}

/// Why `there` (a manifest on disk, or a shard's record) does not hold the runs `here` would
/// write, or None when it does: the campaign itself, its base configuration, how it runs.
pub fn mismatch(there: &serde_json::Value, here: &serde_json::Value) -> Option<String> {
    let name = here["name"].as_str().unwrap_or("unnamed");
    let start_over = "use a new name (or --out) or --force to start over";
    if there.get("base").is_none() {
        return Some(format!(
            "campaign {name}: the rows there were written without their resolved configuration (by an older hil), so they cannot be checked; {start_over}"
        ));
    }
    let changes = base_changes(&there["base"], &here["base"]);
    if !changes.is_empty() {
        return Some(format!(
            "campaign {name}: the base scenario changed since the rows were written: {}; {start_over}",
            changes.join(", ")
        ));
    }
    let how = spec::differences(&there["execution"], &here["execution"], 5);
    if !how.is_empty() {
        return Some(format!(
            "campaign {name}: how the runs run changed since the rows were written: {}; {start_over}",
            how.join(", ")
        ));
    }
    None
}

/// Remove what a campaign wrote into `dir` (rows, logs, report), keeping the directory. A
/// directory without a campaign manifest is left alone: its `logs/` are not a campaign's.
pub fn start_over(dir: &Path) -> Result<()> {
    let manifest = dir.join("campaign.json");
    let is_campaign = std::fs::read_to_string(&manifest)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|m| m.get("total_runs").is_some());
    if !is_campaign {
        if manifest.exists() {
            bail!(
                "{} is not a campaign manifest: --force removes nothing there",
                manifest.display()
            );
        }
        return Ok(());
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let path = e.path();
        let ours = name == "campaign.json"
            || name == "rows.csv"
            || (name.starts_with("rows") && (name.ends_with(".jsonl") || name.ends_with(".json")))
            || matches!(name.as_str(), "logs" | ".tmp" | "report");
        if !ours {
            continue;
        }
        let gone = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        gone.with_context(|| format!("cannot remove {}", path.display()))?;
    }
    Ok(())
}

/// Make `dir` this campaign's: create it with its manifest, or check that the manifest
/// there is this campaign's, with the same base configuration, run the same way.
pub fn claim_dir(c: &Campaign, dir: &Path, two_process: bool) -> Result<()> {
    let path = dir.join("campaign.json");
    let text = serde_json::to_string_pretty(&manifest_of(c, two_process))? + "\n";
    if path.exists() {
        let there: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path)?)
            .with_context(|| format!("{} is not a campaign manifest", path.display()))?;
        // Compared as read back, with the same float parsing on both sides.
        let here: serde_json::Value = serde_json::from_str(&text)?;
        let definition = |m: &serde_json::Value| {
            let mut m = m.clone();
            if let Some(o) = m.as_object_mut() {
                o.remove("base");
                o.remove("execution");
            }
            m
        };
        if definition(&there) != definition(&here) {
            bail!(
                "{} holds another campaign ({}): give another --out, remove it, or --force to start over",
                dir.display(),
                there["name"].as_str().unwrap_or("unnamed")
            );
        }
        if let Some(why) = mismatch(&there, &here) {
            bail!("{why}");
        }
        return Ok(());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // Written whole and renamed, so that shards starting together never see half of it.
    let tmp = dir.join(format!(".campaign.json.{}", std::process::id()));
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, &path)?;
    Ok(())
}

/// The record a shard keeps beside its rows (`rows-shard-K-of-N.json`): the base configuration
/// and how it ran, for `collect` to check against the manifest.
pub fn shard_record_file(dir: &Path, (k, n): (u64, u64)) -> PathBuf {
    dir.join(format!("rows-shard-{k}-of-{n}.json"))
}

fn json<T: serde::Serialize>(m: Option<T>) -> Option<serde_json::Value> {
    m.map(|m| serde_json::to_value(m).expect("metrics serialise"))
}

/// The row of a run whose configurations were built.
fn row_of(
    spec: &RunSpec,
    ended: std::result::Result<(), (RunOutcome, String)>,
    metrics: Option<RunMetrics>,
    after_t0: Option<RunMetrics>,
    wall_s: f64,
) -> Row {
    let (outcome, reason) = match ended {
        Err((o, why)) => (o, Some(why)),
        Ok(()) => {
            let not: Vec<String> = metrics
                .iter()
                .flat_map(|m| m.joints.iter().enumerate())
                .filter(|(_, j)| !j.settled())
                .map(|(i, _)| format!("joint {}", i + 1))
                .collect();
            match (&metrics, not.as_slice()) {
                (None, _) => (RunOutcome::Error, Some("no control cycles".into())),
                (Some(_), []) => (RunOutcome::Converged, None),
                (Some(_), n) => (
                    RunOutcome::NotConverged,
                    Some(format!("{} did not converge", n.join(" and "))),
                ),
            }
        }
    };
    Row {
        index: spec.index,
        point: spec.point,
        law: spec.law.label().to_owned(),
        case: spec.case.clone(),
        params: spec.params.iter().cloned().collect(),
        outcome,
        reason,
        metrics: json(metrics),
        metrics_after_t0: json(after_t0),
        log: None,
        wall_s,
        config_hash: spec
            .plan
            .as_ref()
            .ok()
            .map(|(cc, p)| spec::config_hash(cc, p)),
    }
}

fn error_row(spec: &RunSpec, why: String) -> Row {
    row_of(spec, Err((RunOutcome::Error, why)), None, None, 0.0)
}

/// A run in this thread; None when abandoned for a stop.
fn in_process(
    c: &Campaign,
    spec: &RunSpec,
    log: Option<&Path>,
    stop: &dyn Fn() -> bool,
) -> Option<Row> {
    let (cc, plant) = match &spec.plan {
        Ok(p) => p,
        Err(why) => return Some(error_row(spec, why.clone())),
    };
    let start = Instant::now();
    let run = match crate::runs::sim::simulate_on(&c.daq, cc, plant, c.t0_s, log, stop) {
        Ok(Some(run)) => run,
        Ok(None) => return None,
        Err(e) => return Some(error_row(spec, e.to_string())),
    };
    let ended = match &run.outcome {
        Outcome::Finished => Ok(()),
        o @ Outcome::SafetyStop { .. } => Err((RunOutcome::SafetyStop, o.to_string())),
        o => Err((RunOutcome::Error, o.to_string())),
    };
    let whole = run_metrics(&run.whole, cc, 0.0, BITRATE);
    let after = run_metrics(&run.after_t0, cc, c.t0_s, BITRATE);
    Some(row_of(
        spec,
        ended,
        whole,
        after,
        start.elapsed().as_secs_f64(),
    ))
}

/// A run as `hil run` does it, in `dir`, on a user-space bus of its own; None when
/// interrupted.
fn two_process(c: &Campaign, spec: &RunSpec, dir: &Path) -> Option<Row> {
    let (cc, plant) = match &spec.plan {
        Ok(p) => p,
        Err(why) => return Some(error_row(spec, why.clone())),
    };
    let plan = RunPlan {
        case: spec.case.clone(),
        law: spec.law,
        controller: cc.clone(),
        plant: plant.clone(),
    };
    let go = || -> Result<Option<Row>> {
        let exe = std::env::current_exe().context("cannot find this program's own path")?;
        let bus = BusSpec::Local {
            name: format!("campaign-{}-{}", std::process::id(), spec.index),
        };
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let label = format!("run {}", spec.index);
        let (o, interrupted) = rt.block_on(runner::run_one(
            &exe,
            &bus,
            &plan,
            dir,
            &label,
            &ProcessOptions {
                daq: c.daq_arg.clone(),
                ..ProcessOptions::default()
            },
            true,
        ))?;
        // Ctrl-C reaches the processes of the run too: what they did then is no result.
        if interrupted || bus::shutdown::requested() {
            return Ok(None);
        }
        let log = dir.join("controller.mcap");
        let failures = o.failures();
        // A failed run may leave a log too short to analyse; a finished one may not.
        let after = match crate::logs::analyse_controller_log(&log, c.t0_s, BITRATE) {
            Ok(m) => Some(m),
            Err(e) if failures.is_empty() => {
                return Ok(Some(error_row(
                    spec,
                    format!("cannot analyse the controller log: {e:#}"),
                )))
            }
            Err(_) => None,
        };
        let ended = if failures.is_empty() {
            Ok(())
        } else {
            match &o.controller.message {
                Some(m) if m.contains("safety stop") => Err((RunOutcome::SafetyStop, m.clone())),
                _ => Err((RunOutcome::Error, failures.join("; "))),
            }
        };
        Ok(Some(row_of(spec, ended, o.metrics, after, o.wall_s)))
    };
    go().unwrap_or_else(|e| Some(error_row(spec, format!("{e:#}"))))
}

/// Where a kept log of run `index` goes, relative to the campaign directory.
fn log_dir(index: u64) -> String {
    format!("logs/run-{index}")
}

/// Run one index, keeping its log as the campaign asks; None when abandoned. An error is
/// the campaign directory's (a run's own failure is its row).
fn execute(c: &Campaign, opts: &ExecOptions, index: u64, keep: bool) -> Result<Option<Row>> {
    let spec = c.run(index);
    let rel = log_dir(index);
    let dir = opts.dir.join(&rel);
    let log_rel = format!("{rel}/controller.mcap");
    let stop = || bus::shutdown::requested();
    if opts.two_process {
        let tmp = opts.dir.join(format!(".tmp/run-{index}"));
        let run_dir = if keep { &dir } else { &tmp };
        let Some(mut row) = two_process(c, &spec, run_dir) else {
            return Ok(None);
        };
        let kept = keep || c.keep_logs == KeepLogs::Failed && row.outcome != RunOutcome::Converged;
        if kept && !keep {
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(dir.parent().expect("logs/ is under the campaign"))?;
            std::fs::rename(&tmp, &dir)?;
        }
        let _ = std::fs::remove_dir_all(&tmp);
        if kept && dir.join("controller.mcap").exists() {
            row.log = Some(log_rel);
        }
        return Ok(Some(row));
    }
    let with_log = |row: Option<Row>| -> Option<Row> {
        let mut row = row?;
        if dir.join("controller.mcap").exists() {
            row.log = Some(log_rel.clone());
        }
        Some(row)
    };
    if keep {
        std::fs::create_dir_all(&dir)?;
        return Ok(with_log(in_process(
            c,
            &spec,
            Some(&dir.join("controller.mcap")),
            &stop,
        )));
    }
    let Some(row) = in_process(c, &spec, None, &stop) else {
        return Ok(None);
    };
    if c.keep_logs == KeepLogs::Failed && row.outcome != RunOutcome::Converged {
        // Runs are deterministic: the same run again, with its log this time.
        std::fs::create_dir_all(&dir)?;
        let again = in_process(c, &spec, Some(&dir.join("controller.mcap")), &stop);
        return Ok(with_log(again.map(|again| Row {
            wall_s: row.wall_s,
            ..again
        })));
    }
    Ok(Some(row))
}

/// Progress: a bar on a terminal, else a plain line now and then.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    plain: bool,
    total: u64,
    done: AtomicU64,
    /// Per outcome, in [`RunOutcome::ALL`]'s order.
    outcomes: [AtomicU64; 4],
    start: Instant,
    last_line: Mutex<Instant>,
}

impl Progress {
    fn new(total: u64, show: bool) -> Self {
        let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let bar = (show && terminal).then(|| {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} runs, {msg}, ETA {eta}",
                )
                .expect("a valid template"),
            );
            b.set_message(format!("{}, 0.0 runs/s", tally([0; 4])));
            b
        });
        Self {
            bar,
            plain: show && !terminal,
            total,
            done: AtomicU64::new(0),
            outcomes: Default::default(),
            start: Instant::now(),
            last_line: Mutex::new(Instant::now()),
        }
    }

    fn ran(&self, outcome: RunOutcome) {
        let done = self.done.fetch_add(1, Ordering::SeqCst) + 1;
        let slot = RunOutcome::ALL.iter().position(|o| *o == outcome);
        self.outcomes[slot.expect("every outcome is listed")].fetch_add(1, Ordering::SeqCst);
        let counts = tally(self.outcomes.each_ref().map(|n| n.load(Ordering::SeqCst)));
        let rate = done as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
        if let Some(b) = &self.bar {
            b.set_message(format!("{counts}, {rate:.1} runs/s"));
            b.inc(1);
        } else if self.plain {
            let mut last = self.last_line.lock().expect("progress lock");
            if last.elapsed().as_secs_f64() >= 10.0 || done == self.total {
                *last = Instant::now();
                eprintln!(
                    "hil campaign: {done}/{} runs, {counts}, {rate:.1} runs/s, ETA {:.0} s",
                    self.total,
                    (self.total - done) as f64 / rate.max(1e-9)
                );
            }
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Run what is missing of campaign `c` in `opts.dir`; the exit status.
pub fn run(c: &Campaign, opts: &ExecOptions) -> Result<i32> {
    claim_dir(c, &opts.dir, opts.two_process)?;
    if let Some(shard) = opts.shard {
        let m = manifest_of(c, opts.two_process);
        let record = serde_json::json!({
            "name": m["name"], "base": m["base"], "execution": m["execution"],
            "shard": [shard.0, shard.1],
        });
        std::fs::write(
            shard_record_file(&opts.dir, shard),
            serde_json::to_string_pretty(&record)? + "\n",
        )?;
    }
    let rows_path = rows_file(&opts.dir, opts.shard);
    let total = c.total();
    let mut done = vec![false; total as usize];
    let mut already = 0u64;
    scan_rows(&rows_path, |row, _| {
        let slot = done.get_mut(row.index as usize).ok_or_else(|| {
            anyhow!(
                "{}: run {} is beyond this campaign's {total}",
                rows_path.display(),
                row.index
            )
        })?;
        // The manifest matched; each row's own configuration must too (a manifest edited by
        // hand, rows copied in from elsewhere).
        let now = c
            .run(row.index)
            .plan
            .ok()
            .map(|(cc, p)| spec::config_hash(&cc, &p));
        if row.config_hash != now {
            bail!(
                "campaign {}: run {} in {} was written with another configuration ({}) than it resolves to now ({}); use a new name (or --out) or --force to start over",
                c.name,
                row.index,
                rows_path.display(),
                row.config_hash.as_deref().unwrap_or("none recorded"),
                now.as_deref().unwrap_or("none: not a valid run")
            );
        }
        already += u64::from(!*slot);
        *slot = true;
        Ok(())
    })?;
    let pending: Vec<u64> = (0..total)
        .filter(|&i| opts.shard.is_none_or(|(k, n)| i % n == k) && !done[i as usize])
        .collect();
    drop(done);
    let csv = opts.dir.join("rows.csv");
    let writer = Mutex::new(RowWriter::open(
        &rows_path,
        opts.shard.is_none().then(|| {
            (
                csv.as_path(),
                csv_layout_of(c.axes.iter().map(|a| a.name.clone()).collect()),
            )
        }),
    )?);
    let mine = total / opts.shard.map_or(1, |s| s.1);
    eprintln!(
        "hil campaign: {} — {} of {} runs to go{}{}, {} in {}, on {} thread(s)",
        c.name,
        pending.len(),
        if opts.shard.is_some() {
            mine.max(pending.len() as u64)
        } else {
            total
        },
        opts.shard
            .map_or(String::new(), |(k, n)| format!(" in shard {k}/{n}")),
        if already > 0 {
            format!(" ({already} done before)")
        } else {
            String::new()
        },
        if opts.two_process {
            "two processes each"
        } else {
            "in-process"
        },
        opts.dir.display(),
        opts.jobs
    );
    bus::shutdown::install();
    let progress = Progress::new(pending.len() as u64, opts.progress);
    let next = AtomicUsize::new(0);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let failed = AtomicBool::new(false);
    let finished = AtomicU64::new(0);
    let keep_all = c.keep_logs == KeepLogs::All;
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.max(1) {
            s.spawn(|| loop {
                if bus::shutdown::requested() || failed.load(Ordering::SeqCst) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(&index) = pending.get(i) else { return };
                let ran = execute(c, opts, index, keep_all).and_then(|row| {
                    let Some(row) = row else { return Ok(None) };
                    writer
                        .lock()
                        .expect("rows lock")
                        .write(&row)
                        .with_context(|| format!("cannot write {}", rows_path.display()))?;
                    Ok(Some(row))
                });
                let row = match ran {
                    Ok(Some(row)) => row,
                    Ok(None) => return,
                    Err(e) => {
                        failure.lock().expect("failure lock").get_or_insert(e);
                        failed.store(true, Ordering::SeqCst);
                        return;
                    }
                };
                finished.fetch_add(1, Ordering::SeqCst);
                progress.ran(row.outcome);
            });
        }
    });
    progress.finish();
    if let Some(e) = failure.into_inner().expect("failure lock") {
        return Err(crate::outcome::Failed(e).into());
    }
    let _ = std::fs::remove_dir_all(opts.dir.join(".tmp"));
    let left = pending.len() as u64 - finished.load(Ordering::SeqCst);
    if left > 0 {
        eprintln!(
            "hil campaign: interrupted: {left} of {} runs left; the same command runs them",
            pending.len()
        );
        return Ok(crate::outcome::INTERRUPTED);
    }
    if c.keep_logs == KeepLogs::Worst {
        keep_worst(c, opts, &rows_path)?;
    }
    let mut counts = [0u64; 4];
    let mut n = 0;
    scan_rows(&rows_path, |row, _| {
        let slot = RunOutcome::ALL.iter().position(|o| *o == row.outcome);
        counts[slot.expect("every outcome is listed")] += 1;
        n += 1;
        Ok(())
    })?;
    let wall = progress.start.elapsed().as_secs_f64();
    eprintln!(
        "hil campaign: {n} runs in {} ({}); this session {} runs in {wall:.1} s ({:.1} runs/s)",
        rows_path.display(),
        tally(counts),
        pending.len(),
        pending.len() as f64 / wall.max(1e-9)
    );
    Ok(0)
}

/// Per law label, the worst run's RMS after t0 and its index.
type WorstPerLaw = BTreeMap<String, (f64, u64)>;

/// Per law, the run that ranks worst: the largest RMS error of both joints after t0, the
/// lower index on a tie (so that any order of the rows, any split into shards, agrees).
/// Also every run that has a log.
fn worst_per_law(rows_path: &Path) -> Result<(WorstPerLaw, Vec<u64>)> {
    let mut worst: BTreeMap<String, (f64, u64)> = BTreeMap::new();
    let mut had_log: Vec<u64> = vec![];
    scan_rows(rows_path, |row, _| {
        if row.log.is_some() {
            had_log.push(row.index);
        }
        if let Some(r) = row.rms_after_t0() {
            let w = worst.entry(row.law.clone()).or_insert((r, row.index));
            if r > w.0 || (r == w.0 && row.index < w.1) {
                *w = (r, row.index);
            }
        }
        Ok(())
    })?;
    Ok((worst, had_log))
}

/// Per law, the run with the largest RMS error after t0 run again with its log, and the rows
/// pointing at the logs that are kept (a previous session's worst, no longer worst, loses its).
fn keep_worst(c: &Campaign, opts: &ExecOptions, rows_path: &Path) -> Result<()> {
    let (worst, had_log) = worst_per_law(rows_path)?;
    let keep: HashSet<u64> = worst.values().map(|w| w.1).collect();
    let mut logs: BTreeMap<u64, String> = BTreeMap::new();
    for &index in &keep {
        if had_log.contains(&index) {
            logs.insert(index, format!("{}/controller.mcap", log_dir(index)));
            continue;
        }
        if let Some(row) = execute(c, opts, index, true)? {
            if let Some(l) = row.log {
                logs.insert(index, l);
            }
        }
    }
    for index in had_log.iter().filter(|i| !keep.contains(i)) {
        let _ = std::fs::remove_dir_all(opts.dir.join(log_dir(*index)));
    }
    rewrite_rows(rows_path, |row| row.log = logs.get(&row.index).cloned())
}

/// After shards are merged into `rows_path`: each shard kept its own worst run per law; only
/// the overall worst of each law keeps its log, the others' are deleted. The overall worst was
/// the worst of its shard, so its log is there (a law whose worst has none is named).
pub fn rerank_worst(dir: &Path, rows_path: &Path) -> Result<Vec<String>> {
    let (worst, had_log) = worst_per_law(rows_path)?;
    let keep: HashSet<u64> = worst.values().map(|w| w.1).collect();
    let mut notes = vec![];
    for (law, (_, index)) in &worst {
        if !had_log.contains(index) {
            notes.push(format!("the worst {law} run, {index}, has no kept log"));
        }
    }
    for index in had_log.iter().filter(|i| !keep.contains(i)) {
        let _ = std::fs::remove_dir_all(dir.join(log_dir(*index)));
    }
    rewrite_rows(rows_path, |row| {
        if !keep.contains(&row.index) {
            row.log = None;
        }
    })?;
    Ok(notes)
}
