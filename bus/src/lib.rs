//! The only code of the harness that does CAN I/O.
//!
//! One blocking interface, [`CanBus`], over three transports chosen at run time by a
//! [`BusSpec`] such as `socketcan:vcan0`:
//! - [`socketcan`]: Linux SocketCAN (vcan or a real interface such as can0);
//! - [`inproc`]: an in-process bus for unit and lock-step tests;
//! - [`local`]: a user-space bus between processes on one machine, for kernels without CAN.
//!
//! The interface is blocking on purpose: the control loop runs on a dedicated thread with
//! absolute-deadline sleeps (tokio's timer has millisecond granularity), and lock-step runs are
//! a strict ping-pong that gains nothing from an executor.
//!
//! [`log`] is the `hil-log` crate (MCAP writer and reader, with `hil-schema`'s records),
//! re-exported under its old path; [`recorder::RecordingBus`] wraps any bus and logs every frame it sends and
//! receives; [`busy_poll::BusyPoll`] wraps any bus and polls it for a few microseconds before
//! each blocking wait (lock-step throughput with a core per process).
//!
//! [`frame_syntax`] reads the `ID#HEXDATA` frames of `hil-can send`. The `hil-can` tool and
//! the command-line helpers ([`init_tracing`], [`parse_args`],
//! [`busy_poll::BusyPollArg`]) stay here: the tool only drives buses, and every binary that
//! needs the helpers already depends on this crate, which a crate of their own would not improve.

pub mod affinity;
pub mod busy_poll;
pub mod clock;
pub mod frame_syntax;
pub mod inproc;
pub mod local;
pub mod recorder;
pub mod shutdown;
pub mod socketcan;

/// Error frames' classes, decoded sans-IO in the protocol crate.
pub use protocol::can_error;

pub use hil_log as log;

use protocol::CanFrame;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

/// Diagnostics to stderr, filtered by `PANTOGRAPH_LOG` (default `warn`); safe to call twice.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("PANTOGRAPH_LOG")
        .unwrap_or_else(|_| "warn".into());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Parse a command line for a `main_with_args`: help and version print and give exit status
/// 0, usage errors print and give 2.
pub fn parse_args<C, I, T>(args: I) -> Result<C, i32>
where
    C: clap::Parser,
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    C::try_parse_from(args).map_err(|e| {
        let _ = e.print();
        if e.use_stderr() {
            2
        } else {
            0
        }
    })
}

/// A frame as received, with its receive time (wall clock, ns since the epoch).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RxFrame {
    pub frame: CanFrame,
    pub timestamp_ns: u64,
}

/// Something a bus reports besides frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusEvent {
    Frame(RxFrame),
    /// A CAN error frame (SocketCAN only): bus-off, error passive, no ACK, ...
    Error(ErrorEvent),
}

/// A decoded CAN error frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorEvent {
    pub timestamp_ns: u64,
    /// The error class bits of the error frame's ID (linux/can/error.h `CAN_ERR_*`).
    pub class: u32,
    /// The error frame's data: the details of each class (controller state, protocol
    /// violation, counters).
    pub data: [u8; 8],
    pub description: String,
}

impl ErrorEvent {
    /// What the frame says, decoded ([`can_error::classes`]).
    pub fn classes(&self) -> Vec<can_error::ErrorClass> {
        can_error::classes(self.class, &self.data)
    }
}

#[derive(Debug, Error)]
pub enum BusError {
    #[error("unknown bus '{0}': expected socketcan:IFACE (e.g. socketcan:vcan0) or local[:NAME]")]
    UnknownSpec(String),
    #[error("cannot open {bus}")]
    Open {
        bus: String,
        #[source]
        source: std::io::Error,
    },
    #[error("transmit queue of {bus} still full after {attempts} attempts (ENOBUFS)")]
    TxQueueFull { bus: String, attempts: u32 },
    #[error("I/O error on {bus}")]
    Io {
        bus: String,
        #[source]
        source: std::io::Error,
    },
    #[error("the in-process bus is closed")]
    Closed,
}

/// Transmit-side counts every transport keeps: nothing is ever dropped without a count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TxStats {
    pub sent: u64,
    /// Retries after a full transmit queue (ENOBUFS, or a peer's full receive queue).
    pub retries: u64,
    /// Frames given up on after the bounded retry (returned as an error, or, on the user-space
    /// bus, a peer that stopped reading: counted per frame and warned about).
    pub dropped: u64,
}

/// One endpoint on a CAN bus: it sends frames to every other endpoint and receives theirs
/// (CAN broadcast semantics; its own frames are not received back).
pub trait CanBus: Send {
    /// Send one frame. A full transmit queue is retried a bounded number of times and counted.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// Wait up to `timeout` for the next frame or bus event; `None` when the time ran out.
    /// `Some(Duration::ZERO)` polls; `None` as timeout waits for ever.
    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError>;
    /// A label for logs and reports, e.g. `vcan0` or `local:pantograph`.
    fn name(&self) -> &str;
    fn tx_stats(&self) -> TxStats;
    /// Whether `recv` timestamps come from the kernel at reception (SocketCAN) rather than
    /// from user space after the read.
    fn kernel_timestamps(&self) -> bool {
        false
    }
}

/// The [`CanBus`] methods a wrapper passes through unchanged to the bus it wraps, which
/// `$inner` names from `self`: `name`, `tx_stats` and `kernel_timestamps` (a wrapper writes
/// only `send` and `recv`, where it adds something).
#[macro_export]
macro_rules! pass_through_bus_info {
    (|$this:ident| $inner:expr) => {
        fn name(&self) -> &str {
            let $this = self;
            $crate::CanBus::name($inner)
        }
        fn tx_stats(&self) -> $crate::TxStats {
            let $this = self;
            $crate::CanBus::tx_stats($inner)
        }
        fn kernel_timestamps(&self) -> bool {
            let $this = self;
            $crate::CanBus::kernel_timestamps($inner)
        }
    };
}

impl CanBus for Box<dyn CanBus> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        (**self).recv(timeout)
    }
    pass_through_bus_info!(|this| &**this);
}

/// Which bus to open, parsed from text such as `socketcan:vcan0` or `local:bench`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum BusSpec {
    SocketCan { interface: String },
    Local { name: String },
}

impl BusSpec {
    pub fn parse(text: &str) -> Result<Self, BusError> {
        let (kind, arg) = match text.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (text, None),
        };
        let valid_name = |s: &str| {
            !s.is_empty()
                && s.len() <= 64
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
                && !s.starts_with('.')
        };
        match (kind, arg) {
            ("socketcan", Some(iface)) if valid_name(iface) && iface.len() < 16 => {
                Ok(Self::SocketCan {
                    interface: iface.to_owned(),
                })
            }
            ("local", None) => Ok(Self::Local {
                name: local::DEFAULT_BUS.to_owned(),
            }),
            ("local", Some(name)) if valid_name(name) => Ok(Self::Local {
                name: name.to_owned(),
            }),
            _ => Err(BusError::UnknownSpec(text.to_owned())),
        }
    }

    /// Open an endpoint on this bus, receiving only `ids` (all frames when empty).
    pub fn open(&self, ids: &[u16]) -> Result<Box<dyn CanBus>, BusError> {
        Ok(match self {
            BusSpec::SocketCan { interface } => {
                Box::new(socketcan::SocketCanBus::open(interface, ids)?)
            }
            BusSpec::Local { name } => Box::new(local::LocalBus::join(name)?),
        })
    }
}

impl std::fmt::Display for BusSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BusSpec::SocketCan { interface } => write!(f, "socketcan:{interface}"),
            BusSpec::Local { name } => write!(f, "local:{name}"),
        }
    }
}

impl std::str::FromStr for BusSpec {
    type Err = BusError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_specs_and_rejects_nonsense() {
        assert_eq!(
            BusSpec::parse("socketcan:vcan0").unwrap(),
            BusSpec::SocketCan {
                interface: "vcan0".into()
            }
        );
        assert_eq!(
            BusSpec::parse("local").unwrap(),
            BusSpec::Local {
                name: local::DEFAULT_BUS.into()
            }
        );
        for bad in [
            "",
            "can0",
            "socketcan:",
            "local:../x",
            "udp:1",
            "socketcan:averyveryverylongname",
        ] {
            let err = BusSpec::parse(bad).unwrap_err();
            assert!(err.to_string().contains(&format!("'{bad}'")), "{err}");
        }
    }
}
