//! The seam between the controller node and a DAQ's wire protocol: a [`DaqProfile`] turns the
//! node's intents (start up, enable, SYNC, drive these volts, stop) into frames, and the DAQ's
//! frames into what the node acts on (a measurement, the DAQ's state, a fault). The node deals in
//! encoder counts in and volts out; nothing above this module knows a CAN ID.
//!
//! [`NativeProfile`] is the pantograph protocol (protocol/README.md). A CANopen profile (CiA 401
//! outputs, CiA 406 encoders) implements the same trait.

use protocol::messages::{ControlRequest, EStop, Heartbeat, NodeControl, PROTOCOL_VERSION};
use protocol::{
    id, CanFrame, Command, EStopReason, FaultBits, Message, NodeId, NodeState, Receiver, RxError,
    Sender, SkipPolicy, Sync,
};
use std::collections::BTreeMap;

/// What one received frame means to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum DaqInput {
    /// Encoder counts sampled at the current cycle's SYNC.
    Measurement([i32; 2]),
    /// A valid measurement of another cycle (late, or replayed): counted, not used.
    StaleMeasurement,
    /// The DAQ is alive and says so.
    Status(DaqStatus),
    /// The DAQ itself stops the run (an e-stop from it, an emergency message).
    Fault(String),
    /// The DAQ cannot be used as configured (a node missing, of the wrong type, refusing its
    /// configuration): the run ends before any cycle, with this line.
    Refused(String),
    /// Nothing to act on: rejected (counted by the profile), foreign or irrelevant frames.
    Nothing,
}

/// A DAQ's liveness message, in the controller's terms.
#[derive(Debug, Clone, PartialEq)]
pub struct DaqStatus {
    /// Outputs enabled and following commands.
    pub operational: bool,
    /// A latched fault that keeps the outputs at 0 V, with its description.
    pub latched_fault: Option<String>,
    /// The joints the DAQ reports resting against a hard stop.
    pub at_stop: [bool; 2],
}

/// What a frame the controller sent was, for re-simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SentKind {
    /// The start of a control cycle.
    Sync,
    /// The outputs driven (a cycle's command, or the 0 V of a stop or finish).
    Command,
    /// The controller's e-stop; `operator`: asked for by the operator (a signal), which
    /// nothing in the log's frames foretells.
    EStop {
        operator: bool,
    },
    /// A step toward ready before the cycles (a CiA 402 walk's SYNC), on the profile's clock.
    Step,
    Other,
}

/// What the controller says of itself in its own heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerHealth {
    /// A command was limited to the voltage limit since the last heartbeat.
    pub saturating: bool,
    /// The run is being stopped (an e-stop is on its way).
    pub stopping: bool,
}

/// Counts of the receiving side, kept by the profile.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames rejected by reason (bad CRC, repeated counter, stale, ...).
    pub rejected: BTreeMap<String, u64>,
    /// Frames lost on the way in by CAN ID, as the alive counters tell.
    pub lost_by_id: BTreeMap<u16, u64>,
}

impl LinkStats {
    pub fn rejected_for(&self, reason: &str) -> u64 {
        self.rejected.get(reason).copied().unwrap_or(0)
    }
}

/// One DAQ wire protocol, as the controller node uses it. Every method that sends appends its
/// frames to `out`, in order.
pub trait DaqProfile {
    /// A short name for logs (`native`, `canopen`).
    fn name(&self) -> &'static str;
    /// The CAN IDs the controller must hear (a SocketCAN filter).
    fn receive_ids(&self) -> Vec<u16>;
    /// The first frames of start-up at `now_ns`, before anything is heard from the DAQ.
    fn hello(&mut self, now_ns: u64, out: &mut Vec<CanFrame>);
    /// Bring the DAQ's outputs up, with a command watchdog of `watchdog_ms`.
    fn enable(&mut self, watchdog_ms: u16, out: &mut Vec<CanFrame>);
    /// Decode a frame received at `now_ns` while cycle `cycle` waits for its measurement
    /// (none outside that wait); a profile with a conversation of its own (SDO transfers at
    /// start-up) answers into `out`.
    fn receive(
        &mut self,
        now_ns: u64,
        frame: &CanFrame,
        cycle: Option<u64>,
        out: &mut Vec<CanFrame>,
    ) -> DaqInput;
    /// The time is `now_ns` (the profile's own time-outs and periodic frames, such as a
    /// start-up conversation's); nothing by default.
    fn poll(&mut self, _now_ns: u64, _out: &mut Vec<CanFrame>) -> DaqInput {
        DaqInput::Nothing
    }
    /// When the profile next needs a [`DaqProfile::poll`] before the cycles run.
    fn next_deadline_ns(&self) -> Option<u64> {
        None
    }
    /// The loop runs in lock-step (`true`) or in real time. A profile that steps its plant
    /// toward ready on a clock of its own before the cycles paces those steps by the plant's
    /// answers in lock-step, so that none is still in flight when the cycles begin.
    fn set_lockstep(&mut self, _lockstep: bool) {}
    /// How long the DAQ may take from the enable to operational.
    fn enable_timeout_ns(&self) -> u64 {
        1_000_000_000
    }
    /// Lifecycle notes for the log's events (kind, detail), taken once.
    fn take_notes(&mut self, _out: &mut Vec<(&'static str, String)>) {}
    /// A metadata record (name, text) for the controller's log, naming what a re-simulation
    /// needs to rebuild the profile; none for the native protocol.
    fn log_metadata(&self) -> Option<(String, String)> {
        None
    }
    /// The start of control cycle `cycle`: the DAQ samples its encoders.
    fn sync(&mut self, cycle: u64, out: &mut Vec<CanFrame>);
    /// The volts the DAQ would apply for `volts`: the wire's quantisation (the observer must see
    /// what the plant gets).
    fn quantise(&self, volts: [f64; 2]) -> [f64; 2];
    /// Drive the outputs (`enable` false: outputs off).
    fn command(&mut self, enable: bool, volts: [f64; 2], out: &mut Vec<CanFrame>);
    /// The controller's own heartbeat.
    fn heartbeat(&mut self, health: ControllerHealth, out: &mut Vec<CanFrame>);
    /// Outputs to 0 V and the DAQ told to stop, because of `reason`.
    fn safe_stop(&mut self, reason: EStopReason, out: &mut Vec<CanFrame>);
    /// A clean end: outputs to 0 V, the DAQ disabled without a latched fault.
    fn finish(&mut self, out: &mut Vec<CanFrame>);
    fn stats(&self) -> LinkStats;
    /// How often the controller's heartbeat goes out, ns.
    fn heartbeat_period_ns(&self) -> u64;
    /// What a frame this profile sends is.
    fn sent_kind(&self, frame: &CanFrame) -> SentKind;
}

/// The pantograph protocol of protocol/README.md: SYNC 0x080, one command and one feedback
/// frame per cycle carrying both axes, E2E counters and CRCs, heartbeats and e-stops.
#[derive(Debug)]
pub struct NativeProfile {
    rx: Receiver,
    tx: Sender,
}

impl Default for NativeProfile {
    fn default() -> Self {
        Self {
            rx: Receiver::new(SkipPolicy::AcceptAndCount),
            tx: Sender::new(),
        }
    }
}

impl NativeProfile {
    pub fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, m: Message, out: &mut Vec<CanFrame>) {
        out.push(self.tx.encode(&m));
    }

    fn own_heartbeat(&mut self, state: NodeState, health: ControllerHealth) -> Message {
        let stats = self.rx.stats();
        Message::Heartbeat(Heartbeat {
            node: NodeId::Controller,
            state,
            faults: FaultBits {
                estop_latched: health.stopping,
                saturating: health.saturating,
                crc_errors_seen: stats.rejected_for("bad_crc") > 0,
                counter_errors_seen: stats.rejected_for("repeated_counter") > 0
                    || stats.lost_total() > 0,
                ..FaultBits::default()
            },
            rejected_frames: stats.rejected.values().sum::<u64>().min(255) as u8,
            protocol_version: PROTOCOL_VERSION,
        })
    }
}

impl DaqProfile for NativeProfile {
    fn name(&self) -> &'static str {
        "native"
    }

    fn receive_ids(&self) -> Vec<u16> {
        vec![id::ESTOP, id::FEEDBACK, id::HEARTBEAT_DAQ]
    }

    fn hello(&mut self, _now_ns: u64, out: &mut Vec<CanFrame>) {
        let hb = self.own_heartbeat(NodeState::Ready, ControllerHealth::default());
        self.push(hb, out);
    }

    fn enable(&mut self, watchdog_ms: u16, out: &mut Vec<CanFrame>) {
        self.push(
            Message::NodeControl(NodeControl {
                request: ControlRequest::Enable,
                watchdog_ms,
            }),
            out,
        );
    }

    fn receive(
        &mut self,
        _now_ns: u64,
        frame: &CanFrame,
        cycle: Option<u64>,
        _out: &mut Vec<CanFrame>,
    ) -> DaqInput {
        // Feedback counts only when it echoes the current cycle's SYNC.
        let current = |m: &Message| match (m, cycle) {
            (Message::Feedback(fb), Some(k)) => fb.sync_echo == k as u8,
            _ => true,
        };
        let accepted = match cycle {
            Some(_) => self.rx.accept_where(frame, current),
            None => self.rx.accept(frame),
        };
        match accepted.map(|a| a.message) {
            Ok(Message::Feedback(_)) if cycle.is_none() => DaqInput::Nothing,
            Ok(Message::Feedback(fb)) => DaqInput::Measurement(fb.counts.map(i32::from)),
            Err(RxError::NotCurrent { .. }) => DaqInput::StaleMeasurement,
            Ok(Message::Heartbeat(h)) if h.node == NodeId::Daq => {
                let f = h.faults;
                DaqInput::Status(DaqStatus {
                    operational: h.state == NodeState::Operational,
                    latched_fault: f.output_latched_off().then(|| {
                        format!(
                            "the DAQ reports a latched fault (watchdog tripped: {}, e-stop latched: {})",
                            f.watchdog_tripped, f.estop_latched
                        )
                    }),
                    at_stop: f.at_stop,
                })
            }
            Ok(Message::EStop(e)) if e.source != NodeId::Controller as u8 => {
                DaqInput::Fault(format!("e-stop from node {} ({:?})", e.source, e.reason))
            }
            _ => DaqInput::Nothing,
        }
    }

    fn sync(&mut self, cycle: u64, out: &mut Vec<CanFrame>) {
        self.push(
            Message::Sync(Sync {
                cycle: cycle as u16,
            }),
            out,
        );
    }

    fn quantise(&self, volts: [f64; 2]) -> [f64; 2] {
        Command::from_volts(true, volts).volts()
    }

    fn command(&mut self, enable: bool, volts: [f64; 2], out: &mut Vec<CanFrame>) {
        let c = if enable {
            Command::from_volts(true, volts)
        } else {
            Command::zero()
        };
        self.push(Message::Command(c), out);
    }

    fn heartbeat(&mut self, health: ControllerHealth, out: &mut Vec<CanFrame>) {
        let hb = self.own_heartbeat(NodeState::Operational, health);
        self.push(hb, out);
    }

    fn safe_stop(&mut self, reason: EStopReason, out: &mut Vec<CanFrame>) {
        self.push(Message::Command(Command::zero()), out);
        self.push(
            Message::EStop(EStop {
                source: NodeId::Controller as u8,
                reason,
            }),
            out,
        );
    }

    fn finish(&mut self, out: &mut Vec<CanFrame>) {
        self.push(Message::Command(Command::zero()), out);
        self.push(
            Message::NodeControl(NodeControl {
                request: ControlRequest::Disable,
                watchdog_ms: 0,
            }),
            out,
        );
    }

    fn stats(&self) -> LinkStats {
        let s = self.rx.stats();
        LinkStats {
            rejected: s.rejected.clone(),
            lost_by_id: s.lost_by_id.clone(),
        }
    }

    fn heartbeat_period_ns(&self) -> u64 {
        protocol::messages::HEARTBEAT_PERIOD_NS
    }

    fn sent_kind(&self, frame: &CanFrame) -> SentKind {
        match frame.id() {
            id::SYNC => SentKind::Sync,
            id::COMMAND => SentKind::Command,
            id::ESTOP => SentKind::EStop {
                operator: matches!(
                    protocol::decode(frame).map(|d| d.message),
                    Ok(Message::EStop(e)) if e.reason == EStopReason::Operator
                ),
            },
            _ => SentKind::Other,
        }
    }
}
