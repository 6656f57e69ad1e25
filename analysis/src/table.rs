//! The comparison table of `hil run` and `hil compare`, laid out like the paper's Table 3:
//! rows per case and error, columns per law.

use crate::metrics::{JointMetrics, RunMetrics};
use std::fmt::Write;

/// The paper's hardware results (Table 3, RMS of the joint errors, rad). Its e1 is the joint
/// with the large initial error: joint 2 (the servo at B) in this harness's convention.
pub const PAPER_TABLE3: [(&str, [f64; 4]); 3] = [
    ("case1", [0.0177, 0.0305, 0.0032, 0.0034]),
    ("case2", [0.0272, 0.0472, 0.0038, 0.0039]),
    ("case3", [0.0272, 0.0478, 0.0047, 0.0196]),
];

/// A number, or "n/a" when the run has none (NaN: no samples of that signal).
pub fn num(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        NA.into()
    }
}

/// What a table prints for a figure the run does not have.
pub const NA: &str = "n/a";

/// Why the task-space error can be n/a.
pub const TASK_NA: &str =
    "n/a: no reference in task space (an open-loop excitation drives the joints, no path)";

/// A convergence time as the tables print it: seconds, "before t0" when the joint was within
/// the band from the start of the analysed window, "never".
pub fn convergence_cell(j: &JointMetrics) -> String {
    match j.convergence_s {
        _ if j.converged_before_t0 => "before t0".into(),
        Some(v) => format!("{v:.3}"),
        None => "never".into(),
    }
}

/// A recovery time: seconds after the disturbance, "never", or "-" without a disturbance.
pub fn recovery_cell(j: &JointMetrics) -> String {
    match (j.disturbance_s, j.recovery_s) {
        (None, _) => "-".into(),
        (Some(_), Some(r)) => format!("{r:.3}"),
        (Some(_), None) => "never".into(),
    }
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
    // Wide enough for the longest row name, that of the recovery after a disturbance.
    let any_disturbance = runs
        .iter()
        .any(|r| r.joints.iter().any(|j| j.disturbance_s.is_some()));
    let w = if any_disturbance { 52 } else { 44 };
    let cw = 19;
    let mut out = String::new();
    let _ = write!(out, "{:<w$}", "");
    for l in &laws {
        let _ = write!(out, "{l:>cw$}");
    }
    out.push('\n');
    let find = |case: &str, law: &str| runs.iter().find(|r| r.scenario == case && r.law == law);
    type Cell = Box<dyn Fn(&RunMetrics) -> String>;
    let mut task_na = false;
    for case in &cases {
        let in_case: Vec<&&RunMetrics> = runs.iter().filter(|r| r.scenario == *case).collect();
        // The first disturbance of the case (every law sees the scenario's).
        let onset = in_case
            .iter()
            .flat_map(|r| r.joints.iter().filter_map(|j| j.disturbance_s))
            .min_by(f64::total_cmp);
        let before = if onset.is_some() {
            " before the disturbance"
        } else {
            ""
        };
        let head: [(String, Cell); 5] = [
            (
                "RMS e, joint 2 (B) [rad] (paper's e1)".into(),
                Box::new(|m: &RunMetrics| num(m.joints[1].rms_rad, 5)),
            ),
            (
                "RMS e, joint 1 (A) [rad] (paper's e2)".into(),
                Box::new(|m: &RunMetrics| num(m.joints[0].rms_rad, 5)),
            ),
            (
                "max |e|, joint 2 / joint 1 [rad]".into(),
                Box::new(|m: &RunMetrics| {
                    format!(
                        "{}/{}",
                        num(m.joints[1].max_rad, 4),
                        num(m.joints[0].max_rad, 4)
                    )
                }),
            ),
            (
                format!("convergence{before}, joint 2 [s]"),
                Box::new(|m: &RunMetrics| convergence_cell(&m.joints[1])),
            ),
            (
                format!("convergence{before}, joint 1 [s]"),
                Box::new(|m: &RunMetrics| convergence_cell(&m.joints[0])),
            ),
        ];
        let mut rows = Vec::from(head);
        if let Some(d) = onset {
            rows.push((
                format!("recovery after it ({d} s), joint 2 [s]"),
                Box::new(|m: &RunMetrics| recovery_cell(&m.joints[1])),
            ));
            rows.push((
                format!("recovery after it ({d} s), joint 1 [s]"),
                Box::new(|m: &RunMetrics| recovery_cell(&m.joints[0])),
            ));
        }
        let tail: [(String, Cell); 4] = [
            (
                "TV(u) per s, joint 2 / joint 1 [V/s]".into(),
                Box::new(|m: &RunMetrics| {
                    format!(
                        "{}/{}",
                        num(m.joints[1].tv_u_per_s, 1),
                        num(m.joints[0].tv_u_per_s, 1)
                    )
                }),
            ),
            (
                "S zero crossings per s, joint 2".into(),
                Box::new(|m: &RunMetrics| num(m.joints[1].s_zero_crossings_per_s, 1)),
            ),
            (
                "task-space RMS / max error [mm]".into(),
                Box::new(|m: &RunMetrics| {
                    if m.task.rms_mm.is_finite() {
                        format!("{}/{}", num(m.task.rms_mm, 3), num(m.task.max_mm, 3))
                    } else {
                        format!("{NA} (1)")
                    }
                }),
            ),
            (
                "frames sent / missing / rejected".into(),
                Box::new(|m: &RunMetrics| {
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
            ),
        ];
        rows.extend(tail);
        task_na |= in_case.iter().any(|m| !m.task.rms_mm.is_finite());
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
    if task_na {
        let _ = writeln!(out, "(1) {TASK_NA}");
    }
    if out.contains(&format!(" {NA}/")) || out.contains(&format!("/{NA}")) {
        let _ = writeln!(out, "n/a: the run has no samples of that signal");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{BusErrors, BusLoad, TaskMetrics, TimingMetrics};
    use crate::stats::Percentiles;

    fn joint(
        convergence_s: Option<f64>,
        before_t0: bool,
        disturbance_s: Option<f64>,
        recovery_s: Option<f64>,
    ) -> JointMetrics {
        JointMetrics {
            rms_rad: 0.01,
            max_rad: 0.1,
            convergence_s,
            converged_before_t0: before_t0,
            disturbance_s,
            recovery_s,
            reaching_s: None,
            tv_u_per_s: 1.0,
            hf_u_rms_v: 0.0,
            hf_u_energy_v2s: 0.0,
            s_zero_crossings_per_s: 0.0,
            saturation_duty: 0.0,
        }
    }

    fn run(law: &str, joints: Vec<JointMetrics>, task_rms_mm: f64) -> RunMetrics {
        let p = Percentiles::of(&[]);
        RunMetrics {
            scenario: "case3".into(),
            law: law.into(),
            params: "table1".into(),
            cycles: 10,
            duration_s: 0.01,
            t0_s: 0.0,
            joints,
            task: TaskMetrics {
                rms_mm: task_rms_mm,
                max_mm: task_rms_mm,
                rms_in: task_rms_mm,
                max_in: task_rms_mm,
            },
            frames: Default::default(),
            timing: TimingMetrics {
                mode: "lockstep".into(),
                period_jitter_us: p,
                latency_us: p,
                sync_to_feedback_us: p,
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
            drives: vec![],
        }
    }

    #[test]
    fn convergence_and_recovery_are_separate_rows_and_t0_is_not_a_time() {
        let a = run(
            "HSF-SMC",
            vec![
                joint(Some(0.133), false, Some(4.0), Some(0.129)),
                joint(Some(0.27), false, Some(4.0), None),
            ],
            2.0,
        );
        let b = run(
            "SMC",
            vec![
                joint(Some(1.0), true, Some(4.0), Some(0.0)),
                joint(None, false, Some(4.0), None),
            ],
            2.0,
        );
        let t = render(&[&a, &b]);
        // The cells of a row, one per law (HSF-SMC, SMC), after its label.
        let row = |name: &str| -> Vec<String> {
            let line = t
                .lines()
                .find(|l| l.trim_start().starts_with(name))
                .unwrap_or_else(|| panic!("no row {name} in\n{t}"));
            let cells = &line[line.find("[s]").expect("a unit") + 3..];
            cells
                .split("  ")
                .map(str::trim)
                .filter(|c| !c.is_empty())
                .map(str::to_owned)
                .collect()
        };
        assert_eq!(
            row("convergence before the disturbance, joint 1"),
            ["0.133", "before t0"]
        );
        assert_eq!(
            row("convergence before the disturbance, joint 2"),
            ["0.270", "never"]
        );
        assert_eq!(row("recovery after it (4 s), joint 1"), ["0.129", "0.000"]);
        assert_eq!(row("recovery after it (4 s), joint 2"), ["never", "never"]);
        assert!(
            !t.contains("1.000"),
            "t0 printed as a convergence time:\n{t}"
        );
    }

    #[test]
    fn a_missing_figure_is_n_a_with_its_reason_never_nan() {
        let chirp = run(
            "HSF-SMC",
            vec![joint(Some(0.1), false, None, None); 2],
            f64::NAN,
        );
        let t = render(&[&chirp]);
        assert!(!t.contains("NaN"), "{t}");
        assert!(t.contains("n/a (1)") && t.contains(TASK_NA), "{t}");
        assert!(
            !t.contains("recovery"),
            "no disturbance, no recovery rows:\n{t}"
        );
    }
}
