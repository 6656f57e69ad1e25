//! DAQ profiles: how the DAQ's inputs and reports look on the bus.
//!
//! The DAQ state machine ([`crate::daq`]) owns the safety semantics (enable, command
//! watchdog, e-stop latch, heartbeat schedule, one driving command per SYNC) and speaks only
//! in the wire-independent terms of this module: it is handed a [`DaqInput`] per received
//! frame and asks for a frame per [`StatusReport`] (heartbeat) or [`FeedbackReport`] (the
//! answer to a SYNC). A [`WireProfile`] does the rest: decoding with its own integrity checks
//! (CRC, alive counters, lengths) and their rejection counts, encoding with its own
//! counters. A profile that is more than a codec (CANopen: devices with their own object
//! dictionaries, SDO answers, boot-up messages and heartbeat timers) also answers frames
//! itself ([`WireProfile::take_replies`]) and keeps timers of its own ([`WireProfile::on_time`]).
//!
//! [`NativeWire`] is the pantograph protocol of the `protocol` crate; the CANopen profile
//! is [`crate::canopen::CanopenWire`].

use crate::faults::FaultConfig;
use protocol::messages::{ControlRequest, FeedbackStatus, PROTOCOL_VERSION};
use protocol::{
    id, CanFrame, Command, DecodeError, EStopReason, FaultBits, Feedback, Heartbeat, Message,
    NodeId, NodeState, Receiver, RxError, SkipPolicy,
};
use std::collections::BTreeMap;

/// What drives the outputs: enabled or not, and the volts the amplifiers see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    pub enable: bool,
    pub volts: [f64; 2],
}

impl Drive {
    pub fn zero() -> Self {
        Self {
            enable: false,
            volts: [0.0; 2],
        }
    }
}

impl From<Command> for Drive {
    fn from(c: Command) -> Self {
        Self {
            enable: c.enable,
            volts: c.volts(),
        }
    }
}

/// One received frame as the DAQ state machine sees it, decoded and checked.
#[derive(Debug, Clone, PartialEq)]
pub enum DaqInput {
    /// The controller's SYNC, numbered by a 16-bit wrapping cycle.
    Sync {
        cycle: u16,
    },
    Command(Drive),
    /// Enable or disable the outputs (or neither); `watchdog_ms` sets the command watchdog.
    Control {
        request: ControlRequest,
        watchdog_ms: Option<u16>,
    },
    EStop {
        source: u8,
        reason: EStopReason,
    },
    /// A valid frame no DAQ acts on, e.g. another DAQ's feedback: counted as ignored.
    Foreign {
        reason: &'static str,
    },
    /// A communication error (a lost master heartbeat, an NMT stop): outputs to their error
    /// values (`None`: keep the present value), `Fault` until the next enable.
    ErrorOutputs {
        kind: &'static str,
        detail: String,
        volts: [Option<f64>; 2],
    },
}

/// What a heartbeat tells of the DAQ; the profile adds what only it knows (its receive errors).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusReport {
    pub state: NodeState,
    pub watchdog_tripped: bool,
    pub estop_latched: bool,
    /// An amplifier saturated since the last heartbeat.
    pub saturating: bool,
    pub at_stop: [bool; 2],
    /// An encoder count did not fit the wire.
    pub encoder_range: bool,
    /// Frames rejected since power-up, the profile's and the state machine's own.
    pub rejected_frames: u64,
}

/// The answer to one SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeedbackReport {
    /// The SYNC answered.
    pub sync_cycle: u16,
    /// Node time of the sample, ns.
    pub time_ns: u64,
    /// Within the native wire's 16-bit range.
    pub counts: [i16; 2],
    /// As the encoders read, faults included, unclamped.
    pub positions: [i32; 2],
    /// An encoder fault is being injected on each axis.
    pub encoder_fault: [bool; 2],
    pub at_stop: [bool; 2],
    /// An amplifier saturated since the last SYNC.
    pub saturating: bool,
    pub output_disabled: bool,
    /// The command watchdog tripped or an e-stop latched: the outputs are off until an enable.
    pub tripped: bool,
}

/// A DAQ's frame codec.
pub trait WireProfile {
    /// Decode and check one received frame at node time `now_ns`; `None` when it is rejected
    /// (and counted) or is nothing for the DAQ (e.g. the controller's heartbeat).
    fn receive(&mut self, frame: &CanFrame, now_ns: u64) -> Option<DaqInput>;
    /// The heartbeat frame of `status`, if the profile's heartbeat follows the DAQ's schedule.
    fn heartbeat(&mut self, status: &StatusReport) -> Option<CanFrame>;
    /// Heartbeats to send now, outside every schedule (lock-step, before the first SYNC).
    fn heartbeats_now(&mut self, status: &StatusReport, out: &mut Vec<CanFrame>) {
        out.extend(self.heartbeat(status));
    }
    /// The frames answering one SYNC (`report`), and what the profile decided on its sample
    /// (a drive's fault on a position beyond its limit).
    fn feedback(&mut self, report: &FeedbackReport, out: &mut Vec<CanFrame>) -> Option<DaqInput>;
    /// Frames the profile sent by itself (answers, boot-up messages, its own heartbeats).
    fn take_replies(&mut self, _out: &mut Vec<CanFrame>) {}
    /// Node time has reached `now_ns`: the profile's own timers.
    fn on_time(&mut self, _now_ns: u64) -> Option<DaqInput> {
        None
    }
    /// When [`Self::on_time`] next has work.
    fn next_due_ns(&self) -> Option<u64> {
        None
    }
    /// Whether a frame of this CAN ID comes from the controller (its silence is watched).
    fn is_from_controller(&self, id: u16) -> bool;
    /// Frames rejected on reception, by reason.
    fn rejected(&self) -> &BTreeMap<String, u64>;
    /// Frames lost on the way in, by CAN ID, as far as the profile can tell.
    fn lost_by_id(&self) -> &BTreeMap<u16, u64>;
}

/// The pantograph protocol: CRC-8 and a 4-bit alive counter per frame (AUTOSAR E2E style).
#[derive(Debug)]
pub struct NativeWire {
    rx: Receiver,
    tx: protocol::Sender,
    /// Deliberately wrong, for the conformance check: frames with a bad CRC are acted on.
    accept_bad_crc: bool,
}

impl NativeWire {
    pub fn new(faults: &FaultConfig) -> Self {
        Self {
            rx: Receiver::new(SkipPolicy::AcceptAndCount),
            tx: protocol::Sender::new(),
            accept_bad_crc: faults.accept_bad_crc,
        }
    }

    fn send(&mut self, message: &Message) -> CanFrame {
        self.tx.encode(message)
    }
}

impl WireProfile for NativeWire {
    fn receive(&mut self, frame: &CanFrame, _now_ns: u64) -> Option<DaqInput> {
        let message = match self.rx.accept(frame) {
            Ok(a) => a.message,
            Err(RxError::Decode(DecodeError::BadCrc { .. })) if self.accept_bad_crc => {
                // Counted as rejected all the same; then the CRC is fixed and the frame used.
                let mut fixed = *frame;
                fixed.data_mut()[0] = protocol::crc::frame_crc(frame.id(), &frame.data()[1..]);
                protocol::decode(&fixed).ok()?.message
            }
            Err(e) => {
                tracing::debug!("rejected frame {frame}: {e}");
                return None;
            }
        };
        Some(match message {
            Message::Sync(s) => DaqInput::Sync { cycle: s.cycle },
            Message::Command(c) => DaqInput::Command(c.into()),
            Message::NodeControl(nc) => DaqInput::Control {
                request: nc.request,
                watchdog_ms: (nc.watchdog_ms != 0).then_some(nc.watchdog_ms),
            },
            Message::EStop(e) => DaqInput::EStop {
                source: e.source,
                reason: e.reason,
            },
            Message::Feedback(_) => DaqInput::Foreign {
                reason: "foreign_feedback",
            },
            Message::Heartbeat(h) if h.node == NodeId::Daq => DaqInput::Foreign {
                reason: "foreign_daq_heartbeat",
            },
            Message::Heartbeat(_) => return None,
        })
    }

    fn heartbeat(&mut self, status: &StatusReport) -> Option<CanFrame> {
        let stats = self.rx.stats();
        let faults = FaultBits {
            watchdog_tripped: status.watchdog_tripped,
            estop_latched: status.estop_latched,
            saturating: status.saturating,
            at_stop: status.at_stop,
            crc_errors_seen: stats.rejected_for("bad_crc") > 0,
            counter_errors_seen: stats.rejected_for("repeated_counter") > 0
                || stats.lost_total() > 0,
            encoder_range: status.encoder_range,
        };
        let hb = Heartbeat {
            node: NodeId::Daq,
            state: status.state,
            faults,
            rejected_frames: status.rejected_frames.min(255) as u8,
            protocol_version: PROTOCOL_VERSION,
        };
        Some(self.send(&Message::Heartbeat(hb)))
    }

    fn feedback(&mut self, report: &FeedbackReport, out: &mut Vec<CanFrame>) -> Option<DaqInput> {
        let fb = Feedback {
            // The low byte of the cycle: enough to match an answer to one of the last SYNCs.
            sync_echo: report.sync_cycle as u8,
            counts: report.counts,
            status: FeedbackStatus {
                at_stop: report.at_stop,
                saturating: report.saturating,
                output_disabled: report.output_disabled,
            },
        };
        out.push(self.send(&Message::Feedback(fb)));
        None
    }

    fn is_from_controller(&self, frame_id: u16) -> bool {
        matches!(
            frame_id,
            id::SYNC | id::COMMAND | id::NODE_CONTROL | id::HEARTBEAT_CONTROLLER | id::ESTOP
        )
    }

    fn rejected(&self) -> &BTreeMap<String, u64> {
        &self.rx.stats().rejected
    }

    fn lost_by_id(&self) -> &BTreeMap<u16, u64> {
        &self.rx.stats().lost_by_id
    }
}
