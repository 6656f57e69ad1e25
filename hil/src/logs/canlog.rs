//! Logs of other CAN tools, in and out (`hil export --asc/--blf`, `hil play`, `hil convert`),
//! through the log crate's one record ([`BusRecord`]): a format added there is a variant here.

use super::replay::Playable;
use crate::logs::{check_front, note_recovery, scan_log_with};
use anyhow::{bail, Context, Result};
use bus::log::canlog::asc::{parse_asc, AscWriter};
use bus::log::canlog::blf::{parse_blf, BlfWriter};
use bus::log::canlog::mdf::{parse_mf4, Mf4Writer};
use bus::log::canlog::{BusEvent, BusLogWriter, BusRecord, CanLog, Direction, Position};
use bus::log::{decode_as, BusErrorRecord, CanFrameRecord, LogError, LogWriter, Topic};
use protocol::CanFrame;
use std::collections::BTreeMap;
use std::path::Path;

/// The kinds of this harness's logs that hold frames: what a node wrote, and what
/// `hil convert` made of another tool's log.
pub const FRAME_LOG_KINDS: [&str; 3] = ["controller", "plant-emulator", CONVERTED_KIND];

/// The kind of a log `hil convert` wrote.
pub const CONVERTED_KIND: &str = "converted";

/// A CAN log format of other tools.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Vector ASC.
    Asc,
    /// Vector BLF.
    Blf,
    /// ASAM MDF 4 bus logging.
    Mf4,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Self::Asc => "ASC",
            Self::Blf => "BLF",
            Self::Mf4 => "MDF4",
        }
    }

    /// The format of a file, from its text: `None` when it is none of these.
    pub fn of(bytes: &[u8]) -> Option<Self> {
        if bytes.starts_with(b"LOGG") {
            return Some(Self::Blf);
        }
        // Finished, and unfinished (its writer died).
        if bytes.starts_with(b"MDF     ") || bytes.starts_with(b"UnFinMF ") {
            return Some(Self::Mf4);
        }
        // ASC begins with its header (`date`, `base`, comments) or its trigger block.
        let head = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]).to_ascii_lowercase();
        let first = head
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty() && !l.starts_with("//"))?;
        [
            "date ",
            "base ",
            "begin triggerblock",
            "internal events logged",
            "no internal events logged",
        ]
        .iter()
        .any(|p| first.starts_with(p))
        .then_some(Self::Asc)
    }

    fn read(self, bytes: &[u8]) -> Result<CanLog> {
        match self {
            Self::Asc => {
                let text = std::str::from_utf8(bytes).map_err(|e| {
                    let line = 1 + bytes[..e.valid_up_to()]
                        .iter()
                        .filter(|b| **b == b'\n')
                        .count();
                    anyhow::anyhow!("ASC line {line} is not UTF-8 text")
                })?;
                Ok(parse_asc(text)?)
            }
            Self::Blf => Ok(parse_blf(bytes)?),
            Self::Mf4 => Ok(parse_mf4(bytes)?),
        }
    }
}

/// The log at `path` when it is another tool's (`None` when it is not), read whole, with a
/// note when it was cut short.
pub fn read_foreign(path: &Path, bytes: &[u8]) -> Result<Option<(Format, CanLog)>> {
    let Some(format) = Format::of(bytes) else {
        return Ok(None);
    };
    let log = format
        .read(bytes)
        .with_context(|| format!("{} (read as {})", path.display(), format.name()))?;
    if let Some(t) = &log.truncated {
        eprintln!("note: {}: {t}", path.display());
    }
    Ok(Some((format, log)))
}

/// The log at `path` as records, for `hil convert` and `hil report`: another tool's, or a
/// candump `-L` log (each interface a channel, numbered in the order it first appears, every
/// frame `Rx`: candump's lines say no direction); `None` when it is neither. Its format's name
/// with it.
pub fn read_frames_log(path: &Path, bytes: &[u8]) -> Result<Option<(&'static str, CanLog)>> {
    if let Some((format, log)) = read_foreign(path, bytes)? {
        return Ok(Some((format.name(), log)));
    }
    let Ok(text) = std::str::from_utf8(bytes) else {
        return Ok(None);
    };
    if !text.trim_start().starts_with('(') {
        return Ok(None);
    }
    let frames = bus::log::candump::parse_candump(text)
        .with_context(|| format!("{} (read as candump)", path.display()))?;
    let mut log = CanLog::default();
    let mut numbers: BTreeMap<String, u16> = BTreeMap::new();
    for f in frames {
        let next = numbers.len() as u16 + 1;
        let channel = *numbers.entry(f.iface.clone()).or_insert(next);
        log.channel_names.entry(channel).or_insert(f.iface);
        log.records.push(BusRecord {
            time_ns: f.timestamp_ns,
            channel,
            direction: Direction::Rx,
            event: BusEvent::Data {
                id: u32::from(f.frame.id()),
                extended: false,
                data: f.frame.data().to_vec(),
            },
            at: Position::Line(f.line),
        });
    }
    Ok(Some(("candump", log)))
}

/// The frames of another tool's log to play, each named by its place. What this harness's bus
/// cannot carry is refused by place, as a candump log's lines are.
pub fn playable(path: &Path, format: Format, log: &CanLog) -> Result<Playable> {
    let mut p = Playable {
        unit: match format {
            Format::Asc => "line",
            // A BLF record's place is its container's.
            Format::Blf => "the object container at byte",
            Format::Mf4 => "the record at byte",
        },
        ..Default::default()
    };
    for r in &log.records {
        let at = |what: &str| anyhow::anyhow!("{}: {}: {what}", path.display(), r.at);
        let frame = match &r.event {
            BusEvent::Data {
                id,
                extended: false,
                data,
            } => u16::try_from(*id)
                .ok()
                .and_then(|id| CanFrame::new(id, data))
                .ok_or_else(|| at("not a frame of an 11-bit ID and 0 to 8 bytes"))?,
            BusEvent::Data { extended: true, .. } | BusEvent::Remote { extended: true, .. } => {
                return Err(at(
                    "an extended (29-bit) ID: this harness's bus carries 11-bit IDs only",
                ))
            }
            BusEvent::Remote { .. } => {
                return Err(at(
                    "a remote frame: this harness's bus carries data frames only",
                ))
            }
            BusEvent::Error => return Err(at("an error frame: not a frame to play")),
        };
        p.places.push(match r.at {
            Position::Line(n) => n,
            Position::Offset(o) => o as usize,
        });
        p.frames.push((r.time_ns, frame));
    }
    Ok(p)
}

/// What the records of one MCAP message are: a frame or an error frame of a channel.
fn record_of(
    m: bus::log::MessageRef<'_>,
) -> Option<Result<(u16, Direction, BusEvent, u64), LogError>> {
    match m.channel.kind() {
        Topic::Frames => Some(
            decode_as::<CanFrameRecord>(&m.channel.topic, m.data).map(|f| {
                let dir = if f.transmitted {
                    Direction::Tx
                } else {
                    Direction::Rx
                };
                let event = BusEvent::Data {
                    id: f.id,
                    extended: false,
                    data: f.data,
                };
                (m.channel_id, dir, event, f.timestamp_ns)
            }),
        ),
        Topic::BusErrors => Some(
            decode_as::<BusErrorRecord>(&m.channel.topic, m.data)
                .map(|e| (m.channel_id, Direction::Rx, BusEvent::Error, e.timestamp_ns)),
        ),
        _ => None,
    }
}

/// Write every frame and error frame of the MCAP log at `path` to `out` in `format`, in file
/// order, each bus a channel numbered from 1 (in the order of the buses' names) and named in
/// the file where the format can say it. On an error the partial file is removed. The number
/// of records.
pub fn export(path: &Path, out: &Path, format: Format) -> Result<usize> {
    check_front(path, &FRAME_LOG_KINDS)?;
    // The header names the buses, so they are needed before the first record: the channels
    // come before their messages, and only a pass over the log finds them all. Frames and
    // errors of one bus share its number.
    // The earliest record starts the file (records are in arrival order, and a format's times
    // count from its start).
    let mut earliest = u64::MAX;
    let channels = scan_log_with(path, record_of, |_, rec| {
        if let Some(rec) = rec {
            earliest = earliest.min(rec?.3);
        }
        Ok::<(), anyhow::Error>(())
    })?
    .channels;
    let earliest = (earliest < u64::MAX).then_some(earliest);
    let buses: std::collections::BTreeSet<String> = channels
        .values()
        .filter_map(|c| c.interface().map(str::to_owned))
        .collect();
    let numbers: BTreeMap<String, u16> = buses
        .iter()
        .enumerate()
        .map(|(i, b)| (b.clone(), i as u16 + 1))
        .collect();
    let names: Vec<(u16, String)> = numbers.iter().map(|(b, n)| (*n, b.clone())).collect();
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut writer: Box<dyn BusLogWriter> = match format {
        Format::Asc => {
            let w = AscWriter::new(std::io::BufWriter::new(file), &names);
            Box::new(match earliest {
                Some(t) => w.starting_at(t),
                None => w,
            })
        }
        Format::Blf => {
            let w = BlfWriter::new(std::io::BufWriter::new(file))?;
            Box::new(match earliest {
                Some(t) => w.starting_at(t),
                None => w,
            })
        }
        Format::Mf4 => {
            let w = Mf4Writer::new(std::io::BufWriter::new(file), &names)?;
            Box::new(match earliest {
                Some(t) => w.starting_at(t),
                None => w,
            })
        }
    };
    let mut n = 0usize;
    let mut write = || -> Result<()> {
        let summary = scan_log_with(path, record_of, |m, rec| {
            let Some(rec) = rec else { return Ok(()) };
            let (_, direction, event, time_ns) = rec?;
            let bus = m.channel.interface().unwrap_or("can");
            let channel = numbers.get(bus).copied().unwrap_or(1);
            n += 1;
            writer
                .record(&BusRecord {
                    time_ns,
                    channel,
                    direction,
                    event,
                    at: Position::Offset(0),
                })
                .map_err(anyhow::Error::from)
        })?;
        writer.finish()?;
        note_recovery(path, &summary);
        Ok(())
    };
    match write() {
        Ok(()) => Ok(n),
        Err(e) => {
            let _ = std::fs::remove_file(out);
            Err(e.context(format!("exporting {} as {}", path.display(), format.name())))
        }
    }
}

/// Turn another tool's log at `input` into an MCAP log of this harness at `out` (the DBC
/// attached, as every log has it): each channel's frames on `/can` and its error frames on
/// `/can/errors`, under the channel's name (`can1`, `can2`, ... where the file names none).
/// The number of records.
pub fn convert(input: &Path, out: &Path) -> Result<usize> {
    let bytes = std::fs::read(input).with_context(|| format!("cannot read {}", input.display()))?;
    let Some((format, log)) = read_frames_log(input, &bytes)? else {
        bail!(
            "{} is not a log format hil convert reads (ASC, BLF, MDF4 or candump -L)",
            input.display()
        );
    };
    let config = serde_json::json!({
        "source": input.display().to_string(),
        "format": format,
    });
    let name = |c: u16| {
        log.channel_names
            .get(&c)
            .cloned()
            .unwrap_or_else(|| format!("can{c}"))
    };
    let write = || -> Result<()> {
        let mut w = LogWriter::create_manual(out, CONVERTED_KIND, &config.to_string())?;
        for r in &log.records {
            let bus = name(r.channel);
            match &r.event {
                BusEvent::Data { id, extended, data } => {
                    if *extended {
                        bail!(
                            "{}: {}: an extended (29-bit) ID: this harness's logs hold 11-bit IDs only",
                            input.display(),
                            r.at
                        );
                    }
                    let ch = w.frames_channel(&bus)?;
                    let rec = CanFrameRecord {
                        timestamp_ns: r.time_ns,
                        id: *id,
                        data: data.clone(),
                        transmitted: r.direction == Direction::Tx,
                    };
                    w.write(ch, r.time_ns, &rec)?;
                }
                BusEvent::Remote { .. } => bail!(
                    "{}: {}: a remote frame: this harness's logs hold data frames only",
                    input.display(),
                    r.at
                ),
                BusEvent::Error => {
                    let ch = w.errors_channel(&bus)?;
                    let rec = BusErrorRecord {
                        timestamp_ns: r.time_ns,
                        description: "error frame".into(),
                        ..Default::default()
                    };
                    w.write(ch, r.time_ns, &rec)?;
                }
            }
        }
        w.finish()?;
        Ok(())
    };
    match write() {
        Ok(()) => Ok(log.records.len()),
        Err(e) => {
            let _ = std::fs::remove_file(out);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Format;

    #[test]
    fn a_file_is_told_by_its_first_bytes() {
        assert_eq!(Format::of(b"LOGG\x90\0\0\0"), Some(Format::Blf));
        assert_eq!(Format::of(b"MDF     4.10    "), Some(Format::Mf4));
        assert_eq!(Format::of(b"UnFinMF 4.10    "), Some(Format::Mf4));
        for asc in [
            "date Thu Dec 24 03:14:15.123 pm 2026\nbase hex  timestamps absolute\n",
            "// a comment first\n\nbase dec  timestamps relative\n",
            "Begin Triggerblock\n0.1 1 123 Rx d 0\n",
            "no internal events logged\n",
        ] {
            assert_eq!(Format::of(asc.as_bytes()), Some(Format::Asc), "{asc}");
        }
        // candump -L, an MCAP file, text that is none of them.
        for other in [
            &b"(1436509052.249713) vcan0 123#DEADBEEF\n"[..],
            b"\x89MCAP0\r\n",
            b"hello\n",
            b"",
        ] {
            assert_eq!(Format::of(other), None);
        }
    }
}
