//! The DAQ as a protocol node, sans-IO: frames and time in, frames out. The I/O loop
//! (`plant_emulator_io::run`) owns the bus, the clock and the log.
//!
//! [`DaqNode`] is the DAQ's state machine, generic over the two things it sits between:
//! - the [`Plant`] it drives: it only sees voltages in and encoder counts out, and is stepped
//!   sub-step by sub-step so the timers below run between sub-steps, or in one exact step up
//!   to the next timer when the plant can take one ([`Plant::advance_exact`]);
//! - the [`WireProfile`] that decodes and encodes frames: the state machine acts on
//!   [`DaqInput`]s and reports in [`StatusReport`]s and [`FeedbackReport`]s, never in frames.
//!
//! What it owns is the DAQ's behaviour, the same under every profile:
//! - lifecycle: `Ready` → (enable) `Operational` → (watchdog, e-stop) `Fault`, latched until
//!   the next enable; a disable returns to `Ready`. Outputs drive only while `Operational`
//!   with an enabled command;
//! - the command watchdog (node time since the last accepted command), and in lock-step the
//!   wall-clock silence of the controller reported by the I/O loop;
//! - one driving command per SYNC (a second one is rejected; a stop is always obeyed);
//! - the heartbeat schedule, and an immediate heartbeat on every state change;
//! - feedback on SYNC, in lock-step after advancing the plant one period;
//! - fault injection: encoder faults on the counts, outgoing-frame faults on the frames the
//!   profile encoded (so they apply to any profile);
//! - the truth log and the safety events.

use crate::config::{EmulatorConfig, Mode};
use crate::faults::{FaultConfig, FaultInjector, Outgoing};
use crate::plant::{Advanced, Plant};
use crate::profile::{DaqInput, Drive, FeedbackReport, StatusReport, WireProfile};
use crate::truth::TruthRecord;
use protocol::messages::ControlRequest;
use protocol::{CanFrame, NodeState};
use std::collections::BTreeMap;

const MS: f64 = 1e6;

/// A safety or lifecycle event for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct DaqEvent {
    pub time_ns: u64,
    pub kind: &'static str,
    pub detail: String,
}

/// The DAQ's timing, ns of node time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DaqTiming {
    pub mode: Mode,
    /// How far one SYNC moves node time in lock-step.
    pub period_ns: u64,
    /// The plant's integration step, and the resolution of the DAQ's timers.
    pub substep_ns: u64,
    /// The command watchdog at power-up (an enable may set another).
    pub watchdog_ns: u64,
    pub heartbeat_ns: u64,
}

impl DaqTiming {
    pub fn of(cfg: &EmulatorConfig) -> Self {
        Self {
            mode: cfg.mode,
            period_ns: (cfg.period_ms * MS).round() as u64,
            substep_ns: (cfg.substep_ms * MS).round() as u64,
            watchdog_ns: (cfg.watchdog_ms * MS).round() as u64,
            heartbeat_ns: (cfg.heartbeat_ms * MS).round() as u64,
        }
    }
}

/// How the plant was integrated, for figures and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlantSteps {
    /// Advances (one per SYNC in lock-step) integrated in exact steps only.
    pub exact_periods: u64,
    /// Advances sub-stepped for at least part of their length.
    pub substepped_periods: u64,
    /// Exact steps taken: one per exact span (an advance a timer fires within takes two).
    pub exact_steps: u64,
    /// Sub-steps taken.
    pub substeps: u64,
}

pub struct DaqNode<P, W> {
    plant: P,
    wire: W,
    timing: DaqTiming,
    faults: FaultInjector,
    /// Counts a stuck encoder keeps reporting.
    frozen: [Option<i32>; 2],
    /// Node time the plant has reached, ns since power-up (simulated in lock-step).
    now_ns: u64,
    state: NodeState,
    watchdog_tripped: bool,
    estop_latched: bool,
    command: Drive,
    /// What the outputs hold while not driven: 0 V, or the error values of a profile's
    /// communication error ([`DaqInput::ErrorOutputs`]).
    error_volts: [f64; 2],
    last_command_ns: u64,
    cycle_base: Option<u64>,
    last_cycle: Option<u64>,
    command_seen_this_cycle: bool,
    saturated_since_sync: bool,
    saturated_since_heartbeat: bool,
    encoder_range: bool,
    next_heartbeat_ns: u64,
    steps: PlantSteps,
    /// Frames held back by the delay fault, with the node time they are due.
    delayed: Vec<(u64, CanFrame)>,
    out: Vec<CanFrame>,
    /// The profile's frames, before they go through the outgoing-frame faults.
    scratch: Vec<CanFrame>,
    truth: Vec<TruthRecord>,
    /// Whether truth records are kept for [`Self::drain_truth`] (a loop without a log
    /// turns them off: they are most of the node's allocations).
    keep_truth: bool,
    events: Vec<DaqEvent>,
    /// Rejections beyond the profile's (e.g. a second command within one cycle).
    extra_rejected: BTreeMap<String, u64>,
    ignored: BTreeMap<String, u64>,
}

impl<P, W> std::fmt::Debug for DaqNode<P, W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DaqNode")
            .field("now_ns", &self.now_ns)
            .field("state", &self.state)
            .finish()
    }
}

impl<P: Plant, W: WireProfile> DaqNode<P, W> {
    /// The DAQ of `cfg` (its timing and faults) over `plant`, on `wire`, at power-up.
    pub fn of_config(cfg: &EmulatorConfig, plant: P, wire: W) -> Self {
        Self::with_parts(DaqTiming::of(cfg), cfg.faults.clone(), plant, wire)
    }

    /// A DAQ at power-up: `Ready`, outputs off, node time 0.
    pub fn with_parts(timing: DaqTiming, faults: FaultConfig, plant: P, wire: W) -> Self {
        Self {
            plant,
            wire,
            timing,
            faults: FaultInjector::new(faults),
            frozen: [None, None],
            now_ns: 0,
            state: NodeState::Ready,
            watchdog_tripped: false,
            estop_latched: false,
            command: Drive::zero(),
            error_volts: [0.0; 2],
            last_command_ns: 0,
            cycle_base: None,
            last_cycle: None,
            command_seen_this_cycle: false,
            saturated_since_sync: false,
            saturated_since_heartbeat: false,
            encoder_range: false,
            next_heartbeat_ns: 0,
            steps: PlantSteps::default(),
            delayed: vec![],
            out: vec![],
            scratch: vec![],
            truth: vec![],
            keep_truth: true,
            events: vec![],
            extra_rejected: BTreeMap::new(),
            ignored: BTreeMap::new(),
        }
    }

    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// The plant, to change from outside what it will read (an exported controller's inputs).
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.plant
    }

    pub fn wire(&self) -> &W {
        &self.wire
    }

    pub fn timing(&self) -> &DaqTiming {
        &self.timing
    }

    pub fn mode(&self) -> Mode {
        self.timing.mode
    }

    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    pub fn state(&self) -> NodeState {
        self.state
    }

    pub fn plant_steps(&self) -> PlantSteps {
        self.steps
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
        self.command = Drive::zero();
        self.error_volts = [0.0; 2];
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

    pub fn output_enabled(&self) -> bool {
        self.state == NodeState::Operational
            && self.command.enable
            && !self.watchdog_tripped
            && !self.estop_latched
    }

    /// Whether the command reaches the outputs: when enabled, and with the
    /// `flag_but_keep_driving` fault also after a trip or an e-stop (which then leave the
    /// command in place).
    fn outputs_driven(&self) -> bool {
        self.output_enabled() || (self.faults.config().flag_but_keep_driving && self.command.enable)
    }

    /// The voltages at the outputs now.
    fn output_volts(&self) -> [f64; 2] {
        if self.outputs_driven() {
            self.command.volts
        } else {
            self.error_volts
        }
    }

    /// Rejected frames by reason: the profile's and the node's own.
    pub fn rejected(&self) -> BTreeMap<String, u64> {
        let mut all = self.wire.rejected().clone();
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

    /// Frames lost on the way in, by CAN ID, as the profile's counters tell.
    pub fn lost_by_id(&self) -> &BTreeMap<u16, u64> {
        self.wire.lost_by_id()
    }

    pub fn injected_faults(&self) -> &BTreeMap<String, u64> {
        &self.faults.counts
    }

    /// Keep truth records (the default) or not.
    pub fn keep_truth(&mut self, keep: bool) {
        self.keep_truth = keep;
    }

    pub fn drain_truth(&mut self) -> Vec<TruthRecord> {
        std::mem::take(&mut self.truth)
    }

    pub fn drain_events(&mut self) -> Vec<DaqEvent> {
        std::mem::take(&mut self.events)
    }

    fn event(&mut self, kind: &'static str, detail: String) {
        tracing::info!(time_s = self.now_ns as f64 / 1e9, kind, "{detail}");
        self.events.push(DaqEvent {
            time_ns: self.now_ns,
            kind,
            detail,
        });
    }

    /// Frames to send at power-up: the first heartbeat.
    pub fn startup(&mut self) -> Vec<CanFrame> {
        let detail = format!("{}, {:?} mode", self.plant.describe(), self.timing.mode);
        self.event("power_up", detail);
        self.push_heartbeat();
        self.next_heartbeat_ns = self.now_ns + self.timing.heartbeat_ns;
        self.emit_replies();
        std::mem::take(&mut self.out)
    }

    /// A heartbeat now (the I/O loop sends these on the wall clock before the first SYNC of a
    /// lock-step run, while simulated time stands still).
    pub fn heartbeat_now(&mut self) -> Vec<CanFrame> {
        let status = self.status();
        self.saturated_since_heartbeat = false;
        self.emit_profile_frames(None, |w, out| w.heartbeats_now(&status, out));
        std::mem::take(&mut self.out)
    }

    fn status(&self) -> StatusReport {
        StatusReport {
            state: self.state,
            watchdog_tripped: self.watchdog_tripped,
            estop_latched: self.estop_latched,
            saturating: self.saturated_since_heartbeat,
            at_stop: self.plant.at_stop(),
            encoder_range: self.encoder_range,
            rejected_frames: self.rejected_total(),
        }
    }

    /// The frames the profile sent by itself, through the outgoing-frame faults.
    fn emit_replies(&mut self) {
        self.emit_profile_frames(None, |w, out| w.take_replies(out));
    }

    /// Emit the frames `fill` has the profile write ([`Self::emit`]).
    fn emit_profile_frames(
        &mut self,
        feedback_cycle: Option<u32>,
        fill: impl FnOnce(&mut W, &mut Vec<CanFrame>),
    ) {
        let mut frames = std::mem::take(&mut self.scratch);
        fill(&mut self.wire, &mut frames);
        for f in frames.drain(..) {
            self.emit(f, feedback_cycle);
        }
        self.scratch = frames;
    }

    fn push_heartbeat(&mut self) {
        let status = self.status();
        self.saturated_since_heartbeat = false;
        if let Some(frame) = self.wire.heartbeat(&status) {
            self.emit(frame, None);
        }
    }

    /// Send `frame` through the outgoing-frame faults; `feedback_cycle` is the SYNC cycle a
    /// feedback frame answers.
    fn emit(&mut self, frame: CanFrame, feedback_cycle: Option<u32>) {
        match self.faults.outgoing(frame, feedback_cycle) {
            Outgoing::Now(frames) => self.out.extend(frames),
            Outgoing::Delayed(f) => {
                let due = self.now_ns + (self.faults.config().delay_ms * MS) as u64;
                self.delayed.push((due, f));
            }
        }
    }

    /// Outputs to 0 V and `Fault`, latched until the next enable; logged once.
    fn trip(&mut self, kind: &'static str, detail: String) {
        let first = !self.watchdog_tripped;
        self.watchdog_tripped = true;
        self.state = NodeState::Fault;
        self.drop_command();
        if first {
            self.event(kind, detail);
            self.record_truth();
            self.push_heartbeat();
        }
    }

    /// On a trip or an e-stop: the command is void (kept, and still driving, under the
    /// deliberately wrong `flag_but_keep_driving`).
    fn drop_command(&mut self) {
        if !self.faults.config().flag_but_keep_driving {
            self.command = Drive::zero();
        }
    }

    /// Integrate the plant up to node time `target_ns`, running the command watchdog and the
    /// heartbeat schedule on the way at the sub-steps' ends: from one timer to the next in one
    /// exact step where the plant can take it, sub-step by sub-step where it cannot.
    pub fn advance_to(&mut self, target_ns: u64) {
        if self.now_ns >= target_ns {
            self.release_delayed();
            return;
        }
        let mut substepped = false;
        while self.now_ns < target_ns {
            let span_end = self.next_timer_ns(target_ns);
            let exact = self.plant.advance_exact(
                self.now_ns,
                span_end - self.now_ns,
                self.timing.substep_ns,
                self.output_volts(),
            );
            if let Some(step) = exact {
                self.steps.exact_steps += 1;
                self.stepped(step, span_end);
                continue;
            }
            substepped = true;
            while self.now_ns < span_end {
                let h_ns = self.timing.substep_ns.min(span_end - self.now_ns);
                let step = self.plant.advance(self.now_ns, h_ns, self.output_volts());
                self.steps.substeps += 1;
                self.stepped(step, self.now_ns + h_ns);
            }
        }
        if substepped {
            self.steps.substepped_periods += 1;
        } else {
            self.steps.exact_periods += 1;
        }
        self.release_delayed();
    }

    /// The plant has stepped to `now_ns`: its flags, then the timers due there.
    fn stepped(&mut self, step: Advanced, now_ns: u64) {
        self.saturated_since_sync |= step.saturated;
        self.saturated_since_heartbeat |= step.saturated;
        self.now_ns = now_ns;
        self.check_watchdog();
        if self.now_ns >= self.next_heartbeat_ns {
            self.push_heartbeat();
            self.next_heartbeat_ns += self.timing.heartbeat_ns;
        }
        self.profile_timers();
    }

    /// The profile's own timers at the present node time.
    fn profile_timers(&mut self) {
        if self
            .wire
            .next_due_ns()
            .is_some_and(|due| due <= self.now_ns)
        {
            if let Some(input) = self.wire.on_time(self.now_ns) {
                self.handle(input);
            }
            self.emit_replies();
        }
    }

    /// The first sub-step end, at most `target_ns`, at which the heartbeat or the watchdog
    /// fires: nothing but the plant changes before it.
    fn next_timer_ns(&self, target_ns: u64) -> u64 {
        let sub = self.timing.substep_ns;
        let first_end_at_or_after =
            |due: u64| self.now_ns + due.saturating_sub(self.now_ns).div_ceil(sub).max(1) * sub;
        let mut end = target_ns.min(first_end_at_or_after(self.next_heartbeat_ns));
        if self.watchdog_armed() {
            end = end.min(first_end_at_or_after(
                self.last_command_ns + self.timing.watchdog_ns,
            ));
        }
        if let Some(due) = self.wire.next_due_ns() {
            end = end.min(first_end_at_or_after(due));
        }
        end
    }

    fn watchdog_armed(&self) -> bool {
        self.state == NodeState::Operational
            && !self.watchdog_tripped
            && !self.faults.config().ignore_watchdog
    }

    fn check_watchdog(&mut self) {
        if self.watchdog_armed()
            && self.now_ns.saturating_sub(self.last_command_ns) >= self.timing.watchdog_ns
        {
            let ms = (self.now_ns - self.last_command_ns) as f64 / MS;
            self.trip(
                "watchdog_tripped",
                format!("no valid command for {ms:.1} ms: outputs at 0 V"),
            );
        }
    }

    /// The delayed frames that are due, in the order they were held. Called after every
    /// frame and tick, so it allocates nothing (nearly always there are none).
    fn release_delayed(&mut self) {
        let now = self.now_ns;
        self.out.extend(
            self.delayed
                .extract_if(.., |(t, _)| *t <= now)
                .map(|(_, f)| f),
        );
    }

    /// Real-time mode: time has moved on to `now_ns`; lock-step mode: only releases frames
    /// (time moves with SYNC there). Returns the frames to send.
    pub fn on_tick(&mut self, now_ns: u64) -> Vec<CanFrame> {
        if self.timing.mode == Mode::Realtime {
            self.advance_to(now_ns);
        } else {
            self.release_delayed();
        }
        std::mem::take(&mut self.out)
    }

    /// Lock-step only: the controller has been silent on the wall clock for longer than
    /// `peer_silence_ms` (its process died): outputs to 0 V as on a watchdog trip.
    pub fn controller_silent(&mut self, silent_ms: f64) -> Vec<CanFrame> {
        if self.state == NodeState::Operational && !self.faults.config().ignore_watchdog {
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
            next = next.min(self.last_command_ns + self.timing.watchdog_ns);
        }
        for (t, _) in &self.delayed {
            next = next.min(*t);
        }
        if let Some(due) = self.wire.next_due_ns() {
            next = next.min(due);
        }
        next.max(self.now_ns)
    }

    /// One received frame at node time `now_ns` (used in real-time mode; in lock-step the
    /// node's own time, moved by SYNC, is used). Returns the frames to send.
    pub fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) -> Vec<CanFrame> {
        if self.timing.mode == Mode::Realtime {
            self.advance_to(now_ns);
        }
        let now = self.now_ns;
        if let Some(input) = self.wire.receive(frame, now) {
            self.handle(input);
        }
        self.emit_replies();
        std::mem::take(&mut self.out)
    }

    fn ignore(&mut self, reason: &str) {
        *self.ignored.entry(reason.to_owned()).or_default() += 1;
    }

    fn handle(&mut self, input: DaqInput) {
        match input {
            DaqInput::Sync { cycle } => self.on_sync(cycle),
            DaqInput::Command(c) => self.on_command(c),
            DaqInput::Control {
                request,
                watchdog_ms,
            } => self.on_control(request, watchdog_ms),
            DaqInput::EStop { source, reason } => {
                if self.faults.config().ignore_estop {
                    self.ignore("estop_ignored_by_fault_injection");
                    return;
                }
                let first = !self.estop_latched;
                self.estop_latched = true;
                self.state = NodeState::Fault;
                self.drop_command();
                if first {
                    self.event(
                        "estop_latched",
                        format!("e-stop from node {source} ({reason:?}): outputs at 0 V"),
                    );
                    self.record_truth();
                    self.push_heartbeat();
                }
            }
            DaqInput::Foreign { reason } => self.ignore(reason),
            DaqInput::ErrorOutputs {
                kind,
                detail,
                volts,
            } => {
                let held = self.output_volts();
                self.error_volts = [0, 1].map(|i| volts[i].unwrap_or(held[i]));
                if self.watchdog_tripped {
                    // Already off by the watchdog: the error is logged all the same.
                    self.event(kind, detail);
                    self.record_truth();
                } else {
                    self.trip(kind, detail);
                }
            }
        }
    }

    fn on_command(&mut self, c: Drive) {
        if self.state != NodeState::Operational {
            self.ignore("command_while_not_operational");
        } else if self.command_seen_this_cycle && (c.enable || c.volts != [0.0, 0.0]) {
            // One driving command per SYNC: a second one is a replay or a foreign sender. A
            // stop (disabled, 0 V) is always obeyed.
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

    fn on_control(&mut self, request: ControlRequest, watchdog_ms: Option<u16>) {
        if let Some(ms) = watchdog_ms {
            self.timing.watchdog_ns = u64::from(ms) * 1_000_000;
        }
        match request {
            ControlRequest::Enable => {
                let was = (self.watchdog_tripped, self.estop_latched);
                self.watchdog_tripped = false;
                self.estop_latched = false;
                self.state = NodeState::Operational;
                self.command = Drive::zero();
                self.error_volts = [0.0; 2];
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
                self.command = Drive::zero();
                self.error_volts = [0.0; 2];
                self.event("disabled", "outputs disabled".into());
            }
            ControlRequest::None => {}
        }
        // Answer at once, so the controller sees the new state without waiting.
        self.push_heartbeat();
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
        if self.timing.mode == Mode::Lockstep {
            self.advance_to((ext - base) * self.timing.period_ns);
        }
        let cycle = (ext - base) as u32;
        let readings = self.plant.encoder_counts();
        let mut counts = [0i16; 2];
        let mut positions = [0i32; 2];
        for (i, c) in counts.iter_mut().enumerate() {
            let raw = i32::from(readings[i].counts);
            let faulted = self.faults.encoder(i, cycle, raw, &mut self.frozen);
            let wire = faulted.clamp(i32::from(i16::MIN), i32::from(i16::MAX));
            self.encoder_range |= readings[i].clamped || wire != faulted;
            *c = wire as i16;
            positions[i] = faulted;
        }
        let report = FeedbackReport {
            sync_cycle: cycle16,
            time_ns: self.now_ns,
            counts,
            positions,
            encoder_fault: [0, 1].map(|i| self.faults.encoder_fault_active(i, cycle)),
            at_stop: self.plant.at_stop(),
            saturating: self.saturated_since_sync,
            output_disabled: !self.output_enabled(),
            tripped: self.watchdog_tripped || self.estop_latched,
        };
        self.record_truth_with(counts);
        self.saturated_since_sync = false;
        self.command_seen_this_cycle = false;
        let mut decided = None;
        self.emit_profile_frames(Some(cycle), |w, out| decided = w.feedback(&report, out));
        if let Some(input) = decided {
            self.handle(input);
        }
    }

    fn record_truth(&mut self) {
        let counts = self.plant.encoder_counts().map(|r| r.counts);
        self.record_truth_with(counts);
    }

    fn record_truth_with(&mut self, counts: [i16; 2]) {
        if !self.keep_truth {
            return;
        }
        let enabled = self.output_enabled();
        let driven = self.outputs_driven();
        let plant = self.plant.truth();
        // Not driven, the outputs hold their error values (0 V but after a profile's error).
        let held = driven || self.error_volts != [0.0; 2];
        let when_driven = |v: [f64; 2]| if held { v.to_vec() } else { vec![0.0, 0.0] };
        let rec = TruthRecord {
            time_s: self.now_ns as f64 / 1e9,
            cycle: self
                .last_cycle
                .map_or(0, |c| c - self.cycle_base.unwrap_or(c)),
            theta_rad: plant.theta_rad.to_vec(),
            omega_rad_s: plant.omega_rad_s.to_vec(),
            command_v: self.output_volts().to_vec(),
            applied_v: when_driven(plant.applied_v),
            effective_v: when_driven(plant.effective_v),
            disturbance_v: plant.disturbance_v.to_vec(),
            counts: counts.iter().map(|&c| i32::from(c)).collect(),
            output_enabled: enabled,
            watchdog_tripped: self.watchdog_tripped,
            estop_latched: self.estop_latched,
            at_stop: plant.at_stop.to_vec(),
            saturated: self.saturated_since_sync,
            rejected_frames: self.rejected_total(),
            last_command_s: self.last_command_ns as f64 / 1e9,
        };
        self.truth.push(rec);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{EncoderReading, PlantTruth};
    use crate::profile::NativeWire;
    use protocol::messages::NodeControl;
    use protocol::{encode, Message, Sync};

    /// A plant that only records the voltages it was given, per sub-step.
    #[derive(Default)]
    struct VoltsRecorder {
        volts: Vec<(u64, [f64; 2])>,
    }

    impl Plant for VoltsRecorder {
        fn advance(&mut self, from_ns: u64, _dt_ns: u64, volts: [f64; 2]) -> Advanced {
            self.volts.push((from_ns, volts));
            Advanced::default()
        }
        fn encoder_counts(&self) -> [EncoderReading; 2] {
            [EncoderReading {
                counts: 0,
                clamped: false,
            }; 2]
        }
        fn at_stop(&self) -> [bool; 2] {
            [false; 2]
        }
        fn truth(&self) -> PlantTruth {
            PlantTruth {
                theta_rad: [0.0; 2],
                omega_rad_s: [0.0; 2],
                applied_v: [0.0; 2],
                effective_v: [0.0; 2],
                disturbance_v: [0.0; 2],
                at_stop: [false; 2],
            }
        }
        fn describe(&self) -> String {
            "a voltage recorder".into()
        }
    }

    #[test]
    fn the_state_machine_drives_any_plant_and_the_watchdog_takes_the_voltage_off_it() {
        let timing = DaqTiming {
            mode: Mode::Lockstep,
            period_ns: 1_000_000,
            substep_ns: 500_000,
            watchdog_ns: 5_000_000,
            heartbeat_ns: 100_000_000,
        };
        let faults = FaultConfig::default();
        let wire = NativeWire::new(&faults);
        let mut n = DaqNode::with_parts(timing, faults, VoltsRecorder::default(), wire);
        n.startup();
        let enable = Message::NodeControl(NodeControl {
            request: ControlRequest::Enable,
            watchdog_ms: 0,
        });
        n.on_frame(&encode(&Message::Sync(Sync { cycle: 0 }), 0), 0);
        n.on_frame(&encode(&enable, 0), 0);
        n.on_frame(
            &encode(
                &Message::Command(protocol::Command::from_volts(true, [1.5, -2.0])),
                0,
            ),
            0,
        );
        // Silence from here: the command holds for the 5 ms watchdog, then 0 V.
        for k in 1..=10u16 {
            n.on_frame(&encode(&Message::Sync(Sync { cycle: k }), k as u8), 0);
        }
        assert_eq!(n.state(), NodeState::Fault);
        let volts = &n.plant().volts;
        assert_eq!(volts.len(), 20, "two sub-steps per period");
        for &(t, v) in volts {
            let expected = if t < 5_000_000 { [1.5, -2.0] } else { [0.0; 2] };
            assert_eq!(v, expected, "at {t} ns");
        }
    }
}
