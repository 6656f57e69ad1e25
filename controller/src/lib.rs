//! The pantograph controller: everything between encoder counts and voltage commands.
//!
//! - [`jet`]: second-order automatic differentiation (exact θ̇d, θ̈d);
//! - [`kinematics`]: FK, IK, Jacobian, condition number and the motion guard;
//! - [`trajectory`]: the paper's paths, circles, lines, point-to-point moves, CSV waypoints;
//! - [`estimator`]: speed from counts (filtered difference, model-based observer);
//! - [`laws`]: the registry of control laws: SMC, HSF-SMC (product and additive), power-rate
//!   SMC, PID;
//! - [`excitation`]: open-loop voltage programs per axis for identifying the rig;
//! - [`config`], [`core`]: the sans-IO control cycle with its safety supervisor;
//! - [`daq`]: the DAQ-profile seam (counts in, volts out) and the native protocol behind it;
//! - [`canopen`]: the CANopen DAQ profile (CiA 401 outputs, CiA 406 encoders);
//! - [`edge`]: what a loop gives the node, and the one function that hands it the node's
//!   effects (every loop, resim and the in-process run are edges);
//! - [`node`]: the controller as one sans-IO node (frames and time in, frames, records and
//!   the outcome out), driven by every loop;
//! - [`gain_change`]: gains changed while a run goes, applied at a cycle boundary;
//! - [`resim`]: a logged run through a fresh node, command for command;
//! - [`schedule`]: the real-time grid and what the loop does after a stall (skip or catch up).
//!
//! Pure: frames and time in, frames and records out. The loops over a bus, the log files, the
//! live view and the command line are the `controller-io` crate's.

pub mod canopen;
pub mod cia402;
pub mod config;
pub mod core;
pub mod daq;
pub mod edge;
pub mod error;
pub mod estimator;
pub mod excitation;
pub mod gain_change;
pub mod jet;
pub mod kinematics;
pub mod laws;
pub mod metrics;
pub mod node;
pub mod record;
pub mod resim;
pub mod scenario;
pub mod schedule;
pub mod trajectory;

pub use config::{ControllerConfig, Mode};
pub use core::ControllerCore;
pub use node::ControllerNode;
