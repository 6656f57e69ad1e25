//! Metrics of a run, from its logs (pantograph-model.md §5).

use anyhow::{anyhow, bail, Context, Result};
use bus::log::{
    decode_into, scan_log, scan_log_with, CanFrameRecord, FrameHeader, LogError, LogSummary,
    MessageRef,
};
use controller::config::ControllerConfig;
use controller::metrics::{
    joint_convergence_time, max_abs, rms, total_variation_per_s, zero_crossings_per_s,
};
use controller::record::{CycleMetricsView, RECORD_TOPIC};
use protocol::busload::{frame_bits_unstuffed, frame_bits_worst_case};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Hysteresis band of the S zero-crossing count, rad/s.
pub const S_BAND: f64 = 1e-3;
/// |S| below which the sliding surface counts as reached, rad/s.
pub const S_REACHED: f64 = 0.05;
/// Chattering is the part of u above this frequency, Hz.
pub const HF_CUTOFF_HZ: f64 = 20.0;

#[derive(Debug, Clone, Serialize)]
pub struct JointMetrics {
    pub rms_rad: f64,
    pub max_rad: f64,
    pub convergence_s: Option<f64>,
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

#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Percentiles {
    /// p50 and p99 (nearest rank) and the maximum; selection, not a sort, as logs are long.
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let mut v = values.to_vec();
        let rank = |p: f64| ((v.len() - 1) as f64 * p).round() as usize;
        let (i50, i99) = (rank(0.5), rank(0.99));
        let (below, &mut p99, above) = v.select_nth_unstable_by(i99, f64::total_cmp);
        let max = above.iter().copied().fold(p99, f64::max);
        let p50 = if i50 == i99 {
            p99
        } else {
            *below.select_nth_unstable_by(i50, f64::total_cmp).1
        };
        Self { p50, p99, max }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TimingMetrics {
    pub mode: String,
    /// |period − nominal| of SYNC-to-SYNC intervals, µs (meaningful in real-time mode).
    pub period_jitter_us: Percentiles,
    /// SYNC to command sent, µs.
    pub latency_us: Percentiles,
    pub sync_to_feedback_us: Percentiles,
    pub deadline_misses: u64,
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
    /// The log had no footer (its writer was killed): figures cover what was recovered.
    pub recovered_from_truncated_log: bool,
}

/// The controller's configuration stored in its log.
pub fn stored_config(log: &LogSummary) -> Result<ControllerConfig> {
    let json = log
        .info("config")
        .ok_or_else(|| anyhow!("the log has no stored configuration"))?;
    ControllerConfig::from_logged_json(json).context("the stored configuration does not parse")
}

/// Check that a log was written by one of this harness's `wants` (controller,
/// plant-emulator); its kind.
fn check_kind(path: &Path, log: &LogSummary, wants: &[&str]) -> Result<String> {
    let want = wants.join(" or ");
    match log.info("kind") {
        Some(k) if wants.contains(&k) => Ok(k.to_owned()),
        Some(other) => bail!("{} is a {other} log, not a {want} log", path.display()),
        None if !log.complete => bail!(
            "{} ends before the harness's metadata ({} messages, no footer): nothing to recover",
            path.display(),
            log.message_count
        ),
        None => bail!(
            "{} is an MCAP file but not a log of this harness (no pantograph metadata)",
            path.display()
        ),
    }
}

/// Check a log's kind from its front matter, before reading any of it: its kind, and the
/// metadata (configuration included) found there.
pub fn check_front(path: &Path, wants: &[&str]) -> Result<(String, LogSummary)> {
    let front = bus::log::front_matter(path)?;
    if front.info("kind").is_some() {
        return Ok((check_kind(path, &front, wants)?, front));
    }
    // No kind up front: the whole log says why (cut short, or not this harness's), or has it
    // later on.
    let whole = scan_log(path, |_| Ok::<(), LogError>(()))?;
    Ok((check_kind(path, &whole, wants)?, whole))
}

/// Check that a log was written by this harness's `want` (controller, plant-emulator, ...),
/// and say how much was recovered when its writer was killed.
pub fn check_log(path: &Path, log: &LogSummary, want: &str) -> Result<()> {
    check_kind(path, log, &[want])?;
    note_recovery(path, log);
    Ok(())
}

/// Say how much of a log was recovered when its writer was killed.
pub fn note_recovery(path: &Path, log: &LogSummary) {
    if !log.complete {
        eprintln!(
            "note: {} has no footer (its writer was killed?): recovered {} messages over {:.2} s of log time, up to the last whole chunk",
            path.display(),
            log.message_count,
            log.span_s()
        );
    }
}

/// A controller log given as itself or as a run directory holding one (or several).
pub fn controller_logs(arg: &Path) -> Result<Vec<PathBuf>> {
    if arg.is_dir() {
        let mut found = vec![];
        let direct = arg.join("controller.mcap");
        if direct.exists() {
            found.push(direct);
        }
        let mut subdirs: Vec<PathBuf> = std::fs::read_dir(arg)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        subdirs.sort();
        for d in subdirs {
            let c = d.join("controller.mcap");
            if c.exists() {
                found.push(c);
            }
        }
        if found.is_empty() {
            bail!(
                "{} holds no controller.mcap (is it a run directory?)",
                arg.display()
            );
        }
        Ok(found)
    } else if arg.exists() {
        Ok(vec![arg.to_owned()])
    } else {
        bail!("{} does not exist", arg.display())
    }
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
#[derive(Debug, Clone, Copy)]
struct CycleSample {
    t: f64,
    e: [f64; 2],
    u: [f64; 2],
    s: [f64; 2],
    saturated: [bool; 2],
    task_err: f64,
    period_ns: u64,
    sync_to_command_ns: u64,
    /// SYNC to feedback, when the feedback arrived.
    sync_to_feedback_ns: Option<u64>,
    deadline_missed: bool,
}

impl CycleSample {
    /// The sample of a record with both joints, if it has them.
    fn of(r: &CycleMetricsView) -> Option<Self> {
        let pair = |v: &[f64]| -> Option<[f64; 2]> { v.get(..2)?.try_into().ok() };
        let (d, m) = (pair(&r.xy_desired_m)?, pair(&r.xy_measured_m)?);
        Some(Self {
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
    }
}

/// The signals of the analysed cycles (t ≥ t0), one column per signal.
#[derive(Debug, Default)]
struct Columns {
    t: Vec<f64>,
    e: [Vec<f64>; 2],
    u: [Vec<f64>; 2],
    s: [Vec<f64>; 2],
    saturated: [u64; 2],
    task_err: Vec<f64>,
    period_ns: Vec<u64>,
    sync_to_command_ns: Vec<u64>,
    /// SYNC to feedback of the cycles whose feedback arrived.
    sync_to_feedback_ns: Vec<u64>,
    deadline_misses: u64,
}

impl Columns {
    fn push(&mut self, c: &CycleSample) {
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

/// One message as the report's decoder leaves it.
#[derive(Debug)]
enum Decoded {
    /// A control cycle (`None`: a record without both joints).
    Cycle(Option<CycleSample>),
    Frame(FrameHeader),
    Other,
}

/// The report's decoder, one per worker thread: each message is decoded once, into buffers
/// reused from message to message.
#[derive(Debug, Clone, Default)]
struct ReportDecoder {
    record: CycleMetricsView,
}

impl ReportDecoder {
    fn decode(&mut self, m: MessageRef<'_>) -> Result<Decoded> {
        let topic = &m.channel.topic;
        Ok(if topic == RECORD_TOPIC {
            decode_into(topic, m.data, &mut self.record)?;
            Decoded::Cycle(CycleSample::of(&self.record))
        } else if topic.starts_with("/can/") && !topic.ends_with("/errors") {
            Decoded::Frame(
                CanFrameRecord::peek(m.data)
                    .ok_or_else(|| anyhow!("a malformed frame record on {topic}"))?,
            )
        } else {
            Decoded::Other
        })
    }
}

/// Metrics of a controller log, excluding t < t0; bus load at `bitrate`. One pass over the log,
/// decoding on every core.
pub fn analyse_controller_log(path: &Path, t0: f64, bitrate: f64) -> Result<RunMetrics> {
    let mut cols = Columns::default();
    let mut cycles = 0u64;
    // Frames by (transmitted, ID), and their bits without and with worst-case stuffing.
    let mut by_id: BTreeMap<(bool, u32), u64> = BTreeMap::new();
    let mut bits = (0u64, 0u64);
    let mut decoder = ReportDecoder::default();
    let summary = scan_log_with(
        path,
        move |m| decoder.decode(m),
        |_, decoded| -> Result<()> {
            match decoded? {
                Decoded::Cycle(sample) => {
                    cycles += 1;
                    if let Some(c) = sample.filter(|c| c.t >= t0) {
                        cols.push(&c);
                    }
                }
                Decoded::Frame(FrameHeader {
                    transmitted,
                    id,
                    len,
                }) => {
                    *by_id.entry((transmitted, id)).or_default() += 1;
                    bits.0 += u64::from(frame_bits_unstuffed(len));
                    bits.1 += u64::from(frame_bits_worst_case(len));
                }
                Decoded::Other => {}
            }
            Ok(())
        },
    )?;
    check_log(path, &summary, "controller")?;
    let cfg = stored_config(&summary)?;
    if cols.t.is_empty() {
        bail!("{}: no control cycles after t0 = {t0} s", path.display());
    }
    let dt = cfg.period_s();
    let n = cols.t.len();
    let span = n as f64 * dt;
    let joint = |j: usize| {
        let (e, u, s) = (&cols.e[j], &cols.u[j], &cols.s[j]);
        let hf = high_pass(u, HF_CUTOFF_HZ, dt);
        JointMetrics {
            rms_rad: rms(e),
            max_rad: max_abs(e),
            convergence_s: joint_convergence_time(&cols.t, e),
            reaching_s: controller::metrics::convergence_time(&cols.t, s, S_REACHED, 0.0),
            tv_u_per_s: total_variation_per_s(u, span),
            hf_u_rms_v: rms(&hf),
            hf_u_energy_v2s: hf.iter().map(|v| v * v).sum::<f64>() * dt,
            s_zero_crossings_per_s: zero_crossings_per_s(s, S_BAND, span),
            saturation_duty: cols.saturated[j] as f64 / n as f64,
        }
    };
    // The two joints' figures are independent: one on another core.
    let joints: Vec<JointMetrics> = std::thread::scope(|scope| {
        let second = scope.spawn(|| joint(1));
        vec![joint(0), second.join().expect("no panic in the metrics")]
    });
    let task_err = &cols.task_err;
    let (task_rms, task_max) = (rms(task_err), max_abs(task_err));
    let mut frames = BTreeMap::new();
    for ((transmitted, id), count) in by_id {
        let kind = protocol::messages::spec_of(id as u16).map_or("foreign", |s| s.name);
        let dir = if transmitted { "sent" } else { "received" };
        *frames.entry(format!("{dir}.{kind}")).or_default() += count;
    }
    let counters: Option<serde_json::Value> = summary
        .metadata_named("controller-summary")
        .and_then(|m| m.get("summary"))
        .and_then(|s| serde_json::from_str(s).ok());
    if let Some(s) = &counters {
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
    }
    let nominal_ns = cfg.period_ms * 1e6;
    let us = |ns: &[u64]| -> Vec<f64> { ns.iter().map(|&v| v as f64 / 1e3).collect() };
    let jitter: Vec<f64> = cols
        .period_ns
        .iter()
        .filter(|&&p| p > 0)
        .map(|&p| (p as f64 - nominal_ns).abs() / 1e3)
        .collect();
    let timing = TimingMetrics {
        mode: format!("{:?}", cfg.mode).to_lowercase(),
        period_jitter_us: Percentiles::of(&jitter),
        latency_us: Percentiles::of(&us(&cols.sync_to_command_ns)),
        sync_to_feedback_us: Percentiles::of(&us(&cols.sync_to_feedback_ns)),
        deadline_misses: cols.deadline_misses,
    };
    // The load the logged traffic would put on a real bus over the run's simulated time.
    let seconds = cycles as f64 * dt;
    let bus_load = BusLoad {
        bitrate,
        unstuffed_percent: bits.0 as f64 / seconds.max(1e-9) / bitrate * 100.0,
        worst_case_percent: bits.1 as f64 / seconds.max(1e-9) / bitrate * 100.0,
    };
    Ok(RunMetrics {
        scenario: cfg.scenario.clone(),
        law: cfg.law.label().to_owned(),
        params: cfg.params.clone(),
        cycles,
        duration_s: span,
        t0_s: t0,
        joints,
        task: TaskMetrics {
            rms_mm: task_rms * 1e3,
            max_mm: task_max * 1e3,
            rms_in: task_rms / controller::kinematics::INCH,
            max_in: task_max / controller::kinematics::INCH,
        },
        frames,
        timing,
        bus_load,
        recovered_from_truncated_log: !summary.complete,
    })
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
        let _ = writeln!(o, "  (recovered from a log without footer)");
    }
    let _ = writeln!(
        o,
        "  {:<36} {:>14} {:>14}",
        "", "joint 1 (A)", "joint 2 (B)"
    );
    type Row = (&'static str, fn(&JointMetrics) -> String);
    let rows: [Row; 9] = [
        ("RMS error [rad]", |j| format!("{:.5}", j.rms_rad)),
        ("max |error| [rad]", |j| format!("{:.5}", j.max_rad)),
        ("convergence", |j| {
            j.convergence_s
                .map_or("never".into(), |v| format!("{v:.3} s"))
        }),
        ("reaching of S (|S| <= 0.05)", |j| {
            j.reaching_s.map_or("never".into(), |v| format!("{v:.3} s"))
        }),
        ("total variation of u [V/s]", |j| {
            format!("{:.1}", j.tv_u_per_s)
        }),
        ("u above 20 Hz, RMS [V]", |j| format!("{:.4}", j.hf_u_rms_v)),
        ("u above 20 Hz, energy [V^2 s]", |j| {
            format!("{:.3e}", j.hf_u_energy_v2s)
        }),
        ("S zero crossings [1/s]", |j| {
            format!("{:.1}", j.s_zero_crossings_per_s)
        }),
        ("saturation duty", |j| {
            format!("{:.2} %", j.saturation_duty * 100.0)
        }),
    ];
    for (name, f) in rows.iter() {
        let _ = writeln!(
            o,
            "  {name:<36} {:>14} {:>14}",
            f(&m.joints[0]),
            f(&m.joints[1])
        );
    }
    let _ = writeln!(
        o,
        "  task-space error: RMS {:.3} mm ({:.4} in), max {:.3} mm ({:.4} in)",
        m.task.rms_mm, m.task.rms_in, m.task.max_mm, m.task.max_in
    );
    let frames: Vec<String> = m.frames.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let _ = writeln!(o, "  frames: {}", frames.join(", "));
    let t = &m.timing;
    let _ = writeln!(
        o,
        "  timing ({} mode{}): period jitter p50 {:.1} / p99 {:.1} / max {:.1} us; SYNC-to-command p50 {:.1} / p99 {:.1} / max {:.1} us; SYNC-to-feedback p50 {:.1} / p99 {:.1} / max {:.1} us; {} deadline misses",
        t.mode,
        if t.mode == "lockstep" { ", periods are as fast as the bus allows" } else { "" },
        t.period_jitter_us.p50, t.period_jitter_us.p99, t.period_jitter_us.max,
        t.latency_us.p50, t.latency_us.p99, t.latency_us.max,
        t.sync_to_feedback_us.p50, t.sync_to_feedback_us.p99, t.sync_to_feedback_us.max,
        t.deadline_misses
    );
    let _ = writeln!(
        o,
        "  bus load of this traffic at {:.0} kbit/s: {:.1} % without stuffing, {:.1} % worst case",
        m.bus_load.bitrate / 1e3,
        m.bus_load.unstuffed_percent,
        m.bus_load.worst_case_percent
    );
    o
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let p = Percentiles::of(&v);
        assert_eq!((p.p50, p.max), (51.0, 100.0));
        assert_eq!(p.p99, 99.0);
    }
}
