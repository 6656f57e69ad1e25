//! What reads a log back besides the report: CSV and candump export, bit-exact
//! re-simulation, and playback onto a bus.

use crate::logs::{check_front, note_recovery, stored_config};
use crate::stats::Percentiles;
use anyhow::{bail, Context, Result};
use bus::clock::{monotonic_ns, wait_until_monotonic};
use bus::log::{
    decode_as, decode_into, scan_log_with, CanFrameRecord, ChannelInfo, EventRecord, LogError,
    LogSummary, MessageRef, Topic, EVENTS_TOPIC,
};
use bus::CanBus;
use controller::gain_change::{GainChange, GAIN_CHANGED};
use controller::record::{CycleRecord, RECORD_TOPIC};
use controller::resim::{Resimulator, Verdict};
use controller::schedule::{Skip, CYCLES_SKIPPED};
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
    let t = f.timestamp_ns;
    let data: String = f.data.iter().map(|b| format!("{b:02X}")).collect();
    format!(
        "({}.{:06}) {} {:03X}#{}",
        t / 1_000_000_000,
        (t % 1_000_000_000) / 1000,
        iface,
        f.id,
        data
    )
}

/// Parse candump `-L` lines back: (timestamp ns, iface, frame).
pub fn parse_candump(text: &str) -> Result<Vec<(u64, String, CanFrame)>> {
    let mut out = vec![];
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = || anyhow::anyhow!("candump line {}: cannot parse '{line}'", n + 1);
        let mut parts = line.split_whitespace();
        let ts = parts
            .next()
            .ok_or_else(bad)?
            .trim_start_matches('(')
            .trim_end_matches(')');
        let (s, us) = ts.split_once('.').ok_or_else(bad)?;
        let t = s.parse::<u64>().map_err(|_| bad())? * 1_000_000_000
            + us.parse::<u64>().map_err(|_| bad())? * 1000;
        let iface = parts.next().ok_or_else(bad)?.to_owned();
        let (id, data) = parts
            .next()
            .ok_or_else(bad)?
            .split_once('#')
            .ok_or_else(bad)?;
        let id = u16::from_str_radix(id, 16).map_err(|_| bad())?;
        let bytes = (0..data.len() / 2)
            .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16))
            .collect::<Result<Vec<u8>, _>>()
            .map_err(|_| bad())?;
        out.push((t, iface, CanFrame::new(id, &bytes).ok_or_else(bad)?));
    }
    Ok(out)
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
    // A CANopen run's log holds its device map; the native protocol's holds nothing more.
    match front.metadata_named(CANOPEN_MAP_METADATA) {
        Some(m) => {
            let text = m.get("text").map_or("", String::as_str);
            let map = canopen::DeviceMap::from_toml(text)
                .map_err(|e| anyhow::anyhow!("the log's device map: {e}"))?;
            let period_ns = (cfg.period_ms * 1e6).round() as u64;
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
    pub frames: usize,
    pub error_us: Percentiles,
}

/// The frames to play from a file: an MCAP log of this harness, or a candump `-L` log (from
/// `hil export --candump`, can-utils or python-can).
pub fn playable_frames(path: &Path) -> Result<Vec<(u64, CanFrame)>> {
    let mut head = [0u8; 8];
    let n = std::io::Read::read(
        &mut std::fs::File::open(path)
            .with_context(|| format!("cannot open {}", path.display()))?,
        &mut head,
    )?;
    if n == 8 && head == *mcap::MAGIC {
        check_front(path, &["controller", "plant-emulator"])?;
        let mut frames = vec![];
        let summary = scan_frames(path, |f| {
            frames.extend(CanFrame::new(f.id as u16, &f.data).map(|c| (f.timestamp_ns, c)));
            Ok(())
        })?;
        note_recovery(path, &summary);
        return Ok(frames);
    }
    let text = std::fs::read_to_string(path).map_err(|_| {
        anyhow::anyhow!(
            "{} is neither an MCAP log nor a candump log",
            path.display()
        )
    })?;
    let frames = parse_candump(&text).with_context(|| {
        format!(
            "{} is neither an MCAP log nor a candump log",
            path.display()
        )
    })?;
    Ok(frames.into_iter().map(|(t, _, f)| (t, f)).collect())
}

/// Put frames back on `bus` at their original times (÷ `speed`), each on its absolute
/// deadline (never accumulated sleeps), optionally only some IDs.
pub fn play(
    frames: &[(u64, CanFrame)],
    bus: &mut dyn CanBus,
    speed: f64,
    only: Option<&[u16]>,
) -> Result<PlayReport> {
    let frames: Vec<&(u64, CanFrame)> = frames
        .iter()
        .filter(|(_, c)| only.is_none_or(|ids| ids.contains(&c.id())))
        .collect();
    if frames.is_empty() {
        bail!(
            "nothing to play: no frames{}",
            if only.is_some() {
                " with those IDs"
            } else {
                ""
            }
        );
    }
    let t0_log = frames[0].0;
    // SAFETY: prctl(PR_SET_TIMERSLACK) on the calling thread with a valid value: without it a
    // sleep ends up to 50 µs late.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
    let start = monotonic_ns() + 20_000_000;
    let mut errors = Vec::with_capacity(frames.len());
    for (t, f) in &frames {
        let due = start + ((t - t0_log) as f64 / speed) as u64;
        // Sleep to just before the deadline, then wait the last stretch awake: a wake-up is
        // never exact, a clock read is.
        wait_until_monotonic(due, SPIN_NS);
        let at = monotonic_ns();
        bus.send(f)?;
        errors.push(at.saturating_sub(due) as f64 / 1e3);
    }
    Ok(PlayReport {
        frames: frames.len(),
        error_us: Percentiles::of(&errors),
    })
}
