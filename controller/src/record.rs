//! The controller's internals, logged every cycle beside the bus traffic. The schema is in
//! `hil-schema` with every other record's; this module keeps the controller's names for it.

pub use hil_schema::{CycleMetricsView, CycleRecord, CYCLE_TOPIC as RECORD_TOPIC};
