//! What the rows say: per law and case the outcomes, the spread of each metric and the worst
//! run; law against law per case.

use super::load::{CampaignResults, CONVERGENCE, METRICS, RMS, TASK};
use crate::campaign::rows::RunOutcome;
use hil_analysis::stats::Spread;
use serde::Serialize;
use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;

/// The worst run of a law and case.
#[derive(Debug, Clone, Serialize)]
pub struct Worst {
    pub index: u64,
    pub point: u64,
    pub outcome: RunOutcome,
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
pub fn rms_by_point(c: &CampaignResults, case: usize) -> BTreeMap<u64, Vec<f64>> {
    let r = &c.runs;
    let mut by_point: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for k in (0..r.index.len()).filter(|&k| r.case[k] == case) {
        by_point
            .entry(r.point[k])
            .or_insert_with(|| vec![f64::NAN; c.manifest.laws.len()])[r.law[k]] = r.metrics[k][RMS];
    }
    by_point
}

pub fn summarise(c: &CampaignResults) -> Summary {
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
                RunOutcome::ALL.iter().map(|o| (o.label(), 0)).collect();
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
            .filter(|&k| r.case[k] == case && r.outcome[k] != RunOutcome::Converged)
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
fn missing_reason(i: usize, [whole, after]: [bool; 2], outcome: RunOutcome) -> &'static str {
    let has = if i == CONVERGENCE { whole } else { after };
    match (has, i) {
        (false, CONVERGENCE) => "no metrics (an error)",
        (false, _) if outcome == RunOutcome::Error => "no metrics after t0 (an error)",
        (false, _) => "no metrics after t0 (the run stopped before t0)",
        (true, CONVERGENCE) => "a joint never converged",
        (true, TASK) => {
            "no task-space figure (the pose left the linkage's workspace, where the forward kinematics have no solution)"
        }
        (true, _) => "not computable",
    }
}
