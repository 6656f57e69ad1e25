//! The plant emulator's I/O edge: its loop over a bus, on the wall clock, with the MCAP truth
//! log, and the `plant-emulator` command line. The servos, the DAQ's state machine and the
//! wire profiles live in the pure `plant-emulator` crate.
//!
//! - [`run`]: the I/O loop over a bus, with the truth log;
//! - [`cli`]: the `plant-emulator` command line, which the binary and `hil plant-emulator` share.

pub mod cli;
pub mod run;
