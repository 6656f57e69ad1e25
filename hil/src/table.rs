//! The comparison table of `hil run` and `hil compare`, laid out like the paper's Table 3:
//! rows per case and error, columns per law.

use crate::metrics::RunMetrics;
use std::fmt::Write;

/// The paper's hardware results (Table 3, RMS of the joint errors, rad). Its e1 is the joint
/// with the large initial error: joint 2 (the servo at B) in this harness's convention.
pub const PAPER_TABLE3: [(&str, [f64; 4]); 3] = [
    ("case1", [0.0177, 0.0305, 0.0032, 0.0034]),
    ("case2", [0.0272, 0.0472, 0.0038, 0.0039]),
    ("case3", [0.0272, 0.0478, 0.0047, 0.0196]),
];

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("never".into(), |x| format!("{x:.digits$}"))
}

/// Render the table for runs (each with its case name and law label).
pub fn render(runs: &[&RunMetrics]) -> String {
    let mut laws: Vec<&str> = vec![];
    let mut cases: Vec<&str> = vec![];
    for r in runs {
        if !laws.contains(&r.law.as_str()) {
            laws.push(&r.law);
        }
        if !cases.contains(&r.scenario.as_str()) {
            cases.push(&r.scenario);
        }
    }
    let w = 44;
    let cw = 19;
    let mut out = String::new();
    let _ = write!(out, "{:<w$}", "");
    for l in &laws {
        let _ = write!(out, "{l:>cw$}");
    }
    out.push('\n');
    let find = |case: &str, law: &str| runs.iter().find(|r| r.scenario == case && r.law == law);
    type Row = (&'static str, fn(&RunMetrics) -> String);
    let rows: [Row; 9] = [
        ("RMS e, joint 2 (B) [rad] (paper's e1)", |m| {
            format!("{:.5}", m.joints[1].rms_rad)
        }),
        ("RMS e, joint 1 (A) [rad] (paper's e2)", |m| {
            format!("{:.5}", m.joints[0].rms_rad)
        }),
        ("max |e|, joint 2 / joint 1 [rad]", |m| {
            format!("{:.4}/{:.4}", m.joints[1].max_rad, m.joints[0].max_rad)
        }),
        ("convergence, joint 2 [s]", |m| {
            fmt_opt(m.joints[1].convergence_s, 3)
        }),
        ("convergence, joint 1 [s]", |m| {
            fmt_opt(m.joints[0].convergence_s, 3)
        }),
        ("TV(u) per s, joint 2 / joint 1 [V/s]", |m| {
            format!(
                "{:.1}/{:.1}",
                m.joints[1].tv_u_per_s, m.joints[0].tv_u_per_s
            )
        }),
        ("S zero crossings per s, joint 2", |m| {
            format!("{:.1}", m.joints[1].s_zero_crossings_per_s)
        }),
        ("task-space RMS / max error [mm]", |m| {
            format!("{:.3}/{:.3}", m.task.rms_mm, m.task.max_mm)
        }),
        ("frames sent / missing / rejected", |m| {
            let sent: u64 = m
                .frames
                .iter()
                .filter(|(k, _)| k.starts_with("sent."))
                .map(|(_, v)| v)
                .sum();
            let rejected: u64 = m
                .frames
                .iter()
                .filter(|(k, _)| k.starts_with("rejected."))
                .map(|(_, v)| v)
                .sum();
            format!(
                "{sent}/{}/{rejected}",
                m.frames.get("feedback_missing").copied().unwrap_or(0)
            )
        }),
    ];
    for case in &cases {
        let _ = writeln!(out, "{case}");
        for (name, f) in rows.iter() {
            let _ = write!(out, "  {name:<width$}", width = w - 2);
            for l in &laws {
                let cell = find(case, l).map_or("-".to_owned(), |m| f(m));
                let _ = write!(out, "{cell:>cw$}");
            }
            out.push('\n');
        }
        if let Some((_, p)) = PAPER_TABLE3.iter().find(|(c, _)| c == case) {
            let _ = writeln!(
                out,
                "  {:<width$}  HSF-SMC e1 {:.4}, e2 {:.4}; SMC e1 {:.4}, e2 {:.4}",
                "paper, hardware (Table 3) [rad]",
                p[0],
                p[2],
                p[1],
                p[3],
                width = w - 2
            );
        }
    }
    out
}
