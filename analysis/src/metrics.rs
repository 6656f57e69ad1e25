//! Metrics of a run (pantograph-model.md §5): pure functions over the samples read from its
//! controller log (`hil::logs::read_controller_log` gathers them).

use crate::stats::Percentiles;
use controller::config::ControllerConfig;
use controller::metrics::{
    convergence_time, max_abs, rms, total_variation_per_s, zero_crossings_per_s,
};
use protocol::can_error::ErrorClass;
use serde::Serialize;
use std::collections::BTreeMap;

/// Hysteresis band of the S zero-crossing count, rad/s.
pub const S_BAND: f64 = 1e-3;
/// |S| below which the sliding surface counts as reached, rad/s.
pub const S_REACHED: f64 = 0.05;
/// Chattering is the part of u above this frequency, Hz.
pub const HF_CUTOFF_HZ: f64 = 20.0;

/// The convergence band of pantograph-model.md §5: max(0.01 rad, 2 % of the initial error).
pub const CONVERGENCE_FLOOR_RAD: f64 = 0.01;
pub const CONVERGENCE_SHARE: f64 = 0.02;

#[derive(Debug, Clone, Serialize)]
pub struct JointMetrics {
    pub rms_rad: f64,
    pub max_rad: f64,
    /// Log time from which |e| stays within the band (max(0.01 rad, 2 % of |e| at the first
    /// analysed cycle)) up to this joint's first disturbance, or to the end without one. When
    /// |e| was within it from t0 > 0 on, this is t0 and `converged_before_t0` says so.
    pub convergence_s: Option<f64>,
    /// |e| was within the band from the first analysed cycle, t0 > 0, on: the joint converged
    /// before t0, at a time the analysis does not see.
    pub converged_before_t0: bool,
    /// Log time at which the first scheduled disturbance on this joint starts, within the
    /// analysed window (the scenario's, as stored in the log's configuration).
    pub disturbance_s: Option<f64>,
    /// Seconds from `disturbance_s` until |e| is back within the same band for good (0 when
    /// it never left it); none without a disturbance, or when it never came back.
    pub recovery_s: Option<f64>,
    /// First t after which |S| ≤ 0.05 rad/s for good.
    pub reaching_s: Option<f64>,
    pub tv_u_per_s: f64,
    /// RMS of u above 20 Hz, V, and its energy, V²·s.
    pub hf_u_rms_v: f64,
    pub hf_u_energy_v2s: f64,
    pub s_zero_crossings_per_s: f64,
    pub saturation_duty: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TaskMetrics {
    pub rms_mm: f64,
    pub max_mm: f64,
    pub rms_in: f64,
    pub max_in: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TimingMetrics {
    pub mode: String,
    /// |period − nominal| of SYNC-to-SYNC intervals, µs (meaningful in real-time mode).
    pub period_jitter_us: Percentiles,
    /// SYNC to command sent, µs.
    pub latency_us: Percentiles,
    pub sync_to_feedback_us: Percentiles,
    /// Cycles whose command went out after their period ended, plus the skipped ones.
    pub deadline_misses: u64,
    /// Slots the real-time loop skipped after stalls (`--overrun skip`): the gaps in the
    /// cycle numbers of the records.
    pub cycles_skipped: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BusLoad {
    pub bitrate: f64,
    pub unstuffed_percent: f64,
    pub worst_case_percent: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunMetrics {
    pub scenario: String,
    pub law: String,
    pub params: String,
    pub cycles: u64,
    pub duration_s: f64,
    pub t0_s: f64,
    pub joints: Vec<JointMetrics>,
    pub task: TaskMetrics,
    /// Frames by direction and kind (`sent.SYNC`, `received.FEEDBACK`, `received.foreign`),
    /// and the controller's counters (`feedback_missing`, `rejected.<reason>`, `lost`).
    pub frames: BTreeMap<String, u64>,
    pub timing: TimingMetrics,
    pub bus_load: BusLoad,
    pub bus_errors: BusErrors,
    /// The log had no footer (its writer was killed): figures cover what was recovered.
    pub recovered_from_truncated_log: bool,
    /// A CiA 402 run's drives: each one's power states and emergencies over the whole log.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub drives: Vec<DriveHistory>,
}

/// One CiA 402 drive's history, from the statuswords and EMCY messages it sent.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct DriveHistory {
    pub node: u8,
    /// 1 or 2.
    pub joint: usize,
    /// Statuswords received.
    pub statuswords: u64,
    /// Each change of power state, the first one included, up to [`MAX_STATE_CHANGES`].
    pub changes: Vec<StateChange>,
    /// Changes past those.
    pub changes_left_out: u64,
    /// Each emergency message, up to [`MAX_STATE_CHANGES`].
    pub emergencies: Vec<Emergency>,
    /// The state of the last statusword (the last change kept may be older).
    #[serde(skip)]
    state: String,
}

/// The changes and emergencies a report lists per drive: a drive toggling between two states
/// every cycle would otherwise fill it.
pub const MAX_STATE_CHANGES: usize = 100;

/// A drive entering a power state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateChange {
    /// From the log's first message, s.
    pub t_s: f64,
    pub statusword: u16,
    /// The CiA 402 state the statusword shows, or `no CiA 402 state`.
    pub state: String,
}

/// An EMCY message: its error code and error register (0x0000 says an error was cleared).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Emergency {
    /// From the log's first message, s.
    pub t_s: f64,
    pub code: u16,
    pub register: u8,
    /// What the code means (CiA 301 and 402), when it is one the reader knows.
    pub meaning: Option<&'static str>,
}

impl DriveHistory {
    /// Drive `node` of joint `joint` (1 or 2), nothing heard yet.
    pub fn new(node: u8, joint: usize) -> Self {
        Self {
            node,
            joint,
            ..Self::default()
        }
    }

    /// A statusword at `t_s`, whose state is `state`: kept when the state changed.
    pub fn statusword(&mut self, t_s: f64, statusword: u16, state: &str) {
        self.statuswords += 1;
        if self.statuswords > 1 && self.state == state {
            return;
        }
        state.clone_into(&mut self.state);
        if self.changes.len() < MAX_STATE_CHANGES {
            self.changes.push(StateChange {
                t_s,
                statusword,
                state: state.to_owned(),
            });
        } else {
            self.changes_left_out += 1;
        }
    }

    /// Every time less `start_s` (log times to times from the log's start).
    pub fn shift_times(&mut self, start_s: f64) {
        for c in &mut self.changes {
            c.t_s -= start_s;
        }
        for e in &mut self.emergencies {
            e.t_s -= start_s;
        }
    }

    pub fn emergency(&mut self, t_s: f64, code: u16, register: u8, meaning: Option<&'static str>) {
        if self.emergencies.len() < MAX_STATE_CHANGES {
            self.emergencies.push(Emergency {
                t_s,
                code,
                register,
                meaning,
            });
        }
    }
}

/// Both joints' RMS errors as one figure, √(e1² + e2²), rad: what campaigns rank and compare
/// runs by and what `hil tune` weighs.
pub fn combined_rms(joint_rms: impl IntoIterator<Item = f64>) -> f64 {
    joint_rms.into_iter().map(|r| r * r).sum::<f64>().sqrt()
}

/// High-pass part of x above `cutoff_hz`: x minus its zero-phase (forward-backward) second-
/// order Butterworth low-pass.
pub fn high_pass(x: &[f64], cutoff_hz: f64, dt: f64) -> Vec<f64> {
    if x.len() < 3 {
        return vec![0.0; x.len()];
    }
    // Bilinear-transform Butterworth biquad.
    let k = (std::f64::consts::PI * cutoff_hz * dt).tan();
    let q = std::f64::consts::FRAC_1_SQRT_2;
    let norm = 1.0 / (1.0 + k / q + k * k);
    let b0 = k * k * norm;
    let (b1, b2) = (2.0 * b0, b0);
    let a1 = 2.0 * (k * k - 1.0) * norm;
    let a2 = (1.0 - k / q + k * k) * norm;
    let run = |input: &[f64]| -> Vec<f64> {
        let mut out = Vec::with_capacity(input.len());
        // Start at rest on the first sample, so no start-up step is mistaken for chattering.
        let (mut x1, mut x2, mut y1, mut y2) = (input[0], input[0], input[0], input[0]);
        for &v in input {
            let y = b0 * v + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2;
            x2 = x1;
            x1 = v;
            y2 = y1;
            y1 = y;
            out.push(y);
        }
        out
    };
    let forward = run(x);
    let mut rev: Vec<f64> = forward.into_iter().rev().collect();
    rev = run(&rev);
    rev.reverse();
    x.iter().zip(rev).map(|(a, b)| a - b).collect()
}

/// What the report needs of one control cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleSample {
    pub t: f64,
    pub e: [f64; 2],
    pub u: [f64; 2],
    pub s: [f64; 2],
    pub saturated: [bool; 2],
    /// Distance between the desired and the measured tool point, m.
    pub task_err: f64,
    pub period_ns: u64,
    pub sync_to_command_ns: u64,
    /// SYNC to feedback, when the feedback arrived.
    pub sync_to_feedback_ns: Option<u64>,
    pub deadline_missed: bool,
}

/// The sample of a cycle record with both joints, if it has them: of the controller's
/// `CycleRecord` in memory or of its `CycleMetricsView` read from a log (the same fields).
#[macro_export]
macro_rules! cycle_sample {
    ($r:expr) => {{
        let r = $r;
        let pair = |v: &[f64]| -> Option<[f64; 2]> { v.get(..2)?.try_into().ok() };
        (|| {
            let (d, m) = (pair(&r.xy_desired_m)?, pair(&r.xy_measured_m)?);
            Some($crate::metrics::CycleSample {
                t: r.t_s,
                e: pair(&r.e)?,
                u: pair(&r.u)?,
                s: pair(&r.s)?,
                saturated: [0, 1].map(|j| r.saturated.get(j).copied().unwrap_or(false)),
                task_err: ((d[0] - m[0]).powi(2) + (d[1] - m[1]).powi(2)).sqrt(),
                period_ns: r.period_ns,
                sync_to_command_ns: r.sync_to_command_ns,
                sync_to_feedback_ns: r.feedback_valid.then_some(r.sync_to_feedback_ns),
                deadline_missed: r.deadline_missed,
            })
        })()
    }};
}
pub use crate::cycle_sample;

/// The signals of the analysed cycles (t ≥ t0), one column per signal.
#[derive(Debug, Default)]
pub struct Columns {
    pub t: Vec<f64>,
    pub e: [Vec<f64>; 2],
    pub u: [Vec<f64>; 2],
    pub s: [Vec<f64>; 2],
    pub saturated: [u64; 2],
    pub task_err: Vec<f64>,
    pub period_ns: Vec<u64>,
    pub sync_to_command_ns: Vec<u64>,
    /// SYNC to feedback of the cycles whose feedback arrived.
    pub sync_to_feedback_ns: Vec<u64>,
    pub deadline_misses: u64,
}

impl Columns {
    /// Room for `n` cycles.
    pub fn reserve(&mut self, n: usize) {
        self.t.reserve(n);
        for j in 0..2 {
            self.e[j].reserve(n);
            self.u[j].reserve(n);
            self.s[j].reserve(n);
        }
        self.task_err.reserve(n);
        self.period_ns.reserve(n);
        self.sync_to_command_ns.reserve(n);
        self.sync_to_feedback_ns.reserve(n);
    }

    pub fn push(&mut self, c: &CycleSample) {
        self.t.push(c.t);
        for j in 0..2 {
            self.e[j].push(c.e[j]);
            self.u[j].push(c.u[j]);
            self.s[j].push(c.s[j]);
            self.saturated[j] += u64::from(c.saturated[j]);
        }
        self.task_err.push(c.task_err);
        self.period_ns.push(c.period_ns);
        self.sync_to_command_ns.push(c.sync_to_command_ns);
        self.sync_to_feedback_ns.extend(c.sync_to_feedback_ns);
        self.deadline_misses += u64::from(c.deadline_missed);
    }
}

/// Everything the metrics are computed from, as read from one controller log.
#[derive(Debug, Default)]
pub struct RunSamples {
    /// The analysed cycles (t ≥ t0).
    pub columns: Columns,
    /// Every cycle record of the log, analysed or not.
    pub cycles: u64,
    /// Frames by (transmitted, ID).
    pub frames_by_id: BTreeMap<(bool, u32), u64>,
    /// Bits of those frames without and with worst-case stuffing.
    pub bits: (u64, u64),
    /// The controller's `controller-summary` counters, when the log has them.
    pub counters: Option<serde_json::Value>,
    /// The log had its footer.
    pub complete: bool,
    /// The bus's error frames: log time, ns, and the classes each named.
    pub bus_errors: Vec<(u64, Vec<String>)>,
    /// Log time of the last message, ns.
    pub end_ns: u64,
    /// A CiA 402 run's drives.
    pub drives: Vec<DriveHistory>,
    /// What a frame of an ID is, in the run's DAQ profile: none names the native protocol's.
    pub frame_kind: Option<fn(u32) -> Option<&'static str>>,
}

/// The bus's error frames over a run (SocketCAN only): how many of each class, and how long
/// the controller was error-passive.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BusErrors {
    pub frames: u64,
    pub by_class: BTreeMap<String, u64>,
    /// From each error-passive to the next error-active or restart (or the end of the log), s.
    pub error_passive_s: f64,
}

/// The history of `errors` (log time, classes), in any order, up to `end_ns`.
pub fn bus_error_history(errors: &[(u64, Vec<String>)], end_ns: u64) -> BusErrors {
    let mut sorted: Vec<&(u64, Vec<String>)> = errors.iter().collect();
    sorted.sort_by_key(|e| e.0);
    let mut h = BusErrors {
        frames: errors.len() as u64,
        ..Default::default()
    };
    let mut passive_since: Option<u64> = None;
    let mut passive_ns = 0u64;
    for (t, classes) in sorted {
        for c in classes {
            *h.by_class.entry(c.clone()).or_default() += 1;
        }
        let known: Vec<ErrorClass> = classes
            .iter()
            .filter_map(|c| ErrorClass::from_name(c))
            .collect();
        match (
            passive_since,
            ErrorClass::passive_after(passive_since.is_some(), &known),
        ) {
            (Some(s), false) => {
                passive_ns += t.saturating_sub(s);
                passive_since = None;
            }
            (None, true) => passive_since = Some(*t),
            _ => {}
        }
    }
    if let Some(s) = passive_since {
        passive_ns += end_ns.saturating_sub(s);
    }
    h.error_passive_s = passive_ns as f64 / 1e9;
    h
}

/// One joint's figures from its columns, `dt` apart over `span` seconds; `disturbances`: when
/// the scenario's disturbances on this joint start; `after_t0`: the columns start at t0 > 0.
fn joint_metrics(
    cols: &Columns,
    j: usize,
    dt: f64,
    span: f64,
    disturbances: &[f64],
    after_t0: bool,
) -> JointMetrics {
    let (e, u, s) = (&cols.e[j], &cols.u[j], &cols.s[j]);
    let hf = high_pass(u, HF_CUTOFF_HZ, dt);
    // The first disturbance inside the analysed window: one before it is part of the past.
    let (first, last) = (cols.t.first().copied(), cols.t.last().copied());
    let onset = disturbances
        .iter()
        .copied()
        .filter(|&d| first.is_some_and(|f| d > f) && last.is_some_and(|l| d <= l))
        .min_by(f64::total_cmp);
    let (convergence_s, converged_before_t0, recovery_s) =
        convergence_and_recovery(&cols.t, e, onset, after_t0);
    JointMetrics {
        rms_rad: rms(e),
        max_rad: max_abs(e),
        convergence_s,
        converged_before_t0,
        disturbance_s: onset,
        recovery_s,
        reaching_s: convergence_time(&cols.t, s, S_REACHED, 0.0),
        tv_u_per_s: total_variation_per_s(u, span),
        hf_u_rms_v: rms(&hf),
        hf_u_energy_v2s: hf.iter().map(|v| v * v).sum::<f64>() * dt,
        s_zero_crossings_per_s: zero_crossings_per_s(s, S_BAND, span),
        saturation_duty: cols.saturated[j] as f64 / cols.t.len() as f64,
    }
}

impl JointMetrics {
    /// Converged before any disturbance and, after one, recovered: what a run must do to
    /// count as converged.
    pub fn settled(&self) -> bool {
        self.convergence_s.is_some() && (self.disturbance_s.is_none() || self.recovery_s.is_some())
    }
}

/// Convergence before the first disturbance at `onset` (the whole series without one) and
/// recovery after it, over samples (t, e) starting at `t[0]`; `after_t0`: the series starts
/// at a t0 > 0, not at the run's start. Returns (convergence_s, converged_before_t0,
/// recovery_s).
pub fn convergence_and_recovery(
    t: &[f64],
    e: &[f64],
    onset: Option<f64>,
    after_t0: bool,
) -> (Option<f64>, bool, Option<f64>) {
    let Some(&e0) = e.first() else {
        return (None, false, None);
    };
    let band = CONVERGENCE_FLOOR_RAD.max(CONVERGENCE_SHARE * e0.abs());
    let split = onset.map_or(t.len(), |d| t.partition_point(|&x| x < d));
    let (before, after) = ((&t[..split], &e[..split]), (&t[split..], &e[split..]));
    let convergence = convergence_time(before.0, before.1, band, 0.0);
    let converged_before_t0 =
        after_t0 && !before.1.is_empty() && before.1.iter().all(|v| v.abs() <= band);
    let recovery = onset.and_then(|d| {
        if after.1.is_empty() {
            return None;
        }
        convergence_time(after.0, after.1, band, 0.0).map(|at| (at - d).max(0.0))
    });
    (convergence, converged_before_t0, recovery)
}

/// The cycles missing between consecutive records' times `t` (each a whole number of periods
/// `dt`): the slots a real-time loop skipped.
pub fn skipped_cycles(t: &[f64], dt: f64) -> u64 {
    t.windows(2)
        .map(|w| (((w[1] - w[0]) / dt).round() as u64).saturating_sub(1))
        .sum()
}

/// Frames by direction and kind, and the controller's own counters.
fn frame_counts(samples: &RunSamples) -> BTreeMap<String, u64> {
    let mut frames = BTreeMap::new();
    for (&(transmitted, id), &count) in &samples.frames_by_id {
        let kind = match samples.frame_kind {
            Some(kind_of) => kind_of(id),
            None => protocol::messages::spec_of(id as u16).map(|s| s.name),
        }
        .unwrap_or("foreign");
        let dir = if transmitted { "sent" } else { "received" };
        *frames.entry(format!("{dir}.{kind}")).or_default() += count;
    }
    if let Some(s) = &samples.counters {
        for key in [
            "feedback_missing",
            "feedback_lost",
            "stale_echo",
            "deadline_misses",
        ] {
            frames.insert(key.to_owned(), s[key].as_u64().unwrap_or(0));
        }
        if let Some(r) = s["rejected"].as_object() {
            for (k, v) in r {
                frames.insert(format!("rejected.{k}"), v.as_u64().unwrap_or(0));
            }
        }
        if let Some(l) = s["lost_by_id"].as_object() {
            frames.insert(
                "lost_by_counter".into(),
                l.values().filter_map(|v| v.as_u64()).sum(),
            );
        }
        // The transport's own counts (logs from before they were kept have none).
        if let Some(t) = s["transport"].as_object() {
            for (k, v) in t {
                frames.insert(format!("transport.{k}"), v.as_u64().unwrap_or(0));
            }
        }
    }
    frames
}

/// The metrics of a run configured by `cfg`, from t0 on; bus load at `bitrate`. None when no
/// cycle is at or after t0.
pub fn run_metrics(
    samples: &RunSamples,
    cfg: &ControllerConfig,
    t0: f64,
    bitrate: f64,
) -> Option<RunMetrics> {
    let cols = &samples.columns;
    if cols.t.is_empty() {
        return None;
    }
    let dt = cfg.period_s();
    let span = cols.t.len() as f64 * dt;
    // The two joints' figures are independent: one on another core.
    let after_t0 = t0 > 0.0;
    let d = &cfg.disturbance_starts_s;
    let joints: Vec<JointMetrics> = std::thread::scope(|scope| {
        let second = scope.spawn(|| joint_metrics(cols, 1, dt, span, &d[1], after_t0));
        vec![
            joint_metrics(cols, 0, dt, span, &d[0], after_t0),
            second.join().expect("no panic in the metrics"),
        ]
    });
    let (task_rms, task_max) = (rms(&cols.task_err), max_abs(&cols.task_err));
    let nominal_ns = cfg.period_ms * 1e6;
    let us = |ns: &[u64]| -> Vec<f64> { ns.iter().map(|&v| v as f64 / 1e3).collect() };
    let jitter: Vec<f64> = cols
        .period_ns
        .iter()
        .filter(|&&p| p > 0)
        .map(|&p| (p as f64 - nominal_ns).abs() / 1e3)
        .collect();
    // Lock-step never skips; its records are every cycle's. In real time the gaps between the
    // records show the skipped slots, but not those after the last record (a stall as the run
    // ends): the node's own count has them, and holds when every cycle is analysed.
    let cycles_skipped = match cfg.mode {
        controller::config::Mode::Realtime => {
            let gaps = skipped_cycles(&cols.t, dt);
            let counted = samples
                .counters
                .as_ref()
                .and_then(|c| c["cycles_skipped"].as_u64())
                .filter(|_| cols.t.len() as u64 == samples.cycles);
            counted.map_or(gaps, |n| n.max(gaps))
        }
        controller::config::Mode::Lockstep => 0,
    };
    let timing = TimingMetrics {
        mode: format!("{:?}", cfg.mode).to_lowercase(),
        period_jitter_us: Percentiles::of(&jitter),
        latency_us: Percentiles::of(&us(&cols.sync_to_command_ns)),
        sync_to_feedback_us: Percentiles::of(&us(&cols.sync_to_feedback_ns)),
        deadline_misses: cols.deadline_misses + cycles_skipped,
        cycles_skipped,
    };
    // The load the logged traffic would put on a real bus over the run's simulated time.
    let seconds = (samples.cycles as f64 * dt).max(1e-9);
    let bus_load = BusLoad {
        bitrate,
        unstuffed_percent: samples.bits.0 as f64 / seconds / bitrate * 100.0,
        worst_case_percent: samples.bits.1 as f64 / seconds / bitrate * 100.0,
    };
    Some(RunMetrics {
        scenario: cfg.scenario.clone(),
        law: cfg.law.label().to_owned(),
        params: cfg.params.clone(),
        cycles: samples.cycles,
        duration_s: span,
        t0_s: t0,
        joints,
        task: TaskMetrics {
            rms_mm: task_rms * 1e3,
            max_mm: task_max * 1e3,
            rms_in: task_rms / controller::kinematics::INCH,
            max_in: task_max / controller::kinematics::INCH,
        },
        frames: frame_counts(samples),
        timing,
        bus_load,
        bus_errors: bus_error_history(&samples.bus_errors, samples.end_ns),
        recovered_from_truncated_log: !samples.complete,
        drives: samples.drives.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drive_history_keeps_changes_of_state_up_to_its_cap() {
        let mut d = DriveHistory::default();
        d.statusword(0.0, 0x0250, "switch on disabled");
        d.statusword(0.001, 0x0270, "switch on disabled");
        d.statusword(0.002, 0x0231, "ready to switch on");
        assert_eq!(d.statuswords, 3);
        assert_eq!(
            d.changes.iter().map(|c| c.t_s).collect::<Vec<_>>(),
            [0.0, 0.002]
        );
        // A drive toggling every cycle: the first MAX_STATE_CHANGES changes, then a count.
        for k in 0..2 * MAX_STATE_CHANGES {
            let state = if k % 2 == 0 {
                "fault"
            } else {
                "switch on disabled"
            };
            d.statusword(1.0 + k as f64, 0, state);
        }
        assert_eq!(d.changes.len(), MAX_STATE_CHANGES);
        assert_eq!(
            d.changes_left_out as usize,
            2 * MAX_STATE_CHANGES + 2 - MAX_STATE_CHANGES
        );
    }

    #[test]
    fn skipped_cycles_are_the_gaps_in_the_records_times() {
        // Cycles 0, 1, 2, then 6 (3 to 5 skipped), 7, then 60 (8 to 59 skipped), at 0.2 ms.
        let dt = 2e-4;
        let t: Vec<f64> = [0u64, 1, 2, 6, 7, 60]
            .iter()
            .map(|&k| k as f64 * dt)
            .collect();
        assert_eq!(skipped_cycles(&t, dt), 3 + 52);
        assert_eq!(skipped_cycles(&t[..3], dt), 0);
        assert_eq!(skipped_cycles(&[], dt), 0);
    }

    #[test]
    fn bus_errors_are_counted_by_class_and_passive_time_summed() {
        let ms = 1_000_000;
        let e = |t: u64, c: &[&str]| (t * ms, c.iter().map(|s| s.to_string()).collect());
        // Passive from 100 to 250 ms, then again from 900 ms to the end at 1000 ms: 250 ms.
        let errors = vec![
            e(900, &["error-passive"]),
            e(100, &["error-warning", "error-passive"]),
            e(180, &["error-passive"]),
            e(250, &["error-active"]),
            e(400, &["no-ack"]),
        ];
        let h = bus_error_history(&errors, 1000 * ms);
        assert_eq!(h.frames, 5);
        assert_eq!(h.by_class["error-passive"], 3);
        assert_eq!(h.by_class["no-ack"], 1);
        assert!((h.error_passive_s - 0.250).abs() < 1e-12, "{h:?}");
        assert_eq!(bus_error_history(&[], 0), BusErrors::default());
    }

    #[test]
    fn high_pass_keeps_the_fast_part_only() {
        let dt = 1e-3;
        let slow: Vec<f64> = (0..10_000)
            .map(|k| 2.0 * (2.0 * std::f64::consts::PI * 1.0 * k as f64 * dt).sin())
            .collect();
        let fast: Vec<f64> = (0..10_000)
            .map(|k| 0.3 * (2.0 * std::f64::consts::PI * 150.0 * k as f64 * dt).sin())
            .collect();
        let sum: Vec<f64> = slow.iter().zip(&fast).map(|(a, b)| a + b).collect();
        let hf = high_pass(&sum, 20.0, dt);
        // 150 Hz passes (RMS 0.3/√2), 1 Hz is attenuated by (1/20)^4 after the double pass.
        let mid = &hf[1000..9000];
        assert!(
            (rms(mid) - 0.3 / 2f64.sqrt()).abs() < 0.01 * 0.3,
            "{}",
            rms(mid)
        );
        assert!(rms(&high_pass(&slow, 20.0, dt)[1000..9000]) < 1e-3);
    }

    /// `n` cycles 1 ms apart with errors `e`, joint 1 saturated every other cycle.
    fn samples(n: usize, e: [f64; 2]) -> RunSamples {
        let mut s = RunSamples {
            cycles: n as u64,
            complete: true,
            ..Default::default()
        };
        for k in 0..n {
            s.columns.push(&CycleSample {
                t: k as f64 * 1e-3,
                e,
                u: [1.0, -1.0],
                s: [0.0, 0.0],
                saturated: [k % 2 == 0, false],
                task_err: 0.002,
                period_ns: 1_000_000 + 10_000,
                sync_to_command_ns: 50_000,
                sync_to_feedback_ns: (k % 4 != 0).then_some(20_000),
                deadline_missed: false,
            });
        }
        s
    }

    /// Seen in CI beside a CPU hog: a stall as the run ended skipped a slot after the last
    /// record, which no gap between records shows; the node's own count has it.
    #[test]
    fn skipped_slots_after_the_last_record_count_from_the_nodes_summary() {
        let cfg = ControllerConfig {
            mode: controller::config::Mode::Realtime,
            ..Default::default()
        };
        let mut s = samples(100, [0.1, -0.2]);
        // Cycles 0..=49, then 53..=102: 3 slots skipped between records.
        for (i, t) in s.columns.t.iter_mut().enumerate() {
            let k = if i < 50 { i } else { i + 3 };
            *t = k as f64 * 1e-3;
        }
        let gaps = run_metrics(&s, &cfg, 0.0, 1e6)
            .unwrap()
            .timing
            .cycles_skipped;
        assert_eq!(gaps, 3);
        s.counters = Some(serde_json::json!({ "cycles_skipped": 4 }));
        assert_eq!(
            run_metrics(&s, &cfg, 0.0, 1e6)
                .unwrap()
                .timing
                .cycles_skipped,
            4
        );
        // Not every cycle analysed (t0 past the start): the window's own gaps.
        s.cycles += 10;
        assert_eq!(
            run_metrics(&s, &cfg, 0.0, 1e6)
                .unwrap()
                .timing
                .cycles_skipped,
            3
        );
    }

    #[test]
    fn run_metrics_of_known_samples() {
        let cfg = ControllerConfig::default();
        assert_eq!(cfg.period_ms, 1.0, "the samples are 1 ms apart");
        let mut s = samples(1000, [0.1, -0.2]);
        s.frames_by_id
            .insert((true, u32::from(protocol::id::SYNC)), 1000);
        s.frames_by_id.insert((false, 0x7FF), 3);
        // 100 000 bits over 1000 cycles of 1 ms: 10 % of 1 Mbit/s.
        s.bits = (100_000, 150_000);
        let m = run_metrics(&s, &cfg, 0.0, 1e6).unwrap();
        assert_eq!(m.cycles, 1000);
        assert!((m.duration_s - 1.0).abs() < 1e-12);
        assert!((m.joints[0].rms_rad - 0.1).abs() < 1e-12);
        assert!((m.joints[1].max_rad - 0.2).abs() < 1e-12);
        assert_eq!(m.joints[0].saturation_duty, 0.5);
        assert_eq!(m.joints[1].saturation_duty, 0.0);
        // Constant u: no variation and nothing above 20 Hz.
        assert_eq!(m.joints[0].tv_u_per_s, 0.0);
        assert!(m.joints[0].hf_u_rms_v < 1e-9);
        assert!((m.task.rms_mm - 2.0).abs() < 1e-9 && (m.task.max_mm - 2.0).abs() < 1e-9);
        assert!((m.timing.period_jitter_us.p99 - 10.0).abs() < 1e-9);
        assert_eq!(m.timing.latency_us.max, 50.0);
        assert_eq!(m.timing.sync_to_feedback_us.p50, 20.0);
        assert!((m.bus_load.unstuffed_percent - 10.0).abs() < 1e-9);
        assert!((m.bus_load.worst_case_percent - 15.0).abs() < 1e-9);
        assert_eq!(m.frames["sent.SYNC"], 1000);
        assert_eq!(m.frames["received.foreign"], 3);
        assert!(!m.recovered_from_truncated_log);
    }

    /// A joint error that decays as e0·exp(−t/τ), is kicked back to `kick` at the onset and
    /// decays again, 1 ms apart over 10 s.
    fn decay_kick_decay(e0: f64, tau: f64, onset: f64, kick: f64) -> (Vec<f64>, Vec<f64>) {
        let t: Vec<f64> = (0..10_000).map(|k| k as f64 * 1e-3).collect();
        let e = t
            .iter()
            .map(|&t| {
                if t < onset {
                    e0 * (-t / tau).exp()
                } else {
                    kick * (-(t - onset) / tau).exp()
                }
            })
            .collect();
        (t, e)
    }

    #[test]
    fn convergence_stops_at_the_disturbance_and_recovery_is_timed_from_it() {
        // 0.5 rad with τ = 0.1 s: the band is max(0.01, 2 % of 0.5) = 0.01 rad, entered at
        // τ·ln(0.5/0.01); after the kick to 0.05 rad at 4 s, re-entered τ·ln(0.05/0.01) later.
        let (tau, onset) = (0.1, 4.0);
        let (t, e) = decay_kick_decay(0.5, tau, onset, 0.05);
        let (conv, before_t0, rec) = convergence_and_recovery(&t, &e, Some(onset), false);
        assert!(
            (conv.unwrap() - tau * 50f64.ln()).abs() < 1.5e-3,
            "{conv:?}"
        );
        assert!(!before_t0);
        assert!((rec.unwrap() - tau * 5f64.ln()).abs() < 1.5e-3, "{rec:?}");
        // Without the onset the kick restarts the clock: the old, misleading figure.
        let (whole, _, none) = convergence_and_recovery(&t, &e, None, false);
        assert!((whole.unwrap() - (onset + tau * 5f64.ln())).abs() < 1.5e-3);
        assert_eq!(none, None);
        // A kick it never recovers from: converged before, no recovery.
        let e_stuck: Vec<f64> = t
            .iter()
            .zip(&e)
            .map(|(&t, &v)| if t >= onset { 0.05 } else { v })
            .collect();
        let (conv2, _, rec2) = convergence_and_recovery(&t, &e_stuck, Some(onset), false);
        assert_eq!(conv2, conv);
        assert_eq!(rec2, None);
    }

    #[test]
    fn an_error_already_in_the_band_at_t0_is_converged_before_t0_not_at_it() {
        let (t, e) = decay_kick_decay(0.5, 0.1, 4.0, 0.05);
        // From t0 = 1 s the error (0.5·e^−10 rad) is inside the band from the first sample.
        let from = t.partition_point(|&x| x < 1.0);
        let (conv, before_t0, _) =
            convergence_and_recovery(&t[from..], &e[from..], Some(4.0), true);
        assert!(before_t0);
        assert_eq!(conv, Some(1.0), "the analysed window's start, flagged");
        // At t0 = 0 the same start is a real convergence at 0 s, not "before t0".
        let zero = vec![0.0; 100];
        let (c0, b0, _) = convergence_and_recovery(&t[..100], &zero, None, false);
        assert_eq!((c0, b0), (Some(0.0), false));
    }

    #[test]
    fn no_cycles_no_metrics() {
        assert!(run_metrics(
            &samples(0, [0.0; 2]),
            &ControllerConfig::default(),
            0.0,
            1e6
        )
        .is_none());
    }
}
