//! Every record the logs hold, each defined once in `proto/pantograph.proto` and compiled at
//! build time (see [`schema`]), and the topics they go on ([`topics`]). Pure: the nodes fill
//! these records without pulling in an MCAP writer; `hil-log` writes and reads them.

pub mod schema;
pub mod topics;

pub use schema::{
    BusErrorRecord, CanFrameRecord, CycleMetricsView, CycleRecord, EventRecord, FrameHeader,
    LogSchema, TruthRecord, FILE_DESCRIPTOR_SET,
};
pub use topics::{
    Topic, CYCLE_TOPIC, ERRORS_TOPIC, EVENTS_TOPIC, FRAMES_TOPIC, INTERFACE_KEY, TOPIC_SCHEMAS,
    TRUTH_TOPIC,
};
