//! Two Quanser SRV02 servos behind the pantograph CAN protocol.
//!
//! - [`servo`]: one axis, stepped exactly (zero-order hold) at a sub-step, with amplifier
//!   saturation, Coulomb friction with stiction, hard stops and a quantising encoder;
//! - [`disturbance`]: input disturbances on a schedule;
//! - [`faults`]: seeded fault injection on outgoing frames and encoders;
//! - [`config`]: profiles, overrides, modes (TOML);
//! - [`node`]: the emulator as a sans-IO protocol node (frames and time in, frames out);
//! - [`run`]: the I/O loop over a bus, with the MCAP truth log.

pub mod cli;
pub mod config;
pub mod disturbance;
pub mod faults;
pub mod node;
pub mod run;
pub mod servo;
pub mod truth;

pub use config::{EmulatorConfig, Mode};
pub use node::EmulatorNode;
