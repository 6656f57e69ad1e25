//! Finding, checking and reading the logs of this harness: the kind and front matter of a log,
//! the controller logs of run directories, and the samples the metrics are computed from.
//!
//! Every command reads logs through [`scan_log_with`] here, under one policy for damage set
//! from its `--recover` flag: a damaged log is refused (exit 2) naming the damaged part, or,
//! recovering, its damaged parts are skipped with a note naming each.

pub mod bus_report;
pub mod canlog;
pub mod replay;

use anyhow::{anyhow, bail, Context, Result};
use bus::log::{
    decode_into, BusErrorRecord, CanFrameRecord, FrameHeader, LogError, LogSummary, MessageRef,
    ReadOptions, Topic,
};
use canopen::cia402::PowerState;
use canopen::frame::cob;
use controller::config::ControllerConfig;
use controller::record::{CycleMetricsView, RECORD_TOPIC};
use hil_analysis::metrics::{
    cycle_sample, run_metrics, CycleSample, DriveHistory, RunMetrics, RunSamples,
};
use protocol::busload::{frame_bits_unstuffed, frame_bits_worst_case};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Whether this process skips the damaged parts of the logs it reads (`--recover`).
static RECOVER_DAMAGED: AtomicBool = AtomicBool::new(false);

/// Set from a command's `--recover`: the logs read from now on skip their damaged chunks and
/// records, with a note naming each, instead of being refused.
pub fn recover_damaged_logs(recover: bool) {
    RECOVER_DAMAGED.store(recover, Ordering::Relaxed);
}

/// How this process reads logs.
pub fn read_options() -> ReadOptions {
    ReadOptions {
        recover_damaged: RECOVER_DAMAGED.load(Ordering::Relaxed),
    }
}

/// [`bus::log::scan_log_with`] under this process's policy for damage; the error of a damaged
/// log says how to read it anyway.
pub fn scan_log_with<T, D, V>(path: &Path, decode: D, visit: V) -> Result<LogSummary>
where
    T: Send,
    D: FnMut(MessageRef<'_>) -> T + Clone + Send,
    V: FnMut(MessageRef<'_>, T) -> Result<()>,
{
    bus::log::scan_log_with_options(path, read_options(), decode, visit).map_err(|e| {
        if matches!(e.downcast_ref::<LogError>(), Some(LogError::Damaged { .. })) {
            anyhow!("{e} (--recover skips the damage and reads the rest)")
        } else {
            e
        }
    })
}

/// The controller's configuration stored in its log.
pub fn stored_config(log: &LogSummary) -> Result<ControllerConfig> {
    let json = log
        .info("config")
        .ok_or_else(|| anyhow!("the log has no stored configuration"))?;
    ControllerConfig::from_logged_json(json).context("the stored configuration does not parse")
}

/// The drive map stored in a CiA 402 run's controller log; none in a log of another profile.
pub fn stored_drive_map(log: &LogSummary) -> Result<Option<canopen::drives::DriveMap>> {
    let Some(m) = log.metadata_named(controller::cia402::DRIVE_MAP_METADATA) else {
        return Ok(None);
    };
    let text = m.get("text").map_or("", String::as_str);
    canopen::drives::DriveMap::from_toml(text)
        .map(Some)
        .map_err(|e| anyhow!("the log's drive map: {e}"))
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
    let whole = scan_log_with(path, |_| (), |_, ()| Ok(()))?;
    Ok((check_kind(path, &whole, wants)?, whole))
}

/// Check that a log was written by this harness's `want` (controller, plant-emulator, ...),
/// and say how much was recovered when its writer was killed.
pub fn check_log(path: &Path, log: &LogSummary, want: &str) -> Result<()> {
    check_kind(path, log, &[want])?;
    note_recovery(path, log);
    Ok(())
}

/// Say what was skipped of a damaged log, and how much of a log was recovered when its writer
/// was killed.
pub fn note_recovery(path: &Path, log: &LogSummary) {
    for note in recovery_notes(path, log) {
        eprintln!("note: {note}");
    }
}

/// The notes of [`note_recovery`], one line each: every damaged part skipped, then where a
/// file without a footer ends. Log times count from the log's first message.
pub fn recovery_notes(path: &Path, log: &LogSummary) -> Vec<String> {
    let origin = log.origin_ns();
    let mut notes: Vec<String> = log
        .damage
        .iter()
        .map(|d| format!("{}: skipped {}", path.display(), d.describe(origin)))
        .collect();
    if !log.damage.is_empty() {
        notes.push(format!(
            "{}: read the rest: {} messages in {} whole chunks",
            path.display(),
            log.message_count,
            log.chunks_read
        ));
    }
    if let Some(cut) = &log.truncated {
        let span = match (log.time_span_ns, origin) {
            (Some((a, b)), Some(o)) => format!(
                ", log time {:.3} to {:.3} s",
                (a - o) as f64 / 1e9,
                (b - o) as f64 / 1e9
            ),
            _ => String::new(),
        };
        notes.push(format!(
            "{} has no footer (its writer was killed?): recovered {} messages{span}, up to the last whole chunk; the last {} bytes, from byte {}, are lost ({})",
            path.display(),
            log.message_count,
            cut.lost_bytes,
            cut.offset,
            cut.detail
        ));
    }
    notes
}

/// [`note_recovery`] for a controller log, in the run time its recovered cycles cover (a
/// lock-step run's wall-clock span is far shorter than the run time it logged).
pub fn note_recovered_cycles(path: &Path, log: &LogSummary, cycles: u64, period_s: f64) {
    let mut notes = recovery_notes(path, log);
    if log.truncated.is_some() {
        // The cut's note (the last) in the run time its cycles cover as well.
        if let Some(last) = notes.last_mut() {
            last.push_str(&format!(
                "; in run time: recovered {cycles} control cycles, {:.3} s of run time",
                cycles as f64 * period_s
            ));
        }
    }
    for note in notes {
        eprintln!("note: {note}");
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

/// A log given as itself, or the one controller log of a run directory; a directory holding
/// several is one line naming them, to choose from.
pub fn one_controller_log(arg: &Path) -> Result<PathBuf> {
    if !arg.is_dir() {
        return Ok(arg.to_owned());
    }
    match controller_logs(arg)?.as_slice() {
        [one] => Ok(one.clone()),
        many => {
            let names: Vec<String> = many
                .iter()
                .map(|p| p.strip_prefix(arg).unwrap_or(p).display().to_string())
                .collect();
            bail!(
                "{} holds {} controller logs ({}): which one? Give its path, e.g. {}",
                arg.display(),
                many.len(),
                names.join(", "),
                many[0].display()
            )
        }
    }
}

/// The controller logs of every argument, in order (see [`controller_logs`]).
pub fn all_controller_logs(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut v = vec![];
    for a in args {
        v.extend(controller_logs(a)?);
    }
    Ok(v)
}

/// One message as the report's decoder leaves it.
#[derive(Debug)]
enum Decoded {
    /// A control cycle (`None`: a record without both joints).
    Cycle(Option<CycleSample>),
    Frame(FrameHeader),
    /// An error frame: its log time and classes.
    BusError(u64, Vec<String>),
    /// A CiA 402 drive's TPDO1 or EMCY, received: its log time, ID and data.
    DriveFrame(u64, u32, Vec<u8>),
    Other,
}

/// The report's decoder, one per worker thread: each message is decoded once, into buffers
/// reused from message to message.
#[derive(Debug, Clone, Default)]
struct ReportDecoder {
    record: CycleMetricsView,
    /// The IDs of a CiA 402 run's drives' TPDO1s and EMCYs, whose data the report reads.
    drive_ids: Vec<u32>,
}

impl ReportDecoder {
    fn decode(&mut self, m: MessageRef<'_>) -> Result<Decoded> {
        let topic = &m.channel.topic;
        Ok(match m.channel.kind() {
            Topic::Cycle => {
                decode_into(topic, m.data, &mut self.record)?;
                Decoded::Cycle(cycle_sample!(&self.record))
            }
            Topic::BusErrors => {
                let e: BusErrorRecord = bus::log::decode_as(topic, m.data)?;
                Decoded::BusError(m.log_time_ns, e.classes)
            }
            Topic::Frames => {
                let h = CanFrameRecord::peek(m.data)
                    .ok_or_else(|| anyhow!("a malformed frame record on {topic}"))?;
                if !h.transmitted && self.drive_ids.contains(&h.id) {
                    let r: CanFrameRecord = bus::log::decode_as(topic, m.data)?;
                    return Ok(Decoded::DriveFrame(m.log_time_ns, h.id, r.data));
                }
                Decoded::Frame(h)
            }
            _ => Decoded::Other,
        })
    }
}

/// The samples of a controller log from t0 on, and its stored configuration. One pass over
/// the log, decoding on every core.
pub fn read_controller_log(path: &Path, t0: f64) -> Result<(RunSamples, ControllerConfig)> {
    let mut samples = RunSamples::default();
    let (_, front) = check_front(path, &["controller"])?;
    let drives = stored_drive_map(&front)?;
    let nodes: Vec<u8> = drives
        .iter()
        .flat_map(|m| m.drives.iter().map(|d| d.node))
        .collect();
    let mut decoder = ReportDecoder {
        drive_ids: nodes
            .iter()
            .flat_map(|&n| [cob::TPDO[0], cob::EMCY].map(|base| u32::from(base + u16::from(n))))
            .collect(),
        ..ReportDecoder::default()
    };
    // Folded as they come (a long run has millions of statuswords), in log time; from the
    // log's start once it is known.
    let mut histories: Vec<DriveHistory> = nodes
        .iter()
        .enumerate()
        .map(|(j, &node)| DriveHistory::new(node, j + 1))
        .collect();
    let summary = scan_log_with(
        path,
        move |m| decoder.decode(m),
        |_, decoded| -> Result<()> {
            match decoded? {
                Decoded::Cycle(sample) => {
                    samples.cycles += 1;
                    if let Some(c) = sample.filter(|c| c.t >= t0) {
                        samples.columns.push(&c);
                    }
                }
                Decoded::Frame(FrameHeader {
                    transmitted,
                    id,
                    len,
                }) => {
                    *samples.frames_by_id.entry((transmitted, id)).or_default() += 1;
                    samples.bits.0 += u64::from(frame_bits_unstuffed(len));
                    samples.bits.1 += u64::from(frame_bits_worst_case(len));
                }
                Decoded::BusError(t, classes) => samples.bus_errors.push((t, classes)),
                Decoded::DriveFrame(t, id, data) => {
                    *samples.frames_by_id.entry((false, id)).or_default() += 1;
                    samples.bits.0 += u64::from(frame_bits_unstuffed(data.len()));
                    samples.bits.1 += u64::from(frame_bits_worst_case(data.len()));
                    fold_drive_frame(&mut histories, t, id, &data);
                }
                Decoded::Other => {}
            }
            Ok(())
        },
    )?;
    check_kind(path, &summary, &["controller"])?;
    let cfg = stored_config(&summary)?;
    note_recovered_cycles(path, &summary, samples.cycles, cfg.period_s());
    samples.counters = summary
        .metadata_named("controller-summary")
        .and_then(|m| m.get("summary"))
        .and_then(|s| serde_json::from_str(s).ok());
    // Metrics of part of a log (cut short, or with damage skipped) say so.
    samples.complete = summary.complete && summary.damage.is_empty();
    samples.end_ns = summary.time_span_ns.map_or(0, |s| s.1);
    // A CANopen run's frames are named by the predefined connection set.
    if drives.is_some() || front.metadata_named(replay::CANOPEN_MAP_METADATA).is_some() {
        samples.frame_kind = Some(cob::kind_of);
    }
    let start_ns = summary.time_span_ns.map_or(0, |s| s.0);
    for h in &mut histories {
        h.shift_times(start_ns as f64 / 1e9);
    }
    samples.drives = histories;
    Ok((samples, cfg))
}

/// A drive's TPDO1 (its statusword first, as the controller maps it) or EMCY, at log time
/// `t_ns`, into the history of its drive.
fn fold_drive_frame(histories: &mut [DriveHistory], t_ns: u64, id: u32, data: &[u8]) {
    let t_s = t_ns as f64 / 1e9;
    let node = (id & 0x7F) as u8;
    let Some(d) = histories.iter_mut().find(|d| d.node == node) else {
        return;
    };
    let base = (id & !0x7F) as u16;
    match (base, data) {
        (b, [lo, hi, ..]) if b == cob::TPDO[0] => {
            let word = u16::from_le_bytes([*lo, *hi]);
            let state = PowerState::of_statusword(word)
                .map_or_else(|| "no CiA 402 state".to_string(), |s| s.to_string());
            d.statusword(t_s, word, &state);
        }
        (b, [c0, c1, register, ..]) if b == cob::EMCY => {
            let code = u16::from_le_bytes([*c0, *c1]);
            d.emergency(
                t_s,
                code,
                *register,
                canopen::frame::error_code_meaning(code),
            );
        }
        _ => {}
    }
}

/// Metrics of a controller log, excluding t < t0; bus load at `bitrate`.
pub fn analyse_controller_log(path: &Path, t0: f64, bitrate: f64) -> Result<RunMetrics> {
    let (samples, cfg) = read_controller_log(path, t0)?;
    run_metrics(&samples, &cfg, t0, bitrate)
        .ok_or_else(|| anyhow!("{}: no control cycles after t0 = {t0} s", path.display()))
}

/// What identification and the twin check read of a controller log, cycle by cycle: the
/// command as sent and the encoder counts (none where the feedback was lost).
#[derive(Debug, Clone, Default)]
pub struct CycleSeries {
    pub cycle: Vec<u64>,
    pub t_s: Vec<f64>,
    pub u: [Vec<f64>; 2],
    pub counts: [Vec<Option<i32>>; 2],
    /// The CiA 402 drives the commands went to, as torque: none when they were volts.
    pub drives: Option<canopen::drives::DriveMap>,
}

/// The cycle series of a controller log, with its stored configuration.
pub fn read_cycle_series(path: &Path) -> Result<(CycleSeries, ControllerConfig)> {
    let (_, front) = check_front(path, &["controller"])?;
    let cfg = stored_config(&front)?;
    let drives = stored_drive_map(&front)?;
    /// One cycle as decoded on a worker: number, time, both commands, both counts if measured.
    type Cycle = (u64, f64, [f64; 2], Option<[i32; 2]>);
    let mut scratch = controller::record::CycleRecord::default();
    let mut series = CycleSeries {
        drives,
        ..CycleSeries::default()
    };
    let summary = scan_log_with(
        path,
        move |m| -> Option<Result<Cycle, LogError>> {
            if m.channel.topic != RECORD_TOPIC {
                return None;
            }
            Some(
                decode_into(&m.channel.topic, m.data, &mut scratch).map(|()| {
                    let r = &scratch;
                    let u = [0, 1].map(|j| r.u.get(j).copied().unwrap_or(0.0));
                    let counts = (r.feedback_valid && r.counts.len() == 2)
                        .then(|| [r.counts[0], r.counts[1]]);
                    (r.cycle, r.t_s, u, counts)
                }),
            )
        },
        |_, decoded| {
            if let Some((cycle, t, u, counts)) = decoded.transpose()? {
                series.cycle.push(cycle);
                series.t_s.push(t);
                for j in 0..2 {
                    series.u[j].push(u[j]);
                    series.counts[j].push(counts.map(|c| c[j]));
                }
            }
            Ok::<(), anyhow::Error>(())
        },
    )?;
    check_log(path, &summary, "controller")?;
    Ok((series, cfg))
}
