//! Reading a log back, front to back, with the MCAP crate's sans-IO linear reader.
//!
//! A log whose writer was killed has no summary and no footer, and may end inside a chunk: it is
//! read up to the last complete chunk (chunk CRCs are checked before a chunk's records are used),
//! and [`LogContents::complete`] says whether the footer was there.

use super::schema::LogSchema;
use super::{LogError, METADATA_NAME};
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

/// One message of a log: its channel's topic and schema name, its log time and its bytes.
#[derive(Debug, Clone)]
pub struct LogMessage {
    pub channel: u16,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, Default)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema_name: String,
    pub message_encoding: String,
}

/// Everything read from one log.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    pub channels: HashMap<u16, ChannelInfo>,
    pub messages: Vec<LogMessage>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    pub attachments: Vec<(String, Vec<u8>)>,
    /// The footer was read: the writer finished the log.
    pub complete: bool,
    /// Why reading stopped before a footer, when it did (a torn chunk, or the end of the file).
    pub torn_tail: Option<String>,
}

impl LogContents {
    /// The `pantograph` metadata entry `key` (`kind`, `config`, ...).
    pub fn info(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(name, _)| name == METADATA_NAME)
            .and_then(|(_, m)| m.get(key))
            .map(String::as_str)
    }

    /// The channel IDs whose topic is `topic`.
    pub fn channel_ids(&self, topic: &str) -> Vec<u16> {
        self.channels
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .collect()
    }

    /// Every message on `topic`, decoded as `M`, with its log time, in file order.
    pub fn decode<M: LogSchema>(&self, topic: &str) -> Result<Vec<(u64, M)>, LogError> {
        let ids = self.channel_ids(topic);
        self.messages
            .iter()
            .filter(|m| ids.contains(&m.channel))
            .map(|m| {
                M::decode(m.data.as_slice())
                    .map(|d| (m.log_time_ns, d))
                    .map_err(|source| LogError::Decode {
                        schema: M::NAME,
                        topic: topic.to_owned(),
                        source,
                    })
            })
            .collect()
    }

    /// Topics in the log, sorted.
    pub fn topics(&self) -> Vec<String> {
        let mut t: Vec<String> = self.channels.values().map(|c| c.topic.clone()).collect();
        t.sort();
        t.dedup();
        t
    }
}

/// Read a whole log.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let display = path.display().to_string();
    let read_err = |source| LogError::Read {
        path: display.clone(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(read_err)?;
    let mut magic = [0u8; 8];
    let got = file.read(&mut magic).map_err(read_err)?;
    if got < 8 || magic != *mcap::MAGIC {
        return Err(LogError::NotMcap { path: display });
    }
    let mut file = std::fs::File::open(path).map_err(read_err)?;
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(false)
            .with_prevalidate_chunk_crcs(true),
    );
    let mut out = LogContents::default();
    let mut schema_names: HashMap<u16, String> = HashMap::new();
    let mut committed = 0usize;
    let mut at_eof = false;
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(e) => e,
            // A file without its footer (a killed writer) ends in a torn chunk, or just
            // ends: keep every whole chunk read so far.
            Err(e) if !out.messages.is_empty() || at_eof || committed > 0 => {
                out.torn_tail = Some(e.to_string());
                break;
            }
            Err(e) => {
                return Err(LogError::Malformed {
                    path: display,
                    detail: e.to_string(),
                })
            }
        };
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let n = file.read(reader.insert(need)).map_err(read_err)?;
                reader.notify_read(n);
                if n == 0 {
                    if at_eof {
                        break;
                    }
                    at_eof = true;
                }
            }
            LinearReadEvent::Record { data, opcode } => {
                let record = mcap::parse_record(opcode, data).map_err(|e| LogError::Malformed {
                    path: display.clone(),
                    detail: e.to_string(),
                })?;
                match record {
                    Record::Channel(c) => {
                        out.channels.insert(
                            c.id,
                            ChannelInfo {
                                topic: c.topic,
                                schema_name: schema_names
                                    .get(&c.schema_id)
                                    .cloned()
                                    .unwrap_or_default(),
                                message_encoding: c.message_encoding,
                            },
                        );
                    }
                    Record::Schema { header, .. } => {
                        schema_names.insert(header.id, header.name);
                    }
                    Record::Message { header, data } => out.messages.push(LogMessage {
                        channel: header.channel_id,
                        log_time_ns: header.log_time,
                        data: data.into_owned(),
                    }),
                    Record::Metadata(m) => out.metadata.push((m.name, m.metadata)),
                    Record::Attachment { header, data, .. } => {
                        out.attachments.push((header.name, data.into_owned()))
                    }
                    Record::Footer(_) => out.complete = true,
                    // The writer puts message indexes right after each chunk it closes (and
                    // DataEnd after the last): the messages before them are whole.
                    Record::MessageIndex(_) | Record::DataEnd(_) => committed = out.messages.len(),
                    _ => {}
                }
            }
        }
    }
    if !out.complete {
        out.messages.truncate(committed);
    }
    Ok(out)
}
