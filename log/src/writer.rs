//! The MCAP writer of every node.

use crate::schema::{BusErrorRecord, CanFrameRecord, LogSchema, FILE_DESCRIPTOR_SET};
use crate::topics::{can_channel_metadata, ERRORS_TOPIC, FRAMES_TOPIC};
use crate::{LogError, METADATA_NAME};
use mcap::records::{MessageHeader, Metadata};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

/// The open chunk is written out at least this often (wall clock): a killed writer loses at
/// most the messages of the last 100 ms (the chunk being filled), everything before stays
/// readable.
pub const FLUSH_PERIOD_NS: u64 = 100_000_000;

/// Chunks are also closed at this size, whichever comes first.
const CHUNK_SIZE: u64 = 1 << 20;

/// A channel of an open log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelId(u16);

/// One log, shared by the recorder and the node's own channels.
pub type SharedLog = Arc<Mutex<LogWriter>>;

/// Messages written but not yet handed to the MCAP writer: their encodings end to end, and
/// where each one is.
#[derive(Default)]
struct Pending {
    bytes: Vec<u8>,
    messages: Vec<(MessageHeader, Range<usize>)>,
    /// The first failure of the flusher thread, reported by the next call that can.
    failed: Option<String>,
}

/// The MCAP writer and the queue in front of it. A node's loop only ever appends to the
/// queue; compressing and writing chunks (hundreds of microseconds each) happens in
/// [`drain`], on the flusher thread or in an explicit flush, never inside `write`.
struct Inner {
    mcap: Mutex<mcap::Writer<BufWriter<File>>>,
    pending: Mutex<Pending>,
    /// Set to stop the flusher thread; its condition variable wakes it at once.
    stop: Mutex<bool>,
    wake: Condvar,
}

impl Inner {
    /// Hand every queued message to the MCAP writer; with `close_chunk`, also compress and
    /// write out the open chunk.
    fn drain(&self, spare: &mut Pending, close_chunk: bool) -> Result<(), LogError> {
        // The writer is locked before the queue is taken, so two drains (the flusher's and an
        // explicit flush) cannot write their batches in the wrong order. The queue itself is
        // held only for the swap: a loop's `write` never waits for compression.
        let mut mcap = self.mcap.lock().expect("mcap lock");
        {
            let mut p = self.pending.lock().expect("log queue lock");
            if let Some(e) = p.failed.take() {
                return Err(LogError::Flusher(e));
            }
            std::mem::swap(&mut p.bytes, &mut spare.bytes);
            std::mem::swap(&mut p.messages, &mut spare.messages);
        }
        for (header, range) in spare.messages.drain(..) {
            mcap.write_to_known_channel(&header, &spare.bytes[range])?;
        }
        spare.bytes.clear();
        if close_chunk {
            mcap.flush()?;
        }
        Ok(())
    }
}

pub struct LogWriter {
    inner: Arc<Inner>,
    flusher: Option<JoinHandle<()>>,
    path: PathBuf,
    schemas: HashMap<&'static str, u16>,
    /// By topic and channel metadata: two interfaces recorded into one log are two channels
    /// on `/can`.
    channels: HashMap<(String, BTreeMap<String, String>), ChannelId>,
    sequence: u32,
    /// The buffers [`Inner::drain`] swaps with the queue when called from this side.
    spare: Pending,
    finished: bool,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("path", &self.path)
            .finish()
    }
}

impl LogWriter {
    /// Create the log at `path`; `kind` names the writer (`controller`, `plant-emulator`, ...)
    /// and `config` (JSON) is stored beside it in the `pantograph` metadata record. A thread
    /// writes the queued messages out every [`FLUSH_PERIOD_NS`].
    pub fn create(path: &Path, kind: &str, config_json: &str) -> Result<Self, LogError> {
        let mut log = Self::create_manual(path, kind, config_json)?;
        let inner = Arc::clone(&log.inner);
        let flusher = std::thread::Builder::new()
            .name("log-flusher".into())
            .spawn(move || flush_periodically(&inner))
            .map_err(|source| LogError::Create {
                path: path.display().to_string(),
                source,
            })?;
        log.flusher = Some(flusher);
        Ok(log)
    }

    /// [`create`](Self::create) without the flusher thread: messages reach the file only on
    /// [`flush`](Self::flush) and [`finish`](Self::finish), so the caller decides where chunks
    /// end (tools that rewrite logs, and tests).
    pub fn create_manual(path: &Path, kind: &str, config_json: &str) -> Result<Self, LogError> {
        let file = File::create(path).map_err(|source| LogError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let mut mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .chunk_size(Some(CHUNK_SIZE))
            // The reader checks these: a damaged chunk, record or summary is told from a file
            // cut short by its killed writer.
            .calculate_chunk_crcs(true)
            .calculate_data_section_crc(true)
            .calculate_summary_section_crc(true)
            .calculate_attachment_crcs(true)
            .profile("")
            .library(format!("pantograph-hil {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))?;
        let mut meta = BTreeMap::new();
        meta.insert("kind".to_owned(), kind.to_owned());
        meta.insert("config".to_owned(), config_json.to_owned());
        meta.insert(
            "protocol_version".to_owned(),
            protocol::messages::PROTOCOL_VERSION.to_string(),
        );
        mcap.write_metadata(&Metadata {
            name: METADATA_NAME.to_owned(),
            metadata: meta,
        })?;
        // Wall clock, the time base of the records (0 for a clock set before 1970).
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        mcap.attach(&mcap::Attachment {
            log_time: now,
            create_time: now,
            name: "pantograph.dbc".to_owned(),
            media_type: "text/plain".to_owned(),
            data: std::borrow::Cow::Borrowed(protocol::DBC.as_bytes()),
        })?;
        Ok(Self {
            inner: Arc::new(Inner {
                mcap: Mutex::new(mcap),
                pending: Mutex::new(Pending::default()),
                stop: Mutex::new(false),
                wake: Condvar::new(),
            }),
            flusher: None,
            path: path.to_owned(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            spare: Pending::default(),
            finished: false,
        })
    }

    pub fn into_shared(self) -> SharedLog {
        Arc::new(Mutex::new(self))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The channel on `topic` carrying `M`, added on first use.
    pub fn channel<M: LogSchema>(&mut self, topic: &str) -> Result<ChannelId, LogError> {
        self.channel_with::<M>(topic, BTreeMap::new())
    }

    /// The `/can` channel of the frames of interface `iface`.
    pub fn frames_channel(&mut self, iface: &str) -> Result<ChannelId, LogError> {
        self.channel_with::<CanFrameRecord>(FRAMES_TOPIC, can_channel_metadata(iface))
    }

    /// The `/can/errors` channel of the error frames of interface `iface`.
    pub fn errors_channel(&mut self, iface: &str) -> Result<ChannelId, LogError> {
        self.channel_with::<BusErrorRecord>(ERRORS_TOPIC, can_channel_metadata(iface))
    }

    /// The channel on `topic` carrying `M` with channel metadata `metadata`, added on first use.
    pub fn channel_with<M: LogSchema>(
        &mut self,
        topic: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<ChannelId, LogError> {
        let key = (topic.to_owned(), metadata);
        if let Some(id) = self.channels.get(&key) {
            return Ok(*id);
        }
        let mut mcap = self.inner.mcap.lock().expect("mcap lock");
        let schema_id = match self.schemas.get(M::NAME) {
            Some(id) => *id,
            None => {
                let id = mcap.add_schema(M::NAME, "protobuf", FILE_DESCRIPTOR_SET)?;
                self.schemas.insert(M::NAME, id);
                id
            }
        };
        let id = ChannelId(mcap.add_channel(schema_id, topic, "protobuf", &key.1)?);
        self.channels.insert(key, id);
        Ok(id)
    }

    /// Queue one message at `log_time_ns` (wall clock, ns since the epoch): an encoding into a
    /// buffer, no I/O and, once the buffer has grown, no allocation.
    pub fn write<M: LogSchema>(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        message: &M,
    ) -> Result<(), LogError> {
        self.sequence = self.sequence.wrapping_add(1);
        let mut p = self.inner.pending.lock().expect("log queue lock");
        if let Some(e) = p.failed.take() {
            return Err(LogError::Flusher(e));
        }
        let start = p.bytes.len();
        message.encode(&mut p.bytes).expect("a Vec grows as needed");
        let end = p.bytes.len();
        p.messages.push((
            MessageHeader {
                channel_id: channel.0,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            start..end,
        ));
        Ok(())
    }

    /// Write a metadata record (for example a run's final counters), after every message
    /// queued before it.
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.inner.drain(&mut self.spare, false)?;
        self.inner
            .mcap
            .lock()
            .expect("mcap lock")
            .write_metadata(&Metadata {
                name: name.to_owned(),
                metadata: entries,
            })?;
        Ok(())
    }

    /// Write every queued message out and close the open chunk.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.inner.drain(&mut self.spare, true)
    }

    /// Write the rest, the summary and the footer. Later calls do nothing.
    pub fn finish(&mut self) -> Result<(), LogError> {
        if self.finished {
            return Ok(());
        }
        self.finished = true;
        self.stop_flusher();
        self.inner.drain(&mut self.spare, false)?;
        self.inner.mcap.lock().expect("mcap lock").finish()?;
        Ok(())
    }

    fn stop_flusher(&mut self) {
        if let Some(t) = self.flusher.take() {
            *self.inner.stop.lock().expect("stop lock") = true;
            self.inner.wake.notify_all();
            let _ = t.join();
        }
    }
}

impl Drop for LogWriter {
    /// A log dropped unfinished (an error path) is finished: nothing queued is lost.
    fn drop(&mut self) {
        if let Err(e) = self.finish() {
            tracing::error!(path = %self.path.display(), "the log could not be finished: {e}");
        }
    }
}

/// The flusher thread: every period, the queue goes to the file as one chunk.
fn flush_periodically(inner: &Inner) {
    let mut spare = Pending::default();
    let period = std::time::Duration::from_nanos(FLUSH_PERIOD_NS);
    let mut stop = inner.stop.lock().expect("stop lock");
    loop {
        // Checked before waiting too: a stop asked for during a drain is not waited out.
        if *stop {
            return;
        }
        let (guard, _) = inner.wake.wait_timeout(stop, period).expect("stop lock");
        stop = guard;
        if *stop {
            return;
        }
        drop(stop);
        if let Err(e) = inner.drain(&mut spare, true) {
            let mut p = inner.pending.lock().expect("log queue lock");
            p.failed.get_or_insert(e.to_string());
        }
        stop = inner.stop.lock().expect("stop lock");
    }
}

/// Finish a shared log (used on every exit path, errors included).
pub fn finish_shared(log: &SharedLog) -> Result<(), LogError> {
    log.lock().expect("log lock").finish()
}
