//! The frame catalogue of the loop, its IDs, layouts and scaling, and the stateless codec.
//!
//! Every frame starts with the same two-byte E2E header: byte 0 is the CRC-8 (see
//! [`crate::crc`]) over the CAN ID and bytes 1.., and the low nibble of byte 1 is the 4-bit
//! alive counter. The layouts below are the ones in `pantograph.dbc`; a test holds them equal.

use crate::crc::frame_crc;
use crate::frame::CanFrame;
use crate::signal::SignalSpec;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Version of this frame catalogue, carried in every heartbeat.
pub const PROTOCOL_VERSION: u8 = 1;

/// CAN IDs, lowest (highest priority) first: e-stop, SYNC, command, feedback, node control,
/// heartbeats.
pub mod id {
    pub const ESTOP: u16 = 0x001;
    pub const SYNC: u16 = 0x080;
    pub const COMMAND: u16 = 0x100;
    pub const FEEDBACK: u16 = 0x180;
    pub const NODE_CONTROL: u16 = 0x200;
    /// Heartbeats are `HEARTBEAT_BASE + node` (CANopen's convention).
    pub const HEARTBEAT_BASE: u16 = 0x700;
    pub const HEARTBEAT_CONTROLLER: u16 = HEARTBEAT_BASE + super::NodeId::Controller as u16;
    pub const HEARTBEAT_DAQ: u16 = HEARTBEAT_BASE + super::NodeId::Daq as u16;
    /// Every ID of the protocol, for receive filters.
    pub const ALL: [u16; 7] = [
        ESTOP,
        SYNC,
        COMMAND,
        FEEDBACK,
        NODE_CONTROL,
        HEARTBEAT_CONTROLLER,
        HEARTBEAT_DAQ,
    ];
}

crate::wire_enum! {
    /// The two nodes of the loop.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    pub enum NodeId: u8 {
        Controller = 1,
        /// The plant side: the emulator, or a real DAQ.
        Daq = 2,
    }
}

/// Nominal heartbeat period of every node.
pub const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;

/// Resolution of a voltage command: 1 mV per bit.
pub const VOLTS_PER_BIT: f64 = 0.001;

const fn sig(
    name: &'static str,
    start: u8,
    size: u8,
    signed: bool,
    factor: f64,
    (min, max): (f64, f64),
    unit: &'static str,
) -> SignalSpec {
    SignalSpec {
        name,
        start,
        size,
        signed,
        factor,
        offset: 0.0,
        min,
        max,
        unit,
    }
}

const fn flag(name: &'static str, start: u8) -> SignalSpec {
    SignalSpec::raw(name, start, 1)
}

/// Signal layouts, one module per message; names are the DBC's.
pub mod layout {
    use super::{flag, sig, SignalSpec};

    pub mod estop {
        use super::*;
        pub const CRC: SignalSpec = SignalSpec::raw("EStop_CRC", 0, 8);
        pub const ALIVE: SignalSpec = SignalSpec::raw("EStop_Alive", 8, 4);
        pub const REASON: SignalSpec = SignalSpec::raw("EStop_Reason", 12, 4);
        pub const SOURCE: SignalSpec = SignalSpec::raw("EStop_Source", 16, 8);
        pub const LEN: usize = 3;
        pub const SIGNALS: &[SignalSpec] = &[CRC, ALIVE, REASON, SOURCE];
    }

    pub mod sync {
        use super::*;
        pub const CRC: SignalSpec = SignalSpec::raw("Sync_CRC", 0, 8);
        pub const ALIVE: SignalSpec = SignalSpec::raw("Sync_Alive", 8, 4);
        pub const CYCLE: SignalSpec = SignalSpec::raw("Sync_Cycle", 16, 16);
        pub const LEN: usize = 4;
        pub const SIGNALS: &[SignalSpec] = &[CRC, ALIVE, CYCLE];
    }

    pub mod command {
        use super::*;
        pub const CRC: SignalSpec = SignalSpec::raw("Cmd_CRC", 0, 8);
        pub const ALIVE: SignalSpec = SignalSpec::raw("Cmd_Alive", 8, 4);
        pub const ENABLE: SignalSpec = flag("Cmd_Enable", 12);
        pub const VOLTAGE_1: SignalSpec =
            sig("Cmd_Voltage1", 16, 16, true, 0.001, (-32.768, 32.767), "V");
        pub const VOLTAGE_2: SignalSpec =
            sig("Cmd_Voltage2", 32, 16, true, 0.001, (-32.768, 32.767), "V");
        pub const LEN: usize = 6;
        pub const SIGNALS: &[SignalSpec] = &[CRC, ALIVE, ENABLE, VOLTAGE_1, VOLTAGE_2];
    }

    pub mod feedback {
        use super::*;
        pub const CRC: SignalSpec = SignalSpec::raw("Fb_CRC", 0, 8);
        pub const ALIVE: SignalSpec = SignalSpec::raw("Fb_Alive", 8, 4);
        pub const AT_STOP_1: SignalSpec = flag("Fb_AtStop1", 12);
        pub const AT_STOP_2: SignalSpec = flag("Fb_AtStop2", 13);
        pub const SATURATING: SignalSpec = flag("Fb_Saturating", 14);
        pub const OUTPUT_DISABLED: SignalSpec = flag("Fb_OutputDisabled", 15);
        pub const SYNC_ECHO: SignalSpec = SignalSpec::raw("Fb_SyncEcho", 16, 8);
        pub const COUNTS_1: SignalSpec = sig(
            "Fb_Counts1",
            24,
            16,
            true,
            1.0,
            (-32768.0, 32767.0),
            "counts",
        );
        pub const COUNTS_2: SignalSpec = sig(
            "Fb_Counts2",
            40,
            16,
            true,
            1.0,
            (-32768.0, 32767.0),
            "counts",
        );
        pub const LEN: usize = 7;
        pub const SIGNALS: &[SignalSpec] = &[
            CRC,
            ALIVE,
            AT_STOP_1,
            AT_STOP_2,
            SATURATING,
            OUTPUT_DISABLED,
            SYNC_ECHO,
            COUNTS_1,
            COUNTS_2,
        ];
    }

    pub mod node_control {
        use super::*;
        pub const CRC: SignalSpec = SignalSpec::raw("Ctl_CRC", 0, 8);
        pub const ALIVE: SignalSpec = SignalSpec::raw("Ctl_Alive", 8, 4);
        pub const REQUEST: SignalSpec = SignalSpec::raw("Ctl_Request", 16, 8);
        pub const WATCHDOG_MS: SignalSpec =
            sig("Ctl_WatchdogMs", 24, 16, false, 1.0, (0.0, 65535.0), "ms");
        pub const LEN: usize = 5;
        pub const SIGNALS: &[SignalSpec] = &[CRC, ALIVE, REQUEST, WATCHDOG_MS];
    }

    pub mod heartbeat {
        use super::*;
        pub const CRC: SignalSpec = SignalSpec::raw("Hb_CRC", 0, 8);
        pub const ALIVE: SignalSpec = SignalSpec::raw("Hb_Alive", 8, 4);
        pub const STATE: SignalSpec = SignalSpec::raw("Hb_State", 12, 4);
        pub const WATCHDOG_TRIPPED: SignalSpec = flag("Hb_WatchdogTripped", 16);
        pub const ESTOP_LATCHED: SignalSpec = flag("Hb_EStopLatched", 17);
        pub const SATURATING: SignalSpec = flag("Hb_Saturating", 18);
        pub const AT_STOP_1: SignalSpec = flag("Hb_AtStop1", 19);
        pub const AT_STOP_2: SignalSpec = flag("Hb_AtStop2", 20);
        pub const CRC_ERRORS_SEEN: SignalSpec = flag("Hb_CrcErrorsSeen", 21);
        pub const COUNTER_ERRORS_SEEN: SignalSpec = flag("Hb_CounterErrorsSeen", 22);
        pub const ENCODER_RANGE: SignalSpec = flag("Hb_EncoderRange", 23);
        pub const REJECTED_FRAMES: SignalSpec = SignalSpec::raw("Hb_RejectedFrames", 24, 8);
        pub const PROTOCOL_VERSION: SignalSpec = SignalSpec::raw("Hb_ProtocolVersion", 32, 8);
        pub const LEN: usize = 5;
        pub const SIGNALS: &[SignalSpec] = &[
            CRC,
            ALIVE,
            STATE,
            WATCHDOG_TRIPPED,
            ESTOP_LATCHED,
            SATURATING,
            AT_STOP_1,
            AT_STOP_2,
            CRC_ERRORS_SEEN,
            COUNTER_ERRORS_SEEN,
            ENCODER_RANGE,
            REJECTED_FRAMES,
            PROTOCOL_VERSION,
        ];
    }
}

/// One entry of the catalogue: what a DBC `BO_` line says.
#[derive(Debug, Clone, Copy)]
pub struct MessageSpec {
    pub name: &'static str,
    pub id: u16,
    pub len: usize,
    pub sender: &'static str,
    pub signals: &'static [SignalSpec],
}

/// The whole catalogue, in ID order.
pub const CATALOGUE: &[MessageSpec] = &[
    MessageSpec {
        name: "ESTOP",
        id: id::ESTOP,
        len: layout::estop::LEN,
        sender: "Controller",
        signals: layout::estop::SIGNALS,
    },
    MessageSpec {
        name: "SYNC",
        id: id::SYNC,
        len: layout::sync::LEN,
        sender: "Controller",
        signals: layout::sync::SIGNALS,
    },
    MessageSpec {
        name: "COMMAND",
        id: id::COMMAND,
        len: layout::command::LEN,
        sender: "Controller",
        signals: layout::command::SIGNALS,
    },
    MessageSpec {
        name: "FEEDBACK",
        id: id::FEEDBACK,
        len: layout::feedback::LEN,
        sender: "DAQ",
        signals: layout::feedback::SIGNALS,
    },
    MessageSpec {
        name: "NODE_CONTROL",
        id: id::NODE_CONTROL,
        len: layout::node_control::LEN,
        sender: "Controller",
        signals: layout::node_control::SIGNALS,
    },
    MessageSpec {
        name: "HEARTBEAT_CONTROLLER",
        id: id::HEARTBEAT_CONTROLLER,
        len: layout::heartbeat::LEN,
        sender: "Controller",
        signals: layout::heartbeat::SIGNALS,
    },
    MessageSpec {
        name: "HEARTBEAT_DAQ",
        id: id::HEARTBEAT_DAQ,
        len: layout::heartbeat::LEN,
        sender: "DAQ",
        signals: layout::heartbeat::SIGNALS,
    },
];

/// The catalogue entry of `id`, if the protocol has one.
pub fn spec_of(id: u16) -> Option<&'static MessageSpec> {
    CATALOGUE.iter().find(|m| m.id == id)
}

crate::wire_enum! {
    /// Why a node stopped everything.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    pub enum EStopReason: u8 {
        Operator = 1,
        StaleFeedback = 2,
        HeartbeatLost = 3,
        LimitViolated = 4,
        PeerFault = 5,
        Shutdown = 6,
        InternalFault = 7,
    }
}

crate::wire_enum! {
    /// Node state in the heartbeat.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    pub enum NodeState: u8 {
        Boot = 0,
        /// Up, outputs disabled, waiting for an enable.
        Ready = 1,
        /// Outputs follow the commands.
        Operational = 2,
        /// A fault is latched; outputs at 0 V until cleared by a node-control enable.
        Fault = 3,
    }
}

crate::wire_enum! {
    /// Requests of the node-control frame.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
    pub enum ControlRequest: u8 {
        /// Only (re)configure the watchdog.
        None = 0,
        /// Clear latched faults and enable the outputs: the explicit re-enable.
        Enable = 1,
        /// Disable the outputs (0 V) without latching a fault.
        Disable = 2,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EStop {
    pub source: u8,
    pub reason: EStopReason,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sync {
    pub cycle: u16,
}

/// Voltage command for both axes, in millivolts on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Command {
    pub enable: bool,
    pub millivolts: [i16; 2],
}

impl Command {
    /// Quantise volts to the wire's 1 mV (round half away from zero), clamped to its range.
    pub fn from_volts(enable: bool, volts: [f64; 2]) -> Self {
        Self {
            enable,
            millivolts: volts.map(volts_to_millivolts),
        }
    }

    pub fn volts(&self) -> [f64; 2] {
        self.millivolts.map(|mv| f64::from(mv) * VOLTS_PER_BIT)
    }

    pub fn zero() -> Self {
        Self {
            enable: false,
            millivolts: [0, 0],
        }
    }
}

/// The wire value of a voltage: 1 mV per bit, rounded, clamped to ±32.767 V; NaN gives 0.
pub fn volts_to_millivolts(volts: f64) -> i16 {
    if volts.is_nan() {
        return 0;
    }
    // Clamped before rounding (the ends are whole numbers, so the order does not matter), and
    // rounded by hand: `f64::round` needs std.
    let mv = (volts / VOLTS_PER_BIT).clamp(f64::from(i16::MIN), f64::from(i16::MAX));
    let whole = mv as i32;
    // Exact: `mv` is below 2^15 in magnitude, so its fraction loses no bits.
    let fraction = mv - f64::from(whole);
    let rounded = if fraction >= 0.5 {
        whole + 1
    } else if fraction <= -0.5 {
        whole - 1
    } else {
        whole
    };
    rounded as i16
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FeedbackStatus {
    pub at_stop: [bool; 2],
    pub saturating: bool,
    pub output_disabled: bool,
}

/// Encoder counts of both axes, sampled at the SYNC whose cycle's low byte is `sync_echo`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Feedback {
    pub sync_echo: u8,
    pub counts: [i16; 2],
    pub status: FeedbackStatus,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeControl {
    pub request: ControlRequest,
    /// New command-watchdog timeout; 0 keeps the current one.
    pub watchdog_ms: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FaultBits {
    pub watchdog_tripped: bool,
    pub estop_latched: bool,
    pub saturating: bool,
    pub at_stop: [bool; 2],
    pub crc_errors_seen: bool,
    pub counter_errors_seen: bool,
    pub encoder_range: bool,
}

impl FaultBits {
    /// A fault that keeps the outputs at 0 V.
    pub fn output_latched_off(&self) -> bool {
        self.watchdog_tripped || self.estop_latched
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    pub node: NodeId,
    pub state: NodeState,
    pub faults: FaultBits,
    /// Frames rejected since power-up, saturating at 255.
    pub rejected_frames: u8,
    pub protocol_version: u8,
}

/// Every message of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Message {
    EStop(EStop),
    Sync(Sync),
    Command(Command),
    Feedback(Feedback),
    NodeControl(NodeControl),
    Heartbeat(Heartbeat),
}

impl Message {
    pub fn id(&self) -> u16 {
        match self {
            Message::EStop(_) => id::ESTOP,
            Message::Sync(_) => id::SYNC,
            Message::Command(_) => id::COMMAND,
            Message::Feedback(_) => id::FEEDBACK,
            Message::NodeControl(_) => id::NODE_CONTROL,
            Message::Heartbeat(h) => id::HEARTBEAT_BASE + h.node as u16,
        }
    }

    /// Short kind name, as used in logs and counters.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::EStop(_) => "estop",
            Message::Sync(_) => "sync",
            Message::Command(_) => "command",
            Message::Feedback(_) => "feedback",
            Message::NodeControl(_) => "node_control",
            Message::Heartbeat(_) => "heartbeat",
        }
    }
}

/// Why a frame could not be decoded. Each variant carries the offending values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum DecodeError {
    #[error("unknown CAN ID 0x{id:03X}")]
    UnknownId { id: u16 },
    #[error("wrong length on ID 0x{id:03X}: expected {expected} bytes, got {actual}")]
    WrongLength {
        id: u16,
        expected: usize,
        actual: usize,
    },
    #[error(
        "bad CRC on ID 0x{id:03X}: frame says 0x{received:02X}, payload gives 0x{computed:02X}"
    )]
    BadCrc { id: u16, received: u8, computed: u8 },
    #[error("invalid {signal} {raw} on ID 0x{id:03X}")]
    InvalidValue {
        id: u16,
        signal: &'static str,
        raw: u64,
    },
}

impl DecodeError {
    /// Counter name of the reason, for reports.
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeError::UnknownId { .. } => "unknown_id",
            DecodeError::WrongLength { .. } => "wrong_length",
            DecodeError::BadCrc { .. } => "bad_crc",
            DecodeError::InvalidValue { .. } => "invalid_value",
        }
    }
}

/// A decoded frame: its message and the alive counter it carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoded {
    pub message: Message,
    pub alive: u8,
}

/// Encode `message` with alive counter `alive` (taken mod 16) into a frame with its CRC.
pub fn encode(message: &Message, alive: u8) -> CanFrame {
    use layout::*;
    let id = message.id();
    // The payload is little-endian: every signal is a masked field of one 64-bit word.
    let mut w = 0u64;
    let len = match message {
        Message::EStop(m) => {
            w |= estop::REASON.place(m.reason as u64);
            w |= estop::SOURCE.place(u64::from(m.source));
            estop::LEN
        }
        Message::Sync(m) => {
            w |= sync::CYCLE.place(u64::from(m.cycle));
            sync::LEN
        }
        Message::Command(m) => {
            w |= command::ENABLE.place(u64::from(m.enable));
            w |= command::VOLTAGE_1.place(i64::from(m.millivolts[0]) as u64);
            w |= command::VOLTAGE_2.place(i64::from(m.millivolts[1]) as u64);
            command::LEN
        }
        Message::Feedback(m) => {
            w |= feedback::AT_STOP_1.place(u64::from(m.status.at_stop[0]));
            w |= feedback::AT_STOP_2.place(u64::from(m.status.at_stop[1]));
            w |= feedback::SATURATING.place(u64::from(m.status.saturating));
            w |= feedback::OUTPUT_DISABLED.place(u64::from(m.status.output_disabled));
            w |= feedback::SYNC_ECHO.place(u64::from(m.sync_echo));
            w |= feedback::COUNTS_1.place(i64::from(m.counts[0]) as u64);
            w |= feedback::COUNTS_2.place(i64::from(m.counts[1]) as u64);
            feedback::LEN
        }
        Message::NodeControl(m) => {
            w |= node_control::REQUEST.place(m.request as u64);
            w |= node_control::WATCHDOG_MS.place(u64::from(m.watchdog_ms));
            node_control::LEN
        }
        Message::Heartbeat(m) => {
            let f = &m.faults;
            w |= heartbeat::STATE.place(m.state as u64);
            w |= heartbeat::WATCHDOG_TRIPPED.place(u64::from(f.watchdog_tripped));
            w |= heartbeat::ESTOP_LATCHED.place(u64::from(f.estop_latched));
            w |= heartbeat::SATURATING.place(u64::from(f.saturating));
            w |= heartbeat::AT_STOP_1.place(u64::from(f.at_stop[0]));
            w |= heartbeat::AT_STOP_2.place(u64::from(f.at_stop[1]));
            w |= heartbeat::CRC_ERRORS_SEEN.place(u64::from(f.crc_errors_seen));
            w |= heartbeat::COUNTER_ERRORS_SEEN.place(u64::from(f.counter_errors_seen));
            w |= heartbeat::ENCODER_RANGE.place(u64::from(f.encoder_range));
            w |= heartbeat::REJECTED_FRAMES.place(u64::from(m.rejected_frames));
            w |= heartbeat::PROTOCOL_VERSION.place(u64::from(m.protocol_version));
            heartbeat::LEN
        }
    };
    // The alive counter sits in the same place in every message.
    w |= sync::ALIVE.place(u64::from(alive % 16));
    let mut data = w.to_le_bytes();
    data[0] = frame_crc(id, &data[1..len]);
    CanFrame::new(id, &data[..len]).expect("catalogue lengths are at most 8")
}

/// Decode a frame: ID, length and CRC are checked here; the alive counter is returned for the
/// receiver's sequence check ([`crate::Receiver`]).
pub fn decode(frame: &CanFrame) -> Result<Decoded, DecodeError> {
    use layout::*;
    let id = frame.id();
    let spec = spec_of(id).ok_or(DecodeError::UnknownId { id })?;
    let data = frame.data();
    if data.len() != spec.len {
        return Err(DecodeError::WrongLength {
            id,
            expected: spec.len,
            actual: data.len(),
        });
    }
    let computed = frame_crc(id, &data[1..]);
    if computed != data[0] {
        return Err(DecodeError::BadCrc {
            id,
            received: data[0],
            computed,
        });
    }
    let invalid = |signal: &SignalSpec| DecodeError::InvalidValue {
        id,
        signal: signal.name,
        raw: signal.get(data),
    };
    let alive = sync::ALIVE.get(data) as u8;
    let message = match id {
        id::ESTOP => Message::EStop(EStop {
            reason: EStopReason::from_raw(estop::REASON.get(data) as u8)
                .ok_or_else(|| invalid(&estop::REASON))?,
            source: estop::SOURCE.get(data) as u8,
        }),
        id::SYNC => Message::Sync(Sync {
            cycle: sync::CYCLE.get(data) as u16,
        }),
        id::COMMAND => Message::Command(Command {
            enable: command::ENABLE.get_bool(data),
            millivolts: [
                command::VOLTAGE_1.get_signed(data) as i16,
                command::VOLTAGE_2.get_signed(data) as i16,
            ],
        }),
        id::FEEDBACK => Message::Feedback(Feedback {
            sync_echo: feedback::SYNC_ECHO.get(data) as u8,
            counts: [
                feedback::COUNTS_1.get_signed(data) as i16,
                feedback::COUNTS_2.get_signed(data) as i16,
            ],
            status: FeedbackStatus {
                at_stop: [
                    feedback::AT_STOP_1.get_bool(data),
                    feedback::AT_STOP_2.get_bool(data),
                ],
                saturating: feedback::SATURATING.get_bool(data),
                output_disabled: feedback::OUTPUT_DISABLED.get_bool(data),
            },
        }),
        id::NODE_CONTROL => Message::NodeControl(NodeControl {
            request: ControlRequest::from_raw(node_control::REQUEST.get(data) as u8)
                .ok_or_else(|| invalid(&node_control::REQUEST))?,
            watchdog_ms: node_control::WATCHDOG_MS.get(data) as u16,
        }),
        id::HEARTBEAT_CONTROLLER | id::HEARTBEAT_DAQ => Message::Heartbeat(Heartbeat {
            node: NodeId::from_raw((id - id::HEARTBEAT_BASE) as u8)
                .expect("catalogue heartbeat IDs map to nodes"),
            state: NodeState::from_raw(heartbeat::STATE.get(data) as u8)
                .ok_or_else(|| invalid(&heartbeat::STATE))?,
            faults: FaultBits {
                watchdog_tripped: heartbeat::WATCHDOG_TRIPPED.get_bool(data),
                estop_latched: heartbeat::ESTOP_LATCHED.get_bool(data),
                saturating: heartbeat::SATURATING.get_bool(data),
                at_stop: [
                    heartbeat::AT_STOP_1.get_bool(data),
                    heartbeat::AT_STOP_2.get_bool(data),
                ],
                crc_errors_seen: heartbeat::CRC_ERRORS_SEEN.get_bool(data),
                counter_errors_seen: heartbeat::COUNTER_ERRORS_SEEN.get_bool(data),
                encoder_range: heartbeat::ENCODER_RANGE.get_bool(data),
            },
            rejected_frames: heartbeat::REJECTED_FRAMES.get(data) as u8,
            protocol_version: heartbeat::PROTOCOL_VERSION.get(data) as u8,
        }),
        _ => unreachable!("spec_of accepted only catalogue IDs"),
    };
    Ok(Decoded { message, alive })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worked_example_command_frame() {
        // The worked example of protocol/README.md, derived by hand there.
        let frame = encode(
            &Message::Command(Command {
                enable: true,
                millivolts: [1500, -250],
            }),
            3,
        );
        assert_eq!(frame.id(), 0x100);
        assert_eq!(&frame.data()[1..], &[0x13, 0xDC, 0x05, 0x06, 0xFF]);
        // CRC-8/SAE-J1850 of 00 01 13 DC 05 06 FF, computed with an independent implementation
        // (Python crccheck's Crc8SaeJ1850).
        assert_eq!(frame.data()[0], 0xB2);
    }

    #[test]
    fn worked_example_sync_and_feedback_frames() {
        // protocol/README.md; CRCs from Python crccheck's Crc8SaeJ1850.
        let sync = encode(&Message::Sync(Sync { cycle: 42 }), 10);
        assert_eq!(sync.data(), &[0x8B, 0x0A, 0x2A, 0x00]);
        let fb = encode(
            &Message::Feedback(Feedback {
                sync_echo: 42,
                counts: [1000, -2048],
                status: FeedbackStatus::default(),
            }),
            10,
        );
        assert_eq!(fb.data(), &[0x80, 0x0A, 0x2A, 0xE8, 0x03, 0x00, 0xF8]);
    }

    #[test]
    fn rejections_carry_values() {
        let good = encode(&Message::Sync(Sync { cycle: 7 }), 1);
        let mut bad = good;
        bad.data_mut()[2] ^= 0x01;
        assert!(matches!(
            decode(&bad),
            Err(DecodeError::BadCrc { id: 0x080, .. })
        ));
        let short = CanFrame::new(0x080, &good.data()[..3]).unwrap();
        assert_eq!(
            decode(&short),
            Err(DecodeError::WrongLength {
                id: 0x080,
                expected: 4,
                actual: 3
            })
        );
        let unknown = CanFrame::new(0x123, &[0; 4]).unwrap();
        assert_eq!(decode(&unknown), Err(DecodeError::UnknownId { id: 0x123 }));
    }

    #[test]
    fn voltage_quantisation() {
        assert_eq!(volts_to_millivolts(1.2345), 1235);
        assert_eq!(volts_to_millivolts(-1.2345), -1235);
        assert_eq!(volts_to_millivolts(100.0), i16::MAX);
        assert_eq!(volts_to_millivolts(f64::NAN), 0);
        assert_eq!(volts_to_millivolts(f64::NEG_INFINITY), i16::MIN);
        // Halves go away from zero.
        assert_eq!(volts_to_millivolts(0.0005), 1);
        assert_eq!(volts_to_millivolts(-0.0005), -1);
        assert_eq!(volts_to_millivolts(-32.7685), i16::MIN);
    }

    proptest::proptest! {
        /// The hand-made rounding (no std) is std's `round` (half away from zero), clamped.
        #[test]
        fn voltage_quantisation_is_std_rounding(volts in proptest::num::f64::ANY) {
            let reference = if volts.is_nan() {
                0
            } else {
                (volts / VOLTS_PER_BIT)
                    .round()
                    .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
            };
            proptest::prop_assert_eq!(volts_to_millivolts(volts), reference);
        }
    }
}
