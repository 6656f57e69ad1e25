//! CAN logs of other tools, in and out, through one record. Each format is a reader that makes
//! [`BusRecord`]s from a file's text or bytes and a writer that takes them, so a new format is
//! one reader and one writer, and every command that takes or gives frames ([`hil export`],
//! `hil play`, `hil convert`) gets it at once. No file I/O here: readers take what was read,
//! writers write to any [`std::io::Write`].
//!
//! Formats: [`asc`] and [`blf`] (Vector's ASCII and binary logs, CANoe and CANalyzer), [`mdf`]
//! (ASAM MDF 4 bus logging: CANape, asammdf, hardware loggers).

pub mod asc;
pub mod blf;
mod civil;
pub mod mdf;

use std::collections::BTreeMap;

/// Which way a frame went, as the logging node saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Received.
    Rx,
    /// Sent by the logging node.
    Tx,
}

/// What was on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusEvent {
    /// A data frame: 0 to 8 bytes.
    Data {
        id: u32,
        extended: bool,
        data: Vec<u8>,
    },
    /// A remote frame, asking for `dlc` bytes.
    Remote { id: u32, extended: bool, dlc: u8 },
    /// An error frame. The formats give it no direction: it is read as `Rx`.
    Error,
}

/// The largest ID of a frame: 29 bits for an extended one, 11 for a standard one.
pub const fn max_id(extended: bool) -> u32 {
    if extended {
        0x1FFF_FFFF
    } else {
        0x7FF
    }
}

/// One record of a CAN log, whatever its format.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusRecord {
    /// ns since the Unix epoch.
    pub time_ns: u64,
    /// The bus, numbered from 1 as the formats number them.
    pub channel: u16,
    pub direction: Direction,
    pub event: BusEvent,
    /// Where the record is in its file (a line of a text format, a byte offset of a binary
    /// one), for the errors of whoever takes it.
    pub at: Position,
}

/// A record's place in its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Position {
    Line(usize),
    Offset(u64),
}

impl std::fmt::Display for Position {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Line(n) => write!(f, "line {n}"),
            Self::Offset(o) => write!(f, "byte offset {o}"),
        }
    }
}

/// A CAN log read: its records in file order, the channels' names where the file gives them,
/// and what was left unread at its end, when it was cut short.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CanLog {
    pub records: Vec<BusRecord>,
    pub channel_names: BTreeMap<u16, String>,
    /// Events of the file that are not frames (statistics, status lines, comments), skipped.
    pub skipped: usize,
    /// The file ends before its end marker: read up to its last whole record; this says where.
    pub truncated: Option<String>,
}

/// A writer of one format. `finish` writes the end marker (ASC) or the file header with its
/// counts (BLF); a writer dropped without it leaves an ASC file the reader takes as cut short,
/// a BLF file it refuses (its header is zero).
pub trait BusLogWriter {
    fn record(&mut self, r: &BusRecord) -> std::io::Result<()>;
    fn finish(&mut self) -> std::io::Result<()>;
}
