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

use crate::schema::LogSchema;
use crate::topics::{legacy_interface, Topic, INTERFACE_KEY};
use crate::{LogError, METADATA_NAME};
use mcap::records::{op, Record};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::ops::Range;
use std::os::unix::fs::FileExt;
use std::path::Path;
use std::sync::{mpsc, Arc, Mutex};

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

/// A record that matters to a reader, in file order; a message's bytes are a range of its batch.
enum Item {
    Schema {
        id: u16,
        name: String,
    },
    Channel {
        id: u16,
        schema_id: u16,
        topic: String,
        encoding: String,
        metadata: BTreeMap<String, String>,
    },
    Message {
        channel: u16,
        log_time_ns: u64,
        data: Range<usize>,
    },
    Metadata(String, BTreeMap<String, String>),
    Attachment(String, Vec<u8>),
    Footer,
}

/// The records of one chunk (or one record outside any chunk) and the bytes they point into,
/// with what a worker decoded of its messages (one entry per message; `None` where the worker
/// did not know the message's channel yet).
struct Batch<T> {
    bytes: Vec<u8>,
    items: Vec<Item>,
    decoded: Vec<Option<T>>,
    /// A whole chunk (not a record outside the chunks).
    from_chunk: bool,
}

/// The schemas and channels the workers have seen so far, shared between them.
#[derive(Default)]
struct Known {
    schema_names: HashMap<u16, String>,
    channels: Vec<Option<ChannelInfo>>,
}

impl Known {
    fn learn(&mut self, item: &Item) {
        match item {
            Item::Schema { id, name } => {
                self.schema_names.insert(*id, name.clone());
            }
            Item::Channel {
                id,
                schema_id,
                topic,
                encoding,
                metadata,
            } => {
                let at = usize::from(*id);
                if self.channels.len() <= at {
                    self.channels.resize(at + 1, None);
                }
                self.channels[at] = Some(ChannelInfo {
                    topic: topic.clone(),
                    schema_name: self
                        .schema_names
                        .get(schema_id)
                        .cloned()
                        .unwrap_or_default(),
                    message_encoding: encoding.clone(),
                    metadata: metadata.clone(),
                });
            }
            _ => {}
        }
    }

    fn channel(&self, id: u16) -> Option<&ChannelInfo> {
        self.channels.get(usize::from(id)).and_then(Option::as_ref)
    }
}

impl<T> Batch<T> {
    fn empty() -> Self {
        Self {
            bytes: Vec::new(),
            items: Vec::new(),
            decoded: Vec::new(),
            from_chunk: false,
        }
    }

    /// Split `bytes`, framed as in a chunk (opcode, length, body), into items.
    fn split_records(&mut self) -> Result<(), String> {
        let bytes = &self.bytes;
        let mut at = 0usize;
        while at < bytes.len() {
            let header = bytes
                .get(at..at + 9)
                .ok_or_else(|| format!("a record header is cut at byte {at}"))?;
            let opcode = header[0];
            let len = u64::from_le_bytes(header[1..9].try_into().expect("8 bytes"));
            let len = usize::try_from(len).unwrap_or(usize::MAX);
            let body_start = at + 9;
            let body_end = body_start
                .checked_add(len)
                .filter(|end| *end <= bytes.len())
                .ok_or_else(|| format!("a record of {len} bytes overruns its chunk"))?;
            if let Some(item) = item_of(opcode, &bytes[body_start..body_end], body_start)? {
                self.items.push(item);
            }
            at = body_end;
        }
        Ok(())
    }

    /// Decompress and check a chunk record's body into this (emptied) batch, and split it into
    /// records. On failure, what is wrong and the log times its header gives, if it parses.
    fn fill_from_chunk(
        &mut self,
        record: &[u8],
        zstd: &mut zstd::bulk::Decompressor<'_>,
    ) -> Result<(), (String, Option<(u64, u64)>)> {
        self.bytes.clear();
        self.items.clear();
        self.decoded.clear();
        let (header, data) = match mcap::parse_record(op::CHUNK, record) {
            Ok(Record::Chunk { header, data }) => (header, data),
            Ok(_) => return Err(("not a chunk record".into(), None)),
            Err(e) => return Err((format!("its header does not parse: {e}"), None)),
        };
        let times = Some((header.message_start_time, header.message_end_time));
        let fail = |detail: String| Err((detail, times));
        // The size is read from the file: it bounds an allocation only once checked.
        let size = match usize::try_from(header.uncompressed_size) {
            Ok(size) if header.uncompressed_size <= MAX_CHUNK_BYTES => size,
            _ => {
                return fail(format!(
                    "its header gives {} bytes uncompressed, more than the {MAX_CHUNK_BYTES} this reader takes",
                    header.uncompressed_size
                ))
            }
        };
        match header.compression.as_str() {
            "" => self.bytes.extend_from_slice(&data),
            "zstd" => {
                self.bytes.reserve(size);
                if let Err(e) = zstd.decompress_to_buffer(&data, &mut self.bytes) {
                    return fail(format!("its zstd data does not decompress: {e}"));
                }
            }
            other => {
                return fail(format!(
                    "chunk compression {other:?} is not supported (this harness writes zstd)"
                ))
            }
        }
        if self.bytes.len() != size {
            return fail(format!(
                "it decompressed to {} bytes, its header says {size}",
                self.bytes.len()
            ));
        }
        if header.uncompressed_crc != 0 {
            let crc = crc32fast::hash(&self.bytes);
            if crc != header.uncompressed_crc {
                return fail(format!(
                    "CRC mismatch: computed {crc:#010x}, stored {:#010x}",
                    header.uncompressed_crc
                ));
            }
        }
        self.split_records().or_else(fail)
    }

    /// Decode every message whose channel is known, after learning this batch's channels.
    fn decode_known<D: FnMut(MessageRef<'_>) -> T>(
        &mut self,
        known: &Mutex<Known>,
        decode: &mut D,
    ) {
        let table = {
            let mut k = known.lock().expect("no worker panics");
            self.items.iter().for_each(|i| k.learn(i));
            k.channels.clone()
        };
        let table = Known {
            schema_names: HashMap::new(),
            channels: table,
        };
        let bytes = &self.bytes;
        let decoded = self.items.iter().filter_map(|item| match item {
            Item::Message {
                channel,
                log_time_ns,
                data,
            } => Some(table.channel(*channel).map(|info| {
                decode(MessageRef {
                    channel_id: *channel,
                    channel: info,
                    log_time_ns: *log_time_ns,
                    data: &bytes[data.clone()],
                })
            })),
            _ => None,
        });
        self.decoded.extend(decoded);
    }
}

/// Buffers handed back for reuse: a scan touches the same few megabytes over and over instead
/// of faulting in fresh pages for every chunk.
struct Pool<B>(Mutex<Vec<B>>);

impl<B> Pool<B> {
    fn new() -> Self {
        Self(Mutex::new(Vec::new()))
    }

    fn take(&self, fresh: impl FnOnce() -> B) -> B {
        let reused = self.0.lock().expect("no pool user panics").pop();
        reused.unwrap_or_else(fresh)
    }

    fn give(&self, b: B) {
        self.0.lock().expect("no pool user panics").push(b);
    }
}

/// Records a reader looks into; the others (indexes, statistics, data end) only help seeking.
fn is_interesting(opcode: u8) -> bool {
    [
        op::MESSAGE,
        op::SCHEMA,
        op::CHANNEL,
        op::METADATA,
        op::ATTACHMENT,
        op::FOOTER,
    ]
    .contains(&opcode)
}

/// The item of one record whose body starts at `offset` in its batch, if it matters.
fn item_of(opcode: u8, body: &[u8], offset: usize) -> Result<Option<Item>, String> {
    // Messages are most records: their fixed header is read without building a Record.
    if opcode == op::MESSAGE {
        // channel_id u16, sequence u32, log_time u64, publish_time u64, then the data.
        if body.len() < 22 {
            return Err(format!("a message record of {} bytes", body.len()));
        }
        return Ok(Some(Item::Message {
            channel: u16::from_le_bytes([body[0], body[1]]),
            log_time_ns: u64::from_le_bytes(body[6..14].try_into().expect("8 bytes")),
            data: offset + 22..offset + body.len(),
        }));
    }
    if !is_interesting(opcode) {
        return Ok(None);
    }
    let item = match mcap::parse_record(opcode, body).map_err(|e| e.to_string())? {
        Record::Schema { header, .. } => Item::Schema {
            id: header.id,
            name: header.name,
        },
        Record::Channel(c) => Item::Channel {
            id: c.id,
            schema_id: c.schema_id,
            topic: c.topic,
            encoding: c.message_encoding,
            metadata: c.metadata,
        },
        Record::Metadata(m) => Item::Metadata(m.name, m.metadata),
        Record::Attachment { header, data, .. } => Item::Attachment(header.name, data.into_owned()),
        Record::Footer(_) => Item::Footer,
        _ => return Ok(None),
    };
    Ok(Some(item))
}

/// What a scan knows so far, in file order, and the visitor.
struct Scan<D, V> {
    summary: LogSummary,
    known: Known,
    /// Decodes the messages the workers could not (their channel was not known to them yet).
    decode: D,
    visit: V,
}

impl<T, E, D, V> Scan<D, V>
where
    D: FnMut(MessageRef<'_>) -> T,
    V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
{
    fn apply(&mut self, batch: &mut Batch<T>) -> Result<(), E> {
        let Batch {
            bytes,
            items,
            decoded,
            ..
        } = batch;
        let mut decoded = decoded.drain(..);
        for item in items.iter() {
            match item {
                Item::Message {
                    channel,
                    log_time_ns,
                    data,
                } => {
                    let ready = decoded.next().flatten();
                    let Some(info) = self.known.channel(*channel) else {
                        // A message on a channel never announced: nothing can decode it.
                        continue;
                    };
                    self.summary.message_count += 1;
                    let span = self
                        .summary
                        .time_span_ns
                        .get_or_insert((*log_time_ns, *log_time_ns));
                    // Channels interleave with times slightly out of order: the span is
                    // the earliest and the latest, not the first and the last.
                    span.0 = span.0.min(*log_time_ns);
                    span.1 = span.1.max(*log_time_ns);
                    let m = MessageRef {
                        channel_id: *channel,
                        channel: info,
                        log_time_ns: *log_time_ns,
                        data: &bytes[data.clone()],
                    };
                    let value = match ready {
                        Some(v) => v,
                        None => (self.decode)(m),
                    };
                    (self.visit)(m, value)?;
                }
                Item::Schema { .. } => self.known.learn(item),
                Item::Channel { id, .. } => {
                    self.known.learn(item);
                    let info = self.known.channel(*id).cloned().unwrap_or_default();
                    self.summary.channels.insert(*id, info);
                }
                Item::Metadata(name, m) => self.summary.metadata.push((name.clone(), m.clone())),
                Item::Attachment(name, data) => {
                    self.summary.attachments.push((name.clone(), data.clone()))
                }
                Item::Footer => self.summary.complete = true,
            }
        }
        Ok(())
    }
}

/// Why a batch could not be used: damage (the scan may go on past it) or the file's end.
enum Failure {
    Damaged(Damage),
    Truncated(Truncation),
}

/// The batches of a scan, put back in file order: each gets a sequence number when it is
/// queued or sent to a worker, and is applied once all before it have been.
struct InOrder<T> {
    pending: BTreeMap<u64, Result<Batch<T>, Failure>>,
    submitted: u64,
    applied: u64,
    /// The file's end (or, without recovery, damage) was applied: nothing after it is.
    stopped: bool,
    recover: bool,
    /// The sequence number of each damaged chunk in the summary's damage list, by its index
    /// there: their message counts come from the indexes after them, read later.
    damaged_seqs: Vec<(usize, u64)>,
}

impl<T> InOrder<T> {
    fn new(recover: bool) -> Self {
        Self {
            pending: BTreeMap::new(),
            submitted: 0,
            applied: 0,
            stopped: false,
            recover,
            damaged_seqs: Vec::new(),
        }
    }

    /// The sequence number of the next batch.
    fn next_seq(&mut self) -> u64 {
        self.submitted += 1;
        self.submitted - 1
    }

    /// A batch made here, next in file order.
    fn queue(&mut self, batch: Result<Batch<T>, Failure>) {
        let seq = self.next_seq();
        self.pending.insert(seq, batch);
    }

    /// A batch back from a worker.
    fn arrived(&mut self, seq: u64, batch: Result<Batch<T>, Failure>) {
        self.pending.insert(seq, batch);
    }

    /// Batches submitted and not applied yet.
    fn in_flight(&self) -> u64 {
        self.submitted - self.applied
    }

    /// Whether the next batch to apply is still with a worker.
    fn waiting(&self) -> bool {
        self.applied < self.submitted && !self.pending.contains_key(&self.applied)
    }

    /// Apply every batch that is next in file order. Damage is an error unless recovering;
    /// the file's end stops the scan.
    fn apply<E, D, V>(
        &mut self,
        pool: &Pool<Batch<T>>,
        scan: &mut Scan<D, V>,
        path: &str,
    ) -> Result<(), E>
    where
        E: From<LogError>,
        D: FnMut(MessageRef<'_>) -> T,
        V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
    {
        while let Some(batch) = self.pending.remove(&self.applied) {
            let seq = self.applied;
            self.applied += 1;
            if self.stopped {
                continue;
            }
            match batch {
                Ok(mut b) => {
                    scan.summary.chunks_read += u64::from(b.from_chunk);
                    scan.apply(&mut b)?;
                    pool.give(b);
                }
                Err(Failure::Damaged(d)) if self.recover => {
                    if matches!(d.part, DamagedPart::Chunk { .. }) {
                        self.damaged_seqs.push((scan.summary.damage.len(), seq));
                    }
                    scan.summary.damage.push(d);
                }
                Err(Failure::Damaged(d)) => {
                    self.stopped = true;
                    return Err(damaged(path, &scan.summary, d).into());
                }
                Err(Failure::Truncated(t)) => {
                    scan.summary.truncated = Some(t);
                    self.stopped = true;
                }
            }
        }
        Ok(())
    }
}

/// The error of a damaged part, its times counted from the log's first message read.
fn damaged(path: &str, summary: &LogSummary, damage: Damage) -> LogError {
    let origin = summary
        .time_span_ns
        .map(|s| s.0)
        .into_iter()
        .chain(damage.time_ns.map(|t| t.0))
        .min();
    LogError::Damaged {
        path: path.to_owned(),
        description: damage.describe(origin),
        damage: Box::new(damage),
    }
}

/// The bytes a log is read from: a file, read at offsets by every worker, or memory.
trait Source: Sync {
    fn size(&self) -> u64;
    fn read_at(&self, buf: &mut [u8], at: u64) -> std::io::Result<()>;
}

struct FileSource {
    file: std::fs::File,
    len: u64,
}

impl Source for FileSource {
    fn size(&self) -> u64 {
        self.len
    }
    fn read_at(&self, buf: &mut [u8], at: u64) -> std::io::Result<()> {
        self.file.read_exact_at(buf, at)
    }
}

struct BytesSource<'a>(&'a [u8]);

impl Source for BytesSource<'_> {
    fn size(&self) -> u64 {
        self.0.len() as u64
    }
    fn read_at(&self, buf: &mut [u8], at: u64) -> std::io::Result<()> {
        let range = usize::try_from(at)
            .ok()
            .and_then(|a| Some(a..a.checked_add(buf.len())?));
        match range.and_then(|r| self.0.get(r)) {
            Some(bytes) => {
                buf.copy_from_slice(bytes);
                Ok(())
            }
            None => Err(std::io::ErrorKind::UnexpectedEof.into()),
        }
    }
}

/// Open `path` as an MCAP file, or a clear error when it is not one.
fn open_mcap(path: &Path) -> Result<FileSource, LogError> {
    let read_err = |source| LogError::Read {
        path: path.display().to_string(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(read_err)?;
    let mut magic = [0u8; 8];
    let got = file.read(&mut magic).map_err(read_err)?;
    if got < 8 || magic != *mcap::MAGIC {
        return Err(LogError::NotMcap {
            path: path.display().to_string(),
        });
    }
    let len = file.metadata().map_err(read_err)?.len();
    Ok(FileSource { file, len })
}

/// The name of an in-memory log in errors.
const BYTES_NAME: &str = "the log bytes";

fn bytes_source(bytes: &[u8]) -> Result<BytesSource<'_>, LogError> {
    if bytes.get(..8) != Some(mcap::MAGIC) {
        return Err(LogError::NotMcap {
            path: BYTES_NAME.into(),
        });
    }
    Ok(BytesSource(bytes))
}

/// The opcode and body length of the record at byte `at`, if a whole header is there.
fn record_header<S: Source + ?Sized>(
    src: &S,
    at: u64,
    end: u64,
) -> std::io::Result<Option<(u8, u64)>> {
    if end.saturating_sub(at) < 9 {
        return Ok(None);
    }
    let mut header = [0u8; 9];
    src.read_at(&mut header, at)?;
    let len = u64::from_le_bytes(header[1..9].try_into().expect("8 bytes"));
    Ok(Some((header[0], len)))
}

/// `len` bytes of `src` from `at`, after checking they are inside it.
fn read_vec<S: Source + ?Sized>(src: &S, at: u64, len: u64) -> std::io::Result<Vec<u8>> {
    let fits = at.checked_add(len).is_some_and(|end| end <= src.size());
    let len = usize::try_from(len).ok().filter(|_| fits);
    let Some(len) = len else {
        return Err(std::io::ErrorKind::UnexpectedEof.into());
    };
    let mut buf = vec![0u8; len];
    src.read_at(&mut buf, at)?;
    Ok(buf)
}

/// The metadata and attachments written before a log's first message: what this harness's
/// writer puts there (its kind and configuration, the DBC), read without touching the data,
/// so a tool can refuse a log of the wrong kind before doing any work.
pub fn front_matter(path: &Path) -> Result<LogSummary, LogError> {
    let src = open_mcap(path)?;
    front_matter_of(&src).map_err(|source| LogError::Read {
        path: path.display().to_string(),
        source,
    })
}

fn front_matter_of<S: Source + ?Sized>(src: &S) -> std::io::Result<LogSummary> {
    let file_len = src.size();
    let mut summary = LogSummary::default();
    let mut at = mcap::MAGIC.len() as u64;
    while let Some((opcode, len)) = record_header(src, at, file_len)? {
        let body_at = at + 9;
        if [op::CHUNK, op::MESSAGE, op::DATA_END].contains(&opcode) || len > file_len - body_at {
            break;
        }
        if opcode == op::METADATA || opcode == op::ATTACHMENT {
            let body = read_vec(src, body_at, len)?;
            match item_of(opcode, &body, 0) {
                Ok(Some(Item::Metadata(name, m))) => summary.metadata.push((name, m)),
                Ok(Some(Item::Attachment(name, data))) => summary.attachments.push((name, data)),
                _ => {}
            }
        }
        at = body_at + len;
    }
    Ok(summary)
}

/// How many chunks may be read ahead of the visitor (bounds the memory of a scan).
const CHUNKS_IN_FLIGHT_PER_WORKER: u64 = 2;

/// The largest decompressed chunk this reader takes: far above the 1 MiB chunks this harness
/// writes (and the `mcap` tools' defaults), and a bound on what a chunk header read from a file
/// can make it allocate.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// The size of a Data End record (opcode, length, CRC) and of a Footer record.
const DATA_END_RECORD: u64 = 9 + 4;
const FOOTER_RECORD: u64 = 9 + 20;

/// What the end of a finished file says: where its data section ends and its CRC, and the
/// summary's chunk index and channels.
#[derive(Default)]
struct Tail {
    /// The data section ends here: at the Data End record, or the footer without one.
    data_end: u64,
    /// The data section's CRC as its Data End record gives it (0: not computed).
    data_crc: u32,
    /// The chunks' offsets from the summary's chunk index, ascending (empty: no index).
    chunks: Vec<u64>,
    /// The summary's schema and channel records.
    items: Vec<Item>,
    /// The summary's CRC does not match, or its records do not parse.
    damage: Option<Damage>,
}

/// The footer, Data End and summary of a file that ends with a footer and the end magic;
/// `None` when it does not (its writer was killed before finishing it).
fn read_tail<S: Source + ?Sized>(src: &S) -> std::io::Result<Option<Tail>> {
    let size = src.size();
    let magic = mcap::MAGIC.len() as u64;
    if size < 2 * magic + FOOTER_RECORD {
        return Ok(None);
    }
    let footer_at = size - magic - FOOTER_RECORD;
    let mut end = [0u8; (FOOTER_RECORD + 8) as usize];
    src.read_at(&mut end, footer_at)?;
    let le64 = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("8 bytes"));
    if end[0] != op::FOOTER || le64(&end[1..9]) != 20 || end[29..] != *mcap::MAGIC {
        return Ok(None);
    }
    let summary_start = le64(&end[9..17]);
    let offsets_start = le64(&end[17..25]);
    let summary_crc = u32::from_le_bytes(end[25..29].try_into().expect("4 bytes"));
    let mut tail = Tail {
        data_end: footer_at,
        ..Tail::default()
    };
    let summary_damage = |detail: String| Damage {
        part: DamagedPart::Summary,
        offset: summary_start,
        detail,
        messages: None,
        time_ns: None,
        bytes_skipped: footer_at.saturating_sub(summary_start),
    };
    let summary_end = if offsets_start == 0 {
        footer_at
    } else {
        offsets_start
    };
    if summary_start != 0 {
        if !(magic..=summary_end).contains(&summary_start) || summary_end > footer_at {
            tail.damage = Some(summary_damage(format!(
                "the footer places it at bytes {summary_start} to {summary_end}, outside the {size} bytes of the file"
            )));
            return Ok(Some(tail));
        }
        tail.data_end = summary_start;
    }
    // The Data End record just before the summary (or the footer) holds the data's CRC.
    if let Some(at) = tail
        .data_end
        .checked_sub(DATA_END_RECORD)
        .filter(|a| *a >= magic)
    {
        let mut record = [0u8; DATA_END_RECORD as usize];
        src.read_at(&mut record, at)?;
        if record[0] == op::DATA_END && le64(&record[1..9]) == 4 {
            tail.data_end = at;
            tail.data_crc = u32::from_le_bytes(record[9..13].try_into().expect("4 bytes"));
        }
    }
    if summary_start == 0 {
        return Ok(Some(tail));
    }
    // The CRC covers the summary up to the footer's CRC field.
    let covered = read_vec(src, summary_start, footer_at + 9 + 16 - summary_start)?;
    if summary_crc != 0 {
        let crc = crc32fast::hash(&covered);
        if crc != summary_crc {
            tail.damage = Some(summary_damage(format!(
                "CRC mismatch: computed {crc:#010x}, stored {summary_crc:#010x}"
            )));
            return Ok(Some(tail));
        }
    }
    let records = &covered[..usize::try_from(summary_end - summary_start).unwrap_or(0)];
    let mut chunks = vec![];
    let mut at = 0usize;
    while at < records.len() {
        let Some(header) = records.get(at..at + 9) else {
            tail.damage = Some(summary_damage(format!(
                "a record header is cut at byte {}",
                summary_start + at as u64
            )));
            return Ok(Some(tail));
        };
        let (opcode, len) = (header[0], le64(&header[1..9]));
        let body = usize::try_from(len)
            .ok()
            .and_then(|l| records.get(at + 9..(at + 9).checked_add(l)?));
        let Some(body) = body else {
            tail.damage = Some(summary_damage(format!(
                "a record of {len} bytes at byte {} overruns it",
                summary_start + at as u64
            )));
            return Ok(Some(tail));
        };
        let parsed = match opcode {
            op::CHUNK_INDEX => mcap::parse_record(opcode, body).map(|r| {
                if let Record::ChunkIndex(c) = r {
                    chunks.push(c.chunk_start_offset);
                }
            }),
            op::SCHEMA | op::CHANNEL => match item_of(opcode, body, 0) {
                Ok(item) => {
                    tail.items.extend(item);
                    Ok(())
                }
                Err(detail) => {
                    tail.damage = Some(summary_damage(detail));
                    return Ok(Some(tail));
                }
            },
            _ => Ok(()),
        };
        if let Err(e) = parsed {
            tail.damage = Some(summary_damage(format!(
                "its chunk index does not parse: {e}"
            )));
            tail.items.clear();
            return Ok(Some(tail));
        }
        at += 9 + body.len();
    }
    if chunks.windows(2).all(|w| w[0] < w[1]) && chunks.iter().all(|c| *c < tail.data_end) {
        tail.chunks = chunks;
    } else {
        tail.damage = Some(summary_damage(
            "its chunk index lists chunks out of order or past the data".into(),
        ));
    }
    Ok(Some(tail))
}

/// The CRC of `src`'s bytes `0..end`, read in blocks.
fn crc_of<S: Source + ?Sized>(src: &S, end: u64) -> std::io::Result<u32> {
    const BLOCK: u64 = 4 << 20;
    let mut hasher = crc32fast::Hasher::new();
    let mut buf = vec![0u8; BLOCK.min(end) as usize];
    let mut at = 0;
    while at < end {
        let n = (end - at).min(BLOCK) as usize;
        src.read_at(&mut buf[..n], at)?;
        hasher.update(&buf[..n]);
        at += n as u64;
    }
    Ok(hasher.finalize())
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

/// Where the walk goes on after damage at `at`: the next chunk the summary's index knows of,
/// and how many chunks come before it; `None` when there is none (the rest is lost).
fn resume_after(tail: Option<&Tail>, at: u64) -> Option<(u64, u64)> {
    let chunks = &tail?.chunks;
    let next = chunks.partition_point(|c| *c <= at);
    chunks.get(next).map(|c| (*c, next as u64))
}

/// A job for a worker: a chunk's sequence number, number in the file, the offset of its record
/// and of its body, and the body's length.
struct Job {
    seq: u64,
    number: u64,
    at: u64,
    body_at: u64,
    len: usize,
}

fn scan_source<S, T, E, D, V>(
    src: &S,
    display: &str,
    options: ReadOptions,
    decode: D,
    visit: V,
) -> Result<LogSummary, E>
where
    S: Source + ?Sized,
    T: Send,
    E: From<LogError>,
    D: FnMut(MessageRef<'_>) -> T + Clone + Send,
    V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
{
    let read_err = |source| LogError::Read {
        path: display.to_owned(),
        source,
    };
    let file_len = src.size();
    let tail = read_tail(src).map_err(read_err)?;
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get().min(8));
    let mut scan = Scan {
        summary: LogSummary::default(),
        known: Known::default(),
        decode: decode.clone(),
        visit,
    };
    // The summary's channels are known from the start: a message still decodes when the
    // chunk that announced its channel was skipped.
    for item in tail.iter().flat_map(|t| &t.items) {
        scan.known.learn(item);
        if let Item::Channel { id, .. } = item {
            let info = scan.known.channel(*id).cloned().unwrap_or_default();
            scan.summary.channels.insert(*id, info);
        }
    }
    let known = Mutex::new(Known {
        schema_names: scan.known.schema_names.clone(),
        channels: scan.known.channels.clone(),
    });
    scan.summary.chunks_indexed = tail
        .as_ref()
        .filter(|t| t.damage.is_none())
        .map(|t| t.chunks.len() as u64);
    let chunks_of = scan.summary.chunks_indexed.filter(|n| *n > 0);
    let tail = tail.as_ref();
    // A finished file's data section ends at its Data End record; a killed writer's at the
    // end of the file.
    let limit = tail.map_or(file_len, |t| t.data_end);
    let (batches, records) = (Pool::new(), Pool::<Vec<u8>>::new());
    let mut index_counts: HashMap<u64, u64> = HashMap::new();
    let mut order = InOrder::new(options.recover_damaged);
    std::thread::scope(|s| -> Result<(), E> {
        let data_crc = tail
            .filter(|t| t.data_crc != 0)
            .map(|t| (t.data_crc, s.spawn(move || crc_of(src, t.data_end))));
        // A job is a chunk record's body: where it starts in the file and how long it is. The
        // workers read it themselves, so the copy out of the page cache is spread over them.
        let (job_tx, job_rx) = mpsc::channel::<Job>();
        let job_rx = Arc::new(Mutex::new(job_rx));
        let (done_tx, done_rx) = mpsc::channel::<(u64, Result<Batch<T>, Failure>)>();
        for _ in 0..workers {
            let (job_rx, done_tx) = (Arc::clone(&job_rx), done_tx.clone());
            let (known, batches, records) = (&known, &batches, &records);
            let mut decode = decode.clone();
            s.spawn(move || {
                let mut zstd = zstd::bulk::Decompressor::new()
                    .map_err(|e| format!("cannot make a zstd context: {e}"));
                loop {
                    let job = job_rx.lock().expect("no worker panics").recv();
                    let Ok(job) = job else { break };
                    let mut record = records.take(Vec::new);
                    record.resize(job.len, 0);
                    let mut batch = batches.take(Batch::empty);
                    let filled = match (&mut zstd, src.read_at(&mut record, job.body_at)) {
                        (Ok(z), Ok(())) => batch.fill_from_chunk(&record, z),
                        (Err(e), _) => Err((e.clone(), None)),
                        (_, Err(e)) => Err((format!("cannot read it: {e}"), None)),
                    };
                    records.give(record);
                    let batch = match filled {
                        Ok(()) => {
                            batch.decode_known(known, &mut decode);
                            batch.from_chunk = true;
                            Ok(batch)
                        }
                        Err((detail, time_ns)) => {
                            batches.give(batch);
                            Err(Failure::Damaged(Damage {
                                part: DamagedPart::Chunk {
                                    number: job.number,
                                    of: chunks_of,
                                },
                                offset: job.at,
                                detail,
                                messages: None,
                                time_ns,
                                bytes_skipped: 9 + job.len as u64,
                            }))
                        }
                    };
                    if done_tx.send((job.seq, batch)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(done_tx);
        // The data section, record by record: opcode (1 byte), length (8), body.
        let mut at = mcap::MAGIC.len() as u64;
        let mut chunk_number = 0u64;
        let mut last_chunk_seq = None;
        // Damage found by this walk: queued in its place, then the walk resumes at the next
        // chunk the summary knows of, or ends.
        let damaged_record = |order: &mut InOrder<T>, at: u64, opcode: u8, detail: String| {
            let resume = resume_after(tail, at);
            let next = resume.map_or(limit, |r| r.0);
            order.queue(Err(Failure::Damaged(Damage {
                part: DamagedPart::Record { opcode },
                offset: at,
                detail: match resume {
                    Some((next, _)) => {
                        format!("{detail}; the walk resumes at the next chunk, byte {next}")
                    }
                    None => format!("{detail}; nothing after it can be read"),
                },
                messages: None,
                time_ns: None,
                bytes_skipped: next.saturating_sub(at),
            })));
            resume
        };
        while !order.stopped {
            let step = (|| -> Result<Option<u64>, LogError> {
                let Some((opcode, len)) = record_header(src, at, limit).map_err(read_err)? else {
                    if tail.is_some() {
                        if at != limit {
                            return Ok(damaged_record(&mut order, at, 0, format!(
                                "{} bytes are left before the data section's end, too few for a record", limit - at
                            )).map(|r| { chunk_number = r.1; r.0 }));
                        }
                    } else {
                        // The file just ends (its writer was killed between records), or ends
                        // inside a record header.
                        order.queue(Err(Failure::Truncated(Truncation {
                            offset: at,
                            lost_bytes: file_len - at,
                            detail: if at == file_len {
                                "the file ends after a whole record".into()
                            } else {
                                format!("the file ends inside a record header at byte {at}")
                            },
                        })));
                    }
                    return Ok(None);
                };
                let body_at = at + 9;
                if at == mcap::MAGIC.len() as u64 && opcode != op::HEADER {
                    return Err(LogError::Malformed {
                        path: display.to_owned(),
                        detail: format!("the first record has opcode {opcode:#04x}, not a header"),
                    });
                }
                if len > limit - body_at {
                    if tail.is_none() {
                        // A torn record (a chunk the writer did not finish): keep what came before.
                        order.queue(Err(Failure::Truncated(Truncation {
                            offset: at,
                            lost_bytes: file_len - at,
                            detail: format!(
                                "a record of {len} bytes at byte {at} runs past the end of the file ({file_len} bytes)"
                            ),
                        })));
                        return Ok(None);
                    }
                    let detail = format!(
                        "its length, {len} bytes, runs past the data section's end at byte {limit}"
                    );
                    return Ok(damaged_record(&mut order, at, opcode, detail).map(|r| {
                        chunk_number = r.1;
                        r.0
                    }));
                }
                // 0x00 and 0x10..=0x7f are reserved by MCAP: never written, so damage.
                if opcode == 0 || (0x10..0x80).contains(&opcode) {
                    let detail = "no MCAP record has that opcode".to_owned();
                    return Ok(damaged_record(&mut order, at, opcode, detail).map(|r| {
                        chunk_number = r.1;
                        r.0
                    }));
                }
                let body_len = usize::try_from(len).map_err(|_| LogError::Malformed {
                    path: display.to_owned(),
                    detail: format!("a record of {len} bytes"),
                })?;
                if opcode == op::CHUNK {
                    chunk_number += 1;
                    let seq = order.next_seq();
                    last_chunk_seq = Some(seq);
                    job_tx
                        .send(Job {
                            seq,
                            number: chunk_number,
                            at,
                            body_at,
                            len: body_len,
                        })
                        .expect("the workers outlive the jobs");
                } else if opcode == op::MESSAGE_INDEX {
                    // channel (2 bytes), the entries' byte length (4), 16 bytes an entry.
                    if let Some(seq) = last_chunk_seq {
                        *index_counts.entry(seq).or_default() += len.saturating_sub(6) / 16;
                    }
                } else if is_interesting(opcode) {
                    // A record outside any chunk keeps its place among the chunks.
                    let mut bytes = read_vec(src, body_at, len).map_err(read_err)?;
                    let item = match item_of(opcode, &bytes, 0) {
                        Ok(item) => item,
                        Err(detail) => {
                            let detail = format!("it does not parse: {detail}");
                            return Ok(damaged_record(&mut order, at, opcode, detail).map(|r| {
                                chunk_number = r.1;
                                r.0
                            }));
                        }
                    };
                    if let Some(item) = item {
                        let is_footer = matches!(item, Item::Footer);
                        if is_footer {
                            // Only a file without a whole tail gets here.
                            order.queue(Err(Failure::Truncated(Truncation {
                                offset: at,
                                lost_bytes: file_len - at,
                                detail: "the footer is not followed by the end magic".into(),
                            })));
                            return Ok(None);
                        }
                        if !matches!(item, Item::Message { .. }) {
                            bytes = Vec::new();
                        }
                        order.queue(Ok(Batch {
                            bytes,
                            items: vec![item],
                            decoded: Vec::new(),
                            from_chunk: false,
                        }));
                    }
                }
                Ok(Some(body_at + len))
            })()?;
            match step {
                Some(next) => at = next,
                None => break,
            }
            // Without recovery, damage ends the walk (the error is raised in file order).
            if !options.recover_damaged
                && order
                    .pending
                    .values()
                    .any(|b| matches!(b, Err(Failure::Damaged(_))))
            {
                break;
            }
            while order.in_flight() >= CHUNKS_IN_FLIGHT_PER_WORKER * workers as u64 {
                let (seq, batch) = done_rx.recv().expect("the workers outlive the jobs");
                order.arrived(seq, batch);
                order.apply(&batches, &mut scan, display)?;
            }
            while let Ok((seq, batch)) = done_rx.try_recv() {
                order.arrived(seq, batch);
            }
            order.apply(&batches, &mut scan, display)?;
        }
        drop(job_tx);
        while order.in_flight() > 0 {
            if order.waiting() {
                let (seq, batch) = done_rx.recv().expect("every job is answered");
                order.arrived(seq, batch);
            }
            order.apply(&batches, &mut scan, display)?;
        }
        for (i, seq) in &order.damaged_seqs {
            if let Some(d) = scan.summary.damage.get_mut(*i) {
                d.messages = index_counts.get(seq).copied();
            }
        }
        let tail_damage = tail.and_then(|t| t.damage.clone());
        let mut late = vec![];
        if let Some((stored, hasher)) = data_crc {
            let computed = hasher
                .join()
                .expect("the hasher does not panic")
                .map_err(read_err)?;
            // Damage already found explains a mismatch; otherwise it is between the chunks.
            if computed != stored && scan.summary.damage.is_empty() && !order.stopped {
                late.push(Damage {
                    part: DamagedPart::DataSection,
                    offset: limit,
                    detail: format!(
                        "CRC mismatch: computed {computed:#010x}, stored {stored:#010x}, though every chunk's CRC matched: a record between the chunks is damaged"
                    ),
                    messages: None,
                    time_ns: None,
                    bytes_skipped: 0,
                });
            }
        }
        late.extend(tail_damage);
        for d in late {
            if !order.stopped {
                order.queue(Err(Failure::Damaged(d)));
                order.apply(&batches, &mut scan, display)?;
            }
        }
        Ok(())
    })?;
    scan.summary.complete = tail.is_some() && scan.summary.truncated.is_none();
    Ok(scan.summary)
}
