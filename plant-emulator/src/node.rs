//! The emulator as a protocol node, sans-IO: frames and time in, frames out. The I/O loop
//! ([`crate::run`]) owns the bus, the clock and the log.

use crate::config::{ConfigError, EmulatorConfig, Mode};
use crate::disturbance::{total, Disturbance};
use crate::faults::{FaultInjector, Outgoing};
use crate::servo::{Axis, StepReport};
use crate::truth::TruthRecord;
use protocol::e2e::CounterSource;
use protocol::messages::{ControlRequest, FeedbackStatus, PROTOCOL_VERSION};
use protocol::{
    encode, id, CanFrame, Command, DecodeError, FaultBits, Feedback, Heartbeat, Message, NodeId,
    NodeState, Receiver, RxError, SkipPolicy,
};
use std::collections::BTreeMap;

const MS: f64 = 1e6;

/// A safety or lifecycle event for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeEvent {
    pub time_ns: u64,
    pub kind: &'static str,
    pub detail: String,
}

pub struct EmulatorNode {
    cfg: EmulatorConfig,
    axes: [Axis; 2],
    disturbances: [Vec<Disturbance>; 2],
    period_ns: u64,
    substep_ns: u64,
    watchdog_ns: u64,
    heartbeat_ns: u64,
    rx: Receiver,
    faults: FaultInjector,
    frozen: [Option<i32>; 2],
    /// Node time the physics has reached, ns since power-up (simulated in lock-step).
    now_ns: u64,
    state: NodeState,
    watchdog_tripped: bool,
    estop_latched: bool,
    command: Command,
    last_command_ns: u64,
    cycle_base: Option<u64>,
    last_cycle: Option<u64>,
    command_seen_this_cycle: bool,
    saturated_since_sync: bool,
    saturated_since_heartbeat: bool,
    encoder_range: bool,
    last_report: [StepReport; 2],
    last_disturbance: [f64; 2],
    alive: BTreeMap<u16, CounterSource>,
    next_heartbeat_ns: u64,
    delayed: Vec<(u64, CanFrame, bool)>,
    out: Vec<CanFrame>,
    truth: Vec<TruthRecord>,
    events: Vec<NodeEvent>,
    /// Rejections beyond the decoder's (e.g. a second command within one cycle).
    extra_rejected: BTreeMap<String, u64>,
    ignored: BTreeMap<String, u64>,
}

impl std::fmt::Debug for EmulatorNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatorNode")
            .field("now_ns", &self.now_ns)
            .field("state", &self.state)
            .finish()
    }
}

impl EmulatorNode {
    pub fn new(cfg: EmulatorConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let [p1, p2] = cfg.axes()?;
        let substep_s = cfg.substep_ms / 1e3;
        Ok(Self {
            axes: [Axis::new(p1, substep_s), Axis::new(p2, substep_s)],
            disturbances: [cfg.disturbances_of(0), cfg.disturbances_of(1)],
            period_ns: (cfg.period_ms * MS).round() as u64,
            substep_ns: (cfg.substep_ms * MS).round() as u64,
            watchdog_ns: (cfg.watchdog_ms * MS).round() as u64,
            heartbeat_ns: (cfg.heartbeat_ms * MS).round() as u64,
            rx: Receiver::new(SkipPolicy::AcceptAndCount),
            faults: FaultInjector::new(cfg.faults.clone()),
            frozen: [None, None],
            now_ns: 0,
            state: NodeState::Ready,
            watchdog_tripped: false,
            estop_latched: false,
            command: Command::zero(),
            last_command_ns: 0,
            cycle_base: None,
            last_cycle: None,
            command_seen_this_cycle: false,
            saturated_since_sync: false,
            saturated_since_heartbeat: false,
            encoder_range: false,
            last_report: [StepReport::default(); 2],
            last_disturbance: [0.0; 2],
            alive: BTreeMap::new(),
            next_heartbeat_ns: 0,
            delayed: vec![],
            out: vec![],
            truth: vec![],
            events: vec![],
            extra_rejected: BTreeMap::new(),
            ignored: BTreeMap::new(),
            cfg,
        })
    }

    pub fn config(&self) -> &EmulatorConfig {
        &self.cfg
    }

    pub fn mode(&self) -> Mode {
        self.cfg.mode
    }

    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    pub fn state(&self) -> NodeState {
        self.state
    }

    /// SYNCs answered so far.
    pub fn syncs_seen(&self) -> u64 {
        match (self.cycle_base, self.last_cycle) {
            (Some(b), Some(l)) => l - b + 1,
            _ => 0,
        }
    }

    /// Power down: outputs at 0 V, recorded in the truth log.
    pub fn shutdown(&mut self) {
        self.command = Command::zero();
        if self.state == NodeState::Operational {
            self.state = NodeState::Ready;
        }
        self.event("shutdown", "emulator stopping: outputs at 0 V".into());
        self.record_truth();
    }

    /// Whether a SYNC has been seen (the loop has started).
    pub fn started(&self) -> bool {
        self.cycle_base.is_some()
    }

    pub fn axes(&self) -> &[Axis; 2] {
        &self.axes
    }

    pub fn output_enabled(&self) -> bool {
        self.state == NodeState::Operational
            && self.command.enable
            && !self.watchdog_tripped
            && !self.estop_latched
    }

    /// Rejected frames by reason: the decoder's and the node's own.
    pub fn rejected(&self) -> BTreeMap<String, u64> {
        let mut all = self.rx.stats().rejected.clone();
        for (k, v) in &self.extra_rejected {
            *all.entry(k.clone()).or_default() += v;
        }
        all
    }

    pub fn rejected_total(&self) -> u64 {
        self.rejected().values().sum()
    }

    /// Valid frames that were not acted on, by reason (e.g. a command while not enabled).
    pub fn ignored(&self) -> &BTreeMap<String, u64> {
        &self.ignored
    }

    /// Frames lost on the way in, by CAN ID, as the alive counters tell.
    pub fn lost_by_id(&self) -> &BTreeMap<u16, u64> {
        &self.rx.stats().lost_by_id
    }

    pub fn injected_faults(&self) -> &BTreeMap<String, u64> {
        &self.faults.counts
    }

    pub fn drain_truth(&mut self) -> Vec<TruthRecord> {
        std::mem::take(&mut self.truth)
    }

    pub fn drain_events(&mut self) -> Vec<NodeEvent> {
        std::mem::take(&mut self.events)
    }

    fn next_alive(&mut self, can_id: u16) -> u8 {
        self.alive.entry(can_id).or_default().next_value()
    }

    fn event(&mut self, kind: &'static str, detail: String) {
        tracing::info!(time_s = self.now_ns as f64 / 1e9, kind, "{detail}");
        self.events.push(NodeEvent {
            time_ns: self.now_ns,
            kind,
            detail,
        });
    }

    /// Frames to send at power-up: the first heartbeat.
    pub fn startup(&mut self) -> Vec<CanFrame> {
        self.event(
            "power_up",
            format!("profile {}, {:?} mode", self.cfg.profile, self.cfg.mode),
        );
        self.push_heartbeat();
        self.next_heartbeat_ns = self.now_ns + self.heartbeat_ns;
        std::mem::take(&mut self.out)
    }

    /// A heartbeat now (the I/O loop sends these on the wall clock before the first SYNC of a
    /// lock-step run, while simulated time stands still).
    pub fn heartbeat_now(&mut self) -> Vec<CanFrame> {
        self.push_heartbeat();
        std::mem::take(&mut self.out)
    }

    fn push_heartbeat(&mut self) {
        let stats = self.rx.stats();
        let faults = FaultBits {
            watchdog_tripped: self.watchdog_tripped,
            estop_latched: self.estop_latched,
            saturating: self.saturated_since_heartbeat,
            at_stop: [self.axes[0].at_stop != 0, self.axes[1].at_stop != 0],
            crc_errors_seen: stats.rejected_for("bad_crc") > 0,
            counter_errors_seen: stats.rejected_for("repeated_counter") > 0
                || stats.lost_total() > 0,
            encoder_range: self.encoder_range,
        };
        let hb = Heartbeat {
            node: NodeId::Daq,
            state: self.state,
            faults,
            rejected_frames: self.rejected_total().min(255) as u8,
            protocol_version: PROTOCOL_VERSION,
        };
        let alive = self.next_alive(id::HEARTBEAT_DAQ);
        self.saturated_since_heartbeat = false;
        self.emit(encode(&Message::Heartbeat(hb), alive), None);
    }

    fn emit(&mut self, frame: CanFrame, feedback_cycle: Option<u32>) {
        match self.faults.outgoing(frame, feedback_cycle) {
            Outgoing::Now(frames) => self.out.extend(frames),
            Outgoing::Delayed(f) => {
                let due = self.now_ns + (self.faults.config().delay_ms * MS) as u64;
                self.delayed.push((due, f, true));
            }
        }
    }

    fn trip(&mut self, kind: &'static str, detail: String) {
        let first = !self.watchdog_tripped;
        self.watchdog_tripped = true;
        self.state = NodeState::Fault;
        self.command = Command::zero();
        if first {
            self.event(kind, detail);
            self.record_truth();
            self.push_heartbeat();
        }
    }

    /// Integrate the plant up to node time `target_ns`, sub-step by sub-step, running the
    /// command watchdog and the heartbeat schedule on the way.
    pub fn advance_to(&mut self, target_ns: u64) {
        while self.now_ns < target_ns {
            let h_ns = self.substep_ns.min(target_ns - self.now_ns);
            let t = self.now_ns as f64 / 1e9;
            let volts = if self.output_enabled() {
                self.command.volts()
            } else {
                [0.0, 0.0]
            };
            for i in 0..2 {
                let d = total(&self.disturbances[i], t);
                self.last_disturbance[i] = d;
                let h = h_ns as f64 / 1e9;
                let r = self.axes[i].step_for(h, volts[i], d);
                self.saturated_since_sync |= r.saturated;
                self.saturated_since_heartbeat |= r.saturated;
                self.last_report[i] = r;
            }
            self.now_ns += h_ns;
            self.check_watchdog();
            if self.now_ns >= self.next_heartbeat_ns {
                self.push_heartbeat();
                self.next_heartbeat_ns += self.heartbeat_ns;
            }
        }
        self.release_delayed();
    }

    fn check_watchdog(&mut self) {
        if self.state == NodeState::Operational
            && !self.watchdog_tripped
            && !self.cfg.faults.ignore_watchdog
            && self.now_ns.saturating_sub(self.last_command_ns) >= self.watchdog_ns
        {
            let ms = (self.now_ns - self.last_command_ns) as f64 / MS;
            self.trip(
                "watchdog_tripped",
                format!("no valid command for {ms:.1} ms: outputs at 0 V"),
            );
        }
    }

    fn release_delayed(&mut self) {
        let now = self.now_ns;
        let (due, later): (Vec<_>, Vec<_>) =
            self.delayed.drain(..).partition(|(t, _, _)| *t <= now);
        self.delayed = later;
        self.out.extend(due.into_iter().map(|(_, f, _)| f));
    }

    /// Real-time mode: time has moved on to `now_ns`; lock-step mode: only releases frames
    /// (time moves with SYNC there). Returns the frames to send.
    pub fn on_tick(&mut self, now_ns: u64) -> Vec<CanFrame> {
        if self.cfg.mode == Mode::Realtime {
            self.advance_to(now_ns);
        } else {
            self.release_delayed();
        }
        std::mem::take(&mut self.out)
    }

    /// Lock-step only: the controller has been silent on the wall clock for longer than
    /// `peer_silence_ms` (its process died): outputs to 0 V as on a watchdog trip.
    pub fn controller_silent(&mut self, silent_ms: f64) -> Vec<CanFrame> {
        if self.state == NodeState::Operational && !self.cfg.faults.ignore_watchdog {
            self.trip(
                "watchdog_tripped",
                format!("controller silent for {silent_ms:.0} ms of wall time: outputs at 0 V"),
            );
        }
        std::mem::take(&mut self.out)
    }

    /// The next node time at which [`Self::on_tick`] has work (real-time mode).
    pub fn next_deadline_ns(&self) -> u64 {
        let mut next = self.next_heartbeat_ns;
        if self.state == NodeState::Operational && !self.watchdog_tripped {
            next = next.min(self.last_command_ns + self.watchdog_ns);
        }
        for (t, _, _) in &self.delayed {
            next = next.min(*t);
        }
        next.max(self.now_ns)
    }

    /// One received frame at node time `now_ns` (used in real-time mode; in lock-step the
    /// node's own time, moved by SYNC, is used). Returns the frames to send.
    pub fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        if self.cfg.mode == Mode::Realtime {
            self.advance_to(now_ns);
        }
        let accepted = match self.rx.accept(frame) {
            Ok(a) => Some(a.message),
            Err(RxError::Decode(DecodeError::BadCrc { .. })) if self.cfg.faults.accept_bad_crc => {
                // Deliberately wrong behaviour for the conformance check: fix the CRC, use it.
                let mut fixed = *frame;
                fixed.data_mut()[0] = protocol::crc::frame_crc(frame.id(), &frame.data()[1..]);
                protocol::decode(&fixed).ok().map(|d| d.message)
            }
            Err(e) => {
                tracing::debug!("rejected frame {frame}: {e}");
                None
            }
        };
        if let Some(message) = accepted {
            self.handle(message);
        }
        std::mem::take(&mut self.out)
    }

    fn ignore(&mut self, reason: &str) {
        *self.ignored.entry(reason.to_owned()).or_default() += 1;
    }

    fn handle(&mut self, message: Message) {
        match message {
            Message::Sync(s) => self.on_sync(s.cycle),
            Message::Command(c) => {
                if self.state != NodeState::Operational {
                    self.ignore("command_while_not_operational");
                } else if self.command_seen_this_cycle && (c.enable || c.millivolts != [0, 0]) {
                    // One driving command per SYNC: a second one is a replay or a foreign
                    // sender. A stop (disabled, 0 V) is always obeyed.
                    *self
                        .extra_rejected
                        .entry("extra_command".into())
                        .or_default() += 1;
                } else {
                    self.command_seen_this_cycle = true;
                    self.command = c;
                    self.last_command_ns = self.now_ns;
                }
            }
            Message::NodeControl(nc) => {
                if nc.watchdog_ms != 0 {
                    self.watchdog_ns = u64::from(nc.watchdog_ms) * 1_000_000;
                }
                match nc.request {
                    ControlRequest::Enable => {
                        let was = (self.watchdog_tripped, self.estop_latched);
                        self.watchdog_tripped = false;
                        self.estop_latched = false;
                        self.state = NodeState::Operational;
                        self.command = Command::zero();
                        self.last_command_ns = self.now_ns;
                        self.event(
                            "enabled",
                            format!(
                                "outputs enabled (cleared watchdog {}, e-stop {})",
                                was.0, was.1
                            ),
                        );
                    }
                    ControlRequest::Disable => {
                        if self.state == NodeState::Operational {
                            self.state = NodeState::Ready;
                        }
                        self.command = Command::zero();
                        self.event("disabled", "outputs disabled".into());
                    }
                    ControlRequest::None => {}
                }
                // Answer at once, so the controller sees the new state without waiting.
                self.push_heartbeat();
            }
            Message::EStop(e) => {
                if self.cfg.faults.ignore_estop {
                    self.ignore("estop_ignored_by_fault_injection");
                    return;
                }
                let first = !self.estop_latched;
                self.estop_latched = true;
                self.state = NodeState::Fault;
                self.command = Command::zero();
                if first {
                    self.event(
                        "estop_latched",
                        format!(
                            "e-stop from node {} ({:?}): outputs at 0 V",
                            e.source, e.reason
                        ),
                    );
                    self.record_truth();
                    self.push_heartbeat();
                }
            }
            Message::Feedback(_) => self.ignore("foreign_feedback"),
            Message::Heartbeat(h) if h.node == NodeId::Daq => self.ignore("foreign_daq_heartbeat"),
            Message::Heartbeat(_) => {}
        }
    }

    fn on_sync(&mut self, cycle16: u16) {
        let ext = match self.last_cycle {
            None => u64::from(cycle16),
            Some(last) => {
                let delta = u64::from(cycle16.wrapping_sub(last as u16));
                if delta == 0 {
                    self.ignore("repeated_sync_cycle");
                    return;
                }
                last + delta
            }
        };
        self.last_cycle = Some(ext);
        let base = *self.cycle_base.get_or_insert(ext);
        if self.cfg.mode == Mode::Lockstep {
            self.advance_to((ext - base) * self.period_ns);
        }
        let cycle = (ext - base) as u32;
        let mut counts = [0i16; 2];
        for (i, c) in counts.iter_mut().enumerate() {
            let (raw, clamped) = self.axes[i].encoder_counts();
            let faulted = self
                .faults
                .encoder(i, cycle, i32::from(raw), &mut self.frozen);
            let wire = faulted.clamp(i32::from(i16::MIN), i32::from(i16::MAX));
            self.encoder_range |= clamped || wire != faulted;
            *c = wire as i16;
        }
        let status = FeedbackStatus {
            at_stop: [self.axes[0].at_stop != 0, self.axes[1].at_stop != 0],
            saturating: self.saturated_since_sync,
            output_disabled: !self.output_enabled(),
        };
        self.record_truth_with(counts);
        self.saturated_since_sync = false;
        self.command_seen_this_cycle = false;
        let fb = Feedback {
            sync_echo: cycle16 as u8,
            counts,
            status,
        };
        let alive = self.next_alive(id::FEEDBACK);
        self.emit(encode(&Message::Feedback(fb), alive), Some(cycle));
    }

    fn record_truth(&mut self) {
        let counts = [
            self.axes[0].encoder_counts().0,
            self.axes[1].encoder_counts().0,
        ];
        self.record_truth_with(counts);
    }

    fn record_truth_with(&mut self, counts: [i16; 2]) {
        let enabled = self.output_enabled();
        let cmd = if enabled {
            self.command.volts()
        } else {
            [0.0, 0.0]
        };
        let rec = TruthRecord {
            time_s: self.now_ns as f64 / 1e9,
            cycle: self
                .last_cycle
                .map_or(0, |c| c - self.cycle_base.unwrap_or(c)),
            theta_rad: (0..2)
                .map(|i| self.cfg.initial_angles_rad[i] + self.axes[i].theta)
                .collect(),
            omega_rad_s: self.axes.iter().map(|a| a.omega).collect(),
            command_v: cmd.to_vec(),
            applied_v: if enabled {
                self.last_report.iter().map(|r| r.applied_v).collect()
            } else {
                vec![0.0, 0.0]
            },
            effective_v: if enabled {
                self.last_report.iter().map(|r| r.effective_v).collect()
            } else {
                vec![0.0, 0.0]
            },
            disturbance_v: self.last_disturbance.to_vec(),
            counts: counts.iter().map(|&c| i32::from(c)).collect(),
            output_enabled: enabled,
            watchdog_tripped: self.watchdog_tripped,
            estop_latched: self.estop_latched,
            at_stop: self.axes.iter().map(|a| a.at_stop != 0).collect(),
            saturated: self.saturated_since_sync,
            rejected_frames: self.rejected_total(),
            last_command_s: self.last_command_ns as f64 / 1e9,
        };
        self.truth.push(rec);
    }
}
