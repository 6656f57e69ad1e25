//! `hil report` of a log that holds frames and nothing of a node (another tool's ASC, BLF or MDF4 log,
//! a candump `-L` log, or what `hil convert` made of one): what was on the bus, read by the native protocol: frames
//! by kind and direction, rejected by reason and lost by counter (each direction read by its
//! own receiver, as the peer would), the bus load over the log's span, and each kind's period.

use super::canlog::{read_frames_log, CONVERTED_KIND};
use super::check_front;
use anyhow::{Context, Result};
use bus::log::canlog::{BusEvent, Direction};
use bus::log::{decode_as, BusErrorRecord, CanFrameRecord, Topic};
use hil_analysis::stats::Percentiles;
use protocol::busload::{frame_bits_unstuffed, frame_bits_worst_case};
use protocol::messages::spec_of;
use protocol::{CanFrame, Receiver, SkipPolicy};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The figures of a frames-only log.
#[derive(Debug, Clone, Serialize)]
pub struct BusFigures {
    pub frames: u64,
    pub error_frames: u64,
    /// From the first record to the last, s.
    pub span_s: f64,
    /// `sent.SYNC`, `received.FEEDBACK`, `received.0x123`: by the native protocol's names.
    pub by_kind: BTreeMap<String, u64>,
    /// Frames with a native-protocol ID that its receiver refuses, by reason.
    pub rejected: BTreeMap<String, u64>,
    pub lost_by_counter: u64,
    /// The load these frames put on a bus of `bitrate_bps` over the span: without stuffing,
    /// and with the worst case of it, %.
    pub bitrate_bps: f64,
    pub load_percent: [f64; 2],
    /// The interval between consecutive frames of each kind (of 3 frames or more), µs.
    pub period_us: BTreeMap<String, Percentiles>,
    /// Frames this harness's bus cannot carry (extended IDs, remote frames), counted only.
    pub foreign_frames: u64,
}

/// One frame as the figures take it.
struct Seen {
    time_ns: u64,
    sent: bool,
    frame: CanFrame,
}

/// The first 4 KiB of the file at `path` (what the formats are told apart by).
fn head_of(path: &Path) -> Option<Vec<u8>> {
    let mut f = std::fs::File::open(path).ok()?;
    let mut b = vec![0u8; 4096];
    let n = std::io::Read::read(&mut f, &mut b).ok()?;
    b.truncate(n);
    Some(b)
}

fn is_mcap(path: &Path) -> bool {
    head_of(path).is_some_and(|h| h.starts_with(mcap::MAGIC))
}

/// Whether `path` is a log for this report: another tool's, or a converted one.
pub fn is_frames_only(path: &Path) -> bool {
    let Some(head) = head_of(path) else {
        return false;
    };
    if super::canlog::Format::of(&head).is_some() || head.trim_ascii_start().starts_with(b"(") {
        return true;
    }
    head.starts_with(mcap::MAGIC)
        && bus::log::front_matter(path).is_ok_and(|f| f.info("kind") == Some(CONVERTED_KIND))
}

/// The figures of the frames-only log at `path`.
pub fn bus_figures(path: &Path, bitrate_bps: f64) -> Result<BusFigures> {
    let mut seen = vec![];
    let (mut errors, mut foreign) = (vec![], 0u64);
    // An MCAP log is read by the log reader; only another tool's is read whole here.
    let bytes = if is_mcap(path) {
        vec![]
    } else {
        std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?
    };
    if let Some((_, log)) = read_frames_log(path, &bytes)? {
        for r in log.records {
            match r.event {
                BusEvent::Data {
                    id,
                    extended: false,
                    data,
                } => match u16::try_from(id)
                    .ok()
                    .and_then(|id| CanFrame::new(id, &data))
                {
                    Some(frame) => seen.push(Seen {
                        time_ns: r.time_ns,
                        sent: r.direction == Direction::Tx,
                        frame,
                    }),
                    None => foreign += 1,
                },
                BusEvent::Error => errors.push(r.time_ns),
                _ => foreign += 1,
            }
        }
    } else {
        check_front(path, &[CONVERTED_KIND])?;
        let log = bus::log::read_log(path)?;
        for m in &log.messages {
            let c = &log.summary.channels[&m.channel];
            match c.kind() {
                Topic::Frames => {
                    let f = decode_as::<CanFrameRecord>(&c.topic, &m.data)?;
                    let frame = u16::try_from(f.id)
                        .ok()
                        .and_then(|id| CanFrame::new(id, &f.data));
                    match frame.filter(|fr| fr.id() <= 0x7FF) {
                        Some(frame) => seen.push(Seen {
                            time_ns: f.timestamp_ns,
                            sent: f.transmitted,
                            frame,
                        }),
                        None => foreign += 1,
                    }
                }
                Topic::BusErrors => {
                    errors.push(decode_as::<BusErrorRecord>(&c.topic, &m.data)?.timestamp_ns)
                }
                _ => {}
            }
        }
    }
    Ok(figures(&seen, &errors, foreign, bitrate_bps))
}

fn figures(seen: &[Seen], errors: &[u64], foreign: u64, bitrate_bps: f64) -> BusFigures {
    let kind = |s: &Seen| {
        let name = spec_of(s.frame.id())
            .map_or_else(|| format!("0x{:03X}", s.frame.id()), |m| m.name.to_owned());
        format!("{}.{name}", if s.sent { "sent" } else { "received" })
    };
    let mut by_kind = BTreeMap::new();
    let mut times: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    let (mut rx_sent, mut rx_received) = (
        Receiver::new(SkipPolicy::AcceptAndCount),
        Receiver::new(SkipPolicy::AcceptAndCount),
    );
    let mut bits = [0u64; 2];
    for s in seen {
        let k = kind(s);
        *by_kind.entry(k.clone()).or_insert(0u64) += 1;
        times.entry(k).or_default().push(s.time_ns);
        let len = s.frame.data().len();
        bits[0] += u64::from(frame_bits_unstuffed(len));
        bits[1] += u64::from(frame_bits_worst_case(len));
        if spec_of(s.frame.id()).is_some() {
            let rx = if s.sent {
                &mut rx_sent
            } else {
                &mut rx_received
            };
            let _ = rx.accept(&s.frame);
        }
    }
    let all = seen.iter().map(|s| s.time_ns).chain(errors.iter().copied());
    let (first, last) = all.fold((u64::MAX, 0), |(lo, hi), t| (lo.min(t), hi.max(t)));
    let span_s = if last > first {
        (last - first) as f64 / 1e9
    } else {
        0.0
    };
    let load = |b: u64| {
        if span_s > 0.0 {
            100.0 * b as f64 / bitrate_bps / span_s
        } else {
            0.0
        }
    };
    let mut rejected = rx_sent.stats().rejected.clone();
    for (reason, n) in &rx_received.stats().rejected {
        *rejected.entry(reason.clone()).or_insert(0) += n;
    }
    let period_us = times
        .into_iter()
        .filter(|(_, t)| t.len() >= 3)
        .map(|(k, mut t)| {
            t.sort_unstable();
            let gaps: Vec<f64> = t.windows(2).map(|w| (w[1] - w[0]) as f64 / 1e3).collect();
            (k, Percentiles::of(&gaps))
        })
        .collect();
    BusFigures {
        frames: seen.len() as u64,
        error_frames: errors.len() as u64,
        span_s,
        by_kind,
        rejected,
        lost_by_counter: rx_sent.stats().lost_total() + rx_received.stats().lost_total(),
        bitrate_bps,
        load_percent: [load(bits[0]), load(bits[1])],
        period_us,
        foreign_frames: foreign,
    }
}

/// The figures as people read them.
pub fn render(path: &Path, f: &BusFigures) -> String {
    let list = |m: &BTreeMap<String, u64>| {
        if m.is_empty() {
            "none".to_owned()
        } else {
            m.iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    let mut out = format!(
        "{}: {} frames and {} error frames over {:.3} s{}\n",
        path.display(),
        f.frames,
        f.error_frames,
        f.span_s,
        if f.foreign_frames > 0 {
            format!(
                " ({} more this harness's bus cannot carry: extended IDs, remote frames)",
                f.foreign_frames
            )
        } else {
            String::new()
        }
    );
    out += &format!("  frames: {}\n", list(&f.by_kind));
    out += &format!(
        "  rejected by the protocol: {}; lost by counter: {}\n",
        list(&f.rejected),
        f.lost_by_counter
    );
    out += &format!(
        "  bus load at {:.0} kbit/s: {:.1} % without stuffing, {:.1} % worst case\n",
        f.bitrate_bps / 1e3,
        f.load_percent[0],
        f.load_percent[1]
    );
    for (k, p) in &f.period_us {
        out += &format!(
            "  period of {k}: p50 {:.1} / p99 {:.1} / max {:.1} us\n",
            p.p50, p.p99, p.max
        );
    }
    out
}
