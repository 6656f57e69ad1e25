//! The CANopen subset the pantograph plant needs, sans-IO: frames in and out as values, no
//! clock and no bus.
//!
//! - [`frame`]: the CiA 301 messages (NMT, SYNC, EMCY, heartbeat, PDO, SDO) and their COB-IDs;
//! - [`sdo`]: the SDO command layer (expedited and segmented transfers, abort codes);
//! - [`client`]: the SDO client (one transfer at a time, with its timeout);
//! - [`configure`]: the NMT master's start-up of the plant (reset, checks, PDO mapping,
//!   heartbeats, error values, start);
//! - [`objects`]: the object indices of CiA 301, 401 and 406 this project uses;
//! - [`select`]: the `--daq` argument (native, canopen, canopen:MAP.toml);
//! - [`map`]: the plant's device map (which node is what, scalings, heartbeat times), one
//!   source for the controller, the emulator and the tools.

pub mod client;
pub mod configure;
pub mod frame;
pub mod map;
pub mod objects;
pub mod sdo;
pub mod select;

pub use frame::{CanopenMessage, FrameError, NmtCommand, NmtState, NodeId};
pub use map::{DeviceMap, MapError};
pub use sdo::{AbortCode, SdoCommand};
