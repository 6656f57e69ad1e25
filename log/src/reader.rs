//! Reading a log back, front to back.
//!
//! The data section is walked record by record (MCAP framing: opcode, length, body); chunks are
//! read, decompressed, checked and split into records on worker threads, several at once, where
//! a caller's decoder also runs; the messages then reach the caller's visitor in file order,
//! borrowed from their decompressed chunk. Records are parsed by the MCAP crate, and buffers
//! are reused from chunk to chunk: a 10-minute log (2.4 million messages) is read with no copy
//! and no allocation per message, on every core.
//!
//! A log whose writer was killed has no summary and no footer, and may end inside a chunk: it is
//! read up to the last complete chunk (a chunk's CRC is checked before any of its records is
//! used), and [`LogSummary::complete`] says whether the footer was there.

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
    /// Why reading stopped before a footer, when it did (a torn chunk, or the end of the file).
    pub torn_tail: Option<String>,
    /// Messages read (all of them, or up to the last whole chunk).
    pub message_count: u64,
    /// Log times of the first and the last message read, ns.
    pub time_span_ns: Option<(u64, u64)>,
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

    /// Seconds between the first and the last message read.
    pub fn span_s(&self) -> f64 {
        self.time_span_ns
            .map_or(0.0, |(a, b)| b.saturating_sub(a) as f64 / 1e9)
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

/// Read a whole log into memory.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let mut messages = Vec::new();
    let summary = scan_log(path, |m| {
        messages.push(LogMessage {
            channel: m.channel_id,
            log_time_ns: m.log_time_ns,
            data: m.data.to_vec(),
        });
        Ok::<(), LogError>(())
    })?;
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
            let len = u64::from_le_bytes(header[1..9].try_into().expect("8 bytes")) as usize;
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
    /// records.
    fn fill_from_chunk(
        &mut self,
        record: &[u8],
        zstd: &mut zstd::bulk::Decompressor<'_>,
    ) -> Result<(), String> {
        self.bytes.clear();
        self.items.clear();
        self.decoded.clear();
        let Record::Chunk { header, data } =
            mcap::parse_record(op::CHUNK, record).map_err(|e| e.to_string())?
        else {
            unreachable!("parse_record of a chunk opcode gives a chunk")
        };
        let size = usize::try_from(header.uncompressed_size)
            .map_err(|_| format!("a chunk of {} bytes", header.uncompressed_size))?;
        match header.compression.as_str() {
            "" => self.bytes.extend_from_slice(&data),
            "zstd" => {
                self.bytes.reserve(size);
                zstd.decompress_to_buffer(&data, &mut self.bytes)
                    .map_err(|e| format!("a zstd chunk does not decompress: {e}"))?;
            }
            other => {
                return Err(format!(
                    "chunk compression {other:?} is not supported (this harness writes zstd)"
                ))
            }
        }
        if self.bytes.len() != size {
            return Err(format!(
                "a chunk decompressed to {} bytes, its header says {size}",
                self.bytes.len()
            ));
        }
        if header.uncompressed_crc != 0 {
            let crc = crc32fast::hash(&self.bytes);
            if crc != header.uncompressed_crc {
                return Err(format!(
                    "chunk CRC mismatch: computed {crc:#010x}, stored {:#010x}",
                    header.uncompressed_crc
                ));
            }
        }
        self.split_records()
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
                    span.1 = *log_time_ns;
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

/// The batches of a scan, put back in file order: each gets a sequence number when it is
/// queued or sent to a worker, and is applied once all before it have been.
struct InOrder<T> {
    pending: BTreeMap<u64, Result<Batch<T>, String>>,
    submitted: u64,
    applied: u64,
    /// A bad chunk (or a torn end) was applied: nothing after it is.
    stopped: bool,
}

impl<T> InOrder<T> {
    fn new() -> Self {
        Self {
            pending: BTreeMap::new(),
            submitted: 0,
            applied: 0,
            stopped: false,
        }
    }

    /// The sequence number of the next batch.
    fn next_seq(&mut self) -> u64 {
        self.submitted += 1;
        self.submitted - 1
    }

    /// A batch made here, next in file order.
    fn queue(&mut self, batch: Result<Batch<T>, String>) {
        let seq = self.next_seq();
        self.pending.insert(seq, batch);
    }

    /// A batch back from a worker.
    fn arrived(&mut self, seq: u64, batch: Result<Batch<T>, String>) {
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

    /// Apply every batch that is next in file order; a bad chunk ends the scan there.
    fn apply<E, D, V>(&mut self, pool: &Pool<Batch<T>>, scan: &mut Scan<D, V>) -> Result<(), E>
    where
        D: FnMut(MessageRef<'_>) -> T,
        V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
    {
        while let Some(batch) = self.pending.remove(&self.applied) {
            self.applied += 1;
            if self.stopped {
                continue;
            }
            match batch {
                Ok(mut b) => {
                    scan.apply(&mut b)?;
                    pool.give(b);
                }
                Err(e) => {
                    scan.summary.torn_tail = Some(e);
                    self.stopped = true;
                }
            }
        }
        Ok(())
    }
}

/// Open `path` as an MCAP file: the file and its length, or a clear error when it is not one.
fn open_mcap(path: &Path) -> Result<(std::fs::File, u64), LogError> {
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
    Ok((file, len))
}

/// The opcode and body length of the record at byte `at`, if a whole header is there.
fn record_header(
    file: &std::fs::File,
    at: u64,
    file_len: u64,
) -> std::io::Result<Option<(u8, u64)>> {
    if at + 9 > file_len {
        return Ok(None);
    }
    let mut header = [0u8; 9];
    file.read_exact_at(&mut header, at)?;
    let len = u64::from_le_bytes(header[1..9].try_into().expect("8 bytes"));
    Ok(Some((header[0], len)))
}

/// The metadata and attachments written before a log's first message: what this harness's
/// writer puts there (its kind and configuration, the DBC), read without touching the data,
/// so a tool can refuse a log of the wrong kind before doing any work.
pub fn front_matter(path: &Path) -> Result<LogSummary, LogError> {
    let (file, file_len) = open_mcap(path)?;
    let read_err = |source| LogError::Read {
        path: path.display().to_string(),
        source,
    };
    let mut summary = LogSummary::default();
    let mut at = mcap::MAGIC.len() as u64;
    while let Some((opcode, len)) = record_header(&file, at, file_len).map_err(read_err)? {
        let body_at = at + 9;
        if [op::CHUNK, op::MESSAGE, op::DATA_END].contains(&opcode) || len > file_len - body_at {
            break;
        }
        if opcode == op::METADATA || opcode == op::ATTACHMENT {
            let mut body = vec![0u8; usize::try_from(len).unwrap_or(usize::MAX)];
            file.read_exact_at(&mut body, body_at).map_err(read_err)?;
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

/// Read a log front to back, calling `visit` on every message in file order. Chunks are
/// decompressed on worker threads while the visitor runs.
pub fn scan_log<E, F>(path: &Path, mut visit: F) -> Result<LogSummary, E>
where
    E: From<LogError>,
    F: FnMut(MessageRef<'_>) -> Result<(), E>,
{
    scan_log_with(path, |_| (), move |m, ()| visit(m))
}

/// Read a log front to back: `decode` runs on worker threads (one clone each) on every
/// message, and `visit` gets each message and what `decode` made of it, in file order, on the
/// calling thread.
pub fn scan_log_with<T, E, D, V>(path: &Path, decode: D, visit: V) -> Result<LogSummary, E>
where
    T: Send,
    E: From<LogError>,
    D: FnMut(MessageRef<'_>) -> T + Clone + Send,
    V: FnMut(MessageRef<'_>, T) -> Result<(), E>,
{
    let display = path.display().to_string();
    let read_err = |source| LogError::Read {
        path: display.clone(),
        source,
    };
    let (file, file_len) = open_mcap(path)?;
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get().min(8));
    let known = Mutex::new(Known::default());
    let (batches, records) = (Pool::new(), Pool::<Vec<u8>>::new());
    let mut scan = Scan {
        summary: LogSummary::default(),
        known: Known::default(),
        decode: decode.clone(),
        visit,
    };
    let file = &file;
    std::thread::scope(|s| -> Result<(), E> {
        // A job is a chunk record's body: where it starts in the file and how long it is. The
        // workers read it themselves, so the copy out of the page cache is spread over them.
        let (job_tx, job_rx) = mpsc::channel::<(u64, u64, usize)>();
        let job_rx = Arc::new(Mutex::new(job_rx));
        let (done_tx, done_rx) = mpsc::channel::<(u64, Result<Batch<T>, String>)>();
        for _ in 0..workers {
            let (job_rx, done_tx) = (Arc::clone(&job_rx), done_tx.clone());
            let (known, batches, records) = (&known, &batches, &records);
            let mut decode = decode.clone();
            s.spawn(move || {
                let mut zstd = zstd::bulk::Decompressor::new()
                    .map_err(|e| format!("cannot make a zstd context: {e}"));
                loop {
                    let job = job_rx.lock().expect("no worker panics").recv();
                    let Ok((seq, offset, len)) = job else { break };
                    let mut record = records.take(Vec::new);
                    record.resize(len, 0);
                    let mut batch = batches.take(Batch::empty);
                    let filled = match (&mut zstd, file.read_exact_at(&mut record, offset)) {
                        (Ok(z), Ok(())) => batch.fill_from_chunk(&record, z),
                        (Err(e), _) => Err(e.clone()),
                        (_, Err(e)) => Err(format!("cannot read a chunk at byte {offset}: {e}")),
                    };
                    records.give(record);
                    let batch = filled.map(|()| {
                        batch.decode_known(known, &mut decode);
                        batch
                    });
                    if done_tx.send((seq, batch)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(done_tx);
        let mut order = InOrder::new();
        // The data section, record by record: opcode (1 byte), length (8), body.
        let mut at = mcap::MAGIC.len() as u64;
        while !order.stopped {
            let Some((opcode, len)) = record_header(file, at, file_len).map_err(read_err)? else {
                // The file just ends: its writer was killed between records.
                break;
            };
            let body_at = at + 9;
            if at == mcap::MAGIC.len() as u64 && opcode != op::HEADER {
                return Err(LogError::Malformed {
                    path: display.clone(),
                    detail: format!("the first record has opcode {opcode:#04x}, not a header"),
                }
                .into());
            }
            if len > file_len - body_at {
                // A torn record (a chunk the writer did not finish): keep what came before.
                order.queue(Err(format!(
                    "a record of {len} bytes at byte {at} runs past the end of the file ({file_len} bytes)"
                )));
                break;
            }
            let body_len = usize::try_from(len).map_err(|_| LogError::Malformed {
                path: display.clone(),
                detail: format!("a record of {len} bytes"),
            })?;
            if opcode == op::CHUNK {
                while order.in_flight() >= CHUNKS_IN_FLIGHT_PER_WORKER * workers as u64 {
                    let (seq, batch) = done_rx.recv().expect("the workers outlive the jobs");
                    order.arrived(seq, batch);
                    order.apply(&batches, &mut scan)?;
                }
                job_tx
                    .send((order.next_seq(), body_at, body_len))
                    .expect("the workers outlive the jobs");
            } else if is_interesting(opcode) {
                // A record outside any chunk keeps its place among the chunks.
                let mut bytes = vec![0u8; body_len];
                file.read_exact_at(&mut bytes, body_at).map_err(read_err)?;
                let item = item_of(opcode, &bytes, 0).map_err(|detail| LogError::Malformed {
                    path: display.clone(),
                    detail,
                })?;
                if let Some(item) = item {
                    let is_footer = matches!(item, Item::Footer);
                    if is_footer {
                        let mut magic = [0u8; 8];
                        let end = file.read_exact_at(&mut magic, body_at + len);
                        if end.is_err() || magic != *mcap::MAGIC {
                            order.queue(Err("no end magic after the footer".into()));
                            break;
                        }
                    }
                    if !matches!(item, Item::Message { .. }) {
                        bytes = Vec::new();
                    }
                    order.queue(Ok(Batch {
                        bytes,
                        items: vec![item],
                        decoded: Vec::new(),
                    }));
                    if is_footer {
                        break;
                    }
                }
            }
            at = body_at + len;
            while let Ok((seq, batch)) = done_rx.try_recv() {
                order.arrived(seq, batch);
            }
            order.apply(&batches, &mut scan)?;
        }
        drop(job_tx);
        while order.in_flight() > 0 {
            if order.waiting() {
                let (seq, batch) = done_rx.recv().expect("every job is answered");
                order.arrived(seq, batch);
            }
            order.apply(&batches, &mut scan)?;
        }
        Ok(())
    })?;
    Ok(scan.summary)
}
