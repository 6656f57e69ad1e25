//! What reads a log back besides the report: CSV and candump export, bit-exact
//! re-simulation, and playback onto a bus.

use crate::logs::{check_front, note_recovery, scan_log_with, stored_config, stored_drive_map};
use anyhow::{bail, Context, Result};
use bus::clock::{monotonic_ns, wait_until_monotonic};
use bus::log::candump::{parse_candump, CandumpFrame};
use bus::log::{
    decode_as, decode_into, CanFrameRecord, ChannelInfo, EventRecord, LogError, LogSummary,
    MessageRef, Topic, EVENTS_TOPIC,
};
use bus::CanBus;
use controller::gain_change::{GainChange, GAIN_CHANGED};
use controller::record::{CycleRecord, RECORD_TOPIC};
use controller::resim::{Resimulator, Verdict};
use controller::schedule::{Skip, CYCLES_SKIPPED};
use hil_analysis::stats::Percentiles;
use protocol::CanFrame;
use std::io::Write;
use std::path::Path;

/// The interface of a raw-frames channel (`/can` and its `interface` metadata, or an older
/// log's `/can/vcan0`), as candump names it; none for other channels.
fn frames_iface(channel: &ChannelInfo) -> Option<String> {
    (channel.kind() == Topic::Frames).then(|| {
        // candump's interface field is one word: a bus name like `local:x` is written as the
        // older logs' topics wrote it, `local-x`.
        channel
            .interface()
            .unwrap_or(UNKNOWN_IFACE)
            .replace([':', ' '], "-")
    })
}

/// The interface named in candump lines of frames whose channel does not say it.
const UNKNOWN_IFACE: &str = "can";

/// Every raw frame of the log at `path`, in file order; frames are decoded on the reader's
/// worker threads.
pub fn scan_frames(
    path: &Path,
    mut visit: impl FnMut(CanFrameRecord) -> Result<()>,
) -> Result<LogSummary> {
    scan_log_with(
        path,
        |m| {
            (m.channel.kind() == Topic::Frames)
                .then(|| decode_as::<CanFrameRecord>(&m.channel.topic, m.data))
        },
        |_, frame| match frame {
            Some(f) => visit(f?),
            None => Ok(()),
        },
    )
}

/// The CSV columns, with units.
pub const CSV_HEADER: &str = "cycle,t_s,theta_d1_rad,theta_d2_rad,theta_dot_d1_rad_s,theta_dot_d2_rad_s,theta_hat1_rad,theta_hat2_rad,omega_hat1_rad_s,omega_hat2_rad_s,e1_rad,e2_rad,e_dot1_rad_s,e_dot2_rad_s,s1_rad_s,s2_rad_s,u_eq1_V,u_eq2_V,u_sw1_V,u_sw2_V,u1_V,u2_V,saturated1,saturated2,x_desired_m,y_desired_m,x_measured_m,y_measured_m,feedback_valid,counts1,counts2,period_us,sync_to_feedback_us,compute_us,sync_to_command_us,deadline_missed";

/// One CSV row (no newline) of a cycle record.
fn csv_row(r: &CycleRecord) -> String {
    let pair = |v: &[f64]| {
        format!(
            "{},{}",
            v.first().copied().unwrap_or(f64::NAN),
            v.get(1).copied().unwrap_or(f64::NAN)
        )
    };
    let c = |i: usize| r.counts.get(i).map_or(String::new(), |v| v.to_string());
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{}",
        r.cycle,
        r.t_s,
        pair(&r.theta_d),
        pair(&r.theta_dot_d),
        pair(&r.theta_hat),
        pair(&r.omega_hat),
        pair(&r.e),
        pair(&r.e_dot),
        pair(&r.s),
        pair(&r.u_eq),
        pair(&r.u_sw),
        pair(&r.u),
        u8::from(r.saturated.first().copied().unwrap_or(false)),
        u8::from(r.saturated.get(1).copied().unwrap_or(false)),
        pair(&r.xy_desired_m),
        pair(&r.xy_measured_m),
        u8::from(r.feedback_valid),
        c(0),
        c(1),
        r.period_ns as f64 / 1e3,
        r.sync_to_feedback_ns as f64 / 1e3,
        r.compute_ns as f64 / 1e3,
        r.sync_to_command_ns as f64 / 1e3,
        u8::from(r.deadline_missed),
    )
}

/// Write `out` from the log at `path`: an optional header, then one line per message that
/// `line_of` turns into one (it runs on the reader's workers), in file order. On an error the
/// partial file is removed. The number of lines.
fn export_lines<F>(path: &Path, out: &Path, header: Option<&str>, line_of: F) -> Result<usize>
where
    F: FnMut(MessageRef<'_>) -> Option<Result<String, LogError>> + Clone + Send,
{
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut n = 0usize;
    let write = || -> Result<LogSummary> {
        if let Some(h) = header {
            writeln!(w, "{h}")?;
        }
        let summary = scan_log_with(path, line_of, |_, line| match line {
            Some(l) => {
                n += 1;
                writeln!(w, "{}", l?).map_err(anyhow::Error::from)
            }
            None => Ok(()),
        })?;
        w.flush()?;
        Ok(summary)
    };
    match write() {
        Ok(summary) => {
            note_recovery(path, &summary);
            Ok(n)
        }
        Err(e) => {
            let _ = std::fs::remove_file(out);
            Err(e)
        }
    }
}

/// One row per control cycle of the controller log at `path`, formatted on the reader's
/// worker threads; the number of rows.
pub fn export_csv(path: &Path, out: &Path) -> Result<usize> {
    let mut scratch = CycleRecord::default();
    export_lines(path, out, Some(CSV_HEADER), move |m| {
        (m.channel.topic == RECORD_TOPIC).then(|| {
            decode_into(&m.channel.topic, m.data, &mut scratch).map(|()| csv_row(&scratch))
        })
    })
}

/// Every raw frame of the log at `path` in candump's `-L` format, `(seconds.micros) iface
/// ID#DATA`, in file order; the number of frames.
pub fn export_candump(path: &Path, out: &Path) -> Result<usize> {
    export_lines(path, out, None, |m| {
        let iface = frames_iface(m.channel)?;
        Some(
            decode_as::<CanFrameRecord>(&m.channel.topic, m.data).map(|f| candump_line(&iface, &f)),
        )
    })
}

/// A frame as a candump `-L` line (no newline).
fn candump_line(iface: &str, f: &CanFrameRecord) -> String {
    bus::log::candump::candump_line(f.timestamp_ns, iface, f.id, &f.data)
}

/// How a re-simulation went.
#[derive(Debug)]
pub enum Resim {
    Identical {
        cycles: u64,
    },
    Diverged {
        cycle: u64,
        /// The command as logged, in words.
        logged: String,
        /// None: the re-simulated controller sent no command there.
        resimulated: Option<String>,
    },
}

/// A command frame in words: its millivolts and enable when it decodes, else its bytes.
fn describe(frame: &CanFrame) -> String {
    match protocol::decode(frame).map(|d| d.message) {
        Ok(protocol::Message::Command(c)) => format!(
            "{:?} mV{}",
            c.millivolts,
            if c.enable { "" } else { " (disabled)" }
        ),
        _ => format!("{frame}"),
    }
}

/// Feed the frames of the controller log at `path`, in the order the controller saw them, to
/// a fresh controller node built from the configuration stored in it, and compare every
/// command it sends with the logged ones, bit for bit.
pub fn resim(path: &Path, front: &LogSummary) -> Result<Resim> {
    let cfg = stored_config(front)?;
    let period_ns = (cfg.period_ms * 1e6).round() as u64;
    // A CiA 402 run's log holds its drive map.
    if let Some(map) = stored_drive_map(front)? {
        let profile = controller::cia402::Cia402Profile::new(map, period_ns);
        return resim_with(path, Resimulator::new(cfg, profile));
    }
    // A CANopen run's log holds its device map; the native protocol's holds nothing more.
    match front.metadata_named(CANOPEN_MAP_METADATA) {
        Some(m) => {
            let text = m.get("text").map_or("", String::as_str);
            let map = canopen::DeviceMap::from_toml(text)
                .map_err(|e| anyhow::anyhow!("the log's device map: {e}"))?;
            let profile = controller::canopen::CanopenProfile::new(map, period_ns);
            resim_with(path, Resimulator::new(cfg, profile))
        }
        None => resim_with(path, Resimulator::native(cfg)),
    }
}

/// The name of the metadata record of a CANopen run's device map.
pub const CANOPEN_MAP_METADATA: &str = controller::canopen::MAP_METADATA;

fn resim_with<P: controller::daq::DaqProfile>(
    path: &Path,
    sim: Result<Resimulator<P>, controller::error::ConfigError>,
) -> Result<Resim> {
    let (changes, skips) = logged_decisions(path)?;
    let mut sim = sim
        .map_err(|e| anyhow::anyhow!("stored configuration: {e}"))?
        .with_gain_changes(changes)
        .with_skips(skips);
    let summary = scan_frames(path, |f| {
        if let Some(frame) = CanFrame::new(f.id as u16, &f.data) {
            sim.frame(f.timestamp_ns, f.transmitted, &frame);
        }
        Ok(())
    })?;
    note_recovery(path, &summary);
    Ok(match sim.finish() {
        Verdict::Identical { cycles: 0, .. } => {
            bail!("the log holds no control cycles to re-simulate")
        }
        Verdict::Identical { cycles, .. } => Resim::Identical { cycles },
        Verdict::Diverged {
            cycle,
            logged,
            resimulated,
        } => Resim::Diverged {
            cycle,
            logged: describe(&logged),
            resimulated: resimulated.as_ref().map(describe),
        },
    })
}

/// What a logged run decided that its frames alone do not show, in file order: its gain
/// changes (`gain_changed` events) and the slots it skipped after stalls (`cycles_skipped`).
pub fn logged_decisions(path: &Path) -> Result<(Vec<GainChange>, Vec<Skip>)> {
    let (mut changes, mut skips) = (vec![], vec![]);
    scan_log_with(
        path,
        |m| {
            (m.channel.topic == EVENTS_TOPIC)
                .then(|| decode_as::<EventRecord>(&m.channel.topic, m.data))
        },
        |_, event| -> Result<()> {
            if let Some(e) = event.transpose()? {
                if e.kind == GAIN_CHANGED {
                    changes.push(GainChange::parse(&e.detail)?);
                } else if e.kind == CYCLES_SKIPPED {
                    skips.push(Skip::parse(&e.detail)?);
                }
            }
            Ok(())
        },
    )?;
    Ok((changes, skips))
}

/// How long before each deadline `play` stops sleeping and waits awake.
const SPIN_NS: u64 = 150_000;

/// The timing error of a playback against the log, µs.
#[derive(Debug)]
pub struct PlayReport {
    /// Frames played.
    pub frames: usize,
    /// Stopped before the log's end.
    pub interrupted: bool,
    /// Frames sent after a stop to leave a DAQ safe (0 V, e-stop; NMT stop).
    pub safe_frames: usize,
    pub error_us: Percentiles,
}

/// The frames of a log to play, in file order, and where each one is in its file.
#[derive(Debug, Default)]
pub struct Playable {
    pub frames: Vec<(u64, CanFrame)>,
    /// Where each frame is in its file: its line in a candump log, its number (from 1) among
    /// the frames of an MCAP log.
    pub places: Vec<usize>,
    /// `line` or `frame`.
    pub unit: &'static str,
}

impl Playable {
    /// Where frame `i` is: `line 12` of a candump log, `frame 12` of an MCAP log.
    pub fn place(&self, i: usize) -> String {
        format!(
            "{} {}",
            self.unit,
            self.places.get(i).copied().unwrap_or(i + 1)
        )
    }

    /// Only the frames with these IDs.
    pub fn only(self, ids: &[u16]) -> Self {
        let keep: Vec<bool> = self
            .frames
            .iter()
            .map(|(_, f)| ids.contains(&f.id()))
            .collect();
        fn kept<X>(v: Vec<X>, keep: &[bool]) -> Vec<X> {
            v.into_iter()
                .zip(keep)
                .filter(|(_, k)| **k)
                .map(|(x, _)| x)
                .collect()
        }
        Self {
            places: kept(self.places, &keep),
            frames: kept(self.frames, &keep),
            unit: self.unit,
        }
    }
}

/// The frames to play from a file: an MCAP log of this harness, another tool's log (Vector
/// ASC, BLF or MDF4), or a candump `-L` log (from `hil export --candump`, can-utils or python-can).
pub fn playable_frames(path: &Path) -> Result<Playable> {
    let mut head = [0u8; 8];
    let n = std::io::Read::read(
        &mut std::fs::File::open(path)
            .with_context(|| format!("cannot open {}", path.display()))?,
        &mut head,
    )?;
    if n == 8 && head == *mcap::MAGIC {
        check_front(path, &super::canlog::FRAME_LOG_KINDS)?;
        let mut frames = vec![];
        let summary = scan_frames(path, |f| {
            frames.extend(CanFrame::new(f.id as u16, &f.data).map(|c| (f.timestamp_ns, c)));
            Ok(())
        })?;
        note_recovery(path, &summary);
        // A log holds frames in the order they were written, stamped when they were on the bus
        // (a received frame by the kernel, a sent one when sent): played in the order of those
        // times, each named by its place in the log.
        let mut order: Vec<usize> = (0..frames.len()).collect();
        order.sort_by_key(|&i| frames[i].0);
        return Ok(Playable {
            places: order.iter().map(|&i| i + 1).collect(),
            frames: order.iter().map(|&i| frames[i]).collect(),
            unit: "frame",
        });
    }
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    if let Some((format, log)) = super::canlog::read_foreign(path, &bytes)? {
        return super::canlog::playable(path, format, &log);
    }
    let text = std::str::from_utf8(&bytes).map_err(|e| {
        // The line of the first byte that is not UTF-8.
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|b| **b == b'\n')
            .count();
        anyhow::anyhow!(
            "{} is neither an MCAP log nor a candump log: line {line} is not UTF-8 text",
            path.display()
        )
    })?;
    let frames = parse_candump(text).with_context(|| {
        format!(
            "{} is neither an MCAP log nor a candump log",
            path.display()
        )
    })?;
    let (lines, frames) = frames
        .into_iter()
        .map(
            |CandumpFrame {
                 line,
                 timestamp_ns,
                 frame,
                 ..
             }| (line, (timestamp_ns, frame)),
        )
        .unzip();
    Ok(Playable {
        frames,
        places: lines,
        unit: "line",
    })
}

/// A log time, ns since the epoch, as `seconds.micros` (candump's way).
fn log_time(t: u64) -> String {
    format!("{}.{:06}", t / 1_000_000_000, (t % 1_000_000_000) / 1000)
}

/// When each frame of a playback is due, and where its times went backwards.
#[derive(Debug, PartialEq)]
pub struct Schedule {
    /// Per frame, ns after the first is sent: never less than the one before.
    pub due_ns: Vec<u64>,
    /// The frames whose time is before the previous frame's (sent right after it).
    pub backwards: Vec<usize>,
}

/// Why a log cannot be played as it is.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    #[error("{place}: its time {time} s is before {previous_place}'s {previous} s: the log's times go backwards (--allow-backwards plays it in file order)")]
    Backwards {
        place: String,
        time: String,
        previous_place: String,
        previous: String,
    },
    #[error("{place}: {gap_s:.3} s after {previous_place} ({previous} s to {time} s), more than --max-gap {max_gap_s} s of log time (a larger --max-gap plays it)")]
    Gap {
        place: String,
        previous_place: String,
        gap_s: f64,
        previous: String,
        time: String,
        max_gap_s: f64,
    },
}

/// When each frame is due, from the log's times, in file order, at `speed`: the gaps between
/// frames are kept (÷ speed); a time before the previous one is refused, or, with
/// `allow_backwards`, the frame is due with the previous one; a gap longer than `max_gap_s`
/// of log time is refused, so no wait is longer than `max_gap_s / speed`. No clock: a plan.
pub fn schedule(
    playable: &Playable,
    speed: f64,
    allow_backwards: bool,
    max_gap_s: f64,
) -> Result<Schedule, ScheduleError> {
    let max_gap_ns = max_gap_s * 1e9;
    let mut log_offset = 0u64;
    let mut due_ns = Vec::with_capacity(playable.frames.len());
    let mut backwards = vec![];
    for (i, (t, _)) in playable.frames.iter().enumerate() {
        if let Some(k) = i.checked_sub(1) {
            let before = playable.frames[k].0;
            if *t < before {
                if !allow_backwards {
                    return Err(ScheduleError::Backwards {
                        place: playable.place(i),
                        time: log_time(*t),
                        previous_place: playable.place(k),
                        previous: log_time(before),
                    });
                }
                backwards.push(i);
            } else if (t - before) as f64 > max_gap_ns {
                return Err(ScheduleError::Gap {
                    place: playable.place(i),
                    previous_place: playable.place(k),
                    gap_s: (t - before) as f64 / 1e9,
                    previous: log_time(before),
                    time: log_time(*t),
                    max_gap_s,
                });
            } else {
                log_offset += t - before;
            }
        }
        due_ns.push((log_offset as f64 / speed) as u64);
    }
    Ok(Schedule { due_ns, backwards })
}

/// Put frames back on `bus` on their due times (ns after the first, from [`schedule`]), each
/// on its absolute deadline (never accumulated sleeps), until `stop` says so. However it
/// ends, a DAQ that was sent commands is left safe ([`leave_safe`]), unless the log played to
/// its end and its own end left the outputs at 0 (a finished run's log does).
pub fn play(
    frames: &[(u64, CanFrame)],
    due_ns: &[u64],
    bus: &mut dyn CanBus,
    stop: &dyn Fn() -> bool,
) -> Result<PlayReport> {
    if frames.is_empty() {
        bail!("nothing to play: no frames");
    }
    // SAFETY: prctl(PR_SET_TIMERSLACK) on the calling thread with a valid value: without it a
    // sleep ends up to 50 µs late.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
    let start = monotonic_ns() + 20_000_000;
    let mut errors = Vec::with_capacity(frames.len());
    let mut played = 0;
    let ran = (|| -> Result<()> {
        for ((_, f), offset) in frames.iter().zip(due_ns) {
            let due = start + offset;
            // Sleep to just before the deadline, then wait the last stretch awake: a wake-up
            // is never exact, a clock read is. At most 20 ms at a time, so a stop is seen.
            while monotonic_ns() + 20_000_000 < due {
                if stop() {
                    return Ok(());
                }
                wait_until_monotonic(monotonic_ns() + 20_000_000, SPIN_NS);
            }
            if stop() {
                return Ok(());
            }
            wait_until_monotonic(due, SPIN_NS);
            let at = monotonic_ns();
            bus.send(f)?;
            played += 1;
            errors.push(at.saturating_sub(due) as f64 / 1e3);
        }
        Ok(())
    })();
    let interrupted = played < frames.len();
    let left = leave_safe(&frames[..played], interrupted, bus);
    let safe_frames = match (ran, left) {
        (Ok(()), left) => left?,
        (Err(e), Ok(n)) => {
            return Err(e.context(format!(
                "playback failed; {n} frame(s) sent to leave the DAQ safe"
            )))
        }
        (Err(e), Err(left)) => return Err(e.context(format!("playback failed, and {left}"))),
    };
    Ok(PlayReport {
        frames: played,
        interrupted,
        safe_frames,
        error_us: Percentiles::of(&errors),
    })
}

/// What a playback still owes a DAQ it drove, once it stopped (`interrupted`) or played to
/// the end of a log whose last command still drives (a log cut short by a kill). After native
/// commands: a 0 V command (its alive counter the next of the last one played, so the DAQ
/// takes it) and an operator's e-stop. After CANopen RPDOs or NMT commands: each RPDO played,
/// zeroed (CiA 401 outputs at 0, as the controller's own stop sends them), then an NMT stop
/// of every node. Each frame is tried on its own; the count sent is returned, an error when
/// any could not be.
pub fn leave_safe(
    played: &[(u64, CanFrame)],
    interrupted: bool,
    bus: &mut dyn CanBus,
) -> Result<usize> {
    use canopen::frame::{CanopenMessage, NmtCommand};
    use protocol::{Command, EStop, EStopReason, Message, NodeId};
    let native = |id: u16| {
        played
            .iter()
            .rev()
            .filter(|(_, f)| f.id() == id)
            .find_map(|(_, f)| protocol::decode(f).ok())
    };
    let mut owed = vec![];
    if let Some(last) = native(protocol::id::COMMAND) {
        let driving = last.message != Message::Command(Command::zero());
        if interrupted || driving {
            owed.push(protocol::encode(
                &Message::Command(Command::zero()),
                last.alive.wrapping_add(1),
            ));
            let alive = native(protocol::id::ESTOP).map_or(0, |e| e.alive.wrapping_add(1));
            owed.push(protocol::encode(
                &Message::EStop(EStop {
                    source: NodeId::Controller as u8,
                    reason: EStopReason::Operator,
                }),
                alive,
            ));
        }
    }
    // The last frame played of each RPDO, and whether any NMT command was played.
    let mut rpdos: Vec<CanFrame> = vec![];
    let mut nmt = false;
    for (_, f) in played {
        match CanopenMessage::decode(f) {
            Ok(CanopenMessage::Rpdo { .. }) => {
                rpdos.retain(|r| r.id() != f.id());
                rpdos.push(*f);
            }
            Ok(CanopenMessage::Nmt { .. }) => nmt = true,
            _ => {}
        }
    }
    let driving = rpdos.iter().any(|r| r.data().iter().any(|&b| b != 0));
    if (nmt || !rpdos.is_empty()) && (interrupted || driving) {
        for r in &rpdos {
            owed.push(CanFrame::new(r.id(), &vec![0; r.data().len()]).expect("an RPDO's length"));
        }
        owed.push(
            CanopenMessage::Nmt {
                command: NmtCommand::Stop,
                node: None,
            }
            .encode(),
        );
    }
    let failed = owed.iter().filter(|f| bus.send(f).is_err()).count();
    if failed > 0 {
        bail!(
            "{failed} of the {} frame(s) that leave the DAQ safe could not be sent: its watchdog is now what stops the motors",
            owed.len()
        );
    }
    Ok(owed.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candump(times_s: &[f64]) -> Playable {
        let frame = CanFrame::new(0x123, &[1]).unwrap();
        Playable {
            frames: times_s
                .iter()
                .map(|t| ((t * 1e9).round() as u64, frame))
                .collect(),
            places: (1..=times_s.len()).collect(),
            unit: "line",
        }
    }

    #[test]
    fn the_gaps_of_the_log_are_kept_and_divided_by_the_speed() {
        let s = schedule(&candump(&[100.0, 100.5, 102.0]), 2.0, false, 10.0).unwrap();
        assert_eq!(s.due_ns, vec![0, 250_000_000, 1_000_000_000]);
        assert!(s.backwards.is_empty());
    }

    #[test]
    fn a_time_that_goes_backwards_is_refused_naming_both_lines_and_times() {
        let e = schedule(&candump(&[100000.0, 1.0]), 1.0, false, 10.0).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("line 2: its time 1.000000 s is before line 1's 100000.000000 s"),
            "{msg}"
        );
    }

    #[test]
    fn allowed_to_go_backwards_a_frame_is_due_with_the_one_before() {
        // 0.5 s back, then 0.25 s on: due at 0, 0, 0.25 s; never 50 s late nor waiting ages.
        let s = schedule(&candump(&[50.0, 49.5, 49.75]), 1.0, true, 10.0).unwrap();
        assert_eq!(s.due_ns, vec![0, 0, 250_000_000]);
        assert_eq!(s.backwards, vec![1]);
        let s = schedule(&candump(&[100000.0, 1.0]), 1.0, true, 10.0).unwrap();
        assert_eq!(s.due_ns, vec![0, 0]);
    }

    #[test]
    fn a_gap_longer_than_the_limit_is_refused_so_no_wait_is_unbounded() {
        let e = schedule(&candump(&[1.0, 1.5, 12.0]), 1.0, false, 10.0).unwrap_err();
        assert_eq!(
            e,
            ScheduleError::Gap {
                place: "line 3".into(),
                previous_place: "line 2".into(),
                gap_s: 10.5,
                previous: "1.500000".into(),
                time: "12.000000".into(),
                max_gap_s: 10.0,
            }
        );
        // Exactly the limit is played.
        assert!(schedule(&candump(&[1.0, 11.0]), 1.0, false, 10.0).is_ok());
    }

    #[test]
    fn an_mcap_log_names_its_frames_by_number_and_only_keeps_the_places() {
        let p = Playable {
            frames: vec![
                (5, CanFrame::new(0x80, &[]).unwrap()),
                (6, CanFrame::new(0x180, &[]).unwrap()),
                (7, CanFrame::new(0x80, &[]).unwrap()),
            ],
            places: vec![1, 2, 3],
            unit: "frame",
        };
        assert_eq!(p.place(1), "frame 2");
        let only = p.only(&[0x80]);
        assert_eq!(only.frames.len(), 2);
        assert_eq!(only.frames[1].0, 7);
        // The second frame kept is still named as the third of the file.
        assert_eq!(only.place(1), "frame 3");
    }

    /// Everything an endpoint of `hub` has received so far.
    fn received(bus: &mut dyn CanBus) -> Vec<CanFrame> {
        let mut got = vec![];
        while let Some(bus::BusEvent::Frame(f)) = bus.recv(Some(std::time::Duration::ZERO)).unwrap()
        {
            got.push(f.frame);
        }
        got
    }

    #[test]
    fn a_stopped_playback_of_commands_leaves_the_daq_at_0_v_and_e_stopped() {
        use protocol::{decode, encode, Command, EStopReason, Message};
        let hub = bus::inproc::InProcHub::new();
        let mut daq = hub.endpoint("daq");
        let mut player = hub.endpoint("player");
        // 1 V commands 1 ms apart, then the rest of the log 10 s later: stopped in between.
        let frames: Vec<(u64, CanFrame)> = (0..6u8)
            .map(|k| {
                let t = if k < 3 {
                    u64::from(k) * 1_000_000
                } else {
                    10_000_000_000
                };
                (
                    t,
                    encode(&Message::Command(Command::from_volts(true, [1.0, 1.0])), k),
                )
            })
            .collect();
        let due: Vec<u64> = frames.iter().map(|(t, _)| *t).collect();
        let begun = std::time::Instant::now();
        let stop = || begun.elapsed() > std::time::Duration::from_millis(200);
        let r = play(&frames, &due, &mut player, &stop).unwrap();
        assert!(r.interrupted && r.frames < frames.len(), "{r:?}");
        assert_eq!(r.safe_frames, 2);
        let got: Vec<_> = received(&mut daq)
            .iter()
            .map(|f| decode(f).unwrap())
            .collect();
        // What was played, then 0 V with the next alive counter, then the operator's e-stop.
        assert_eq!(got.len(), r.frames + 2);
        let zero = &got[r.frames];
        assert_eq!(zero.message, Message::Command(Command::zero()));
        assert_eq!(zero.alive, r.frames as u8 % 16);
        assert!(
            matches!(got[r.frames + 1].message, Message::EStop(e) if e.reason == EStopReason::Operator),
            "{:?}",
            got[r.frames + 1]
        );
    }

    #[test]
    fn a_stopped_playback_of_canopen_rpdos_zeroes_them_and_stops_every_node() {
        let hub = bus::inproc::InProcHub::new();
        let mut daq = hub.endpoint("daq");
        let mut player = hub.endpoint("player");
        // RPDO1 of node 3 (0x203) with two nonzero output words, twice; no NMT played (as
        // `--only 203` would play).
        let rpdo = CanFrame::new(0x203, &[0x10, 0x27, 0xF0, 0xD8]).unwrap();
        let frames = vec![(0, rpdo), (1_000_000, rpdo), (10_000_000_000, rpdo)];
        let due: Vec<u64> = frames.iter().map(|(t, _)| *t).collect();
        let begun = std::time::Instant::now();
        let stop = || begun.elapsed() > std::time::Duration::from_millis(200);
        let r = play(&frames, &due, &mut player, &stop).unwrap();
        assert!(r.interrupted, "{r:?}");
        let got = received(&mut daq);
        let owed = &got[r.frames..];
        // The RPDO at 0 (0 V on both outputs), then NMT stop (0x02) to all nodes (0).
        assert_eq!(owed.len(), 2, "{owed:?}");
        assert_eq!((owed[0].id(), owed[0].data()), (0x203, &[0u8; 4][..]));
        assert_eq!((owed[1].id(), owed[1].data()), (0x000, &[0x02, 0x00][..]));
    }

    #[test]
    fn a_log_cut_short_while_driving_is_left_safe_even_played_to_its_end() {
        use protocol::{encode, Command, Message};
        let hub = bus::inproc::InProcHub::new();
        let mut daq = hub.endpoint("daq");
        let mut player = hub.endpoint("player");
        // A killed controller's log: its last command still 1 V.
        let frames: Vec<(u64, CanFrame)> = (0..3u8)
            .map(|k| {
                let c = Command::from_volts(true, [1.0, 1.0]);
                (u64::from(k) * 1_000_000, encode(&Message::Command(c), k))
            })
            .collect();
        let due: Vec<u64> = frames.iter().map(|(t, _)| *t).collect();
        let r = play(&frames, &due, &mut player, &|| false).unwrap();
        assert!(!r.interrupted && r.safe_frames == 2, "{r:?}");
        let got = received(&mut daq);
        assert_eq!(
            protocol::decode(&got[3]).unwrap().message,
            Message::Command(Command::zero())
        );
    }

    #[test]
    fn a_playback_to_the_logs_end_adds_nothing() {
        let hub = bus::inproc::InProcHub::new();
        let mut daq = hub.endpoint("daq");
        let mut player = hub.endpoint("player");
        let frames: Vec<(u64, CanFrame)> = (0..3u64)
            .map(|k| (k * 1_000_000, CanFrame::new(0x123, &[k as u8]).unwrap()))
            .collect();
        let due: Vec<u64> = frames.iter().map(|(t, _)| *t).collect();
        let r = play(&frames, &due, &mut player, &|| false).unwrap();
        assert!(!r.interrupted && r.safe_frames == 0, "{r:?}");
        assert_eq!(received(&mut daq).len(), 3);
    }
}
