//! `hil campaign report DIR`: what a campaign's result rows say, per law and case (outcomes,
//! the spread of the main metrics, the worst run), law against law per case, and plots over
//! the campaign's axes ([`crate::plots::campaign`]).
//!
//! The rows are streamed: each line of `rows.jsonl` is parsed into the few columns kept here
//! (a handful of numbers per run), so memory grows with the runs by tens of bytes each, never
//! by their JSON.

use crate::plots::campaign as report_plots;
use anyhow::{anyhow, bail, Context, Result};
use hil_analysis::stats::Spread;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt::Write as _;
use std::io::BufRead;
use std::path::{Path, PathBuf};

pub const MANIFEST: &str = "campaign.json";
pub const ROWS: &str = "rows.jsonl";

/// How an axis draws its values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AxisKind {
    Grid,
    Uniform,
    Normal,
    LogUniform,
}

/// An axis of the manifest, as far as the report needs it.
#[derive(Debug, Clone, Deserialize)]
#[serde(try_from = "ManifestAxis")]
pub struct Axis {
    pub name: String,
    pub kind: AxisKind,
}

/// An axis as the campaign writes it (`spec::Axis`): a grid, or a random draw.
#[derive(Debug, Deserialize)]
struct ManifestAxis {
    name: String,
    kind: String,
    draw: Option<String>,
}

impl TryFrom<ManifestAxis> for Axis {
    type Error = String;
    fn try_from(a: ManifestAxis) -> Result<Self, String> {
        let kind = match (a.kind.as_str(), a.draw.as_deref()) {
            ("grid", _) => AxisKind::Grid,
            ("random", Some("uniform")) => AxisKind::Uniform,
            ("random", Some("normal")) => AxisKind::Normal,
            ("random", Some("log-uniform")) => AxisKind::LogUniform,
            (k, d) => return Err(format!("axis {}: unknown kind {k} (draw {d:?})", a.name)),
        };
        Ok(Axis { name: a.name, kind })
    }
}

/// `campaign.json`, as far as the report needs it.
#[derive(Debug, Clone, Deserialize)]
pub struct Manifest {
    pub name: String,
    pub axes: Vec<Axis>,
    pub laws: Vec<String>,
    pub cases: Vec<String>,
    #[serde(rename = "total_runs")]
    pub runs: u64,
    pub t0_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize, Serialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Converged,
    NotConverged,
    SafetyStop,
    Error,
}

impl Outcome {
    const ALL: [Outcome; 4] = [
        Outcome::Converged,
        Outcome::NotConverged,
        Outcome::SafetyStop,
        Outcome::Error,
    ];

    fn label(self) -> &'static str {
        self.row().label()
    }

    /// The words of the progress line and of `hil campaign run`'s summary.
    fn words(self) -> &'static str {
        self.row().words()
    }

    fn row(self) -> super::rows::RunOutcome {
        use super::rows::RunOutcome as R;
        match self {
            Outcome::Converged => R::Converged,
            Outcome::NotConverged => R::NotConverged,
            Outcome::SafetyStop => R::SafetyStop,
            Outcome::Error => R::Error,
        }
    }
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
    outcome: Outcome,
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
const TASK: usize = 5;
const CONVERGENCE: usize = 6;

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
    pub outcome: Vec<Outcome>,
    pub metrics: Vec<[f64; METRICS.len()]>,
    /// Whether the row has metrics of the whole run, and after t0 (why a figure is missing).
    pub has_metrics: Vec<[bool; 2]>,
    /// The log of the worst run so far of each (law, case), by RMS after t0.
    worst: HashMap<(usize, usize), (f64, usize, Option<String>)>,
}

/// A manifest and its rows.
#[derive(Debug)]
pub struct Campaign {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub runs: Runs,
}

fn position(list: &[String], name: &str) -> Option<usize> {
    list.iter().position(|x| x == name)
}

/// Read `dir`'s manifest and stream its rows; one clear error naming the file (and the line)
/// for anything missing or malformed.
pub fn load(dir: &Path) -> Result<Campaign> {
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
    Ok(Campaign {
        dir: dir.to_owned(),
        manifest,
        runs,
    })
}

/// The worst run of a law and case.
#[derive(Debug, Clone, Serialize)]
pub struct Worst {
    pub index: u64,
    pub point: u64,
    pub outcome: Outcome,
    /// Its RMS after t0, sqrt(e1² + e2²), rad (null when no run of the group has metrics).
    pub rms_after_t0_rad: Option<f64>,
    pub params: BTreeMap<String, f64>,
    /// Its log, when the campaign kept it.
    pub log: Option<PathBuf>,
}

/// One law on one case.
#[derive(Debug, Clone, Serialize)]
pub struct Group {
    pub law: String,
    pub case: String,
    pub runs: usize,
    pub outcomes: BTreeMap<&'static str, usize>,
    /// Converged runs over all runs.
    pub success_rate: f64,
    /// Per metric key: its spread over the runs that have it.
    pub metrics: BTreeMap<&'static str, Spread>,
    /// Per metric key, the runs without it, by why (only the metrics some runs lack).
    pub missing: BTreeMap<&'static str, BTreeMap<&'static str, usize>>,
    pub worst: Worst,
}

/// One law against another on one case, over the points where both have an RMS after t0.
#[derive(Debug, Clone, Serialize)]
pub struct Versus {
    pub case: String,
    pub a: String,
    pub b: String,
    /// What is compared.
    pub on: &'static str,
    pub points: usize,
    pub a_better: usize,
    pub b_better: usize,
    pub ties: usize,
    /// Points left out: one of the two has no RMS after t0 there (an error, a stop before t0).
    pub left_out: usize,
    /// Of the points compared, those where one of the two runs (or both) did not converge:
    /// they are compared too, on their RMS, while the success rate counts them as failures.
    pub not_converged_points: usize,
}

impl Versus {
    pub fn a_share(&self) -> f64 {
        self.a_better as f64 / self.points.max(1) as f64
    }
    pub fn b_share(&self) -> f64 {
        self.b_better as f64 / self.points.max(1) as f64
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub campaign: String,
    pub rows: usize,
    /// The runs the manifest announced.
    pub planned_runs: u64,
    pub t0_s: f64,
    pub groups: Vec<Group>,
    pub law_vs_law: Vec<Versus>,
    pub plots: Vec<PathBuf>,
}

/// Per (case, point), each law's RMS after t0 (NaN where none).
pub fn rms_by_point(c: &Campaign, case: usize) -> BTreeMap<u64, Vec<f64>> {
    let r = &c.runs;
    let mut by_point: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for k in (0..r.index.len()).filter(|&k| r.case[k] == case) {
        by_point
            .entry(r.point[k])
            .or_insert_with(|| vec![f64::NAN; c.manifest.laws.len()])[r.law[k]] = r.metrics[k][RMS];
    }
    by_point
}

pub fn summarise(c: &Campaign) -> Summary {
    let (m, r) = (&c.manifest, &c.runs);
    let mut groups = vec![];
    for case in 0..m.cases.len() {
        for law in 0..m.laws.len() {
            let rows: Vec<usize> = (0..r.index.len())
                .filter(|&k| r.law[k] == law && r.case[k] == case)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let mut outcomes: BTreeMap<&'static str, usize> =
                Outcome::ALL.iter().map(|o| (o.label(), 0)).collect();
            for &k in &rows {
                *outcomes.entry(r.outcome[k].label()).or_default() += 1;
            }
            let metrics = METRICS
                .iter()
                .enumerate()
                .map(|(i, (key, _))| {
                    let v: Vec<f64> = rows
                        .iter()
                        .map(|&k| r.metrics[k][i])
                        .filter(|x| !x.is_nan())
                        .collect();
                    (*key, Spread::of(&v))
                })
                .collect();
            let missing = METRICS
                .iter()
                .enumerate()
                .filter_map(|(i, (key, _))| {
                    let mut why: BTreeMap<&'static str, usize> = BTreeMap::new();
                    for &k in rows.iter().filter(|&&k| r.metrics[k][i].is_nan()) {
                        *why.entry(missing_reason(i, r.has_metrics[k], r.outcome[k]))
                            .or_default() += 1;
                    }
                    (!why.is_empty()).then_some((*key, why))
                })
                .collect();
            let (rms, k, log) = r.worst[&(law, case)].clone();
            let worst = Worst {
                index: r.index[k],
                point: r.point[k],
                outcome: r.outcome[k],
                rms_after_t0_rad: (!rms.is_nan()).then_some(rms),
                params: m
                    .axes
                    .iter()
                    .zip(&r.params[k])
                    .map(|(a, v)| (a.name.clone(), *v))
                    .collect(),
                log: log.map(|l| c.dir.join(l)),
            };
            groups.push(Group {
                law: m.laws[law].clone(),
                case: m.cases[case].clone(),
                runs: rows.len(),
                success_rate: outcomes["converged"] as f64 / rows.len() as f64,
                outcomes,
                metrics,
                missing,
                worst,
            });
        }
    }
    let mut law_vs_law = vec![];
    for case in 0..m.cases.len() {
        let by_point = rms_by_point(c, case);
        let unconverged: HashSet<(u64, usize)> = (0..r.index.len())
            .filter(|&k| r.case[k] == case && r.outcome[k] != Outcome::Converged)
            .map(|k| (r.point[k], r.law[k]))
            .collect();
        if by_point.is_empty() {
            continue;
        }
        for a in 0..m.laws.len() {
            for b in a + 1..m.laws.len() {
                let mut v = Versus {
                    case: m.cases[case].clone(),
                    a: m.laws[a].clone(),
                    b: m.laws[b].clone(),
                    on: "RMS after t0, sqrt(e1² + e2²)",
                    points: 0,
                    a_better: 0,
                    b_better: 0,
                    ties: 0,
                    left_out: 0,
                    not_converged_points: 0,
                };
                for (point, laws) in &by_point {
                    let (x, y) = (laws[a], laws[b]);
                    if x.is_nan() || y.is_nan() {
                        v.left_out += 1;
                        continue;
                    }
                    v.points += 1;
                    if unconverged.contains(&(*point, a)) || unconverged.contains(&(*point, b)) {
                        v.not_converged_points += 1;
                    }
                    match x.total_cmp(&y) {
                        std::cmp::Ordering::Less => v.a_better += 1,
                        std::cmp::Ordering::Greater => v.b_better += 1,
                        std::cmp::Ordering::Equal => v.ties += 1,
                    }
                }
                law_vs_law.push(v);
            }
        }
    }
    Summary {
        campaign: m.name.clone(),
        rows: r.index.len(),
        planned_runs: m.runs,
        t0_s: m.t0_s,
        groups,
        law_vs_law,
        plots: vec![],
    }
}

/// Why run metric `i` is missing from a row: the run has no metrics at all (it ended before
/// t0, or in an error), or that one figure could not be computed.
fn missing_reason(i: usize, [whole, after]: [bool; 2], outcome: Outcome) -> &'static str {
    let has = if i == CONVERGENCE { whole } else { after };
    match (has, i) {
        (false, CONVERGENCE) => "no metrics (an error)",
        (false, _) if outcome == Outcome::Error => "no metrics after t0 (an error)",
        (false, _) => "no metrics after t0 (the run stopped before t0)",
        (true, CONVERGENCE) => "a joint never converged",
        (true, TASK) => {
            "no task-space figure (the pose left the linkage's workspace, where the forward kinematics have no solution)"
        }
        (true, _) => "not computable",
    }
}

fn fmt(x: f64) -> String {
    if x == 0.0 || (1e-3..1e4).contains(&x.abs()) {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}

pub fn render(s: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "campaign {}: {} runs of {} planned; metrics after t0 = {} s",
        s.campaign, s.rows, s.planned_runs, s.t0_s
    );
    for g in &s.groups {
        let counts: Vec<String> = Outcome::ALL
            .iter()
            .map(|o| format!("{} {}", g.outcomes[o.label()], o.words()))
            .collect();
        let _ = writeln!(
            out,
            "\n{} on {}: {} runs, success rate {:.1} % converged ({})",
            g.law,
            g.case,
            g.runs,
            g.success_rate * 100.0,
            counts.join(", ")
        );
        let _ = writeln!(
            out,
            "  {:<46}{:>7}{:>11}{:>11}{:>11}{:>11}",
            "", "n", "p5", "p50", "p95", "max"
        );
        for (key, label) in METRICS {
            let sp = g.metrics[key];
            if sp.n == 0 {
                let _ = writeln!(out, "  {label:<46}{:>7}  none", 0);
                continue;
            }
            let _ = writeln!(
                out,
                "  {label:<46}{:>7}{:>11}{:>11}{:>11}{:>11}",
                sp.n,
                fmt(sp.p5),
                fmt(sp.p50),
                fmt(sp.p95),
                fmt(sp.max)
            );
        }
        for (key, label) in METRICS {
            if let Some(why) = g.missing.get(key) {
                let parts: Vec<String> = why.iter().map(|(w, n)| format!("{n} {w}")).collect();
                let _ = writeln!(
                    out,
                    "  {label}: {} of {} runs without it: {}",
                    why.values().sum::<usize>(),
                    g.runs,
                    parts.join(", ")
                );
            }
        }
        let w = &g.worst;
        let params: Vec<String> = w
            .params
            .iter()
            .map(|(k, v)| format!("{k} = {}", super::spec::show(*v)))
            .collect();
        let _ = writeln!(
            out,
            "  worst run (by RMS after t0): #{} (point {}), {}, RMS {}{}{}",
            w.index,
            w.point,
            w.outcome.words(),
            w.rms_after_t0_rad.map_or("none".into(), fmt),
            if params.is_empty() {
                String::new()
            } else {
                format!(", {}", params.join(", "))
            },
            w.log.as_ref().map_or(", log not kept".into(), |l| format!(
                ", log {}",
                l.display()
            ))
        );
    }
    if !s.law_vs_law.is_empty() {
        let _ = writeln!(
            out,
            "\nlaw against law, per point: better = the lower RMS after t0 with both joints combined as sqrt(e1² + e2²), at the same point; every run with that figure is compared, converged or not (the success rate above counts only converged runs):"
        );
        for v in &s.law_vs_law {
            let _ = writeln!(
                out,
                "  {}: {} better than {} in {:.0} % of {} points, {} better in {:.0} %{}{}{}",
                v.case,
                v.a,
                v.b,
                v.a_share() * 100.0,
                v.points,
                v.b,
                v.b_share() * 100.0,
                if v.ties > 0 {
                    format!(", {} ties", v.ties)
                } else {
                    String::new()
                },
                if v.not_converged_points > 0 {
                    format!(
                        "; at {} of these points one of the two did not converge",
                        v.not_converged_points
                    )
                } else {
                    String::new()
                },
                if v.left_out > 0 {
                    format!(
                        " ({} point(s) without the figure for one of them left out)",
                        v.left_out
                    )
                } else {
                    String::new()
                }
            );
        }
    }
    if !s.plots.is_empty() {
        let dir = s.plots[0].parent().unwrap_or(Path::new("."));
        let _ = writeln!(out, "\n{} plots in {}", s.plots.len(), dir.display());
    }
    out
}

/// `hil campaign report DIR [--out PLOTS_DIR] [--json]`: the tables on stdout (as text, or
/// one JSON object), the plots into `out` (default DIR/report/). Exit status 0.
pub fn report(dir: &Path, out: Option<&Path>, json: bool) -> Result<i32> {
    let campaign = load(dir)?;
    let mut summary = summarise(&campaign);
    let plots_dir = out.map_or_else(|| dir.join("report"), Path::to_owned);
    summary.plots = report_plots::write_all(&campaign, &plots_dir)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", render(&summary));
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_analysis::metrics::{
        BusErrors, BusLoad, JointMetrics, RunMetrics, TaskMetrics, TimingMetrics,
    };
    use hil_analysis::stats::Percentiles;
    use serde_json::json;

    /// A `hil report --json` object with these figures (the rest zero).
    fn metrics(rms: [f64; 2], convergence: [Option<f64>; 2]) -> serde_json::Value {
        let joint = |j: usize| JointMetrics {
            rms_rad: rms[j],
            max_rad: 3.0 * rms[j],
            convergence_s: convergence[j],
            converged_before_t0: false,
            disturbance_s: None,
            recovery_s: None,
            reaching_s: None,
            tv_u_per_s: 100.0 * rms[j],
            hf_u_rms_v: 0.0,
            hf_u_energy_v2s: 0.0,
            s_zero_crossings_per_s: 0.0,
            saturation_duty: 0.0,
        };
        serde_json::to_value(RunMetrics {
            scenario: "case3".into(),
            law: "HSF-SMC".into(),
            params: "table1".into(),
            cycles: 10_000,
            duration_s: 10.0,
            t0_s: 1.0,
            joints: vec![joint(0), joint(1)],
            task: TaskMetrics {
                rms_mm: 1e3 * rms[0],
                max_mm: 0.0,
                rms_in: 0.0,
                max_in: 0.0,
            },
            frames: BTreeMap::new(),
            timing: TimingMetrics {
                mode: "lockstep".into(),
                period_jitter_us: Percentiles::default(),
                latency_us: Percentiles::default(),
                sync_to_feedback_us: Percentiles::default(),
                deadline_misses: 0,
                cycles_skipped: 0,
            },
            bus_load: BusLoad {
                bitrate: 1e6,
                unstuffed_percent: 0.0,
                worst_case_percent: 0.0,
            },
            bus_errors: BusErrors::default(),
            recovered_from_truncated_log: false,
        })
        .unwrap()
    }

    /// One synthetic run.
    struct Run {
        point: u64,
        law: &'static str,
        params: Vec<(&'static str, f64)>,
        outcome: &'static str,
        rms: Option<[f64; 2]>,
        convergence: [Option<f64>; 2],
        log: Option<String>,
    }

    fn write_campaign(dir: &Path, axes: serde_json::Value, runs: &[Run]) {
        let manifest = json!({
            "name": "synthetic", "source": "name = \"synthetic\"\n", "axes": axes,
            "laws": ["HSF-SMC", "SMC"], "cases": ["case3"], "total_runs": runs.len(), "t0_s": 1.0,
        });
        std::fs::write(dir.join(MANIFEST), manifest.to_string()).unwrap();
        let mut rows = String::new();
        for (index, r) in runs.iter().enumerate() {
            let params: serde_json::Map<String, serde_json::Value> = r
                .params
                .iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
            let row = json!({
                "index": index, "point": r.point, "law": r.law, "case": "case3",
                "params": params, "outcome": r.outcome,
                "reason": if r.outcome == "error" { json!("the emulator died") } else { json!(null) },
                "metrics": r.rms.map(|e| metrics(e, r.convergence)),
                "metrics_after_t0": r.rms.map(|e| metrics(e, r.convergence)),
                "log": r.log, "wall_s": 0.5,
            });
            rows.push_str(&row.to_string());
            rows.push('\n');
        }
        std::fs::write(dir.join(ROWS), rows).unwrap();
    }

    /// Nearest rank, from its definition: the value at round((n − 1)·p) in order.
    fn nearest_rank(values: &[f64], p: f64) -> f64 {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * p).round() as usize]
    }

    /// A 3 × 4 grid: HSF-SMC's error grows with the pulse, SMC's with Km; SMC fails to
    /// converge at the largest Km, and one SMC run is an error without metrics.
    fn grid_runs() -> Vec<Run> {
        let kms = [1.2, 1.53, 1.9];
        let volts = [0.1, 0.2, 0.3, 0.4];
        let mut runs = vec![];
        let mut point = 0;
        for (i, &km) in kms.iter().enumerate() {
            for (j, &v) in volts.iter().enumerate() {
                let params = vec![("plant.axis1.km", km), ("case3.pulse.volts", v)];
                let hsf = [0.002 + 0.004 * v, 0.001 + 0.0001 * i as f64];
                let smc = [0.001 + 0.002 * i as f64 + 0.0001 * j as f64, 0.0015];
                let error = i == 1 && j == 2;
                runs.push(Run {
                    point,
                    law: "HSF-SMC",
                    params: params.clone(),
                    outcome: "converged",
                    rms: Some(hsf),
                    convergence: [Some(0.2 + v), Some(0.3)],
                    log: (point == 11).then(|| "logs/run-22.mcap".to_owned()),
                });
                runs.push(Run {
                    point,
                    law: "SMC",
                    params,
                    outcome: if error {
                        "error"
                    } else if i == 2 {
                        "not_converged"
                    } else {
                        "converged"
                    },
                    rms: (!error).then_some(smc),
                    convergence: [(i < 2).then_some(0.5), Some(0.4)],
                    log: None,
                });
                point += 1;
            }
        }
        runs
    }

    #[test]
    fn a_grid_campaign_gives_its_percentiles_success_rates_win_shares_and_plots() {
        let dir = tempfile::tempdir().unwrap();
        let runs = grid_runs();
        let axes = json!([
            {"name": "plant.axis1.km", "kind": "grid", "values": [1.2, 1.53, 1.9]},
            {"name": "case3.pulse.volts", "kind": "grid", "values": [0.1, 0.2, 0.3, 0.4]},
        ]);
        write_campaign(dir.path(), axes, &runs);
        let c = load(dir.path()).unwrap();
        let s = summarise(&c);
        assert_eq!(s.rows, runs.len());
        for law in ["HSF-SMC", "SMC"] {
            let mine: Vec<&Run> = runs.iter().filter(|r| r.law == law).collect();
            let g = s.groups.iter().find(|g| g.law == law).unwrap();
            let converged = mine.iter().filter(|r| r.outcome == "converged").count();
            assert_eq!(g.runs, mine.len());
            assert_eq!(g.outcomes["converged"], converged);
            assert_eq!(g.success_rate, converged as f64 / mine.len() as f64);
            let with: Vec<[f64; 2]> = mine.iter().filter_map(|r| r.rms).collect();
            let check = |key: &str, values: Vec<f64>| {
                let sp = g.metrics[key];
                assert_eq!(sp.n, values.len(), "{law} {key}");
                for (p, got) in [(0.05, sp.p5), (0.5, sp.p50), (0.95, sp.p95), (1.0, sp.max)] {
                    // The JSON reader may round the last bit.
                    let want = nearest_rank(&values, p);
                    assert!(
                        (got - want).abs() <= 1e-12 * want.abs(),
                        "{law} {key} p{p}: {got} vs {want}"
                    );
                }
            };
            check("rms_e1_after_t0_rad", with.iter().map(|e| e[0]).collect());
            check("rms_e2_after_t0_rad", with.iter().map(|e| e[1]).collect());
            check(
                "rms_after_t0_rad",
                with.iter()
                    .map(|e| (e[0] * e[0] + e[1] * e[1]).sqrt())
                    .collect(),
            );
            check(
                "max_e_after_t0_rad",
                with.iter().map(|e| 3.0 * e[0].max(e[1])).collect(),
            );
            check(
                "tv_u_after_t0_per_s",
                with.iter().map(|e| 100.0 * e[0] + 100.0 * e[1]).collect(),
            );
            check(
                "task_rms_after_t0_mm",
                with.iter().map(|e| 1e3 * e[0]).collect(),
            );
            check(
                "convergence_s",
                mine.iter()
                    .filter(|r| r.rms.is_some())
                    .filter_map(|r| Some(r.convergence[0]?.max(r.convergence[1]?)))
                    .collect(),
            );
            // The worst run: the largest combined RMS.
            let (worst_index, worst) = runs
                .iter()
                .enumerate()
                .filter(|(_, r)| r.law == law && r.rms.is_some())
                .max_by(|a, b| {
                    let h = |r: &Run| r.rms.map(|e| e[0].hypot(e[1])).unwrap();
                    h(a.1).total_cmp(&h(b.1))
                })
                .unwrap();
            assert_eq!(g.worst.index, worst_index as u64, "{law}");
            assert_eq!(g.worst.params["plant.axis1.km"], worst.params[0].1);
            assert_eq!(g.worst.log, worst.log.as_ref().map(|l| dir.path().join(l)));
        }
        // HSF-SMC's worst is point 11 (the largest pulse and Km), whose log was kept.
        let hsf = s.groups.iter().find(|g| g.law == "HSF-SMC").unwrap();
        assert_eq!(hsf.worst.point, 11);
        assert!(hsf.worst.log.is_some());
        // Law against law: per point, from the written figures.
        let v = &s.law_vs_law[0];
        let (mut a, mut b, mut out) = (0, 0, 0);
        for p in 0..12 {
            let fig = |law: &str| {
                runs.iter()
                    .find(|r| r.point == p && r.law == law)
                    .and_then(|r| r.rms)
                    .map(|e| e[0].hypot(e[1]))
            };
            match (fig("HSF-SMC"), fig("SMC")) {
                (Some(x), Some(y)) if x < y => a += 1,
                (Some(x), Some(y)) if x > y => b += 1,
                (Some(_), Some(_)) => {}
                _ => out += 1,
            }
        }
        assert!(a > 0 && b > 0, "the data must favour each law somewhere");
        assert_eq!(
            (
                v.a.as_str(),
                v.b.as_str(),
                v.a_better,
                v.b_better,
                v.left_out
            ),
            ("HSF-SMC", "SMC", a, b, out)
        );
        assert_eq!(v.points, 12 - out);
        let text = render(&s);
        let line = format!(
            "HSF-SMC better than SMC in {:.0} % of {} points",
            100.0 * a as f64 / (12 - out) as f64,
            12 - out
        );
        assert!(text.contains(&line), "{text}");
        assert!(text.contains("sqrt(e1² + e2²)"));
        // What "better" compares, and how the runs that did not converge count in it.
        assert!(
            text.contains("better = the lower RMS after t0")
                && text.contains(
                    "converged or not (the success rate above counts only converged runs)"
                ),
            "{text}"
        );
        let unconverged_compared = (0..12)
            .filter(|&p| {
                let smc = runs
                    .iter()
                    .find(|r| r.point == p && r.law == "SMC")
                    .unwrap();
                smc.outcome == "not_converged" && smc.rms.is_some()
            })
            .count();
        assert_eq!(v.not_converged_points, unconverged_compared);
        assert!(
            text.contains(&format!(
                "; at {unconverged_compared} of these points one of the two did not converge"
            )),
            "{text}"
        );
        // The same words for the outcomes as the progress line, and why figures are missing.
        assert!(
            text.contains("SMC on case3: 12 runs, success rate 58.3 % converged (7 converged, 4 not converged, 0 safety stop, 1 failed (a process, log or configuration error))"),
            "{text}"
        );
        let smc = s.groups.iter().find(|g| g.law == "SMC").unwrap();
        assert_eq!(
            smc.missing["rms_after_t0_rad"],
            BTreeMap::from([("no metrics after t0 (an error)", 1)])
        );
        assert_eq!(
            smc.missing["convergence_s"],
            BTreeMap::from([("a joint never converged", 4), ("no metrics (an error)", 1)])
        );
        assert!(
            text.contains("  convergence, slower joint, whole run [s]: 5 of 12 runs without it: 4 a joint never converged, 1 no metrics (an error)"),
            "{text}"
        );
        // The plots, into DIR/report/ by default.
        assert_eq!(report(dir.path(), None, false).unwrap(), 0);
        let plots = dir.path().join("report");
        for name in [
            "metrics_vs_plant_axis1_km_case3",
            "metrics_vs_case3_pulse_volts_case3",
            "rms_plant_axis1_km_case3_pulse_volts_case3",
            "beats_hsf_smc_vs_smc_plant_axis1_km_case3_pulse_volts_case3",
        ] {
            for ext in ["png", "svg"] {
                let f = plots.join(format!("{name}.{ext}"));
                let size = std::fs::metadata(&f).map(|m| m.len()).unwrap_or(0);
                assert!(size > 5000, "{} has {size} bytes", f.display());
            }
        }
    }

    #[test]
    fn random_axes_get_scatter_maps_and_the_json_has_the_tables() {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = vec![];
        for p in 0..30u64 {
            let km = 1.2 + 0.7 * ((p * 7) % 30) as f64 / 30.0;
            let tm = 0.02 * (1.0 + ((p * 11) % 30) as f64 / 15.0);
            for (law, e) in [("HSF-SMC", 0.002 * km), ("SMC", 0.3 * tm)] {
                runs.push(Run {
                    point: p,
                    law,
                    params: vec![("plant.axis1.km", km), ("plant.axis1.tm", tm)],
                    outcome: "converged",
                    rms: Some([e, e]),
                    convergence: [Some(0.3), Some(0.3)],
                    log: None,
                });
            }
        }
        let axes = json!([
            {"name": "plant.axis1.km", "kind": "random", "draw": "uniform", "low": 1.2, "high": 1.9, "samples": 30, "seed": 1},
            {"name": "plant.axis1.tm", "kind": "random", "draw": "log-uniform", "low": 0.02, "high": 0.06, "samples": 30, "seed": 2},
        ]);
        write_campaign(dir.path(), axes, &runs);
        let out = dir.path().join("elsewhere");
        assert_eq!(report(dir.path(), Some(&out), true).unwrap(), 0);
        let c = load(dir.path()).unwrap();
        let v = serde_json::to_value(summarise(&c)).unwrap();
        let wins = runs
            .chunks(2)
            .filter(|pair| pair[0].rms.unwrap()[0] < pair[1].rms.unwrap()[0])
            .count();
        assert_eq!(v["law_vs_law"][0]["a_better"], json!(wins));
        assert_eq!(v["law_vs_law"][0]["points"], json!(30));
        assert_eq!(v["groups"][0]["success_rate"], json!(1.0));
        assert_eq!(
            v["groups"][1]["metrics"]["rms_e1_after_t0_rad"]["n"],
            json!(30)
        );
        for name in [
            "metrics_vs_plant_axis1_tm_case3.png",
            "rms_plant_axis1_km_plant_axis1_tm_case3.svg",
            "beats_hsf_smc_vs_smc_plant_axis1_km_plant_axis1_tm_case3.png",
        ] {
            let size = std::fs::metadata(out.join(name))
                .map(|m| m.len())
                .unwrap_or(0);
            assert!(size > 5000, "{name} has {size} bytes");
        }
    }

    #[test]
    fn missing_or_malformed_files_get_one_clear_error_naming_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let err = |d: &Path| format!("{:#}", load(d).unwrap_err());
        assert!(
            err(dir.path()).contains("campaign.json"),
            "{}",
            err(dir.path())
        );
        let axes = json!([{"name": "plant.axis1.km", "kind": "grid", "values": [1.5]}]);
        let run = |law: &'static str| Run {
            point: 0,
            law,
            params: vec![("plant.axis1.km", 1.5)],
            outcome: "converged",
            rms: Some([0.01, 0.01]),
            convergence: [None, None],
            log: None,
        };
        write_campaign(dir.path(), axes, &[run("SMC"), run("HSF-SMC")]);
        std::fs::remove_file(dir.path().join(ROWS)).unwrap();
        let e = err(dir.path());
        assert!(e.contains("cannot read") && e.contains("rows.jsonl"), "{e}");
        let good = json!({"index": 0, "point": 0, "law": "SMC", "case": "case3",
            "params": {"plant.axis1.km": 1.5}, "outcome": "converged", "reason": null,
            "metrics": null, "metrics_after_t0": null, "log": null, "wall_s": 1.0});
        let cases = [
            ("{\"index\": 1, \"point\":", "line 2"),
            ("{\"index\": 1, \"point\": 0, \"law\": \"SMC\"}", "line 2"),
            (
                &good
                    .to_string()
                    .replace("\"SMC\"", "\"PID\"")
                    .replace("\"index\":0", "\"index\":1"),
                "law 'PID'",
            ),
            (&good.to_string(), "run index 0 appears twice"),
            (
                &good
                    .to_string()
                    .replace("plant.axis1.km", "plant.axis2.km")
                    .replace("\"index\":0", "\"index\":1"),
                "no value for axis 'plant.axis1.km'",
            ),
        ];
        for (second, expected) in cases {
            std::fs::write(dir.path().join(ROWS), format!("{good}\n{second}\n")).unwrap();
            let e = err(dir.path());
            assert!(
                e.contains("rows.jsonl line 2") && e.contains(expected),
                "{second}: {e}"
            );
            assert_eq!(e.lines().count(), 1, "{e}");
        }
    }
}
