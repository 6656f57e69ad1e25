//! The MCAP writer of every node.

use super::schema::LogSchema;
use super::{LogError, METADATA_NAME};
use mcap::records::{MessageHeader, Metadata};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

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

pub struct LogWriter {
    mcap: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, ChannelId>,
    sequence: u32,
    last_flush_ns: u64,
    buffer: Vec<u8>,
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
    /// and `config` (JSON) is stored beside it in the `pantograph` metadata record.
    pub fn create(path: &Path, kind: &str, config_json: &str) -> Result<Self, LogError> {
        let file = File::create(path).map_err(|source| LogError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(1)
            .chunk_size(Some(CHUNK_SIZE))
            .profile("")
            .library(format!("pantograph-hil {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))?;
        let mut log = Self {
            mcap,
            path: path.to_owned(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            last_flush_ns: crate::clock::monotonic_ns(),
            buffer: Vec::with_capacity(256),
        };
        let mut meta = BTreeMap::new();
        meta.insert("kind".to_owned(), kind.to_owned());
        meta.insert("config".to_owned(), config_json.to_owned());
        meta.insert(
            "protocol_version".to_owned(),
            protocol::messages::PROTOCOL_VERSION.to_string(),
        );
        log.mcap.write_metadata(&Metadata {
            name: METADATA_NAME.to_owned(),
            metadata: meta,
        })?;
        let now = crate::clock::wall_ns();
        log.mcap.attach(&mcap::Attachment {
            log_time: now,
            create_time: now,
            name: "pantograph.dbc".to_owned(),
            media_type: "text/plain".to_owned(),
            data: std::borrow::Cow::Borrowed(protocol::DBC.as_bytes()),
        })?;
        Ok(log)
    }

    pub fn into_shared(self) -> SharedLog {
        Arc::new(Mutex::new(self))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The channel on `topic` carrying `M`, added on first use.
    pub fn channel<M: LogSchema>(&mut self, topic: &str) -> Result<ChannelId, LogError> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match self.schemas.get(M::NAME) {
            Some(id) => *id,
            None => {
                let id = self
                    .mcap
                    .add_schema(M::NAME, "protobuf", &M::file_descriptor_set())?;
                self.schemas.insert(M::NAME, id);
                id
            }
        };
        let id =
            ChannelId(
                self.mcap
                    .add_channel(schema_id, topic, "protobuf", &BTreeMap::new())?,
            );
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Write one message at `log_time_ns` (wall clock, ns since the epoch).
    pub fn write<M: LogSchema>(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        message: &M,
    ) -> Result<(), LogError> {
        self.buffer.clear();
        message
            .encode(&mut self.buffer)
            .expect("a Vec grows as needed");
        self.sequence = self.sequence.wrapping_add(1);
        self.mcap.write_to_known_channel(
            &MessageHeader {
                channel_id: channel.0,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &self.buffer,
        )?;
        let now = crate::clock::monotonic_ns();
        if now.saturating_sub(self.last_flush_ns) >= FLUSH_PERIOD_NS {
            self.flush()?;
        }
        Ok(())
    }

    /// Write a metadata record (for example a run's final counters).
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        self.mcap.write_metadata(&Metadata {
            name: name.to_owned(),
            metadata: entries,
        })?;
        Ok(())
    }

    /// Close the open chunk and push it to the file.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.mcap.flush()?;
        self.last_flush_ns = crate::clock::monotonic_ns();
        Ok(())
    }

    /// Write the summary and footer.
    pub fn finish(&mut self) -> Result<(), LogError> {
        self.mcap.finish()?;
        Ok(())
    }
}

/// Finish a shared log (used on every exit path, errors included).
pub fn finish_shared(log: &SharedLog) -> Result<(), LogError> {
    log.lock().expect("log lock").finish()
}
