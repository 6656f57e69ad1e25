//! Two Quanser SRV02 servos behind the pantograph CAN protocol.
//!
//! - [`servo`]: one axis, stepped exactly (zero-order hold) at a sub-step, with amplifier
//!   saturation, Coulomb friction with stiction, hard stops and a quantising encoder;
//! - [`disturbance`]: input disturbances on a schedule;
//! - [`faults`]: seeded fault injection on outgoing frames and encoders;
//! - [`config`]: profiles, overrides, modes (TOML);
//! - [`plant`]: the physics behind the DAQ as a [`plant::Plant`]: the two servos and their
//!   disturbances;
//! - [`current_loop`]: a servo drive's current loop, a first-order lag between the torque
//!   command and the servo model;
//! - [`daq`]: the DAQ's state machine (enable, watchdog, e-stop latch, heartbeat, feedback on
//!   SYNC), sans-IO and generic over the plant and the wire profile;
//! - [`profile`]: the wire profiles: the native protocol's frame codec;
//! - [`canopen`]: the CANopen profile: the emulator as a CiA 401 I/O module and two CiA 406
//!   encoders, with their object dictionaries and EDS files;
//! - [`node`]: the emulator as a sans-IO protocol node (frames and time in, frames out): the
//!   DAQ over the servos, speaking the native protocol;
//! - [`lockstep`]: what a lock-step DAQ decides on the loop's clock, not the node's: heartbeats
//!   before the start, the trip of a silent controller (the process's loop and the in-process
//!   run both use it).
//!
//! Pure: frames and time in, frames out. The loop over a bus, the truth log and the command
//! line are the `plant-emulator-io` crate's.

pub mod canopen;
pub mod cia402;
pub mod config;
pub mod current_loop;
pub mod daq;
pub mod disturbance;
pub mod faults;
pub mod lockstep;
pub mod node;
pub mod peer;
pub mod plant;
pub mod profile;
pub mod servo;
pub mod truth;

pub use config::{EmulatorConfig, Mode};
pub use node::EmulatorNode;
