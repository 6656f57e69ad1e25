//! MCAP logs: the writer every node uses, the schemas of every channel, and a reader that also
//! accepts a log whose writer was killed (no footer). Apart from the transports (the `bus`
//! crate records frames through this one), so tools can read logs without any CAN I/O.
//!
//! Encodings are MCAP well-known ones, so the official `mcap` CLI, its Python library and
//! Foxglove read the logs: every channel is `protobuf`, its schema the `FileDescriptorSet` of
//! `proto/pantograph.proto`, compiled at build time (see [`schema`]).
//! A log explains itself: a `pantograph` metadata record names the writer (`kind`) and holds its
//! configuration, and the DBC is attached.

pub mod reader;
pub mod schema;
pub mod writer;

pub use reader::{
    decode_as, decode_into, front_matter, read_log, scan_log, scan_log_with, ChannelInfo,
    LogContents, LogMessage, LogSummary, MessageRef,
};
pub use schema::{
    BusErrorRecord, CanFrameRecord, CycleMetricsView, CycleRecord, EventRecord, FrameHeader,
    LogSchema, TruthRecord, FILE_DESCRIPTOR_SET,
};
pub use writer::{ChannelId, LogWriter, SharedLog, FLUSH_PERIOD_NS};

use thiserror::Error;

/// Topic of the raw frames of interface `iface`.
pub fn frames_topic(iface: &str) -> String {
    format!("/can/{}", iface.replace(':', "-"))
}

/// Topic of the error frames of interface `iface`.
pub fn errors_topic(iface: &str) -> String {
    format!("{}/errors", frames_topic(iface))
}

/// Topic of safety and lifecycle events (watchdog, e-stop, faults, start and stop).
pub const EVENTS_TOPIC: &str = "/events";

/// Topic of the controller's internals, a [`CycleRecord`] per control cycle.
pub const CYCLE_TOPIC: &str = "/controller/cycle";

/// Topic of the plant emulator's truth, [`TruthRecord`]s.
pub const TRUTH_TOPIC: &str = "/plant/truth";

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
