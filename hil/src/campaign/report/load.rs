//! A campaign directory read back: its manifest, its result rows (as far as the report needs
//! them), the metric columns.

use crate::campaign::rows::RunOutcome;
use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::BufRead;
use std::path::{Path, PathBuf};

pub const MANIFEST: &str = "campaign.json";
pub const ROWS: &str = "rows.jsonl";

/// How an axis draws its values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AxisDraw {
    Grid,
    Uniform,
    Normal,
    LogUniform,
}

/// An axis of the manifest, as far as the report needs it.
#[derive(Debug, Clone, Deserialize)]
#[serde(try_from = "WrittenAxis")]
pub struct ManifestAxis {
    pub name: String,
    pub draw: AxisDraw,
}

/// An axis as the campaign writes it (`spec::Axis`): a grid, or a random draw.
#[derive(Debug, Deserialize)]
struct WrittenAxis {
    name: String,
    kind: String,
    draw: Option<String>,
}

impl TryFrom<WrittenAxis> for ManifestAxis {
    type Error = String;
    fn try_from(a: WrittenAxis) -> Result<Self, String> {
        let draw = match (a.kind.as_str(), a.draw.as_deref()) {
            ("grid", _) => AxisDraw::Grid,
            ("random", Some("uniform")) => AxisDraw::Uniform,
            ("random", Some("normal")) => AxisDraw::Normal,
            ("random", Some("log-uniform")) => AxisDraw::LogUniform,
            (k, d) => return Err(format!("axis {}: unknown kind {k} (draw {d:?})", a.name)),
        };
        Ok(ManifestAxis { name: a.name, draw })
    }
}

/// `campaign.json`, as far as the report needs it.
#[derive(Debug, Clone, Deserialize)]
pub struct Manifest {
    pub name: String,
    pub axes: Vec<ManifestAxis>,
    pub laws: Vec<String>,
    pub cases: Vec<String>,
    #[serde(rename = "total_runs")]
    pub runs: u64,
    pub t0_s: f64,
}

/// The parts of a `hil report --json` object the report reads.
#[derive(Debug, Deserialize)]
struct JointIn {
    #[serde(deserialize_with = "nan_for_null")]
    rms_rad: f64,
    #[serde(deserialize_with = "nan_for_null")]
    max_rad: f64,
    convergence_s: Option<f64>,
    #[serde(deserialize_with = "nan_for_null")]
    tv_u_per_s: f64,
}

/// JSON has no NaN: a figure that could not be computed (the task error of a run that left the
/// workspace) is written as null, and read back as NaN, which the spreads leave out.
fn nan_for_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[derive(Debug, Deserialize)]
struct TaskIn {
    #[serde(deserialize_with = "nan_for_null")]
    rms_mm: f64,
}

#[derive(Debug, Deserialize)]
struct MetricsIn {
    joints: Vec<JointIn>,
    task: TaskIn,
}

/// One line of `rows.jsonl`, as far as the report needs it.
#[derive(Debug, Deserialize)]
struct RowIn {
    index: u64,
    point: u64,
    law: String,
    case: String,
    params: BTreeMap<String, f64>,
    outcome: RunOutcome,
    metrics: Option<MetricsIn>,
    metrics_after_t0: Option<MetricsIn>,
    log: Option<String>,
}

/// The main metrics, one column each: (key, label).
pub const METRICS: [(&str, &str); 7] = [
    ("rms_after_t0_rad", "RMS e after t0, sqrt(e1² + e2²) [rad]"),
    ("rms_e1_after_t0_rad", "RMS e joint 1 (A) after t0 [rad]"),
    ("rms_e2_after_t0_rad", "RMS e joint 2 (B) after t0 [rad]"),
    ("max_e_after_t0_rad", "max |e| after t0, both joints [rad]"),
    (
        "tv_u_after_t0_per_s",
        "TV(u) per s after t0, joints summed [V/s]",
    ),
    ("task_rms_after_t0_mm", "task-space RMS after t0 [mm]"),
    ("convergence_s", "convergence, slower joint, whole run [s]"),
];
/// The column the worst run and law against law are judged on.
pub const RMS: usize = 0;
/// The task-space column, and the convergence column (of the whole run).
pub(super) const TASK: usize = 5;
pub(super) const CONVERGENCE: usize = 6;

/// The main metrics of a row (NaN where it has none: no metrics, or never converged).
fn metric_columns(whole: Option<&MetricsIn>, after: Option<&MetricsIn>) -> [f64; METRICS.len()] {
    let mut m = [f64::NAN; METRICS.len()];
    if let Some(a) = after.filter(|a| a.joints.len() == 2) {
        let (e1, e2) = (a.joints[0].rms_rad, a.joints[1].rms_rad);
        m[0] = hil_analysis::metrics::combined_rms([e1, e2]);
        m[1] = e1;
        m[2] = e2;
        m[3] = a.joints[0].max_rad.max(a.joints[1].max_rad);
        m[4] = a.joints[0].tv_u_per_s + a.joints[1].tv_u_per_s;
        m[5] = a.task.rms_mm;
    }
    if let Some(w) = whole.filter(|w| w.joints.len() == 2) {
        if let (Some(c1), Some(c2)) = (w.joints[0].convergence_s, w.joints[1].convergence_s) {
            m[6] = c1.max(c2);
        }
    }
    m
}

/// The runs of a campaign, one entry per row in each column.
#[derive(Debug, Default)]
pub struct Runs {
    pub index: Vec<u64>,
    pub point: Vec<u64>,
    pub law: Vec<usize>,
    pub case: Vec<usize>,
    /// Each run's value of every axis, in the manifest's order.
    pub params: Vec<Vec<f64>>,
    pub outcome: Vec<RunOutcome>,
    pub metrics: Vec<[f64; METRICS.len()]>,
    /// Whether the row has metrics of the whole run, and after t0 (why a figure is missing).
    pub has_metrics: Vec<[bool; 2]>,
    /// The log of the worst run so far of each (law, case), by RMS after t0.
    pub(super) worst: HashMap<(usize, usize), (f64, usize, Option<String>)>,
}

/// A manifest and its rows.
#[derive(Debug)]
pub struct CampaignResults {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub runs: Runs,
}

fn position(list: &[String], name: &str) -> Option<usize> {
    list.iter().position(|x| x == name)
}

/// Read `dir`'s manifest and stream its rows; one clear error naming the file (and the line)
/// for anything missing or malformed.
pub fn load(dir: &Path) -> Result<CampaignResults> {
    let manifest_path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&manifest_path)
        .with_context(|| format!("cannot read {}", manifest_path.display()))?;
    let manifest: Manifest = serde_json::from_str(&text)
        .map_err(|e| anyhow!("{} line {}: {e}", manifest_path.display(), e.line()))?;
    let rows_path = dir.join(ROWS);
    let file = std::fs::File::open(&rows_path)
        .with_context(|| format!("cannot read {}", rows_path.display()))?;
    let mut runs = Runs::default();
    let mut seen = HashSet::new();
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let where_ = || format!("{} line {}", rows_path.display(), n + 1);
        let line = line.with_context(where_)?;
        if line.trim().is_empty() {
            continue;
        }
        let row: RowIn = serde_json::from_str(&line).map_err(|e| anyhow!("{}: {e}", where_()))?;
        let law = position(&manifest.laws, &row.law)
            .ok_or_else(|| anyhow!("{}: law '{}' is not in the manifest", where_(), row.law))?;
        let case = position(&manifest.cases, &row.case)
            .ok_or_else(|| anyhow!("{}: case '{}' is not in the manifest", where_(), row.case))?;
        let params = manifest
            .axes
            .iter()
            .map(|a| {
                row.params.get(&a.name).copied().ok_or_else(|| {
                    anyhow!("{}: params have no value for axis '{}'", where_(), a.name)
                })
            })
            .collect::<Result<Vec<f64>>>()?;
        if !seen.insert(row.index) {
            bail!("{}: run index {} appears twice", where_(), row.index);
        }
        let metrics = metric_columns(row.metrics.as_ref(), row.metrics_after_t0.as_ref());
        let k = runs.index.len();
        let worst = runs.worst.entry((law, case)).or_insert((f64::NAN, k, None));
        // NaN (no metrics) never wins against a figure, and any figure beats NaN.
        if metrics[RMS] > worst.0 || (worst.0.is_nan() && !metrics[RMS].is_nan()) || worst.1 == k {
            *worst = (metrics[RMS], k, row.log);
        }
        runs.index.push(row.index);
        runs.point.push(row.point);
        runs.law.push(law);
        runs.case.push(case);
        runs.params.push(params);
        runs.outcome.push(row.outcome);
        runs.metrics.push(metrics);
        runs.has_metrics
            .push([row.metrics.is_some(), row.metrics_after_t0.is_some()]);
    }
    if runs.index.is_empty() {
        bail!("{}: no runs", rows_path.display());
    }
    Ok(CampaignResults {
        dir: dir.to_owned(),
        manifest,
        runs,
    })
}
