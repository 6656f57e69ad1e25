//! The controller's I/O edge: everything of the controller that touches an OS, a socket or a
//! wall clock. The node, the laws and the supervisor live in the pure `controller` crate.
//!
//! - [`run`]: the loop over a bus (real-time thread or lock-step) with the MCAP log;
//! - [`live`]: the Foxglove live view beside the loop (tap, parameters, server);
//! - [`cli`]: the `controller` command line, which the binary and `hil controller` share.

pub mod cli;
pub mod live;
pub mod run;
