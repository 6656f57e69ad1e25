//! The result rows of a campaign: one JSON line per run (the schema `hil campaign report`
//! reads), and the same as CSV. Rows are appended one whole line per write under a lock and
//! flushed, so a killed campaign leaves at most a torn last line, which a restart drops.

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunOutcome {
    /// Finished, and both joints converged.
    Converged,
    NotConverged,
    SafetyStop,
    Error,
}

impl RunOutcome {
    pub fn label(self) -> &'static str {
        match self {
            RunOutcome::Converged => "converged",
            RunOutcome::NotConverged => "not_converged",
            RunOutcome::SafetyStop => "safety_stop",
            RunOutcome::Error => "error",
        }
    }
}

impl RunOutcome {
    pub const ALL: [RunOutcome; 4] = [
        RunOutcome::Converged,
        RunOutcome::NotConverged,
        RunOutcome::SafetyStop,
        RunOutcome::Error,
    ];

    /// Its words for people: the progress line, the summary and the report use these.
    pub fn words(self) -> &'static str {
        match self {
            RunOutcome::Converged => "converged",
            RunOutcome::NotConverged => "not converged",
            RunOutcome::SafetyStop => "safety stop",
            RunOutcome::Error => "failed (a process, log or configuration error)",
        }
    }
}

/// Counts of the outcomes in [`RunOutcome::ALL`]'s order, as people read them:
/// `7 converged, 2 not converged, 0 safety stop, 1 failed (...)`.
pub fn tally(counts: [u64; 4]) -> String {
    RunOutcome::ALL
        .iter()
        .zip(counts)
        .map(|(o, n)| format!("{n} {}", o.words()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// One run's result. The keys are a schema: `hil campaign report` reads them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub index: u64,
    pub point: u64,
    /// The law's label, as in `hil report`.
    pub law: String,
    pub case: String,
    /// The axes' values by dotted name.
    pub params: serde_json::Map<String, Value>,
    pub outcome: RunOutcome,
    pub reason: Option<String>,
    /// `hil report --json` of the whole run.
    pub metrics: Option<Value>,
    /// The same from t0 on.
    pub metrics_after_t0: Option<Value>,
    /// The run's kept log, relative to the campaign directory.
    pub log: Option<String>,
    pub wall_s: f64,
    /// [`super::spec::config_hash`] of the run's resolved configuration (none: the point
    /// made no valid run).
    #[serde(default)]
    pub config_hash: Option<String>,
}

impl Row {
    /// Combined RMS error of both joints after t0, rad: what "worst" ranks runs by.
    pub fn rms_after_t0(&self) -> Option<f64> {
        let joints = self.metrics_after_t0.as_ref()?.get("joints")?.as_array()?;
        let rms: Option<Vec<f64>> = joints.iter().map(|j| j.get("rms_rad")?.as_f64()).collect();
        let rms = rms?;
        (!rms.is_empty()).then(|| hil_analysis::metrics::combined_rms(rms))
    }
}

/// The CSV layout: fixed columns, one per axis, then the numeric metrics flattened.
#[derive(Debug, Clone)]
pub struct CsvLayout {
    params: Vec<String>,
    /// Paths of the numeric metrics (`joint1.rms_rad`, `task.rms_mm`, ...).
    metrics: Vec<String>,
}

/// Numeric leaves of a metrics value by dotted path; `joints` elements as `joint1`, `joint2`.
/// The frame counts (keys vary from run to run) stay in the JSON rows.
fn flatten(v: &Value, prefix: &str, out: &mut Vec<(String, Value)>) {
    let join = |k: &str| {
        if prefix.is_empty() {
            k.to_owned()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                if prefix.is_empty() && k == "frames" {
                    continue;
                }
                flatten(x, &join(k), out);
            }
        }
        Value::Array(items) if prefix == "joints" => {
            for (i, x) in items.iter().enumerate() {
                flatten(x, &format!("joint{}", i + 1), out);
            }
        }
        Value::Number(_) | Value::Null => out.push((prefix.to_owned(), v.clone())),
        _ => {}
    }
}

/// A CSV field, quoted when it must be.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

fn cell(v: Option<&Value>) -> String {
    match v {
        None | Some(Value::Null) => String::new(),
        Some(Value::String(s)) => csv_field(s),
        Some(other) => csv_field(&other.to_string()),
    }
}

impl CsvLayout {
    /// The layout for these axes; the metric columns are those of `template` (any metrics of
    /// the campaign's shape: every field is there, unset ones as null).
    pub fn new(params: Vec<String>, template: &Value) -> Self {
        let mut leaves = vec![];
        flatten(template, "", &mut leaves);
        Self {
            params,
            metrics: leaves.into_iter().map(|(k, _)| k).collect(),
        }
    }

    pub fn header(&self) -> String {
        let mut cols: Vec<String> = ["index", "point", "law", "case", "outcome", "reason"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        cols.extend(self.params.iter().map(|p| csv_field(p)));
        for part in ["whole", "after_t0"] {
            cols.extend(
                self.metrics
                    .iter()
                    .map(|m| csv_field(&format!("{part}.{m}"))),
            );
        }
        cols.push("wall_s".into());
        cols.join(",") + "\n"
    }

    pub fn line(&self, row: &Row) -> String {
        let mut cells = vec![
            row.index.to_string(),
            row.point.to_string(),
            csv_field(&row.law),
            csv_field(&row.case),
            row.outcome.label().to_owned(),
            row.reason.as_deref().map(csv_field).unwrap_or_default(),
        ];
        cells.extend(self.params.iter().map(|p| cell(row.params.get(p))));
        for m in [&row.metrics, &row.metrics_after_t0] {
            let mut leaves = vec![];
            if let Some(v) = m {
                flatten(v, "", &mut leaves);
            }
            let by_name: BTreeMap<String, Value> = leaves.into_iter().collect();
            cells.extend(self.metrics.iter().map(|k| cell(by_name.get(k))));
        }
        cells.push(format!("{}", row.wall_s));
        cells.join(",") + "\n"
    }
}

/// The rows of a file, line by line, without holding them; a torn last line (a write cut
/// short by a kill) is cut off the file first. Returns how many whole rows it visited.
pub fn scan_rows(path: &Path, mut visit: impl FnMut(Row, u64) -> Result<()>) -> Result<u64> {
    if !path.exists() {
        return Ok(0);
    }
    let file = OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .with_context(|| format!("cannot open {}", path.display()))?;
    let mut reader = BufReader::new(&file);
    let mut line = String::new();
    let (mut offset, mut n) = (0u64, 0u64);
    loop {
        line.clear();
        let read = reader.read_line(&mut line)? as u64;
        if read == 0 {
            break;
        }
        if !line.ends_with('\n') {
            // Torn: drop it, so the next row starts on a line of its own.
            file.set_len(offset)?;
            break;
        }
        let row: Row = serde_json::from_str(&line)
            .map_err(|e| anyhow!("{} line {}: not a campaign row: {e}", path.display(), n + 1))?;
        visit(row, offset)?;
        offset += read;
        n += 1;
    }
    Ok(n)
}

/// Where rows go: the JSON lines, and the CSV beside them when there is one.
#[derive(Debug)]
pub struct RowWriter {
    jsonl: File,
    csv: Option<(File, CsvLayout)>,
}

impl RowWriter {
    /// Append to `jsonl` (and to `csv`, rewritten first from the rows already in `jsonl`, so
    /// the two always agree).
    pub fn open(jsonl: &Path, csv: Option<(&Path, CsvLayout)>) -> Result<Self> {
        let csv = match csv {
            Some((path, layout)) => {
                let mut w = BufWriter::new(
                    File::create(path)
                        .with_context(|| format!("cannot create {}", path.display()))?,
                );
                w.write_all(layout.header().as_bytes())?;
                scan_rows(jsonl, |row, _| {
                    Ok(w.write_all(layout.line(&row).as_bytes())?)
                })?;
                let file = w.into_inner().map_err(|e| e.into_error())?;
                Some((file, layout))
            }
            None => None,
        };
        let jsonl = OpenOptions::new()
            .create(true)
            .append(true)
            .open(jsonl)
            .with_context(|| format!("cannot open {}", jsonl.display()))?;
        Ok(Self { jsonl, csv })
    }

    /// One row: each file gets the whole line in one write.
    pub fn write(&mut self, row: &Row) -> Result<()> {
        let mut line = serde_json::to_string(row)?;
        line.push('\n');
        self.jsonl.write_all(line.as_bytes())?;
        self.jsonl.flush()?;
        if let Some((f, layout)) = &mut self.csv {
            f.write_all(layout.line(row).as_bytes())?;
            f.flush()?;
        }
        Ok(())
    }
}

/// Rewrite a rows file through `edit` (atomically: a new file renamed over it).
pub fn rewrite_rows(path: &Path, mut edit: impl FnMut(&mut Row)) -> Result<()> {
    let tmp = path.with_extension("jsonl.tmp");
    let mut w = BufWriter::new(File::create(&tmp)?);
    scan_rows(path, |mut row, _| {
        edit(&mut row);
        serde_json::to_writer(&mut w, &row)?;
        Ok(w.write_all(b"\n")?)
    })?;
    w.flush()?;
    drop(w);
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Indices as ranges: `4, 7-9`; after 20 ranges, how many more there are.
pub fn ranges(indices: &[u64]) -> String {
    const SHOWN: usize = 20;
    let mut parts = vec![];
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    if parts.len() > SHOWN {
        let more = parts.len() - SHOWN;
        parts.truncate(SHOWN);
        parts.push(format!("and {more} more ranges"));
    }
    parts.join(", ")
}

/// Merge row files into `out_jsonl` (and `out_csv`) sorted by index, every index below
/// `total` exactly once. Memory holds one offset per row, not the rows.
pub fn merge(
    files: &[PathBuf],
    total: u64,
    out_jsonl: &Path,
    out_csv: &Path,
    layout: &CsvLayout,
) -> Result<()> {
    let max = super::spec::MAX_RUNS;
    if total > max {
        bail!("a campaign of {total} runs is above the limit of {max}");
    }
    let mut at: Vec<Option<(usize, u64)>> = vec![None; total as usize];
    for (f, path) in files.iter().enumerate() {
        scan_rows(path, |row, offset| {
            let slot = at.get_mut(row.index as usize).ok_or_else(|| {
                anyhow!(
                    "{}: run {} is beyond the campaign's {total} runs",
                    path.display(),
                    row.index
                )
            })?;
            // A run done twice (a shard run again) gives the same row: the first is kept.
            slot.get_or_insert((f, offset));
            Ok(())
        })?;
    }
    let missing: Vec<u64> = (0..total).filter(|&i| at[i as usize].is_none()).collect();
    if !missing.is_empty() {
        bail!(
            "{} of {total} runs missing: {}",
            missing.len(),
            ranges(&missing)
        );
    }
    let mut readers: Vec<BufReader<File>> = files
        .iter()
        .map(|p| Ok(BufReader::new(File::open(p)?)))
        .collect::<Result<_>>()?;
    let tmp = out_jsonl.with_extension("jsonl.tmp");
    let mut jw = BufWriter::new(File::create(&tmp)?);
    let mut cw = BufWriter::new(File::create(out_csv)?);
    cw.write_all(layout.header().as_bytes())?;
    let mut line = String::new();
    for (f, offset) in at.into_iter().flatten() {
        let r = &mut readers[f];
        r.seek(SeekFrom::Start(offset))?;
        line.clear();
        r.read_line(&mut line)?;
        let row: Row = serde_json::from_str(&line)?;
        jw.write_all(line.as_bytes())?;
        cw.write_all(layout.line(&row).as_bytes())?;
    }
    jw.flush()?;
    cw.flush()?;
    drop(jw);
    std::fs::rename(&tmp, out_jsonl)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(index: u64) -> Row {
        Row {
            index,
            point: index / 2,
            law: "SMC".into(),
            case: "case3".into(),
            params: serde_json::Map::from_iter([("plant.axis1.km".to_owned(), Value::from(1.5))]),
            outcome: RunOutcome::SafetyStop,
            reason: Some("speed, \"12 rad/s\"".into()),
            metrics: Some(
                serde_json::json!({"cycles": 10, "joints": [{"rms_rad": 0.3}, {"rms_rad": 0.4}], "frames": {"sent.SYNC": 10}}),
            ),
            metrics_after_t0: None,
            log: None,
            wall_s: 0.5,
            config_hash: Some("fnv1a64:0123456789abcdef".into()),
        }
    }

    #[test]
    fn a_torn_last_line_is_dropped_and_rows_append_after_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rows.jsonl");
        let mut w = RowWriter::open(&p, None).unwrap();
        w.write(&row(0)).unwrap();
        drop(w);
        let mut f = OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"{\"index\": 1, \"poi").unwrap();
        let mut seen = vec![];
        let n = scan_rows(&p, |r, _| {
            seen.push(r.index);
            Ok(())
        });
        assert_eq!((n.unwrap(), seen), (1, vec![0]));
        let mut w = RowWriter::open(&p, None).unwrap();
        w.write(&row(1)).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), 2);
        let back: Row = serde_json::from_str(text.lines().nth(1).unwrap()).unwrap();
        assert_eq!(back, row(1));
    }

    #[test]
    fn csv_has_a_column_per_param_and_metric_and_quotes_text() {
        let template = serde_json::json!({"cycles": 0, "joints": [{"rms_rad": null}, {"rms_rad": null}], "task": {"rms_mm": 0}, "law": "x", "frames": {}});
        let l = CsvLayout::new(vec!["plant.axis1.km".into()], &template);
        assert_eq!(
            l.header(),
            "index,point,law,case,outcome,reason,plant.axis1.km,whole.cycles,whole.joint1.rms_rad,whole.joint2.rms_rad,whole.task.rms_mm,after_t0.cycles,after_t0.joint1.rms_rad,after_t0.joint2.rms_rad,after_t0.task.rms_mm,wall_s\n"
        );
        assert_eq!(
            l.line(&row(3)),
            "3,1,SMC,case3,safety_stop,\"speed, \"\"12 rad/s\"\"\",1.5,10,0.3,0.4,,,,,,0.5\n"
        );
        assert!((row(3).rms_after_t0().is_none()));
    }

    #[test]
    fn ranges_are_compact() {
        assert_eq!(ranges(&[4, 7, 8, 9, 12]), "4, 7-9, 12");
        let every_other: Vec<u64> = (0..50).map(|i| 2 * i).collect();
        assert!(ranges(&every_other).ends_with("36, 38, and 30 more ranges"));
    }
}
