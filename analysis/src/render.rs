//! The text output of the report: one run's metrics as the human reads them.

use crate::metrics::{DriveHistory, JointMetrics, RunMetrics};
use crate::table::{convergence_cell, num, recovery_cell, TASK_NA};
use std::path::Path;

/// A time cell with its unit ("0.270 s"); words ("never", "before t0") as they are.
fn seconds(cell: String) -> String {
    if cell.starts_with(|c: char| c.is_ascii_digit()) {
        format!("{cell} s")
    } else {
        cell
    }
}

/// The human report of one run.
pub fn render_report(path: &Path, m: &RunMetrics) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "{}: {} on {} ({}), {} cycles, {:.3} s analysed from t0 = {} s",
        path.display(),
        m.law,
        m.scenario,
        m.params,
        m.cycles,
        m.duration_s,
        m.t0_s
    );
    if m.recovered_from_truncated_log {
        let _ = writeln!(
            o,
            "  (recovered from a log without footer: the figures cover the {} cycles it kept)",
            m.cycles
        );
    }
    let _ = writeln!(
        o,
        "  {:<36} {:>14} {:>14}",
        "", "joint 1 (A)", "joint 2 (B)"
    );
    type Row = (String, fn(&JointMetrics) -> String);
    let onset = m
        .joints
        .iter()
        .filter_map(|j| j.disturbance_s)
        .min_by(f64::total_cmp);
    let head: [Row; 2] = [
        ("RMS error [rad]".into(), |j: &JointMetrics| {
            num(j.rms_rad, 5)
        }),
        ("max |error| [rad]".into(), |j: &JointMetrics| {
            num(j.max_rad, 5)
        }),
    ];
    let mut rows = Vec::from(head);
    match onset {
        Some(d) => {
            rows.push((
                "convergence before the disturbance".into(),
                |j: &JointMetrics| seconds(convergence_cell(j)),
            ));
            rows.push((
                format!("recovery after it (at {d} s)"),
                |j: &JointMetrics| seconds(recovery_cell(j)),
            ));
        }
        None => rows.push(("convergence".into(), |j: &JointMetrics| {
            seconds(convergence_cell(j))
        })),
    }
    let tail: [Row; 6] = [
        ("reaching of S (|S| <= 0.05)".into(), |j: &JointMetrics| {
            j.reaching_s.map_or("never".into(), |v| format!("{v:.3} s"))
        }),
        ("total variation of u [V/s]".into(), |j: &JointMetrics| {
            num(j.tv_u_per_s, 1)
        }),
        ("u above 20 Hz, RMS [V]".into(), |j: &JointMetrics| {
            num(j.hf_u_rms_v, 4)
        }),
        (
            "u above 20 Hz, energy [V^2 s]".into(),
            |j: &JointMetrics| {
                if j.hf_u_energy_v2s.is_finite() {
                    format!("{:.3e}", j.hf_u_energy_v2s)
                } else {
                    crate::table::NA.into()
                }
            },
        ),
        ("S zero crossings [1/s]".into(), |j: &JointMetrics| {
            num(j.s_zero_crossings_per_s, 1)
        }),
        ("saturation duty".into(), |j: &JointMetrics| {
            format!("{} %", num(j.saturation_duty * 100.0, 2))
        }),
    ];
    rows.extend(tail);
    for (name, f) in rows.iter() {
        let _ = writeln!(
            o,
            "  {name:<36} {:>14} {:>14}",
            f(&m.joints[0]),
            f(&m.joints[1])
        );
    }
    if m.task.rms_mm.is_finite() {
        let _ = writeln!(
            o,
            "  task-space error: RMS {:.3} mm ({:.4} in), max {:.3} mm ({:.4} in)",
            m.task.rms_mm, m.task.rms_in, m.task.max_mm, m.task.max_in
        );
    } else {
        let _ = writeln!(o, "  task-space error: {TASK_NA}");
    }
    let frames: Vec<String> = m.frames.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let _ = writeln!(o, "  frames: {}", frames.join(", "));
    let t = &m.timing;
    let _ = writeln!(
        o,
        "  timing ({} mode{}): period jitter p50 {:.1} / p99 {:.1} / max {:.1} us; SYNC-to-command p50 {:.1} / p99 {:.1} / max {:.1} us; SYNC-to-feedback p50 {:.1} / p99 {:.1} / max {:.1} us; {} deadline misses{}",
        t.mode,
        if t.mode == "lockstep" { ", periods are as fast as the bus allows" } else { "" },
        t.period_jitter_us.p50, t.period_jitter_us.p99, t.period_jitter_us.max,
        t.latency_us.p50, t.latency_us.p99, t.latency_us.max,
        t.sync_to_feedback_us.p50, t.sync_to_feedback_us.p99, t.sync_to_feedback_us.max,
        t.deadline_misses,
        match t.cycles_skipped {
            0 => String::new(),
            n => format!(" ({n} of them cycles skipped after stalls)"),
        }
    );
    let _ = writeln!(
        o,
        "  bus load of this traffic at {:.0} kbit/s: {:.1} % without stuffing, {:.1} % worst case",
        m.bus_load.bitrate / 1e3,
        m.bus_load.unstuffed_percent,
        m.bus_load.worst_case_percent
    );
    let b = &m.bus_errors;
    if b.frames == 0 {
        let _ = writeln!(o, "  bus errors: none");
    } else {
        let classes: Vec<String> = b.by_class.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(
            o,
            "  bus errors: {} error frames ({}); error-passive for {:.3} s",
            b.frames,
            classes.join(", "),
            b.error_passive_s
        );
    }
    for d in &m.drives {
        render_drive(&mut o, d);
    }
    o
}

/// A drive's power states as a line of changes, then its emergencies.
fn render_drive(o: &mut String, d: &DriveHistory) {
    use std::fmt::Write;
    let _ = writeln!(
        o,
        "  drive 0x{:02X} (joint {}), {} statuswords:",
        d.node, d.joint, d.statuswords
    );
    for c in &d.changes {
        let _ = writeln!(
            o,
            "    {:>9.4} s  {} (0x{:04X})",
            c.t_s, c.state, c.statusword
        );
    }
    if d.changes_left_out > 0 {
        let _ = writeln!(o, "    ... and {} changes more", d.changes_left_out);
    }
    for e in &d.emergencies {
        let what = match (e.code, e.meaning) {
            (0, _) => "error reset".to_string(),
            (code, Some(m)) => format!(
                "error code 0x{code:04X} ({m}), register 0x{:02X}",
                e.register
            ),
            (code, None) => format!("error code 0x{code:04X}, register 0x{:02X}", e.register),
        };
        let _ = writeln!(o, "    {:>9.4} s  EMCY: {what}", e.t_s);
    }
}
