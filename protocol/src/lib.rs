//! The CAN protocol of the pantograph HIL loop, pure: no I/O and no clock.
//!
//! - [`messages`]: the frame catalogue (IDs, layouts, scaling) and the stateless codec;
//! - [`crc`] and [`e2e`]: the AUTOSAR-E2E-style CRC-8 and 4-bit alive counter;
//! - [`rx`]: the receiving rules (decode, sequence check, counts by reason);
//! - [`tx`]: the sending rule (each ID's next alive counter);
//! - [`busload`]: the bus load of the frame plan;
//! - [`can_error`]: CAN error frames (SocketCAN's layout) decoded into their classes;
//! - `pantograph.dbc` (beside this crate's manifest), the layouts for other tools, held equal
//!   to [`messages::CATALOGUE`] by a test.
//!
//! `no_std`, for DAQ firmware. Features: `alloc` adds [`rx`], [`tx`], [`can_error`] and [`busload::frame_plan`];
//! `std` (default) implies it and turns on the dependencies' std support.

#![no_std]

#[cfg(feature = "alloc")]
extern crate alloc;
// The tests use std freely.
#[cfg(test)]
#[macro_use]
extern crate std;

pub mod busload;
#[cfg(feature = "alloc")]
pub mod can_error;
pub mod crc;
pub mod e2e;
pub mod frame;
pub mod messages;
#[cfg(feature = "alloc")]
pub mod rx;
pub mod signal;
pub mod timing;
#[cfg(feature = "alloc")]
pub mod tx;
mod wire_enum;

pub use frame::CanFrame;
pub use messages::{
    decode, encode, id, Command, ControlRequest, DecodeError, EStop, EStopReason, FaultBits,
    Feedback, FeedbackStatus, Heartbeat, Message, NodeControl, NodeId, NodeState, Sync,
};
#[cfg(feature = "alloc")]
pub use rx::{Accepted, Receiver, RxError, RxStats, SkipPolicy};
pub use timing::Mode;
#[cfg(feature = "alloc")]
pub use tx::Sender;

/// The DBC text, for attaching to logs.
pub const DBC: &str = include_str!("../pantograph.dbc");
