//! MCAP logs: the writer every node uses, the schemas of every channel, and a reader that also
//! accepts a log whose writer was killed (no footer). Apart from the transports (the `bus`
//! crate records frames through this one), so tools can read logs without any CAN I/O.
//!
//! Encodings are MCAP well-known ones, so the official `mcap` CLI, its Python library and
//! Foxglove read the logs: every channel is `protobuf`, its schema the `FileDescriptorSet` of
//! `schema/proto/pantograph.proto` (the `hil-schema` crate), compiled at build time.
//! A log explains itself: a `pantograph` metadata record names the writer (`kind`) and holds its
//! configuration, and the DBC is attached. The topics are fixed (`/can`, `/can/errors`,
//! `/controller/cycle`, `/plant/truth`, `/events`): [`topics`] lists them with their schemas
//! and fields, and how logs of the older format, with CAN topics named after the interface,
//! are still read. [`candump`] parses candump `-L` logs, the other format `hil play` takes.

pub mod candump;
pub mod canlog;
pub mod reader;
pub mod writer;

/// The records and topics, defined in `hil-schema` (pure, so the nodes need no MCAP writer).
pub use hil_schema::{schema, topics};

pub use hil_schema::{
    BusErrorRecord, CanFrameRecord, CycleMetricsView, CycleRecord, EventRecord, FrameHeader,
    LogSchema, TruthRecord, FILE_DESCRIPTOR_SET,
};
pub use hil_schema::{
    Topic, CYCLE_TOPIC, ERRORS_TOPIC, EVENTS_TOPIC, FRAMES_TOPIC, INTERFACE_KEY, TOPIC_SCHEMAS,
    TRUTH_TOPIC,
};
pub use reader::{
    decode_as, decode_into, front_matter, read_log, read_log_bytes, read_log_bytes_with,
    read_log_with, scan_log, scan_log_with, scan_log_with_options, ChannelInfo, Damage,
    DamagedPart, LogContents, LogMessage, LogSummary, MessageRef, ReadOptions, Truncation,
};
pub use writer::{ChannelId, LogWriter, SharedLog, FLUSH_PERIOD_NS};

use thiserror::Error;

/// Name of the metadata record that says what wrote a log.
pub const METADATA_NAME: &str = "pantograph";

#[derive(Debug, Error)]
pub enum LogError {
    #[error("cannot create log {path}")]
    Create {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read {path}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file")]
    NotMcap { path: String },
    #[error("{path}: malformed MCAP: {detail}")]
    Malformed { path: String, detail: String },
    /// A damaged chunk or record, or a CRC of the data or the summary that does not match
    /// (not a file cut short: that is read up to its last whole chunk).
    #[error("{path} is damaged: {description}")]
    Damaged {
        path: String,
        description: String,
        damage: Box<reader::Damage>,
    },
    #[error("the log's flusher thread failed: {0}")]
    Flusher(String),
    #[error("MCAP write failed: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("cannot decode a {schema} message on {topic}")]
    Decode {
        schema: &'static str,
        topic: String,
        #[source]
        source: prost::DecodeError,
    },
}
