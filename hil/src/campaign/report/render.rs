//! The summary as people read it.

use super::load::METRICS;
use super::summary::Summary;
use crate::campaign::rows::RunOutcome;
use std::fmt::Write as _;
use std::path::Path;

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
        let counts: Vec<String> = RunOutcome::ALL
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
            .map(|(k, v)| format!("{k} = {}", crate::campaign::spec::show(*v)))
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
