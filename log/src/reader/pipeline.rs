//! The walk over the data section: chunks read, checked and decoded on worker threads, their
//! messages handed to the visitor in file order, damage told apart from a cut-short file.

use super::source::{crc_of, read_tail, read_vec, record_header, Source, Tail, MAX_CHUNK_BYTES};
use super::{ChannelInfo, Damage, DamagedPart, LogSummary, MessageRef, ReadOptions, Truncation};
use crate::LogError;
use mcap::records::{op, Record};
use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::sync::{mpsc, Arc, Mutex};

/// How many chunks may be read ahead of the visitor (bounds the memory of a scan).
const CHUNKS_IN_FLIGHT_PER_WORKER: u64 = 2;

/// A record that matters to a reader, in file order; a message's bytes are a range of its batch.
pub(super) enum Item {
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
pub(super) fn item_of(opcode: u8, body: &[u8], offset: usize) -> Result<Option<Item>, String> {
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

pub(super) fn scan_source<S, T, E, D, V>(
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
