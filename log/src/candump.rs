//! candump `-L` logs (`(1436509052.249713) vcan0 123#DEADBEEF`, as can-utils' candump,
//! python-can and `hil export --candump` write them), parsed without I/O and without panics on
//! any text: a line this harness's bus cannot carry is an error naming the line and what is
//! wrong with it, never a frame silently changed.
//!
//! Taken: classic data frames with an 11-bit ID (three hex digits), 0 to 8 data bytes as hex
//! pairs (optionally separated by `.`), an optional trailing `R` or `T` (python-can's
//! direction). Refused, each by name: extended 29-bit IDs (eight hex digits), error frames,
//! remote frames (`R`), CAN FD frames (`##`), DLCs above 8 (`_`), odd hex, more than 8 bytes.

use protocol::frame::MAX_STANDARD_ID;
use protocol::CanFrame;
use thiserror::Error;

/// One frame of a candump log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CandumpFrame {
    /// Its line in the text, from 1.
    pub line: usize,
    /// Its time stamp, ns since the epoch.
    pub timestamp_ns: u64,
    pub iface: String,
    pub frame: CanFrame,
}

/// A line that cannot be taken, and why.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("candump line {line}: {problem}")]
pub struct CandumpError {
    /// The line, from 1.
    pub line: usize,
    pub problem: CandumpProblem,
}

/// What is wrong with a candump line. The offending text is quoted (escaped, and cut to
/// [`QUOTE_CHARS`] characters).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CandumpProblem {
    #[error("expected '(SECONDS.FRACTION) IFACE ID#DATA', got {0}")]
    Layout(String),
    #[error("the time stamp {0} is not (SECONDS.FRACTION) in decimal digits")]
    Timestamp(String),
    #[error("the time stamp {0} is too large (past the year 2554)")]
    TimestampRange(String),
    #[error("the ID {0} is not hexadecimal")]
    Id(String),
    #[error("the ID {0:#x} is above {MAX_STANDARD_ID:#x}, the largest 11-bit ID")]
    IdRange(u32),
    #[error("{0} is an extended (29-bit) ID: this harness's bus carries 11-bit IDs only")]
    ExtendedId(String),
    #[error("{0} is an error frame (its ID has the error flag 0x20000000): not a frame to play")]
    ErrorFrame(String),
    #[error("{0} is a remote frame: this harness's bus carries data frames only")]
    RemoteFrame(String),
    #[error("{0} is a CAN FD frame ('##'): this harness's bus is classic CAN")]
    CanFd(String),
    #[error("{0} has a DLC above 8 ('_'): this harness's bus carries 0 to 8 bytes")]
    LongDlc(String),
    #[error("the data {0} has an odd number of hex digits")]
    OddHex(String),
    #[error("the data {0} is not hexadecimal")]
    DataHex(String),
    #[error("the data {data} is {bytes} bytes, more than the 8 of a CAN frame")]
    TooLong { data: String, bytes: usize },
    #[error("unexpected {0} after the frame (only R or T may follow it)")]
    Trailing(String),
}

/// How many characters of a line's text an error quotes.
pub const QUOTE_CHARS: usize = 40;

/// `text` quoted for an error: escaped, at most [`QUOTE_CHARS`] characters.
fn quote(text: &str) -> String {
    let mut q: String = text.chars().take(QUOTE_CHARS).collect();
    if q.len() < text.len() {
        q.push('…');
    }
    format!("{q:?}")
}

/// Every frame of a candump `-L` log, in the order of its lines; blank lines are skipped.
pub fn parse_candump(text: &str) -> Result<Vec<CandumpFrame>, CandumpError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| {
            parse_line(l, n + 1).map_err(|problem| CandumpError {
                line: n + 1,
                problem,
            })
        })
        .collect()
}

/// One non-blank line.
pub fn parse_line(line: &str, number: usize) -> Result<CandumpFrame, CandumpProblem> {
    let mut parts = line.split_whitespace();
    let (Some(ts), Some(iface), Some(frame)) = (parts.next(), parts.next(), parts.next()) else {
        return Err(CandumpProblem::Layout(quote(line)));
    };
    if let Some(extra) = parts.next() {
        if !matches!(extra, "R" | "T") || parts.next().is_some() {
            return Err(CandumpProblem::Trailing(quote(extra)));
        }
    }
    let timestamp_ns = parse_timestamp(ts)?;
    Ok(CandumpFrame {
        line: number,
        timestamp_ns,
        iface: iface.to_owned(),
        frame: parse_frame(frame)?,
    })
}

/// `(SECONDS.FRACTION)` as ns; 1 to 9 digits of fraction, each weighed by its place.
fn parse_timestamp(ts: &str) -> Result<u64, CandumpProblem> {
    let bad = || CandumpProblem::Timestamp(quote(ts));
    let inner = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(bad)?;
    let (s, frac) = inner.split_once('.').ok_or_else(bad)?;
    let digits = |d: &str| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit());
    if !digits(s) || !digits(frac) || frac.len() > 9 {
        return Err(bad());
    }
    let range = || CandumpProblem::TimestampRange(quote(ts));
    let seconds: u64 = s.parse().map_err(|_| range())?;
    // `frac` is 1 to 9 ASCII digits: it parses, and scaled to 9 digits it is below 1e9.
    let fraction: u64 = frac.parse().map_err(|_| bad())?;
    let fraction_ns = fraction * 10u64.pow(9 - frac.len() as u32);
    seconds
        .checked_mul(1_000_000_000)
        .and_then(|ns| ns.checked_add(fraction_ns))
        .ok_or_else(range)
}

/// `ID#DATA`.
fn parse_frame(text: &str) -> Result<CanFrame, CandumpProblem> {
    let (id, data) = text
        .split_once('#')
        .ok_or_else(|| CandumpProblem::Layout(quote(text)))?;
    if !id.is_empty() && id.bytes().all(|b| b.is_ascii_hexdigit()) && id.len() == 8 {
        // candump writes an extended or error frame's ID as eight digits.
        let raw = u32::from_str_radix(id, 16).map_err(|_| CandumpProblem::Id(quote(id)))?;
        return Err(if raw & 0x2000_0000 != 0 {
            CandumpProblem::ErrorFrame(quote(text))
        } else {
            CandumpProblem::ExtendedId(quote(id))
        });
    }
    if id.is_empty() || id.len() > 3 || !id.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(CandumpProblem::Id(quote(id)));
    }
    let raw = u32::from_str_radix(id, 16).map_err(|_| CandumpProblem::Id(quote(id)))?;
    let id = u16::try_from(raw)
        .ok()
        .filter(|i| *i <= MAX_STANDARD_ID)
        .ok_or(CandumpProblem::IdRange(raw))?;
    if data.starts_with('#') {
        return Err(CandumpProblem::CanFd(quote(text)));
    }
    if data.starts_with(['R', 'r']) {
        return Err(CandumpProblem::RemoteFrame(quote(text)));
    }
    if data.contains('_') {
        return Err(CandumpProblem::LongDlc(quote(text)));
    }
    let bytes = parse_data(data)?;
    CanFrame::new(id, &bytes).ok_or(CandumpProblem::TooLong {
        data: quote(data),
        bytes: bytes.len(),
    })
}

/// Hex pairs, optionally separated by dots between bytes.
fn parse_data(data: &str) -> Result<Vec<u8>, CandumpProblem> {
    let hex: String = data.split('.').collect();
    if !hex.bytes().all(|b| b.is_ascii_hexdigit()) || data.split('.').any(|g| g.len() % 2 == 1) {
        return Err(if hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            CandumpProblem::OddHex(quote(data))
        } else {
            CandumpProblem::DataHex(quote(data))
        });
    }
    let bytes: Vec<u8> = hex
        .as_bytes()
        .chunks(2)
        .map(|pair| {
            // Two ASCII hex digits: both are valid digits, checked above.
            let digit =
                |b: Option<&u8>| b.and_then(|b| (*b as char).to_digit(16)).unwrap_or(0) as u8;
            digit(pair.first()) << 4 | digit(pair.get(1))
        })
        .collect();
    if bytes.len() > 8 {
        return Err(CandumpProblem::TooLong {
            data: quote(data),
            bytes: bytes.len(),
        });
    }
    Ok(bytes)
}

/// A frame as a candump `-L` line (no newline): `(seconds.micros) iface ID#DATA`.
pub fn candump_line(timestamp_ns: u64, iface: &str, id: u32, data: &[u8]) -> String {
    let hex: String = data.iter().map(|b| format!("{b:02X}")).collect();
    format!(
        "({}.{:06}) {} {:03X}#{}",
        timestamp_ns / 1_000_000_000,
        (timestamp_ns % 1_000_000_000) / 1000,
        iface,
        id,
        hex
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem(line: &str) -> CandumpProblem {
        parse_candump(line).expect_err(line).problem
    }

    #[test]
    fn a_classic_frame_is_read_with_its_time_and_interface() {
        let got = parse_candump("\n(1436509052.249713) vcan0 123#DEADBEEF\n").unwrap();
        assert_eq!(got.len(), 1);
        let f = &got[0];
        assert_eq!(f.line, 2);
        assert_eq!(f.timestamp_ns, 1_436_509_052_249_713_000);
        assert_eq!(f.iface, "vcan0");
        assert_eq!(f.frame.id(), 0x123);
        assert_eq!(f.frame.data(), &[0xDE, 0xAD, 0xBE, 0xEF]);
    }

    #[test]
    fn empty_data_dotted_data_and_a_direction_are_taken() {
        let got = parse_candump(
            "(1.000000) can0 080#\n(1.5) can0 7FF#11.22.33\n(2.000000) can0 180#0102 R",
        )
        .unwrap();
        assert_eq!(got[0].frame.data(), &[] as &[u8]);
        assert_eq!(got[1].frame.id(), 0x7FF);
        assert_eq!(got[1].frame.data(), &[0x11, 0x22, 0x33]);
        // One fractional digit is tenths of a second, not microseconds.
        assert_eq!(got[1].timestamp_ns, 1_500_000_000);
        assert_eq!(got[2].frame.data(), &[1, 2]);
    }

    #[test]
    fn a_frame_written_by_candump_line_reads_back() {
        let line = candump_line(12_345_678_901_234, "vcan0", 0x80, &[1, 0xAB]);
        assert_eq!(line, "(12345.678901) vcan0 080#01AB");
        let f = &parse_candump(&line).unwrap()[0];
        assert_eq!(f.timestamp_ns, 12_345_678_901_000);
        assert_eq!(f.frame.data(), &[1, 0xAB]);
    }

    #[test]
    fn odd_hex_is_refused_not_cut_to_a_byte() {
        assert!(matches!(
            problem("(1.000000) vcan0 123#01020"),
            CandumpProblem::OddHex(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 123#0.102"),
            CandumpProblem::OddHex(_)
        ));
    }

    #[test]
    fn non_ascii_text_is_an_error_not_a_panic() {
        // A multi-byte character where the old parser sliced bytes two by two.
        for line in [
            "(1.000000) vcan0 123#0é",
            "(1.000000) vcan0 1é#00",
            "(1.00é000) vcan0 123#00",
            "(١.000000) vcan0 123#00",
            "(1.000000) vcan0 123#ÿÿÿÿ",
        ] {
            let e = parse_candump(line).expect_err(line);
            assert_eq!(e.line, 1, "{line}");
        }
    }

    #[test]
    fn nine_or_more_bytes_are_refused() {
        let e = problem("(1.000000) vcan0 123#000102030405060708");
        assert_eq!(
            e,
            CandumpProblem::TooLong {
                data: "\"000102030405060708\"".into(),
                bytes: 9
            }
        );
        // Eight are a whole frame.
        assert!(parse_candump("(1.000000) vcan0 123#0001020304050607").is_ok());
    }

    #[test]
    fn extended_ids_error_frames_remote_and_fd_frames_are_named() {
        assert!(matches!(
            problem("(1.000000) vcan0 12345678#00"),
            CandumpProblem::ExtendedId(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 20000080#0000000000000000"),
            CandumpProblem::ErrorFrame(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 123#R"),
            CandumpProblem::RemoteFrame(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 123#R4"),
            CandumpProblem::RemoteFrame(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 123##1DEADBEEF"),
            CandumpProblem::CanFd(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 123#0011223344556677_9"),
            CandumpProblem::LongDlc(_)
        ));
        assert_eq!(
            problem("(1.000000) vcan0 800#00"),
            CandumpProblem::IdRange(0x800)
        );
        assert!(matches!(
            problem("(1.000000) vcan0 12345#00"),
            CandumpProblem::Id(_)
        ));
    }

    #[test]
    fn bad_layouts_and_time_stamps_name_their_line() {
        let e = parse_candump("(1.000000) vcan0 123#00\n\n(2.0) vcan0\n").unwrap_err();
        assert_eq!(e.line, 3);
        assert!(matches!(e.problem, CandumpProblem::Layout(_)));
        assert!(e.to_string().starts_with("candump line 3: "), "{e}");
        for ts in [
            "1.000000",
            "(1)",
            "(-1.0)",
            "(1.0000000000)",
            "(.5)",
            "(1.)",
        ] {
            let line = format!("{ts} vcan0 123#00");
            assert!(
                matches!(problem(&line), CandumpProblem::Timestamp(_)),
                "{line}"
            );
        }
        assert!(matches!(
            problem("(18446744074.000000) vcan0 123#00"),
            CandumpProblem::TimestampRange(_)
        ));
        assert!(matches!(
            problem("(1.000000) vcan0 123#00 X"),
            CandumpProblem::Trailing(_)
        ));
    }

    #[test]
    fn a_long_line_is_quoted_short() {
        let line = format!("(1.000000) vcan0 123#{}", "0".repeat(1001));
        let msg = parse_candump(&line).unwrap_err().to_string();
        assert!(msg.len() < 200, "{msg}");
    }
}
