//! The emulator's truth, logged beside the bus traffic. The schema is in `hil-schema`
//! with every other record's; this module keeps the emulator's names for it.

pub use hil_schema::{TruthRecord, TRUTH_TOPIC};
