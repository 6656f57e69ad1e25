//! Reading a log back, front to back.
//!
//! The data section is walked record by record (MCAP framing: opcode, length, body); chunks are
//! read, decompressed, checked and split into records on worker threads, several at once, where
//! a caller's decoder also runs; the messages then reach the caller's visitor in file order,
//! borrowed from their decompressed chunk. Records are parsed by the MCAP crate, and buffers
//! are reused from chunk to chunk: a 10-minute log (2.4 million messages) is read with no copy
//! and no allocation per message, on every core.
//!
//! Three things can be wrong with a file, and they are told apart:
//! - it is **cut short** (its writer was killed): no footer, and it ends between records or inside
//!   one. It is read up to its last whole chunk and [`LogSummary::truncated`] says where it ends;
//!   that is not an error.
//! - a **chunk is damaged**: its CRC (checked before any of its records is used), its
//!   decompression or its records fail, while the file goes on after it.
//! - a **record is damaged** outside the chunks (an impossible opcode or length, a record that
//!   does not parse), or the data section's or the summary's CRC does not match.
//!
//! Damage is an error ([`LogError::Damaged`], naming the part and its byte offset) unless the
//! read is asked to recover ([`ReadOptions::recover_damaged`]): then the damaged part is skipped
//! (up to the next chunk the summary's index knows of, for a damaged record), listed in
//! [`LogSummary::damage`] with what it held, and the rest is read.
//!
//! Nothing read from the file is trusted: no length read from it indexes memory or sizes an
//! allocation before it is checked against the file's size (or, for a chunk's decompressed
//! size, against [`MAX_CHUNK_BYTES`]), so any bytes give an error, never a panic.
//!
//! [`source`] reads the bytes (a file at offsets, or memory) and the file's front and tail;
//! [`pipeline`] walks the data section on the workers and hands the messages back in order.

mod pipeline;
mod source;

use pipeline::scan_source;
use source::{bytes_source, open_mcap, BYTES_NAME};
pub use source::{front_matter, MAX_CHUNK_BYTES};

use crate::schema::LogSchema;
use crate::topics::{legacy_interface, Topic, INTERFACE_KEY};
use crate::{LogError, METADATA_NAME};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// One message of a log, owned: its channel, its log time and its bytes.
#[derive(Debug, Clone)]
pub struct LogMessage {
    pub channel: u16,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// One message as [`scan_log`] hands it over, borrowed from its chunk.
#[derive(Debug, Clone, Copy)]
pub struct MessageRef<'a> {
    pub channel_id: u16,
    pub channel: &'a ChannelInfo,
    pub log_time_ns: u64,
    pub data: &'a [u8],
}

#[derive(Debug, Clone, Default)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema_name: String,
    pub message_encoding: String,
    /// The channel's metadata (a CAN channel's `interface`).
    pub metadata: BTreeMap<String, String>,
}

impl ChannelInfo {
    /// What the channel carries, from its topic (this format's or an older one's).
    pub fn kind(&self) -> Topic {
        Topic::of(&self.topic)
    }

    /// The bus interface of a CAN frames or errors channel: its `interface` metadata, or the
    /// topic's suffix in a log of the older format (`/can/vcan0` → `vcan0`).
    pub fn interface(&self) -> Option<&str> {
        if !matches!(self.kind(), Topic::Frames | Topic::BusErrors) {
            return None;
        }
        self.metadata
            .get(INTERFACE_KEY)
            .map(String::as_str)
            .or_else(|| legacy_interface(&self.topic))
    }
}

/// Everything in a log but its messages.
#[derive(Debug, Clone, Default)]
pub struct LogSummary {
    pub channels: HashMap<u16, ChannelInfo>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    pub attachments: Vec<(String, Vec<u8>)>,
    /// The footer was read: the writer finished the log.
    pub complete: bool,
    /// Where and how the file is cut short, when it has no footer (its writer was killed).
    pub truncated: Option<Truncation>,
    /// The damaged parts skipped, in file order (only when reading with
    /// [`ReadOptions::recover_damaged`]; otherwise the first one is an error).
    pub damage: Vec<Damage>,
    /// Chunks read whole.
    pub chunks_read: u64,
    /// Chunks the summary's index lists, when the file has an intact summary.
    pub chunks_indexed: Option<u64>,
    /// Messages read (all of them, or up to the last whole chunk).
    pub message_count: u64,
    /// The earliest and the latest log time of the messages read, ns.
    pub time_span_ns: Option<(u64, u64)>,
}

/// How a read treats a damaged file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Skip damaged chunks and records (listing them in [`LogSummary::damage`]) instead of
    /// failing on the first one, as the `mcap` tools' recover mode does.
    pub recover_damaged: bool,
}

impl ReadOptions {
    /// Skip what is damaged and read the rest.
    pub fn recovering() -> Self {
        Self {
            recover_damaged: true,
        }
    }
}

/// Which part of a file is damaged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DamagedPart {
    /// The `number`th chunk of the data section (from 1), of `of` when the summary says.
    Chunk { number: u64, of: Option<u64> },
    /// A record outside the chunks, with the opcode found there.
    Record { opcode: u8 },
    /// The data section's CRC does not match, though every chunk's did: a record between the
    /// chunks (metadata, an index) is damaged.
    DataSection,
    /// The summary section's CRC does not match (the data was read without it).
    Summary,
}

/// A damaged part of a file: where it is, what is wrong, and what it held, as far as known.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    pub part: DamagedPart,
    /// Byte offset of the part in the file.
    pub offset: u64,
    /// What is wrong with it.
    pub detail: String,
    /// The messages it held, when the indexes after it say (a chunk's message indexes).
    pub messages: Option<u64>,
    /// Log times of its first and last message, ns, when its chunk header says.
    pub time_ns: Option<(u64, u64)>,
    /// Bytes skipped from `offset` on (the part, or up to the next readable chunk).
    pub bytes_skipped: u64,
}

impl Damage {
    /// The part and where it is: `chunk 3 of 7 at byte 1234`.
    pub fn place(&self) -> String {
        match &self.part {
            DamagedPart::Chunk { number, of } => match of {
                Some(of) => format!("chunk {number} of {of} at byte {}", self.offset),
                None => format!("chunk {number} at byte {}", self.offset),
            },
            DamagedPart::Record { opcode } => {
                format!("the record at byte {} (opcode {opcode:#04x})", self.offset)
            }
            DamagedPart::DataSection => {
                format!("the data section (bytes 0 to {})", self.offset)
            }
            DamagedPart::Summary => format!("the summary section at byte {}", self.offset),
        }
    }

    /// What it held, in words, log times counted from `origin_ns` (the log's first message):
    /// `1500 messages, log time 2.366 to 3.912 s`, or empty when nothing is known.
    pub fn held(&self, origin_ns: Option<u64>) -> String {
        let mut parts = vec![];
        if let Some(n) = self.messages {
            parts.push(format!("{n} messages"));
        }
        if let Some((a, b)) = self.time_ns {
            let origin = origin_ns.unwrap_or(a).min(a);
            parts.push(format!(
                "log time {:.3} to {:.3} s",
                (a - origin) as f64 / 1e9,
                b.saturating_sub(origin) as f64 / 1e9
            ));
        }
        parts.join(", ")
    }

    /// One line: the place, what is wrong, and what it held.
    pub fn describe(&self, origin_ns: Option<u64>) -> String {
        let held = self.held(origin_ns);
        if held.is_empty() {
            format!("{}: {}", self.place(), self.detail)
        } else {
            format!("{}: {} (it held {held})", self.place(), self.detail)
        }
    }
}

/// Where a file without a footer ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Truncation {
    /// Byte offset of the first byte not read (the start of the cut record, or the file's end).
    pub offset: u64,
    /// Bytes from there to the end of the file that could not be read.
    pub lost_bytes: u64,
    pub detail: String,
}

impl LogSummary {
    /// The `pantograph` metadata entry `key` (`kind`, `config`, ...).
    pub fn info(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(name, _)| name == METADATA_NAME)
            .and_then(|(_, m)| m.get(key))
            .map(String::as_str)
    }

    /// The metadata record called `name`.
    pub fn metadata_named(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }

    /// The channel IDs whose topic is `topic`.
    pub fn channel_ids(&self, topic: &str) -> Vec<u16> {
        self.channels
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .collect()
    }

    /// Topics in the log, sorted.
    pub fn topics(&self) -> Vec<String> {
        let mut t: Vec<String> = self.channels.values().map(|c| c.topic.clone()).collect();
        t.sort();
        t.dedup();
        t
    }

    /// The topics that carry `kind`, sorted: `/can` in a log of this format, `/can/<iface>`
    /// (one per interface) in an older one.
    pub fn topics_of(&self, kind: Topic) -> Vec<String> {
        let mut t = self.topics();
        t.retain(|t| Topic::of(t) == kind);
        t
    }

    /// Seconds between the earliest and the latest message read.
    pub fn span_s(&self) -> f64 {
        self.time_span_ns
            .map_or(0.0, |(a, b)| b.saturating_sub(a) as f64 / 1e9)
    }

    /// The log's time origin, ns: its earliest message, read or in a skipped chunk.
    pub fn origin_ns(&self) -> Option<u64> {
        let read = self.time_span_ns.map(|s| s.0);
        let skipped = self.damage.iter().filter_map(|d| d.time_ns.map(|t| t.0));
        read.into_iter().chain(skipped).min()
    }
}

/// Everything read from one log, its messages held in memory.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    pub summary: LogSummary,
    pub messages: Vec<LogMessage>,
}

impl LogContents {
    /// The `pantograph` metadata entry `key` (`kind`, `config`, ...).
    pub fn info(&self, key: &str) -> Option<&str> {
        self.summary.info(key)
    }

    /// Topics in the log, sorted.
    pub fn topics(&self) -> Vec<String> {
        self.summary.topics()
    }

    /// The topics that carry `kind` (see [`LogSummary::topics_of`]).
    pub fn topics_of(&self, kind: Topic) -> Vec<String> {
        self.summary.topics_of(kind)
    }

    /// Every message on `topic`, decoded as `M`, with its log time, in file order.
    pub fn decode<M: LogSchema>(&self, topic: &str) -> Result<Vec<(u64, M)>, LogError> {
        let ids = self.summary.channel_ids(topic);
        self.messages
            .iter()
            .filter(|m| ids.contains(&m.channel))
            .map(|m| decode_as::<M>(topic, &m.data).map(|d| (m.log_time_ns, d)))
            .collect()
    }
}

/// Decode one message of `topic` as `M`.
pub fn decode_as<M: LogSchema>(topic: &str, data: &[u8]) -> Result<M, LogError> {
    M::decode(data).map_err(|source| LogError::Decode {
        schema: M::NAME,
        topic: topic.to_owned(),
        source,
    })
}

/// Decode one message of `topic` into `into`, reusing its buffers: no allocation once warm.
/// `M` may be a view that declares only some of the logged message's fields.
pub fn decode_into<M: prost::Message>(
    topic: &str,
    data: &[u8],
    into: &mut M,
) -> Result<(), LogError> {
    into.clear();
    into.merge(data).map_err(|source| LogError::Decode {
        schema: std::any::type_name::<M>(),
        topic: topic.to_owned(),
        source,
    })
}

/// Read a whole log into memory. Damage is an error.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    read_log_with(path, ReadOptions::default())
}

/// A message as [`LogContents`] holds it: its channel, log time and bytes.
fn keep_message(messages: &mut Vec<LogMessage>, m: MessageRef<'_>) -> Result<(), LogError> {
    messages.push(LogMessage {
        channel: m.channel_id,
        log_time_ns: m.log_time_ns,
        data: m.data.to_vec(),
    });
    Ok(())
}

/// [`read_log`], treating damage as `options` say.
pub fn read_log_with(path: &Path, options: ReadOptions) -> Result<LogContents, LogError> {
    let mut messages = Vec::new();
    let summary = scan_log_with_options(
        path,
        options,
        |_| (),
        |m, ()| keep_message(&mut messages, m),
    )?;
    Ok(LogContents { summary, messages })
}

/// Read a log front to back, calling `visit` on every message in file order. Chunks are
/// decompressed on worker threads while the visitor runs. Damage is an error.
pub fn scan_log<E, F>(path: &Path, mut visit: F) -> Result<LogSummary, E>
where
    E: From<LogError>,
    F: FnMut(MessageRef<'_>) -> Result<(), E>,
{
    scan_log_with(path, |_| (), move |m, ()| visit(m))
}

/// Read a log front to back: `decode` runs on worker threads (one clone each) on every
/// message, and `visit` gets each message and what `decode` made of it, in file order, on the
/// calling thread. Damage is an error.
pub fn scan_log_with<T, E, D, V>(path: &Path, decode: D, visit: V) -> Result<LogSummary, E>
where
    T: Send,
    E: From<LogError>,
    D: FnMut(MessageRef<'_>) -> T + Clone + Send,
    V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
{
    scan_log_with_options(path, ReadOptions::default(), decode, visit)
}

/// [`scan_log_with`], treating damage as `options` say.
pub fn scan_log_with_options<T, E, D, V>(
    path: &Path,
    options: ReadOptions,
    decode: D,
    visit: V,
) -> Result<LogSummary, E>
where
    T: Send,
    E: From<LogError>,
    D: FnMut(MessageRef<'_>) -> T + Clone + Send,
    V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
{
    let src = open_mcap(path)?;
    scan_source(&src, &path.display().to_string(), options, decode, visit)
}

/// Read a whole log held in memory (any bytes: an error, never a panic). Damage is an error.
pub fn read_log_bytes(bytes: &[u8]) -> Result<LogContents, LogError> {
    read_log_bytes_with(bytes, ReadOptions::default())
}

/// [`read_log_bytes`], treating damage as `options` say.
pub fn read_log_bytes_with(bytes: &[u8], options: ReadOptions) -> Result<LogContents, LogError> {
    let src = bytes_source(bytes)?;
    let mut messages = Vec::new();
    let summary = scan_source(
        &src,
        BYTES_NAME,
        options,
        |_| (),
        |m, ()| keep_message(&mut messages, m),
    )?;
    Ok(LogContents { summary, messages })
}
