//! The CANopen DAQ profile: the controller as NMT master and SYNC producer of a CiA 401 I/O
//! module (the amplifiers' analogue outputs) and two CiA 406 encoders, as the device map
//! describes them.
//!
//! - start-up: NMT reset communication, the boot-ups, then (at enable) the configuration by
//!   SDO of [`canopen::configure`], the NMT start and RPDO1 of 0 V; the cycles may run at
//!   once (each node takes the NMT start before the SYNC that follows it), and each node must
//!   report operational within its consumer time;
//! - each cycle: SYNC (0x080, no data), both encoders' TPDO1 back (the measurement, once both
//!   of the cycle are in), RPDO1 with both outputs;
//! - the controller's heartbeat (0x700 + master, operational) every `master_heartbeat_ms`,
//!   also during the configuration, since the I/O module watches it;
//! - each node's heartbeat consumed with a consumer time of twice its producer time, in the
//!   run's nominal time once the cycles run (the time the core judges the DAQ by); an EMCY
//!   with a non-zero code, a lost heartbeat or a node leaving operational stops the run;
//! - stop and finish: both outputs to 0 V (RPDO1 of zeros), then NMT stop of every node.
//!
//! The master is one [`CanopenMaster`] over a [`Plant`]: what differs between plants (which
//! nodes, how the outputs are driven, what the TPDOs carry, when the outputs are ready) is the
//! plant's; the start-up, the heartbeats, the EMCYs and the cycles are the master's. The
//! I/O-module plant is [`IoPlant`]; CiA 402 drives are [`crate::cia402::DrivePlant`].

use crate::daq::{ControllerHealth, DaqInput, DaqProfile, DaqStatus, LinkStats, SentKind};
use canopen::configure::{Configurator, ConfigureError, Progress, Role};
use canopen::{CanopenMessage, DeviceMap, NmtCommand, NmtState, NodeId};
use protocol::{CanFrame, EStopReason};
use std::collections::BTreeMap;

/// What a TPDO of the plant carried.
#[derive(Debug, Clone, PartialEq)]
pub enum TpdoIn {
    /// A joint's position, counts.
    Position { joint: usize, counts: i32 },
    /// A position, and a drive that left the state it must hold: the run stops.
    Fault {
        joint: usize,
        counts: i32,
        reason: String,
    },
    /// Not a TPDO of the plant's.
    NotOurs,
    /// Of the wrong length.
    Malformed,
}

/// What differs between the CANopen plants the controller masters.
pub trait Plant: std::fmt::Debug {
    /// The DAQ profile's name (`canopen`, `cia402`).
    fn name(&self) -> &'static str;
    /// The metadata record of the log that holds the plant's map, and the map as TOML.
    fn metadata(&self) -> (&'static str, String);
    /// The start-up sequence of the plant's nodes.
    fn configurator(&self) -> Configurator;
    /// The controller's node and its heartbeat time, ms.
    fn master(&self) -> NodeId;
    fn master_heartbeat_ms(&self) -> u16;
    /// The heartbeat producer time of the node of `role`, ms.
    fn heartbeat_ms(&self, role: Role) -> u16;
    /// The longest time a node of the plant waits for the master's heartbeat (0x1016), ms.
    fn master_timeout_ms(&self) -> u16;
    fn receive_ids(&self) -> Vec<u16>;
    /// The volts the plant applies for `volts`: the wire's quantisation.
    fn quantise(&self, volts: [f64; 2]) -> [f64; 2];
    /// The frames that drive the outputs at `volts`, or at 0 (`None`).
    fn drive(&mut self, volts: Option<[f64; 2]>, out: &mut Vec<CanFrame>);
    /// The outputs to 0 and the plant made safe, before the NMT stop (`emergency`: a fault
    /// or an e-stop, not a clean end).
    fn stop(&mut self, emergency: bool, out: &mut Vec<CanFrame>);
    /// TPDO1 of `node`.
    fn tpdo(&mut self, node: NodeId, data: &[u8]) -> TpdoIn;
    /// Whether the outputs follow commands once the nodes are started.
    fn ready(&self) -> bool;
    /// Started but not ready: the frames of one step toward ready (sent once a period).
    fn prepare(&mut self, _out: &mut Vec<CanFrame>) {}
    /// Why the plant is not ready, when the steps toward it ran out.
    fn not_ready(&self) -> String {
        "the plant did not become ready".into()
    }
    /// Whether `frame` is one that drives the outputs.
    fn is_command(&self, frame: &CanFrame) -> bool;
}

/// The CiA 401 I/O module and CiA 406 encoders of a [`DeviceMap`].
#[derive(Debug, Clone)]
pub struct IoPlant {
    map: DeviceMap,
    encoders: [NodeId; 2],
    io: NodeId,
}

impl IoPlant {
    /// The plant of `map` (validated).
    pub fn new(map: DeviceMap) -> Self {
        Self {
            encoders: map.encoder_nodes(),
            io: map.io_node(),
            map,
        }
    }

    pub fn map(&self) -> &DeviceMap {
        &self.map
    }

    fn rpdo1(&self, counts: [i16; 2]) -> CanFrame {
        canopen::pdo::outputs_rpdo(&self.map, counts)
    }
}

impl Plant for IoPlant {
    fn name(&self) -> &'static str {
        "canopen"
    }

    fn metadata(&self) -> (&'static str, String) {
        (
            MAP_METADATA,
            toml::to_string(&self.map).expect("the map serialises"),
        )
    }

    fn configurator(&self) -> Configurator {
        Configurator::new(&self.map, SDO_TIMEOUT_NS, BOOT_TIMEOUT_NS)
    }

    fn master(&self) -> NodeId {
        self.map.master()
    }

    fn master_heartbeat_ms(&self) -> u16 {
        self.map.master_heartbeat_ms
    }

    fn heartbeat_ms(&self, role: Role) -> u16 {
        self.map.heartbeat_ms(role)
    }

    fn master_timeout_ms(&self) -> u16 {
        self.map.io_module.master_timeout_ms
    }

    fn receive_ids(&self) -> Vec<u16> {
        self.map.master_receive_ids()
    }

    fn quantise(&self, volts: [f64; 2]) -> [f64; 2] {
        volts.map(|v| self.map.quantise(v))
    }

    fn drive(&mut self, volts: Option<[f64; 2]>, out: &mut Vec<CanFrame>) {
        let counts = volts.map_or([0, 0], |v| v.map(|v| self.map.volts_to_counts(v)));
        out.push(self.rpdo1(counts));
    }

    fn stop(&mut self, _emergency: bool, out: &mut Vec<CanFrame>) {
        out.push(self.rpdo1([0, 0]));
    }

    fn tpdo(&mut self, node: NodeId, data: &[u8]) -> TpdoIn {
        let Some(joint) = self.encoders.iter().position(|&e| e == node) else {
            return TpdoIn::NotOurs;
        };
        match canopen::pdo::position(data) {
            Some(counts) => TpdoIn::Position { joint, counts },
            None => TpdoIn::Malformed,
        }
    }

    fn ready(&self) -> bool {
        true
    }

    fn is_command(&self, frame: &CanFrame) -> bool {
        matches!(CanopenMessage::decode(frame), Ok(CanopenMessage::Rpdo { node, number: 1, .. }) if node == self.io)
    }
}

/// The metadata record of the controller's log that holds the device map (TOML).
pub const MAP_METADATA: &str = "canopen-device-map";
/// How long a node may take to answer one SDO request.
pub const SDO_TIMEOUT_NS: u64 = 200_000_000;
/// How long after the NMT reset communication every node must have booted.
pub const BOOT_TIMEOUT_NS: u64 = 2_000_000_000;
/// From the enable to every node's heartbeat saying operational: some fifty SDO transfers
/// (a silent node fails on its own SDO time-out), then a heartbeat of each node.
pub const ENABLE_TIMEOUT_NS: u64 = 3_000_000_000;
/// A node's heartbeat is lost after this many of its producer times.
pub const CONSUMER_FACTOR: u64 = 2;

/// One node's heartbeat as the controller consumes it.
#[derive(Debug, Clone)]
struct Watched {
    node: NodeId,
    role: Role,
    consumer_ns: u64,
    state: Option<NmtState>,
    /// When its last operational heartbeat came (or the NMT start), in the profile's clock.
    last_ns: u64,
    /// An operational heartbeat came since the NMT start.
    confirmed: bool,
}

/// The controller as the NMT master of a CANopen plant.
#[derive(Debug)]
pub struct CanopenMaster<P: Plant> {
    plant: P,
    configurator: Configurator,
    watched: Vec<Watched>,
    period_ns: u64,
    /// This cycle's positions, as they come.
    positions: [Option<i32>; 2],
    /// The cycle of the last SYNC, and whether a late TPDO of it was counted.
    sync_cycle: Option<u64>,
    late_counted: bool,
    /// The cycles run: the heartbeats are then judged in nominal time.
    running: bool,
    /// The NMT start was sent: the nodes are to be operational.
    operational: bool,
    /// The time of the last frame or poll.
    now_ns: u64,
    /// When the controller's next heartbeat is due while no cycles run.
    next_heartbeat_ns: Option<u64>,
    /// Started, the plant not yet ready: when its next step toward ready is due, and how
    /// many it took.
    next_prepare_ns: Option<u64>,
    prepared: u64,
    /// Lock-step: each step toward ready waits for its SYNC's TPDOs (a joint's entry is set
    /// until its TPDO comes), sent at `step_sync_ns`.
    lockstep: bool,
    step_unanswered: [bool; 2],
    step_sync_ns: u64,
    /// The plant's readiness was reported.
    ready_reported: bool,
    failed: bool,
    rejected: BTreeMap<String, u64>,
    notes: Vec<(&'static str, String)>,
}

/// The CANopen plant of a [`DeviceMap`]: I/O module and encoders.
pub type CanopenProfile = CanopenMaster<IoPlant>;

/// How many steps toward ready (periods) a plant may take once started, at most 1 s.
const PREPARE_PERIODS_MAX_NS: u64 = 1_000_000_000;
/// Lock-step: how long a step toward ready waits for its SYNC's TPDOs, wall time.
const LOCKSTEP_STEP_WAIT_NS: u64 = 2_000_000_000;

impl CanopenMaster<IoPlant> {
    /// The plant of `map` (validated), run at a period of `period_ns`.
    pub fn new(map: DeviceMap, period_ns: u64) -> Self {
        Self::of(IoPlant::new(map), period_ns)
    }

    pub fn map(&self) -> &DeviceMap {
        &self.plant.map
    }
}

impl<P: Plant> CanopenMaster<P> {
    /// The master of `plant`, run at a period of `period_ns`.
    pub fn of(plant: P, period_ns: u64) -> Self {
        let configurator = plant.configurator();
        let ms = |n: u16| u64::from(n) * 1_000_000;
        let watched = configurator
            .nodes()
            .iter()
            .map(|&(node, role)| Watched {
                node,
                role,
                consumer_ns: CONSUMER_FACTOR * ms(plant.heartbeat_ms(role)),
                state: None,
                last_ns: 0,
                confirmed: false,
            })
            .collect();
        Self {
            plant,
            configurator,
            watched,
            period_ns,
            positions: [None; 2],
            sync_cycle: None,
            late_counted: false,
            running: false,
            operational: false,
            now_ns: 0,
            next_heartbeat_ns: None,
            next_prepare_ns: None,
            prepared: 0,
            lockstep: false,
            step_unanswered: [false; 2],
            step_sync_ns: 0,
            ready_reported: false,
            failed: false,
            rejected: BTreeMap::new(),
            notes: Vec::new(),
        }
    }

    pub fn plant(&self) -> &P {
        &self.plant
    }

    fn reject(&mut self, reason: &str) {
        *self.rejected.entry(reason.to_owned()).or_default() += 1;
    }

    fn own_heartbeat(&self) -> CanFrame {
        CanopenMessage::Heartbeat {
            node: self.plant.master(),
            state: NmtState::Operational,
        }
        .encode()
    }

    fn zero_and_stop(&mut self, emergency: bool, out: &mut Vec<CanFrame>) {
        self.plant.stop(emergency, out);
        for &(node, _) in self.configurator.nodes() {
            out.push(
                CanopenMessage::Nmt {
                    command: NmtCommand::Stop,
                    node: Some(node),
                }
                .encode(),
            );
        }
    }

    /// The profile's clock: nominal time once the cycles run, `now_ns` before.
    fn clock(&self, now_ns: u64) -> u64 {
        match (self.running, self.sync_cycle) {
            (true, Some(k)) => k * self.period_ns,
            _ => now_ns,
        }
    }

    fn refused(&mut self, e: ConfigureError) -> DaqInput {
        self.failed = true;
        DaqInput::Refused(e.to_string())
    }

    /// Time-driven duties: the configuration's time-outs, the controller's heartbeat before
    /// the cycles, the nodes' heartbeats.
    fn duties(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) -> DaqInput {
        if self.failed {
            return DaqInput::Nothing;
        }
        if let Err(e) = self.configurator.poll(now_ns, out) {
            return self.refused(e);
        }
        if let Some(due) = self.next_heartbeat_ns.filter(|&t| now_ns >= t) {
            out.push(self.own_heartbeat());
            // On the schedule, but never a burst to catch up.
            let period = self.heartbeat_period_ns();
            self.next_heartbeat_ns = Some((due + period).max(now_ns + period / 2));
        }
        if !self.operational {
            return DaqInput::Nothing;
        }
        let awaiting = self.lockstep && self.step_unanswered.contains(&true);
        if awaiting && now_ns.saturating_sub(self.step_sync_ns) > LOCKSTEP_STEP_WAIT_NS {
            self.failed = true;
            return DaqInput::Refused(format!(
                "{} plant: no TPDO answered the SYNC of step {} toward ready within {} s \
                 (lock-step)",
                self.plant.name(),
                self.prepared,
                LOCKSTEP_STEP_WAIT_NS / 1_000_000_000
            ));
        }
        if let Some(due) = self.next_prepare_ns.filter(|&t| now_ns >= t && !awaiting) {
            if self.prepared * self.period_ns >= PREPARE_PERIODS_MAX_NS {
                self.failed = true;
                return DaqInput::Refused(self.plant.not_ready());
            }
            self.plant.prepare(out);
            self.prepared += 1;
            self.step_unanswered = [true; 2];
            self.step_sync_ns = now_ns;
            self.next_prepare_ns = Some((due + self.period_ns).max(now_ns));
        }
        let t = self.clock(now_ns);
        if let Some(w) = self
            .watched
            .iter()
            .find(|w| t.saturating_sub(w.last_ns) > w.consumer_ns)
        {
            self.failed = true;
            return DaqInput::Fault(format!(
                "node {} ({}): no operational heartbeat for {} ms, its consumer time",
                w.node,
                w.role,
                w.consumer_ns / 1_000_000
            ));
        }
        DaqInput::Nothing
    }

    /// A node's heartbeat. After the NMT start, a node counts as alive from its first
    /// operational heartbeat on; what it sent before it took the start is no news.
    fn heartbeat_in(&mut self, now_ns: u64, node: NodeId, state: NmtState) -> DaqInput {
        let t = self.clock(now_ns);
        let Some(w) = self.watched.iter_mut().find(|w| w.node == node) else {
            return DaqInput::Nothing;
        };
        w.state = Some(state);
        if !self.operational {
            return DaqInput::Nothing;
        }
        let role = w.role;
        if state == NmtState::Operational {
            w.confirmed = true;
            w.last_ns = t;
        } else if !w.confirmed {
            return DaqInput::Nothing;
        }
        DaqInput::Status(DaqStatus {
            // A node's NMT state is not the plant's: drives are operational once walked to
            // operation enabled.
            operational: state == NmtState::Operational && self.plant.ready(),
            latched_fault: (state != NmtState::Operational).then(|| {
                format!("node {node} ({role}) reports NMT state {state:?}: no longer operational")
            }),
            at_stop: [false; 2],
        })
    }

    /// What one frame means, the configuration's conversation included.
    fn message_in(
        &mut self,
        now_ns: u64,
        frame: &CanFrame,
        cycle: Option<u64>,
        out: &mut Vec<CanFrame>,
    ) -> DaqInput {
        let message = match CanopenMessage::decode(frame) {
            Ok(m) => m,
            Err(_) => {
                self.reject("malformed");
                return DaqInput::Nothing;
            }
        };
        if self.failed {
            return DaqInput::Nothing;
        }
        match self.configurator.on_message(now_ns, &message, out) {
            Err(e) => return self.refused(e),
            Ok(Some(Progress::AllBooted)) => {
                return DaqInput::Status(DaqStatus {
                    operational: false,
                    latched_fault: None,
                    at_stop: [false; 2],
                })
            }
            Ok(Some(Progress::Identified {
                node,
                role,
                device_type,
                identity,
            })) => self.notes.push((
                "canopen_identity",
                format!("node {node} ({role}): device type 0x{device_type:08X}, {identity}"),
            )),
            Ok(Some(Progress::Started)) => {
                // The outputs at 0 until the first cycle drives them; the nodes' heartbeats
                // watched from now on. A ready plant lets the cycles run at once (the nodes
                // take the NMT start before any SYNC that follows it); another is brought to
                // ready first, a step each period.
                self.plant.drive(None, out);
                self.notes.push((
                    "canopen_started",
                    "every node configured; NMT start sent".into(),
                ));
                self.operational = true;
                for w in &mut self.watched {
                    w.last_ns = now_ns;
                    w.confirmed = false;
                }
                if !self.plant.ready() {
                    self.next_prepare_ns = Some(now_ns);
                    return DaqInput::Nothing;
                }
                self.ready_reported = true;
                return DaqInput::Status(DaqStatus {
                    operational: true,
                    latched_fault: None,
                    at_stop: [false; 2],
                });
            }
            Ok(None) => {}
        }
        match message {
            CanopenMessage::Heartbeat { node, state } => self.heartbeat_in(now_ns, node, state),
            CanopenMessage::Tpdo {
                node,
                number: 1,
                data,
                len,
            } => self.tpdo_in(node, &data[..usize::from(len)], cycle),
            CanopenMessage::Emcy {
                node,
                error_code,
                error_register,
                ..
            } if error_code != 0 && self.watched.iter().any(|w| w.node == node) => {
                let role = w_role(&self.watched, node);
                let meaning = canopen::frame::error_code_meaning(error_code)
                    .map_or(String::new(), |m| format!("{m}; "));
                let detail = format!(
                    "node {node} ({role}) sent EMCY 0x{error_code:04X} ({meaning}error register 0x{error_register:02X})"
                );
                if self.configurator.started() {
                    DaqInput::Fault(detail)
                } else {
                    self.failed = true;
                    DaqInput::Refused(detail)
                }
            }
            _ => DaqInput::Nothing,
        }
    }

    fn tpdo_in(&mut self, node: NodeId, data: &[u8], cycle: Option<u64>) -> DaqInput {
        let (j, position, fault) = match self.plant.tpdo(node, data) {
            TpdoIn::NotOurs => return DaqInput::Nothing,
            TpdoIn::Malformed => {
                self.reject("bad_length");
                return DaqInput::Nothing;
            }
            TpdoIn::Fault {
                joint,
                counts,
                reason,
            } => (joint, counts, Some(reason)),
            TpdoIn::Position { joint, counts } => (joint, counts, None),
        };
        let input = self.position_in(j, position, cycle);
        // As an EMCY does, the fault stops the run (at the cycle's end at the latest); the
        // position counts for the cycle all the same.
        match fault {
            Some(reason) => DaqInput::Fault(reason),
            None => input,
        }
    }

    fn position_in(&mut self, j: usize, position: i32, cycle: Option<u64>) -> DaqInput {
        if !self.ready_reported {
            self.step_unanswered[j] = false;
        }
        // In lock-step the cycles begin only with every step's SYNC answered: a TPDO still in
        // flight would be taken as the first cycle's, and every cycle's after it one late.
        let answered = !(self.lockstep && self.step_unanswered.contains(&true));
        if self.plant.ready() && !self.ready_reported && answered {
            // Brought to ready: the cycles may run.
            self.ready_reported = true;
            self.next_prepare_ns = None;
            self.notes.push((
                "plant_ready",
                format!(
                    "{} plant ready after {} steps",
                    self.plant.name(),
                    self.prepared
                ),
            ));
            return DaqInput::Status(DaqStatus {
                operational: true,
                latched_fault: None,
                at_stop: [false; 2],
            });
        }
        if cycle.is_none() || cycle != self.sync_cycle {
            // After the cycle's deadline: too late for it, counted once per cycle.
            if self.sync_cycle.is_some() && !std::mem::replace(&mut self.late_counted, true) {
                self.reject("stale");
                return DaqInput::StaleMeasurement;
            }
            return DaqInput::Nothing;
        }
        if self.positions[j].is_some() {
            self.reject("repeated_tpdo");
            return DaqInput::Nothing;
        }
        self.positions[j] = Some(position);
        match self.positions {
            [Some(a), Some(b)] => DaqInput::Measurement([a, b]),
            _ => DaqInput::Nothing,
        }
    }
}

fn w_role(watched: &[Watched], node: NodeId) -> Role {
    watched
        .iter()
        .find(|w| w.node == node)
        .expect("a watched node")
        .role
}

impl<P: Plant> DaqProfile for CanopenMaster<P> {
    fn name(&self) -> &'static str {
        self.plant.name()
    }

    fn receive_ids(&self) -> Vec<u16> {
        self.plant.receive_ids()
    }

    fn hello(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) {
        self.now_ns = now_ns;
        self.configurator.start(now_ns, out);
        out.push(self.own_heartbeat());
        self.next_heartbeat_ns = Some(now_ns + self.heartbeat_period_ns());
    }

    fn enable(&mut self, _watchdog_ms: u16, out: &mut Vec<CanFrame>) {
        // The I/O module's watchdog is its heartbeat consumer (0x1016), from the map.
        self.configurator.configure(self.now_ns, out);
    }

    fn receive(
        &mut self,
        now_ns: u64,
        frame: &CanFrame,
        cycle: Option<u64>,
        out: &mut Vec<CanFrame>,
    ) -> DaqInput {
        self.now_ns = now_ns;
        // The frame first; the time's duties when it says nothing (else at the next call).
        match self.message_in(now_ns, frame, cycle, out) {
            DaqInput::Nothing => self.duties(now_ns, out),
            input => input,
        }
    }

    fn poll(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) -> DaqInput {
        self.now_ns = now_ns;
        self.duties(now_ns, out)
    }

    fn next_deadline_ns(&self) -> Option<u64> {
        // A lock-step step waiting for its answers is due again when they are late.
        let step = if self.lockstep && self.step_unanswered.contains(&true) {
            self.next_prepare_ns
                .map(|_| self.step_sync_ns + LOCKSTEP_STEP_WAIT_NS + 1)
        } else {
            self.next_prepare_ns
        };
        [
            self.configurator.next_deadline_ns(),
            self.next_heartbeat_ns,
            step,
        ]
        .into_iter()
        .flatten()
        .min()
    }

    fn enable_timeout_ns(&self) -> u64 {
        ENABLE_TIMEOUT_NS
    }

    fn set_lockstep(&mut self, lockstep: bool) {
        self.lockstep = lockstep;
    }

    fn take_notes(&mut self, out: &mut Vec<(&'static str, String)>) {
        out.append(&mut self.notes);
    }

    fn sync(&mut self, cycle: u64, out: &mut Vec<CanFrame>) {
        if !self.running {
            // The cycles' own heartbeats take over; the nodes' clocks restart at cycle 0.
            self.running = true;
            self.next_heartbeat_ns = None;
            for w in &mut self.watched {
                w.last_ns = cycle * self.period_ns;
            }
        }
        self.sync_cycle = Some(cycle);
        self.late_counted = false;
        self.positions = [None; 2];
        out.push(CanopenMessage::Sync { counter: None }.encode());
    }

    fn quantise(&self, volts: [f64; 2]) -> [f64; 2] {
        self.plant.quantise(volts)
    }

    fn command(&mut self, enable: bool, volts: [f64; 2], out: &mut Vec<CanFrame>) {
        self.plant.drive(enable.then_some(volts), out);
    }

    fn heartbeat(&mut self, _health: ControllerHealth, out: &mut Vec<CanFrame>) {
        out.push(self.own_heartbeat());
    }

    fn safe_stop(&mut self, _reason: EStopReason, out: &mut Vec<CanFrame>) {
        self.zero_and_stop(true, out);
    }

    fn finish(&mut self, out: &mut Vec<CanFrame>) {
        self.zero_and_stop(false, out);
    }

    fn stats(&self) -> LinkStats {
        LinkStats {
            rejected: self.rejected.clone(),
            lost_by_id: BTreeMap::new(),
        }
    }

    fn heartbeat_period_ns(&self) -> u64 {
        u64::from(self.plant.master_heartbeat_ms()) * 1_000_000
    }

    fn sent_kind(&self, frame: &CanFrame) -> SentKind {
        match CanopenMessage::decode(frame) {
            // The SYNCs that bring a plant to ready are no cycle's.
            Ok(CanopenMessage::Sync { .. }) if self.next_prepare_ns.is_none() => SentKind::Sync,
            Ok(CanopenMessage::Sync { .. }) => SentKind::Step,
            // Nor is the 0 V of the NMT start a cycle's command.
            _ if self.running && self.plant.is_command(frame) => SentKind::Command,
            _ => SentKind::Other,
        }
    }

    fn log_metadata(&self) -> Option<(String, String)> {
        let (name, text) = self.plant.metadata();
        Some((name.into(), text))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::{ControllerConfig, Mode};
    use crate::node::{ControllerNode, Effects, Outcome};
    use canopen::sdo::{Direction, Initiate, SdoCommand};

    const MS: u64 = 1_000_000;

    fn node_id(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    /// Expedited SDO servers that accept every write and answer each read (node, index) with
    /// the bytes `read` gives: the stock plant's dictionaries, as far as a test needs them.
    pub(crate) fn sdo_answer(
        frame: &CanFrame,
        read: impl Fn(u8, u16) -> Vec<u8>,
    ) -> Option<CanFrame> {
        let Ok(CanopenMessage::SdoRequest { node, data }) = CanopenMessage::decode(frame) else {
            return None;
        };
        let reply = match SdoCommand::decode(Direction::ClientToServer, &data).unwrap() {
            SdoCommand::InitiateUpload { index, sub } => SdoCommand::InitiateUploadResponse {
                index,
                sub,
                initiate: Initiate::expedited(&read(node.get(), index)).unwrap(),
            },
            SdoCommand::InitiateDownload { index, sub, .. } => {
                SdoCommand::InitiateDownloadResponse { index, sub }
            }
            other => panic!("unexpected {other:?}"),
        };
        Some(
            CanopenMessage::SdoResponse {
                node,
                data: reply.encode(),
            }
            .encode(),
        )
    }

    /// Reads of 0x1000, 0x1018 and 0x6001 as the stock plant answers them; `io_type` is the
    /// I/O module's device type.
    fn answer(frame: &CanFrame, io_type: u32) -> Option<CanFrame> {
        sdo_answer(frame, |n, index| {
            let v: u32 = match (index, n) {
                (0x1000, 0x10) => io_type,
                (0x1000, _) => 0x0002_0196,
                (0x6001, _) => 4096,
                _ => u32::from(n),
            };
            v.to_le_bytes().to_vec()
        })
    }

    fn heartbeat(n: u8, state: NmtState) -> CanFrame {
        CanopenMessage::Heartbeat {
            node: node_id(n),
            state,
        }
        .encode()
    }

    fn tpdo(n: u8, position: u32) -> CanFrame {
        let mut data = [0u8; 8];
        data[..4].copy_from_slice(&position.to_le_bytes());
        CanopenMessage::Tpdo {
            node: node_id(n),
            number: 1,
            data,
            len: 4,
        }
        .encode()
    }

    fn realtime() -> ControllerConfig {
        ControllerConfig {
            mode: Mode::Realtime,
            duration_s: 1.0,
            ..Default::default()
        }
    }

    /// A node on the stock map through boot-up and configuration at time 0; the frames it
    /// sent that were not SDO requests.
    fn configured(io_type: u32) -> (ControllerNode<CanopenProfile>, Effects, Vec<CanFrame>) {
        let mut node =
            ControllerNode::new(realtime(), CanopenProfile::new(DeviceMap::default(), MS)).unwrap();
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        for n in [0x10, 0x11, 0x12] {
            node.on_frame(10, &heartbeat(n, NmtState::BootUp), &mut fx);
        }
        let mut other = vec![];
        while let Some(f) = (!fx.frames.is_empty()).then(|| fx.frames.remove(0)) {
            match answer(&f, io_type) {
                Some(reply) => node.on_frame(20, &reply, &mut fx),
                None => other.push(f),
            }
        }
        (node, fx, other)
    }

    fn operational(node: &mut ControllerNode<CanopenProfile>, fx: &mut Effects, t: u64) {
        for n in [0x10, 0x11, 0x12] {
            node.on_frame(t, &heartbeat(n, NmtState::Operational), fx);
        }
    }

    #[test]
    fn start_up_is_reset_configure_start_then_operational_heartbeats() {
        let (mut node, mut fx, sent) = configured(0x0008_0191);
        let ids: Vec<(u16, Vec<u8>)> = sent.iter().map(|f| (f.id(), f.data().to_vec())).collect();
        assert_eq!(
            ids[0],
            (0x000, vec![0x82, 0x00]),
            "reset communication first"
        );
        assert_eq!(
            ids[1],
            (0x701, vec![0x05]),
            "the master's heartbeat from the start"
        );
        assert_eq!(
            ids[2..],
            [
                (0x000, vec![0x01, 0x10]),
                (0x000, vec![0x01, 0x11]),
                (0x000, vec![0x01, 0x12]),
                (0x210, vec![0, 0, 0, 0])
            ]
        );
        let kinds: Vec<&str> = fx.events.iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            [
                "canopen_identity",
                "canopen_identity",
                "canopen_identity",
                "canopen_started",
                "started"
            ]
        );
        assert!(fx.events[1]
            .detail
            .contains("node 0x11 (the encoder of joint 1): device type 0x00020196"));
        assert!(fx.events[4].detail.contains("canopen DAQ profile"));
        // A pre-operational heartbeat sent before a node took the start is no news; once it
        // said operational, leaving it stops the run.
        node.on_frame(30, &heartbeat(0x11, NmtState::PreOperational), &mut fx);
        node.on_time(30 + MS, &mut fx);
        node.on_frame(30 + MS, &heartbeat(0x11, NmtState::Operational), &mut fx);
        node.on_frame(30 + MS, &heartbeat(0x11, NmtState::Stopped), &mut fx);
        node.on_frame(30 + MS + 10, &tpdo(0x11, 0), &mut fx);
        node.on_frame(30 + MS + 20, &tpdo(0x12, 0), &mut fx);
        node.cycle_sent(30 + MS + 30, &mut fx);
        let line = node.outcome().unwrap().to_string();
        assert!(
            line.contains("node 0x11 (the encoder of joint 1) reports NMT state Stopped"),
            "{line}"
        );
    }

    #[test]
    fn a_cycle_is_sync_both_tpdos_then_rpdo1_in_output_counts() {
        let (mut node, mut fx, _) = configured(0x0008_0191);
        operational(&mut node, &mut fx, 30);
        fx.frames.clear();
        let sync_at = 30 + MS;
        node.on_time(sync_at, &mut fx);
        assert_eq!(fx.frames, [CanFrame::new(0x080, &[]).unwrap()]);
        fx.frames.clear();
        node.on_frame(sync_at + 100, &tpdo(0x11, 7), &mut fx);
        assert!(!fx.cycle_done, "one encoder is half the measurement");
        // -3 as UNSIGNED32 is 0xFFFFFFFD.
        node.on_frame(sync_at + 200, &tpdo(0x12, (-3i32) as u32), &mut fx);
        assert!(fx.cycle_done);
        let r = node.cycle_sent(sync_at + 300, &mut fx).clone();
        assert_eq!(r.counts, [7, -3]);
        // RPDO1 to 0x210: both outputs INTEGER16, ±10 V over ±32767.
        let rpdo = fx.frames.iter().find(|f| f.id() == 0x210).unwrap();
        let counts =
            [0, 1].map(|j| i16::from_le_bytes([rpdo.data()[2 * j], rpdo.data()[2 * j + 1]]));
        for j in 0..2 {
            assert_eq!(
                f64::from(counts[j]),
                (r.u[j] * 32767.0 / 10.0).round(),
                "output {j}"
            );
        }
        assert_eq!(rpdo.data().len(), 4);
    }

    #[test]
    fn a_wrong_device_type_refuses_the_plant_with_one_line_and_zero_volts() {
        let (node, _, sent) = configured(0x0002_0191);
        let line = node.outcome().unwrap().to_string();
        assert!(
            line.starts_with(
                "node 0x10 (the I/O module), object 0x1000 sub 0: device type 0x00020191"
            ),
            "{line}"
        );
        // No NMT start; 0 V and an NMT stop of every node.
        assert!(!sent.iter().any(|f| f.id() == 0 && f.data()[0] == 0x01));
        assert!(sent.contains(&CanFrame::new(0x210, &[0, 0, 0, 0]).unwrap()));
        assert!(sent.contains(&CanFrame::new(0x000, &[0x02, 0x12]).unwrap()));
        assert!(matches!(node.outcome(), Some(Outcome::Refused { .. })));
    }

    #[test]
    fn an_emcy_stops_the_run_at_zero_volts_and_nmt_stop() {
        let (mut node, mut fx, _) = configured(0x0008_0191);
        operational(&mut node, &mut fx, 30);
        node.on_time(30 + MS, &mut fx);
        fx.frames.clear();
        let emcy = CanopenMessage::Emcy {
            node: node_id(0x11),
            error_code: 0x7305,
            error_register: 0x01,
            vendor: [0; 5],
        };
        node.on_frame(30 + MS + 10, &emcy.encode(), &mut fx);
        node.on_frame(30 + MS + 20, &tpdo(0x11, 0), &mut fx);
        node.on_frame(30 + MS + 30, &tpdo(0x12, 0), &mut fx);
        node.cycle_sent(30 + MS + 40, &mut fx);
        let line = node.outcome().unwrap().to_string();
        assert!(
            line.contains("node 0x11 (the encoder of joint 1) sent EMCY 0x7305"),
            "{line}"
        );
        let tail: Vec<(u16, Vec<u8>)> = fx
            .frames
            .iter()
            .map(|f| (f.id(), f.data().to_vec()))
            .collect();
        assert_eq!(
            tail[tail.len() - 4..],
            [
                (0x210, vec![0, 0, 0, 0]),
                (0x000, vec![0x02, 0x10]),
                (0x000, vec![0x02, 0x11]),
                (0x000, vec![0x02, 0x12])
            ]
        );
    }

    #[test]
    fn a_node_whose_heartbeat_stops_past_its_consumer_time_stops_the_run() {
        let (mut node, mut fx, _) = configured(0x0008_0191);
        operational(&mut node, &mut fx, 30);
        // The encoders keep answering; the I/O module's heartbeat (100 ms, consumed for
        // 200 ms) stops. Cycle k's SYNC is at nominal k ms.
        let mut k = 0u64;
        while node.outcome().is_none() && k < 400 {
            let t = 30 + (k + 1) * MS;
            node.on_time(t, &mut fx);
            if k.is_multiple_of(100) {
                node.on_frame(t, &heartbeat(0x11, NmtState::Operational), &mut fx);
                node.on_frame(t, &heartbeat(0x12, NmtState::Operational), &mut fx);
            }
            node.on_frame(t + 10, &tpdo(0x11, 0), &mut fx);
            node.on_frame(t + 20, &tpdo(0x12, 0), &mut fx);
            if fx.cycle_done {
                fx.cycle_done = false;
                node.cycle_sent(t + 30, &mut fx);
            }
            k += 1;
        }
        let line = node.outcome().unwrap().to_string();
        assert!(
            line.contains("node 0x10 (the I/O module): no operational heartbeat for 200 ms"),
            "{line}"
        );
        // Found at the first frame or SYNC past 200 ms of nominal time, stopped in that cycle
        // or the next.
        assert!((200..=203).contains(&k), "stopped after {k} cycles");
    }

    #[test]
    fn the_master_heartbeat_runs_during_the_configuration() {
        let mut node =
            ControllerNode::new(realtime(), CanopenProfile::new(DeviceMap::default(), MS)).unwrap();
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        fx.frames.clear();
        // Every 10 ms (master_heartbeat_ms), the loop woken for it, before any cycle.
        node.on_time(1, &mut fx);
        assert!(fx.frames.is_empty());
        for k in 1..=3 {
            assert_eq!(
                node.wake(),
                crate::node::Wake::Listen {
                    until_ns: k * 10 * MS
                }
            );
            node.on_time(k * 10 * MS, &mut fx);
            assert_eq!(fx.frames, [CanFrame::new(0x701, &[0x05]).unwrap()]);
            fx.frames.clear();
        }
    }
}
