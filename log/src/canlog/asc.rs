//! Vector ASC, the ASCII log of CANoe and CANalyzer (and python-can's `ASCWriter`).
//!
//! A header (`date`, `base hex|dec  timestamps absolute|relative`, `internal events logged`,
//! `//` comments), then `Begin Triggerblock DATE`, one event per line, `End TriggerBlock`. A
//! classic frame is `TIME CHANNEL ID DIR d DLC BYTES...` (an `x` after the ID: extended), a
//! remote frame `TIME CHANNEL ID DIR r [DLC]`, an error frame `TIME CHANNEL ErrorFrame`.
//! TIME is seconds from the start of the measurement (`absolute`) or from the event before
//! (`relative`); the start is the trigger block's date, which has milliseconds.
//!
//! Dates are written and read as UTC (the format says nothing of a time zone: a file from a
//! machine on local time reads shifted by its offset). Written: 6 decimals (µs). Read: any
//! number of decimals up to 9. Lines of other events (statistics, chip status, J1939 and the
//! like) are skipped and counted; CAN FD lines are refused by line, as is anything that does
//! not read as its event.

use super::civil::{civil_from_days, days_from_civil, weekday, MONTHS, WEEKDAYS};
use super::{max_id, BusEvent, BusLogWriter, BusRecord, CanLog, Direction, Position};
use std::io::Write;
use thiserror::Error;

/// A line that cannot be read, and why.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("ASC line {line}: {problem}")]
pub struct AscError {
    pub line: usize,
    pub problem: String,
}

const NS: u64 = 1_000_000_000;

/// The date of Unix time `ns` as Vector writes it: `Thu Dec 24 03:14:15.123 pm 2026`.
fn vector_date(ns: u64) -> String {
    let secs = ns / NS;
    let days = (secs / 86_400) as i64;
    let (year, month, day) = civil_from_days(days);
    let in_day = secs % 86_400;
    let (h, m, s) = (in_day / 3600, in_day / 60 % 60, in_day % 60);
    let (h12, half) = match h {
        0 => (12, "am"),
        1..=11 => (h, "am"),
        12 => (12, "pm"),
        _ => (h - 12, "pm"),
    };
    format!(
        "{} {} {day:02} {h12:02}:{m:02}:{s:02}.{:03} {half} {year}",
        WEEKDAYS[weekday(days) as usize],
        MONTHS[month as usize - 1],
        ns % NS / 1_000_000,
    )
}

/// Seconds with 6 decimals from integer ns (no float: the µs are exact).
fn seconds(ns: u64) -> String {
    format!("{}.{:06}", ns / NS, ns % NS / 1000)
}

/// Writes an ASC log. The trigger block starts at the first record's time cut to the
/// millisecond (the date's resolution), so that date plus offset is every record's time to
/// the microsecond.
#[derive(Debug)]
pub struct AscWriter<W: Write> {
    out: W,
    channel_names: Vec<(u16, String)>,
    /// The trigger block's start, once its header is written.
    start_ns: Option<u64>,
    /// The start asked for: the earliest record's time, when the caller knows it.
    start_at: Option<u64>,
    finished: bool,
}

impl<W: Write> AscWriter<W> {
    /// A writer to `out`; `channel_names` go into the header as comments (`// channel 1 vcan0`),
    /// which this reader takes back and other readers skip.
    pub fn new(out: W, channel_names: &[(u16, String)]) -> Self {
        Self {
            out,
            channel_names: channel_names.to_vec(),
            start_ns: None,
            start_at: None,
            finished: false,
        }
    }

    /// Start the trigger block at `ns` (cut to the millisecond), not at the first record's
    /// time: a log's records are in arrival order, and one before the start would be written
    /// at it.
    pub fn starting_at(mut self, ns: u64) -> Self {
        self.start_at = Some(ns);
        self
    }

    fn header(&mut self, start_ns: u64) -> std::io::Result<()> {
        let date = vector_date(start_ns);
        writeln!(self.out, "date {date}")?;
        writeln!(self.out, "base hex  timestamps absolute")?;
        writeln!(self.out, "internal events logged")?;
        writeln!(self.out, "// written by the pantograph HIL harness")?;
        for (n, name) in &self.channel_names {
            writeln!(self.out, "// channel {n} {name}")?;
        }
        writeln!(self.out, "Begin Triggerblock {date}")?;
        writeln!(self.out, "{:>11} Start of measurement", seconds(0))
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

impl<W: Write> BusLogWriter for AscWriter<W> {
    fn record(&mut self, r: &BusRecord) -> std::io::Result<()> {
        let start = match self.start_ns {
            Some(s) => s,
            None => {
                let first = self.start_at.unwrap_or(r.time_ns);
                let s = first - first % 1_000_000;
                self.header(s)?;
                self.start_ns = Some(s);
                s
            }
        };
        // A record before the start (logs are written in arrival order, not sorted) is
        // written at the start: the format has no negative times.
        let t = seconds(r.time_ns.saturating_sub(start));
        let dir = match r.direction {
            Direction::Rx => "Rx",
            Direction::Tx => "Tx",
        };
        let id = |id: u32, extended: bool| format!("{id:X}{}", if extended { "x" } else { "" });
        match &r.event {
            BusEvent::Error => writeln!(self.out, "{t:>11} {}  ErrorFrame", r.channel),
            BusEvent::Remote {
                id: i,
                extended,
                dlc,
            } => writeln!(
                self.out,
                "{t:>11} {}  {:<15} {dir:<4} r {dlc:x}",
                r.channel,
                id(*i, *extended)
            ),
            BusEvent::Data {
                id: i,
                extended,
                data,
            } => {
                let bytes: Vec<String> = data.iter().map(|b| format!("{b:02X}")).collect();
                writeln!(
                    self.out,
                    "{t:>11} {}  {:<15} {dir:<4} d {:x} {}",
                    r.channel,
                    id(*i, *extended),
                    data.len(),
                    bytes.join(" ")
                )
            }
        }
    }

    fn finish(&mut self) -> std::io::Result<()> {
        if !self.finished {
            if self.start_ns.is_none() {
                self.header(0)?;
            }
            writeln!(self.out, "End TriggerBlock")?;
            self.finished = true;
        }
        self.out.flush()
    }
}

/// `s` quoted for an error, cut to 40 characters.
fn quote(s: &str) -> String {
    let mut q: String = s.chars().take(40).collect();
    if q.len() < s.len() {
        q.push('…');
    }
    format!("{q:?}")
}

/// A decimal number of seconds as ns: up to 9 decimals, each weighed by its place.
fn parse_seconds(s: &str) -> Option<u64> {
    let (whole, frac) = s.split_once('.').unwrap_or((s, ""));
    let digits = |d: &str| d.bytes().all(|b| b.is_ascii_digit());
    if whole.is_empty() || !digits(whole) || !digits(frac) || frac.len() > 9 {
        return None;
    }
    let frac_ns = if frac.is_empty() {
        0
    } else {
        frac.parse::<u64>().ok()? * 10u64.pow(9 - frac.len() as u32)
    };
    whole
        .parse::<u64>()
        .ok()?
        .checked_mul(NS)?
        .checked_add(frac_ns)
}

/// A date as the header and the trigger block give it, after the weekday:
/// `Dec 24 03:14:15.123 pm 2026` or `Dec 24 15:14:15.123 2026` (or without the fraction),
/// English or German month names. Unix ns, read as UTC.
fn parse_date(text: &str) -> Option<u64> {
    let mut parts = text.split_whitespace();
    let month_name = parts.next()?;
    const GERMAN: [(&str, u32); 4] = [("Mär", 3), ("Mai", 5), ("Okt", 10), ("Dez", 12)];
    let month = MONTHS
        .iter()
        .position(|m| m.eq_ignore_ascii_case(month_name))
        .map(|i| i as u32 + 1)
        .or_else(|| GERMAN.iter().find(|(n, _)| *n == month_name).map(|g| g.1))?;
    let day: u32 = parts.next()?.parse().ok()?;
    let clock = parts.next()?;
    let (mut next, mut half) = (parts.next()?, None);
    if next.eq_ignore_ascii_case("am") || next.eq_ignore_ascii_case("pm") {
        half = Some(next.eq_ignore_ascii_case("pm"));
        next = parts.next()?;
    }
    // Years the times can hold (ns since 1970 in 64 bits end in 2554).
    let year: i64 = next.parse().ok().filter(|y| (1970..=2554).contains(y))?;
    if parts.next().is_some() {
        return None;
    }
    let mut hms = clock.splitn(3, ':');
    let h: u64 = hms.next()?.parse().ok()?;
    let m: u64 = hms.next()?.parse().ok()?;
    let s_ns = parse_seconds(hms.next()?)?;
    let h = match half {
        None if h < 24 => h,
        Some(pm) if (1..=12).contains(&h) => h % 12 + if pm { 12 } else { 0 },
        _ => return None,
    };
    if m >= 60 || s_ns >= 61 * NS {
        return None;
    }
    let days = u64::try_from(days_from_civil(year, month, day)?).ok()?;
    days.checked_mul(86_400)?
        .checked_add(h * 3600 + m * 60)?
        .checked_mul(NS)?
        .checked_add(s_ns)
}

/// `WEEKDAY DATE` as [`parse_date`] reads the date.
fn parse_dated(text: &str) -> Option<u64> {
    let (_weekday, date) = text.trim_start().split_once(char::is_whitespace)?;
    parse_date(date)
}

/// How the numbers of a file are written, from its `base` line.
#[derive(Debug, Clone, Copy)]
struct Base {
    radix: u32,
    relative: bool,
}

/// Read an ASC log. Blank lines, comments and events that are not frames are skipped; a file
/// without `End TriggerBlock` is read up to its last whole line, and [`CanLog::truncated`]
/// says so.
pub fn parse_asc(text: &str) -> Result<CanLog, AscError> {
    let mut log = CanLog::default();
    let mut base = Base {
        radix: 16,
        relative: false,
    };
    let mut start_ns = 0u64;
    let mut last_ns = 0u64;
    let mut ended = false;
    let whole = text.ends_with('\n');
    let lines: Vec<&str> = text.lines().collect();
    for (i, raw) in lines.iter().enumerate() {
        let number = i + 1;
        let err = |problem: String| AscError {
            line: number,
            problem,
        };
        // A last line without its newline was being written when the file was cut (but
        // for the end marker, which some writers end without one).
        let end_marker = raw
            .trim()
            .to_ascii_lowercase()
            .starts_with("end triggerblock");
        if number == lines.len() && !whole && !raw.trim().is_empty() && !end_marker {
            log.truncated = Some(format!(
                "line {number} is cut short ({}): read up to line {}",
                quote(raw),
                number - 1
            ));
            break;
        }
        let line = raw.trim();
        let lower = line.to_ascii_lowercase();
        if line.is_empty() {
            continue;
        }
        if let Some(comment) = line.strip_prefix("//") {
            // `// channel N NAME`, as the writer names the buses.
            let mut w = comment.trim().splitn(3, ' ');
            if let (Some("channel"), Some(n), Some(name)) = (w.next(), w.next(), w.next()) {
                if let (Ok(n), false) = (n.parse(), name.trim().is_empty()) {
                    log.channel_names.insert(n, name.trim().to_owned());
                }
            }
            continue;
        }
        if ended {
            return Err(err(format!("{} after End TriggerBlock", quote(line))));
        }
        if lower.starts_with("date ") {
            // `date WEEKDAY DATE`: the start when no trigger block gives one.
            start_ns = parse_dated(&line["date ".len()..])
                .ok_or_else(|| err(format!("the date {} does not read", quote(line))))?;
            continue;
        }
        if lower.starts_with("base ") {
            let w: Vec<&str> = lower.split_whitespace().collect();
            base.radix = match w.get(1) {
                Some(&"hex") => 16,
                Some(&"dec") => 10,
                _ => return Err(err(format!("{}: the base is hex or dec", quote(line)))),
            };
            base.relative = match (w.get(2), w.get(3)) {
                (None, _) | (Some(&"timestamps"), Some(&"absolute")) => false,
                (Some(&"timestamps"), Some(&"relative")) => true,
                _ => {
                    return Err(err(format!(
                        "{}: timestamps are absolute or relative",
                        quote(line)
                    )))
                }
            };
            continue;
        }
        if lower.ends_with("internal events logged") {
            continue;
        }
        if lower.starts_with("begin triggerblock") {
            let date = &line["begin triggerblock".len()..];
            if !date.trim().is_empty() {
                start_ns = parse_dated(date)
                    .ok_or_else(|| err(format!("the date {} does not read", quote(line))))?;
            }
            last_ns = 0;
            continue;
        }
        if lower.starts_with("end triggerblock") {
            ended = true;
            continue;
        }
        let mut fields = line.split_whitespace();
        let time = fields.next().unwrap_or_default();
        let Some(offset_ns) = parse_seconds(time) else {
            return Err(err(format!(
                "{}: expected an event (TIME CHANNEL ...) or a header line",
                quote(line)
            )));
        };
        let offset_ns = if base.relative {
            last_ns
                .checked_add(offset_ns)
                .ok_or_else(|| err("the time runs past the year 2554".into()))?
        } else {
            offset_ns
        };
        last_ns = offset_ns;
        let time_ns = start_ns
            .checked_add(offset_ns)
            .ok_or_else(|| err("the time runs past the year 2554".into()))?;
        let rest: Vec<&str> = fields.collect();
        match rest.first() {
            Some(c) if c.eq_ignore_ascii_case("canfd") => {
                return Err(err(format!(
                    "{} is a CAN FD frame: this harness's bus is classic CAN",
                    quote(line)
                )))
            }
            Some(c) if c.bytes().all(|b| b.is_ascii_digit()) => {}
            // Start of measurement, statistics, chip status, J1939 and other events.
            _ => {
                log.skipped += 1;
                continue;
            }
        }
        let channel: u16 = rest[0]
            .parse()
            .map_err(|_| err(format!("the channel {} is not a number", quote(rest[0]))))?;
        let event = match event(&rest[1..], base) {
            Ok(Some(e)) => e,
            Ok(None) => {
                log.skipped += 1;
                continue;
            }
            Err(problem) => return Err(err(format!("{}: {problem}", quote(line)))),
        };
        let (direction, event) = event;
        log.records.push(BusRecord {
            time_ns,
            channel,
            direction,
            event,
            at: Position::Line(number),
        });
    }
    if !ended && log.truncated.is_none() {
        log.truncated = Some(format!(
            "no End TriggerBlock: read up to its last line, {}",
            lines.len()
        ));
    }
    Ok(log)
}

/// The event after the channel: a frame, an error frame, or `None` for another event on a
/// channel (a status line).
fn event(w: &[&str], base: Base) -> Result<Option<(Direction, BusEvent)>, String> {
    let Some(first) = w.first() else {
        return Err("nothing after the channel".into());
    };
    if first.eq_ignore_ascii_case("errorframe") {
        return Ok(Some((Direction::Rx, BusEvent::Error)));
    }
    let dir = match w.get(1).map(|d| d.to_ascii_lowercase()) {
        Some(d) if d == "rx" => Direction::Rx,
        Some(d) if d == "tx" => Direction::Tx,
        // Not a frame line: `1 Statistic: ...`, `1 Status: ...`.
        _ => return Ok(None),
    };
    let (digits, extended) = match first.strip_suffix(['x', 'X']) {
        Some(d) => (d, true),
        None => (*first, false),
    };
    let id = u32::from_str_radix(digits, base.radix)
        .ok()
        .filter(|&i| i <= max_id(extended))
        .ok_or_else(|| format!("the ID {} is not an ID of CAN", quote(first)))?;
    let number = |s: &str, what: &str| {
        u8::from_str_radix(s, base.radix)
            .map_err(|_| format!("the {what} {} does not read", quote(s)))
    };
    match w.get(2).map(|k| k.to_ascii_lowercase()).as_deref() {
        Some("r") => {
            let dlc = match w.get(3) {
                Some(d) if d.bytes().all(|b| b.is_ascii_hexdigit()) => number(d, "DLC")?,
                _ => 0,
            };
            Ok(Some((dir, BusEvent::Remote { id, extended, dlc })))
        }
        Some("d") => {
            let dlc = number(w.get(3).ok_or("no DLC after d")?, "DLC")?;
            if dlc > 15 {
                return Err(format!("the DLC {dlc} is above 15"));
            }
            // A classic frame's DLC above 8 still carries 8 bytes.
            let n = usize::from(dlc.min(8));
            let bytes = w
                .get(4..4 + n)
                .ok_or_else(|| format!("the DLC says {n} bytes, fewer follow"))?;
            let data = bytes
                .iter()
                .map(|b| number(b, "byte"))
                .collect::<Result<Vec<u8>, String>>()?;
            Ok(Some((dir, BusEvent::Data { id, extended, data })))
        }
        _ => Err("expected d (data) or r (remote) after the direction".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(time_ns: u64, channel: u16, direction: Direction, id: u32, bytes: &[u8]) -> BusRecord {
        BusRecord {
            time_ns,
            channel,
            direction,
            event: BusEvent::Data {
                id,
                extended: false,
                data: bytes.to_vec(),
            },
            at: Position::Line(0),
        }
    }

    #[test]
    fn the_date_is_vectors_twelve_hour_clock_in_utc() {
        // 2026-12-24 15:14:15.123 UTC: day 20 811 (see civil's test), 15 h 14 min 15.123 s.
        let ns = (20_811 * 86_400 + 15 * 3600 + 14 * 60 + 15) * NS + 123_456_789;
        assert_eq!(vector_date(ns), "Thu Dec 24 03:14:15.123 pm 2026");
        assert_eq!(
            vector_date(20_811 * 86_400 * NS),
            "Thu Dec 24 12:00:00.000 am 2026"
        );
        assert_eq!(
            parse_date("Dec 24 03:14:15.123 pm 2026"),
            Some(ns - 456_789)
        );
        assert_eq!(parse_date("Dez 24 15:14:15.123 2026"), Some(ns - 456_789));
        assert_eq!(parse_date("Dec 24 15:14:15 2026"), Some(ns - 123_456_789));
        assert_eq!(parse_date("Dec 24 13:14:15 pm 2026"), None);
        assert_eq!(parse_date("Feb 30 01:00:00 2026"), None);
    }

    #[test]
    fn written_frames_read_back_to_the_microsecond() {
        let t0 = 1_766_589_255_123_456_789;
        let records = vec![
            data(t0, 1, Direction::Tx, 0x080, &[0x01, 0x02]),
            data(t0 + 1_000_999, 1, Direction::Rx, 0x181, &[]),
            BusRecord {
                time_ns: t0 + 2_000_000,
                channel: 2,
                direction: Direction::Rx,
                event: BusEvent::Error,
                at: Position::Line(0),
            },
        ];
        let mut w = AscWriter::new(Vec::new(), &[(1, "vcan0".into()), (2, "bench bus".into())]);
        for r in &records {
            w.record(r).unwrap();
        }
        w.finish().unwrap();
        let text = String::from_utf8(w.into_inner()).unwrap();
        assert!(
            text.contains("   0.000456 1  80              Tx   d 2 01 02\n"),
            "{text}"
        );
        let back = parse_asc(&text).unwrap();
        assert_eq!(back.truncated, None);
        assert_eq!(back.channel_names[&2], "bench bus");
        assert_eq!(back.records.len(), 3);
        for (a, b) in records.iter().zip(&back.records) {
            assert_eq!(b.time_ns, a.time_ns - a.time_ns % 1000, "to the µs");
            assert_eq!(
                (a.channel, a.direction, &a.event),
                (b.channel, b.direction, &b.event)
            );
        }
    }

    #[test]
    fn a_year_no_time_can_hold_is_refused_not_overflowed() {
        // Found by the asc fuzz target: the year 4e16 overflowed the day count.
        assert_eq!(parse_date("Dec 24 15:34:2.3219 40000000000000052"), None);
        assert_eq!(parse_date("Dec 24 15:34:02 2555"), None);
        assert_eq!(parse_date("Jan 1 00:00:00 1969"), None);
        let e = parse_asc("date Thu Dec 24 15:34:2.3219 40000000000000052\n").unwrap_err();
        assert_eq!(e.line, 1);
        assert!(e.problem.contains("does not read"), "{e}");
    }

    #[test]
    fn relative_times_decimal_numbers_and_other_events() {
        let text = "date Thu Dec 24 03:14:15.000 pm 2026\nbase dec  timestamps relative\n\
                    no internal events logged\nBegin Triggerblock\n\
                    0.5 1 128 Rx d 2 1 255 Length = 0\n\
                    0.25 1 Statistic: D 0 R 0\n\
                    0.25 2 1000x Tx r 8\n\
                    0.001 CAN 1 Status:chip status error active\nEnd TriggerBlock\n";
        let log = parse_asc(text).unwrap();
        let start = parse_date("Dec 24 15:14:15 2026").unwrap();
        assert_eq!(log.skipped, 2);
        assert_eq!(log.records.len(), 2);
        assert_eq!(log.records[0].time_ns, start + 500_000_000);
        assert_eq!(
            log.records[0].event,
            BusEvent::Data {
                id: 128,
                extended: false,
                data: vec![1, 255]
            }
        );
        assert_eq!(log.records[1].time_ns, start + 1_000_000_000);
        assert_eq!(
            log.records[1].event,
            BusEvent::Remote {
                id: 1000,
                extended: true,
                dlc: 8
            }
        );
    }

    #[test]
    fn a_bad_line_is_named_and_a_cut_file_is_read_to_its_last_whole_line() {
        let head = "base hex  timestamps absolute\nBegin Triggerblock\n0.1 1 123 Rx d 2 01 02\n";
        for (bad, says) in [
            ("0.2 1 123 Rx d 4 01 02\n", "fewer follow"),
            ("0.2 1 800 Rx d 1 01\n", "not an ID"),
            ("0.2 1 123 Rx d 1 0G\n", "byte"),
            (
                "0.2 CANFD 1 Rx 123 1 0 8 8 01 02 03 04 05 06 07 08\n",
                "CAN FD",
            ),
            ("hello\n", "expected an event"),
            ("0.2 1 123 Up d 1 00\n", ""),
        ] {
            let r = parse_asc(&format!("{head}{bad}End TriggerBlock\n"));
            if says.is_empty() {
                // A direction that is neither Rx nor Tx: not a frame line, skipped.
                assert_eq!(r.unwrap().skipped, 1);
                continue;
            }
            let e = r.unwrap_err();
            assert_eq!(e.line, 4, "{bad}");
            assert!(e.to_string().contains(says), "{e}");
        }
        let cut = parse_asc(&format!("{head}0.2 1 123 Rx d 2 0")).unwrap();
        assert_eq!(cut.records.len(), 1);
        assert!(cut.truncated.unwrap().contains("line 4 is cut short"));
        let unended = parse_asc(head).unwrap();
        assert_eq!(unended.records.len(), 1);
        assert!(unended.truncated.unwrap().contains("no End TriggerBlock"));
    }
}
