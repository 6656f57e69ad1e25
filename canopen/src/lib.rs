//! The CANopen subset the pantograph plant needs, sans-IO: frames in and out as values, no
//! clock and no bus.
//!
//! - [`cia402`]: the CiA 402 power state machine of a drive, and the master's steps through it;
//! - [`frame`]: the CiA 301 messages (NMT, SYNC, EMCY, heartbeat, PDO, SDO) and their COB-IDs;
//! - [`sdo`]: the SDO command layer (expedited and segmented transfers, abort codes);
//! - [`client`]: the SDO client (one transfer at a time, with its timeout);
//! - [`configure`]: the NMT master's start-up of the plant (reset, checks, PDO mapping,
//!   heartbeats, error values, start);
//! - [`od`], [`server`], [`nmt`], [`device`]: the device side: an object dictionary, the SDO
//!   server over it, the NMT slave with its heartbeats, and the device that ties them to PDOs
//!   and EMCY;
//! - [`eds`]: an EDS file written from an object dictionary;
//! - [`objects`]: the object indices of CiA 301, 401 and 406 this project uses;
//! - [`select`]: the `--daq` argument (native, canopen, canopen:MAP.toml);
//! - [`drives`]: the plant as two CiA 402 drives (nodes, torque scale, stop options);
//! - [`map`]: the plant's device map (which node is what, scalings, heartbeat times), one
//!   source for the controller, the emulator and the tools;
//! - [`pdo`]: the plant's RPDO1 (outputs) and TPDO1 (positions) as the master maps them;
//! - [`busload`]: the frames a loop puts on the bus every second, for `hil busload`.

pub mod busload;
pub mod cia402;
pub mod client;
pub mod configure;
pub mod device;
pub mod drives;
pub mod eds;
pub mod frame;
pub mod map;
pub mod nmt;
pub mod objects;
pub mod od;
pub mod pdo;
pub mod sdo;
pub mod select;
pub mod server;

pub use frame::{CanopenMessage, FrameError, NmtCommand, NmtState, NodeId};
pub use map::{DeviceMap, MapError};
pub use sdo::{AbortCode, SdoCommand};
