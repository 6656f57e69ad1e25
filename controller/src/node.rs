//! The controller as one sans-IO node: received frames and the time in, as values; frames to
//! send, the cycle record, events and the run's outcome out. The real-time loop, the lock-step
//! loop, `hil resim`, `hil bench` and the in-process runs all drive this node, so what the
//! controller does with a frame is decided in one place.
//!
//! A run goes through four phases: wait for the DAQ to be heard, enable it and wait for it to
//! be operational, the control cycles (SYNC, wait for the measurement, compute, command), and
//! the end (a clean finish or a safety stop, both leaving the outputs at 0 V). The DAQ's wire
//! protocol is a [`DaqProfile`]; the control law, estimator and supervisor are the
//! [`ControllerCore`].

use crate::config::{ControllerConfig, Mode};
use crate::core::{ControllerCore, CycleOutput, Stop};
use crate::daq::{ControllerHealth, DaqInput, DaqProfile, NativeProfile};
use crate::error::ConfigError;
use crate::gain_change::{self, GainChange, GainRefused, GAIN_CHANGED};
use crate::record::CycleRecord;
use crate::schedule::{Lateness, LatenessHistogram, OverrunPolicy, Schedule, Skip, CYCLES_SKIPPED};
use protocol::can_error::ErrorClass;
use protocol::{CanFrame, EStopReason};
use serde::Serialize;
use std::collections::BTreeMap;

/// What the driving loop should do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Receive frames (each through [`ControllerNode::on_frame`]) until this monotonic time,
    /// then call [`ControllerNode::on_time`].
    Listen { until_ns: u64 },
    /// Real time: sleep precisely until this time (frames wait in the queue), then call
    /// [`ControllerNode::on_time`]; it sends the next SYNC.
    Sleep { until_ns: u64 },
    /// The run is over: see [`ControllerNode::outcome`].
    Done,
}

impl Wake {
    /// The time the loop is to call back at; none when the run is over.
    pub fn until_ns(self) -> Option<u64> {
        match self {
            Wake::Listen { until_ns } | Wake::Sleep { until_ns } => Some(until_ns),
            Wake::Done => None,
        }
    }
}

/// A lifecycle or safety event, for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeEvent {
    /// Nominal run time, s.
    pub t_s: f64,
    pub kind: &'static str,
    pub detail: String,
}

/// What one call produced. The loop sends `frames` in order, logs `events`, and when
/// `cycle_done` is set calls [`ControllerNode::cycle_sent`] once the frames are out.
#[derive(Debug, Default)]
pub struct Effects {
    pub frames: Vec<CanFrame>,
    pub events: Vec<NodeEvent>,
    pub cycle_done: bool,
}

impl Effects {
    pub fn clear(&mut self) {
        self.frames.clear();
        self.events.clear();
        self.cycle_done = false;
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Every cycle ran; the DAQ was disabled at 0 V.
    Finished,
    /// The supervisor (or the DAQ) stopped the run; 0 V and an e-stop were sent.
    SafetyStop { cycle: u64, stop: Stop },
    /// The operator asked for a stop (a signal); 0 V and an e-stop were sent.
    Interrupted { cycle: u64, signal: i32 },
    /// The DAQ was never heard within the start-up time.
    NoDaq { waited_ms: f64 },
    /// The DAQ did not become operational within `waited_s` of the enable; outputs off and a
    /// disable were sent.
    NotEnabled { waited_s: f64 },
    /// The DAQ cannot be used as configured (its profile says why); outputs off and the DAQ
    /// stopped.
    Refused { detail: String },
    /// The run could not go on (the bus failed); 0 V and an e-stop were tried.
    Aborted { cycle: u64, detail: String },
    /// The bus is lost to this controller (bus-off, or sending failed for longer than the
    /// stale-feedback limit): 0 V and an e-stop were tried, but nothing may reach the DAQ.
    BusLost { cycle: u64, detail: String },
}

/// What the error line of a lost bus says: no frame can leave, so the stop is the DAQ's.
pub const BUS_LOST_CONSEQUENCE: &str = "the DAQ's watchdog is now what stops the motors";

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Outcome::Finished => write!(f, "finished"),
            Outcome::SafetyStop { cycle, stop } => write!(
                f,
                "safety stop at cycle {cycle}: {} (0 V and e-stop sent)",
                stop.detail
            ),
            Outcome::Interrupted { cycle, signal } => write!(
                f,
                "interrupted by signal {signal} at cycle {cycle} (0 V and e-stop sent)"
            ),
            Outcome::NoDaq { waited_ms } => {
                write!(f, "no heartbeat from the DAQ within {waited_ms} ms")
            }
            Outcome::NotEnabled { waited_s } => write!(
                f,
                "the DAQ did not become operational within {waited_s} s of the enable request"
            ),
            Outcome::Refused { detail } => write!(f, "{detail} (0 V and stop sent)"),
            Outcome::Aborted { cycle, detail } => write!(
                f,
                "aborted at cycle {cycle}: {detail} (0 V and e-stop tried)"
            ),
            Outcome::BusLost { cycle, detail } => write!(
                f,
                "bus lost at cycle {cycle}: {detail}; {BUS_LOST_CONSEQUENCE} (0 V and e-stop tried)"
            ),
        }
    }
}

/// Counts of a finished (or stopped) run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RunSummary {
    /// Control cycles run (SYNC, measurement, command); skipped ones are not among them.
    pub cycles: u64,
    /// Real time: slots of the schedule skipped after overruns (`--overrun skip`), each also
    /// counted in `deadline_misses`.
    pub cycles_skipped: u64,
    /// Real time: how late the loop woke for each SYNC against the deadline it slept toward,
    /// µs (a timer's wake-up latency, as cyclictest measures it: a stall is one late wake-up).
    pub wake_late_us: Option<Lateness>,
    /// Real time: the change in that lateness from one wake-up to the next, µs (the period
    /// jitter between consecutive wake-ups, as a timer's is taken).
    pub wake_jitter_us: Option<Lateness>,
    pub feedback_received: u64,
    pub feedback_missing: u64,
    /// Feedback that never came: cycles without feedback less those whose feedback came late.
    pub feedback_lost: u64,
    /// Valid feedback frames not for the current cycle (late, or replayed).
    pub stale_echo: u64,
    pub rejected: BTreeMap<String, u64>,
    pub lost_by_id: BTreeMap<u16, u64>,
    pub deadline_misses: u64,
    pub frames_sent: u64,
    /// The transport's own counts: retries after a full queue, frames given up on.
    pub transport: TransportStats,
    pub stop: Option<String>,
}

/// Send-side counts of the transport, as the bus keeps them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TransportStats {
    pub retries: u64,
    pub dropped: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Idle,
    AwaitDaq {
        until_ns: u64,
    },
    Enabling {
        until_ns: u64,
    },
    /// Waiting to send SYNC of cycle `next` at `at_ns`.
    BetweenCycles {
        at_ns: u64,
    },
    /// SYNC sent; the measurement may come until `deadline_ns`.
    AwaitMeasurement {
        deadline_ns: u64,
    },
    /// The command of the cycle is computed; waiting for [`ControllerNode::cycle_sent`].
    Sending,
    Done,
}

/// The controller node over a DAQ profile (the native protocol by default).
#[derive(Debug)]
pub struct ControllerNode<P: DaqProfile = NativeProfile> {
    core: ControllerCore,
    profile: P,
    phase: Phase,
    outcome: Option<Outcome>,
    period_ns: u64,
    feedback_wait_ns: u64,
    heartbeat_every: u64,
    realtime: bool,
    /// What real time does with the slots a stall passed over.
    overrun: OverrunPolicy,
    /// Each wake-up's lateness against the deadline slept toward, and its change from the
    /// wake-up before (real time).
    wake_lateness: LatenessHistogram,
    wake_jitter: LatenessHistogram,
    last_wake_late_ns: Option<u64>,
    /// Monotonic time of cycle 0's SYNC (real time).
    start_ns: u64,
    /// The cycle being run (or next to run).
    cycle: u64,
    sync_ns: u64,
    last_sync_ns: Option<u64>,
    feedback_ns: Option<u64>,
    compute_ns: u64,
    measurement: Option<[i32; 2]>,
    saturating: bool,
    out: CycleOutput,
    summary: RunSummary,
    /// Frames received since the control cycles started (the record's frame counter).
    frames_received: u64,
    /// Monotonic time of the first of the sends failing in a row.
    send_failing_since_ns: Option<u64>,
    /// The bus has said error-passive and not yet error-active again.
    error_passive: bool,
    /// The profile's notes, on their way to the events.
    notes: Vec<(&'static str, String)>,
    /// Gain changes asked for, applied at the next SYNC.
    pending_gains: Vec<(String, f64)>,
}

impl ControllerNode<NativeProfile> {
    /// A node speaking the native pantograph protocol.
    pub fn native(cfg: ControllerConfig) -> Result<Self, ConfigError> {
        Self::new(cfg, NativeProfile::new())
    }
}

impl<P: DaqProfile> ControllerNode<P> {
    pub fn new(cfg: ControllerConfig, mut profile: P) -> Result<Self, ConfigError> {
        let core = ControllerCore::new(cfg)?;
        let cfg = core.config();
        profile.set_lockstep(cfg.mode == Mode::Lockstep);
        let period_ns = (cfg.period_ms * 1e6).round() as u64;
        let feedback_wait_ns = match cfg.mode {
            // Feedback not in by half a period is lost (protocol/README.md).
            Mode::Realtime => period_ns / 2,
            Mode::Lockstep => (cfg.safety.lockstep_feedback_timeout_ms * 1e6) as u64,
        };
        Ok(Self {
            heartbeat_every: (profile.heartbeat_period_ns() / period_ns).max(1),
            realtime: cfg.mode == Mode::Realtime,
            overrun: cfg.overrun,
            wake_lateness: LatenessHistogram::default(),
            wake_jitter: LatenessHistogram::default(),
            last_wake_late_ns: None,
            core,
            profile,
            phase: Phase::Idle,
            outcome: None,
            period_ns,
            feedback_wait_ns,
            start_ns: 0,
            cycle: 0,
            sync_ns: 0,
            last_sync_ns: None,
            feedback_ns: None,
            compute_ns: 0,
            measurement: None,
            saturating: false,
            out: CycleOutput::default(),
            summary: RunSummary::default(),
            frames_received: 0,
            send_failing_since_ns: None,
            error_passive: false,
            notes: Vec::new(),
            pending_gains: Vec::new(),
        })
    }

    pub fn profile(&self) -> &P {
        &self.profile
    }

    /// The cycle being run, or next to run.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    pub fn outcome(&self) -> Option<&Outcome> {
        self.outcome.as_ref()
    }

    /// The run's counts so far, the profile's receive statistics included.
    pub fn summary(&self) -> RunSummary {
        let mut s = self.summary.clone();
        let stats = self.profile.stats();
        s.feedback_lost = s
            .feedback_missing
            .saturating_sub(stats.rejected_for("stale"));
        s.wake_late_us = self.wake_lateness.lateness();
        s.wake_jitter_us = self.wake_jitter.lateness();
        s.rejected = stats.rejected;
        s.lost_by_id = stats.lost_by_id;
        s
    }

    fn t_s(&self) -> f64 {
        self.cycle as f64 * self.core.config().period_s()
    }

    /// Let the profile write frames, counted as sent; its notes become events.
    fn emit<R>(&mut self, fx: &mut Effects, f: impl FnOnce(&mut P, &mut Vec<CanFrame>) -> R) -> R {
        let before = fx.frames.len();
        let r = f(&mut self.profile, &mut fx.frames);
        self.summary.frames_sent += (fx.frames.len() - before) as u64;
        self.notes.clear();
        self.profile.take_notes(&mut self.notes);
        let t_s = self.t_s();
        fx.events
            .extend(
                self.notes
                    .drain(..)
                    .map(|(kind, detail)| NodeEvent { t_s, kind, detail }),
            );
        r
    }

    fn end(&mut self, outcome: Outcome, fx: &mut Effects) {
        if outcome != Outcome::Finished {
            let detail = outcome.to_string();
            let slots_done = self.summary.cycles + self.summary.cycles_skipped;
            fx.events.push(NodeEvent {
                t_s: slots_done as f64 * self.core.config().period_s(),
                kind: "stopped",
                detail: detail.clone(),
            });
            self.summary.stop = Some(detail);
        }
        self.phase = Phase::Done;
        self.outcome = Some(outcome);
    }

    /// Start-up at `now_ns`: the first frames go out, then the DAQ must be heard.
    pub fn start(&mut self, now_ns: u64, fx: &mut Effects) {
        debug_assert_eq!(self.phase, Phase::Idle, "start once");
        self.emit(fx, |p, out| p.hello(now_ns, out));
        let ms = self.core.config().safety.startup_timeout_ms;
        self.phase = Phase::AwaitDaq {
            until_ns: now_ns + (ms * 1e6) as u64,
        };
    }

    /// What the loop should do next.
    pub fn wake(&self) -> Wake {
        match self.phase {
            Phase::Idle | Phase::Sending => Wake::Listen { until_ns: 0 },
            Phase::AwaitDaq { until_ns } | Phase::Enabling { until_ns } => Wake::Listen {
                until_ns: self
                    .profile
                    .next_deadline_ns()
                    .map_or(until_ns, |t| t.min(until_ns)),
            },
            Phase::AwaitMeasurement { deadline_ns } => Wake::Listen {
                until_ns: deadline_ns,
            },
            Phase::BetweenCycles { at_ns } => Wake::Sleep { until_ns: at_ns },
            Phase::Done => Wake::Done,
        }
    }

    /// A frame received at `now_ns`.
    pub fn on_frame(&mut self, now_ns: u64, frame: &CanFrame, fx: &mut Effects) {
        let waiting = matches!(self.phase, Phase::AwaitMeasurement { .. });
        let running = waiting || matches!(self.phase, Phase::BetweenCycles { .. });
        let cycle = waiting.then_some(self.cycle);
        // Counted from the first cycle on: what came before follows the wall clock (heartbeats
        // while the processes start), and lock-step records stay deterministic.
        self.frames_received += u64::from(running);
        let input = self.emit(fx, |p, out| p.receive(now_ns, frame, cycle, out));
        self.act(now_ns, input, fx);
    }

    /// What the DAQ said, acted on.
    fn act(&mut self, now_ns: u64, input: DaqInput, fx: &mut Effects) {
        let waiting = matches!(self.phase, Phase::AwaitMeasurement { .. });
        let running = waiting || matches!(self.phase, Phase::BetweenCycles { .. });
        match (self.phase, input) {
            (Phase::AwaitDaq { .. } | Phase::Enabling { .. }, DaqInput::Refused(detail)) => {
                self.emit(fx, |p, out| p.finish(out));
                self.end(Outcome::Refused { detail }, fx);
            }
            (Phase::AwaitDaq { .. }, DaqInput::Status(_)) => {
                let wd = self.core.config().safety.daq_watchdog_ms;
                self.emit(fx, |p, out| p.enable(wd, out));
                self.phase = Phase::Enabling {
                    until_ns: now_ns + self.profile.enable_timeout_ns(),
                };
            }
            (Phase::Enabling { .. }, DaqInput::Status(s)) if s.operational => {
                let c = self.core.config();
                fx.events.push(NodeEvent {
                    t_s: 0.0,
                    kind: "started",
                    detail: format!(
                        "{} on the {} DAQ profile, {:?}, error angle {:?}",
                        c.law.label(),
                        self.profile.name(),
                        c.mode,
                        c.error_angle
                    ),
                });
                self.start_ns = now_ns + self.period_ns;
                self.phase = Phase::BetweenCycles {
                    at_ns: if self.realtime { self.start_ns } else { now_ns },
                };
                if self.core.config().cycles() == 0 {
                    // A run shorter than one period: nothing to drive.
                    self.finish(fx);
                }
            }
            (Phase::AwaitMeasurement { .. }, DaqInput::Measurement(m)) => {
                self.measurement = Some(m);
                self.feedback_ns = Some(now_ns);
                self.compute(now_ns, fx);
            }
            (Phase::AwaitMeasurement { .. }, DaqInput::StaleMeasurement) => {
                self.summary.stale_echo += 1
            }
            // The DAQ's word counts whenever cycles run (a driver may read between cycles);
            // the supervisor in the core decides.
            (_, DaqInput::Status(s)) if running => {
                let t = self.t_s();
                self.core.on_daq_status(t, &s);
            }
            (_, DaqInput::Fault(detail) | DaqInput::Refused(detail)) if running => {
                self.core.on_daq_fault(detail)
            }
            _ => {}
        }
    }

    /// The time is `now_ns`: whatever was due happens (a time-out, the next SYNC).
    pub fn on_time(&mut self, now_ns: u64, fx: &mut Effects) {
        if !matches!(self.phase, Phase::Idle | Phase::Done) {
            let input = self.emit(fx, |p, out| p.poll(now_ns, out));
            self.act(now_ns, input, fx);
        }
        match self.phase {
            Phase::AwaitDaq { until_ns } if now_ns >= until_ns => {
                // A profile may have half started the DAQ (a CANopen reset, some SDO writes):
                // outputs off and stopped, to be sure.
                self.emit(fx, |p, out| p.finish(out));
                let waited_ms = self.core.config().safety.startup_timeout_ms;
                self.end(Outcome::NoDaq { waited_ms }, fx);
            }
            Phase::Enabling { until_ns } if now_ns >= until_ns => {
                // The enable may still take effect: outputs off and disabled, to be sure.
                self.emit(fx, |p, out| p.finish(out));
                let waited_s = self.profile.enable_timeout_ns() as f64 / 1e9;
                self.end(Outcome::NotEnabled { waited_s }, fx);
            }
            Phase::BetweenCycles { at_ns } if now_ns >= at_ns => {
                if self.realtime {
                    let late = now_ns - at_ns;
                    self.wake_lateness.record(late);
                    if let Some(before) = self.last_wake_late_ns.replace(late) {
                        self.wake_jitter.record(late.abs_diff(before));
                    }
                }
                if !self.slot_due(now_ns, fx) {
                    return;
                }
                self.apply_gains(fx);
                let k = self.cycle;
                self.emit(fx, |p, out| p.sync(k, out));
                self.sync_ns = now_ns;
                self.measurement = None;
                self.feedback_ns = None;
                self.phase = Phase::AwaitMeasurement {
                    deadline_ns: now_ns + self.feedback_wait_ns,
                };
            }
            Phase::AwaitMeasurement { deadline_ns } if now_ns >= deadline_ns => {
                self.compute(now_ns, fx);
            }
            _ => {}
        }
    }

    /// The real-time grid: slot k's SYNC at `start_ns + k · period`.
    fn schedule(&self) -> Schedule {
        Schedule {
            start_ns: self.start_ns,
            period_ns: self.period_ns,
        }
    }

    /// Whether the current slot's SYNC goes out at `now_ns`, the policy having skipped the
    /// slots a stall passed over (then it may be the next slot's, still ahead: the loop
    /// sleeps again, or the run's time may be over).
    fn slot_due(&mut self, now_ns: u64, fx: &mut Effects) -> bool {
        if !self.realtime {
            return true;
        }
        let slot = self.schedule().next_slot(self.overrun, self.cycle, now_ns);
        if slot.skipped > 0 {
            self.skip_to(slot.cycle, fx);
        }
        slot.due_ns <= now_ns && matches!(self.phase, Phase::BetweenCycles { .. })
    }

    /// Real time, between cycles: skip the slots up to `cycle` (counted as missed, logged as
    /// a `cycles_skipped` event), so that the next SYNC is `cycle`'s, on its own time. The live
    /// loop's policy calls it; `hil resim` calls it where the log says the run skipped. A
    /// skip past the run's last slot finishes the run.
    pub fn skip_to(&mut self, cycle: u64, fx: &mut Effects) {
        if !matches!(self.phase, Phase::BetweenCycles { .. }) || cycle <= self.cycle {
            return;
        }
        let end = self.core.config().cycles();
        let to = cycle.min(end);
        let skip = Skip {
            from: self.cycle,
            count: to - self.cycle,
        };
        self.core.skip_periods(skip.count);
        self.summary.cycles_skipped += skip.count;
        self.summary.deadline_misses += skip.count;
        // The DAQ still hears the controller's heartbeat when its turn fell in the skip.
        if to / self.heartbeat_every > skip.from / self.heartbeat_every {
            let health = ControllerHealth {
                saturating: std::mem::take(&mut self.saturating),
                stopping: false,
            };
            self.emit(fx, |p, out| p.heartbeat(health, out));
        }
        self.cycle = to;
        fx.events.push(NodeEvent {
            t_s: self.t_s(),
            kind: CYCLES_SKIPPED,
            detail: skip.detail(self.core.config().period_s()),
        });
        if to == end {
            self.finish(fx);
        } else {
            self.phase = Phase::BetweenCycles {
                at_ns: self.schedule().due_ns(to),
            };
        }
    }

    /// Set the overrun policy (`hil resim` runs catch-up and replays the logged skips).
    pub fn set_overrun(&mut self, policy: OverrunPolicy) {
        self.overrun = policy;
    }

    /// Change one gain of the running law (its dotted name, as in the config) from the next
    /// cycle boundary on: it applies from the next SYNC's cycle, reported then as a
    /// `gain_changed` event with that cycle and the exact value. Checked now against the
    /// config's bounds.
    pub fn set_gain(&mut self, name: &str, value: f64) -> Result<(), GainRefused> {
        if self.phase == Phase::Done {
            return Err(GainRefused::RunOver);
        }
        gain_change::check(self.core.config(), name, value)?;
        self.pending_gains.push((name.to_owned(), value));
        Ok(())
    }

    fn apply_gains(&mut self, fx: &mut Effects) {
        for (name, value) in std::mem::take(&mut self.pending_gains) {
            let cfg = self.core.config();
            let was = cfg.gains.get(&name).expect("checked when asked");
            let gains = gain_change::check(cfg, &name, value).expect("checked when asked");
            self.core.retune(gains);
            let change = GainChange {
                cycle: self.cycle,
                name,
                value,
            };
            fx.events.push(NodeEvent {
                t_s: self.t_s(),
                kind: GAIN_CHANGED,
                detail: change.detail(was),
            });
        }
    }

    /// A clean end: outputs off, the DAQ disabled (no fault latched).
    fn finish(&mut self, fx: &mut Effects) {
        self.emit(fx, |p, out| p.finish(out));
        let d = self.core.config().duration_s;
        fx.events.push(NodeEvent {
            t_s: d,
            kind: "finished",
            detail: match self.summary.cycles_skipped {
                0 => format!("{} cycles", self.summary.cycles),
                n => format!("{} cycles, {n} skipped after overruns", self.summary.cycles),
            },
        });
        self.end(Outcome::Finished, fx);
    }

    /// The run cannot go on (the bus failed, whatever the phase, the end included): 0 V and
    /// an e-stop are emitted again, for the loop to try frame by frame.
    pub fn abort(&mut self, detail: String, fx: &mut Effects) {
        fx.frames.clear();
        self.emit(fx, |p, out| p.safe_stop(EStopReason::InternalFault, out));
        if self.phase != Phase::Done {
            let cycle = self.cycle;
            self.end(Outcome::Aborted { cycle, detail }, fx);
        }
    }

    /// A CAN error frame, decoded. A bus-off ends the run at once, not at the next cycle: no
    /// frame leaves a bus-off controller, so waiting would only hide it. Error-passive (and
    /// the return to error-active) is a warning in the log: frames still flow.
    pub fn on_bus_error(&mut self, classes: &[ErrorClass], fx: &mut Effects) {
        if classes.contains(&ErrorClass::BusOff) {
            self.lose_bus("the CAN controller is bus-off".into(), fx);
            return;
        }
        let t_s = self.t_s();
        let passive = ErrorClass::passive_after(self.error_passive, classes);
        if passive && !self.error_passive {
            fx.events.push(NodeEvent {
                t_s,
                kind: "bus_error_passive",
                detail:
                    "the CAN controller is error-passive: frames still flow, the bus is failing"
                        .into(),
            });
        } else if !passive && self.error_passive {
            fx.events.push(NodeEvent {
                t_s,
                kind: "bus_error_active",
                detail: "the CAN controller is no longer error-passive".into(),
            });
        }
        self.error_passive = passive;
    }

    /// A frame could not be sent at `now_ns` (the transmit queue stayed full; the transport
    /// counts it as dropped). Tolerated for as long as the supervisor tolerates missing
    /// feedback, then the bus counts as lost. True when the run ends here: the loop then
    /// drops the rest of what it was sending for the stop's frames.
    pub fn on_send_failed(&mut self, now_ns: u64, fx: &mut Effects) -> bool {
        if self.phase == Phase::Done {
            return false;
        }
        let since = *self.send_failing_since_ns.get_or_insert(now_ns);
        if since == now_ns {
            fx.events.push(NodeEvent {
                t_s: self.t_s(),
                kind: "send_failed",
                detail: "a frame could not be sent (transmit queue full): dropped and counted"
                    .into(),
            });
        }
        let cfg = self.core.config();
        let limit_ns = u64::from(cfg.safety.stale_cycles) * self.period_ns;
        if now_ns - since <= limit_ns {
            return false;
        }
        let detail = format!(
            "sending has failed for {:.1} ms (transmit queue full), longer than the stale-feedback limit of {} cycles ({:.1} ms)",
            (now_ns - since) as f64 / 1e6,
            cfg.safety.stale_cycles,
            limit_ns as f64 / 1e6
        );
        self.lose_bus(detail, fx);
        true
    }

    /// A frame went out: sending works again.
    pub fn on_send_ok(&mut self) {
        self.send_failing_since_ns = None;
    }

    fn lose_bus(&mut self, detail: String, fx: &mut Effects) {
        if self.phase == Phase::Done {
            return;
        }
        fx.frames.clear();
        self.emit(fx, |p, out| p.safe_stop(EStopReason::InternalFault, out));
        let cycle = self.cycle;
        self.end(Outcome::BusLost { cycle, detail }, fx);
    }

    /// The operator asks for a stop (a signal): 0 V and an e-stop at once.
    pub fn request_stop(&mut self, signal: i32, fx: &mut Effects) {
        if self.phase == Phase::Done {
            return;
        }
        self.emit(fx, |p, out| p.safe_stop(EStopReason::Operator, out));
        let cycle = self.cycle;
        self.end(Outcome::Interrupted { cycle, signal }, fx);
    }

    fn compute(&mut self, now_ns: u64, fx: &mut Effects) {
        let k = self.cycle;
        self.compute_ns = now_ns;
        let profile = &self.profile;
        self.core
            .step_into(k, self.measurement, |v| profile.quantise(v), &mut self.out);
        self.saturating |= self.out.record.saturated.iter().any(|&s| s);
        let (enable, volts) = (self.out.enable, self.out.volts);
        self.emit(fx, |p, out| p.command(enable, volts, out));
        self.summary.cycles += 1;
        if self.measurement.is_some() {
            self.summary.feedback_received += 1;
        } else {
            self.summary.feedback_missing += 1;
        }
        self.phase = Phase::Sending;
        fx.cycle_done = true;
    }

    /// The cycle's command went out at `now_ns`: its record is complete (timing included), and
    /// the heartbeat, the next SYNC, the finish or the safety stop follow.
    pub fn cycle_sent(&mut self, now_ns: u64, fx: &mut Effects) -> &CycleRecord {
        debug_assert_eq!(self.phase, Phase::Sending);
        let k = self.cycle;
        let r = &mut self.out.record;
        r.period_ns = self.last_sync_ns.map_or(0, |p| self.sync_ns - p);
        r.sync_to_feedback_ns = self.feedback_ns.map_or(0, |t| t - self.sync_ns);
        r.compute_ns = now_ns.saturating_sub(self.compute_ns);
        r.sync_to_command_ns = now_ns.saturating_sub(self.sync_ns);
        r.deadline_missed = self.realtime && now_ns > self.start_ns + (k + 1) * self.period_ns;
        r.frames_sent = self.summary.frames_sent;
        r.frames_received = self.frames_received;
        r.feedback_missing = self.summary.feedback_missing;
        if r.deadline_missed {
            self.summary.deadline_misses += 1;
        }
        self.last_sync_ns = Some(self.sync_ns);
        if let Some(stop) = self.out.stop.take() {
            self.emit(fx, |p, out| p.safe_stop(stop.reason, out));
            self.end(Outcome::SafetyStop { cycle: k, stop }, fx);
        } else {
            if (k + 1).is_multiple_of(self.heartbeat_every) {
                let health = ControllerHealth {
                    saturating: std::mem::take(&mut self.saturating),
                    stopping: false,
                };
                self.emit(fx, |p, out| p.heartbeat(health, out));
            }
            self.cycle = k + 1;
            if self.cycle >= self.core.config().cycles() {
                self.finish(fx);
            } else {
                let at_ns = if self.realtime {
                    self.schedule().due_ns(self.cycle)
                } else {
                    now_ns
                };
                self.phase = Phase::BetweenCycles { at_ns };
            }
        }
        &self.out.record
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::messages::{FeedbackStatus, Heartbeat, PROTOCOL_VERSION};
    use protocol::{decode, encode, FaultBits, Feedback, Message, NodeId, NodeState};

    fn daq_heartbeat(state: NodeState, alive: u8) -> CanFrame {
        encode(
            &Message::Heartbeat(Heartbeat {
                node: NodeId::Daq,
                state,
                faults: FaultBits::default(),
                rejected_frames: 0,
                protocol_version: PROTOCOL_VERSION,
            }),
            alive,
        )
    }

    fn feedback(cycle: u64, counts: [i16; 2]) -> CanFrame {
        encode(
            &Message::Feedback(Feedback {
                sync_echo: cycle as u8,
                counts,
                status: FeedbackStatus::default(),
            }),
            cycle as u8,
        )
    }

    fn messages(fx: &mut Effects) -> Vec<Message> {
        fx.frames
            .drain(..)
            .map(|f| decode(&f).unwrap().message)
            .collect()
    }

    fn realtime(duration_s: f64) -> ControllerConfig {
        ControllerConfig {
            mode: Mode::Realtime,
            duration_s,
            ..Default::default()
        }
    }

    /// A node through start-up at time 0 (ms = 1e6 ns); the first SYNC is due at 1 ms.
    fn started(cfg: ControllerConfig) -> (ControllerNode, Effects) {
        let mut node = ControllerNode::native(cfg).unwrap();
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        assert!(matches!(messages(&mut fx)[..], [Message::Heartbeat(_)]));
        node.on_frame(0, &daq_heartbeat(NodeState::Ready, 0), &mut fx);
        assert!(matches!(messages(&mut fx)[..], [Message::NodeControl(_)]));
        node.on_frame(0, &daq_heartbeat(NodeState::Operational, 1), &mut fx);
        assert_eq!(fx.events[0].kind, "started");
        (node, fx)
    }

    #[test]
    fn a_real_time_cycle_is_sync_then_measurement_then_command_on_its_deadlines() {
        let (mut node, mut fx) = started(realtime(1.0));
        assert_eq!(
            node.wake(),
            Wake::Sleep {
                until_ns: 1_000_000
            }
        );
        // Too early: nothing happens.
        node.on_time(999_999, &mut fx);
        assert!(fx.frames.is_empty());
        node.on_time(1_000_000, &mut fx);
        assert!(matches!(messages(&mut fx)[..], [Message::Sync(s)] if s.cycle == 0));
        // The measurement may come until half a period after the SYNC.
        assert_eq!(
            node.wake(),
            Wake::Listen {
                until_ns: 1_500_000
            }
        );
        node.on_frame(1_100_000, &feedback(0, [0, 0]), &mut fx);
        assert!(fx.cycle_done);
        assert!(matches!(messages(&mut fx)[..], [Message::Command(c)] if c.enable));
        let r = node.cycle_sent(1_120_000, &mut fx).clone();
        assert_eq!(
            (r.sync_to_feedback_ns, r.sync_to_command_ns, r.compute_ns),
            (100_000, 120_000, 20_000)
        );
        assert!(!r.deadline_missed);
        // The next SYNC on the absolute grid, not a period after this one's end.
        assert_eq!(
            node.wake(),
            Wake::Sleep {
                until_ns: 2_000_000
            }
        );
    }

    #[test]
    fn a_missing_measurement_computes_at_the_deadline_and_five_stop_the_run() {
        let (mut node, mut fx) = started(realtime(1.0));
        for k in 0..5u64 {
            let sync_at = (k + 1) * 1_000_000;
            node.on_time(sync_at, &mut fx);
            fx.frames.clear();
            node.on_time(sync_at + 500_000, &mut fx);
            assert!(fx.cycle_done, "cycle {k} computed at its deadline");
            fx.cycle_done = false;
            let r = node.cycle_sent(sync_at + 500_000, &mut fx);
            assert!(!r.feedback_valid);
        }
        match node.outcome() {
            Some(Outcome::SafetyStop { cycle: 4, stop }) => {
                assert_eq!(stop.reason, EStopReason::StaleFeedback)
            }
            other => panic!("expected a stale-feedback stop at cycle 4, got {other:?}"),
        }
        // 0 V and the e-stop follow the zero command.
        assert!(matches!(
            messages(&mut fx)[..],
            [Message::Command(_), Message::Command(c), Message::EStop(_)] if !c.enable
        ));
        assert_eq!(node.wake(), Wake::Done);
        assert_eq!(node.summary().feedback_missing, 5);
    }

    #[test]
    fn an_estop_from_the_daq_while_waiting_wins_over_the_law() {
        let (mut node, mut fx) = started(ControllerConfig::default());
        node.on_time(0, &mut fx);
        fx.frames.clear();
        let estop = encode(
            &Message::EStop(protocol::messages::EStop {
                source: NodeId::Daq as u8,
                reason: EStopReason::Operator,
            }),
            0,
        );
        node.on_frame(10, &estop, &mut fx);
        node.on_frame(20, &feedback(0, [0, 0]), &mut fx);
        assert!(
            matches!(messages(&mut fx)[..], [Message::Command(c)] if !c.enable && c.millivolts == [0, 0])
        );
        node.cycle_sent(30, &mut fx);
        assert!(matches!(
            node.outcome(),
            Some(Outcome::SafetyStop { cycle: 0, stop }) if stop.reason == EStopReason::PeerFault
        ));
    }

    #[test]
    fn no_daq_within_the_startup_time_ends_without_a_cycle() {
        let mut node = ControllerNode::native(ControllerConfig::default()).unwrap();
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        let until = (ControllerConfig::default().safety.startup_timeout_ms * 1e6) as u64;
        assert_eq!(node.wake(), Wake::Listen { until_ns: until });
        node.on_time(until - 1, &mut fx);
        assert_eq!(node.outcome(), None);
        node.on_time(until, &mut fx);
        assert!(matches!(node.outcome(), Some(Outcome::NoDaq { .. })));
        assert_eq!(node.summary().cycles, 0);
    }

    #[test]
    fn lock_step_sends_the_next_sync_as_soon_as_the_cycle_is_sent_and_finishes_cleanly() {
        let (mut node, mut fx) = started(ControllerConfig {
            duration_s: 0.002,
            ..Default::default()
        });
        for k in 0..2u64 {
            let t = 1000 * k;
            assert_eq!(node.wake(), Wake::Sleep { until_ns: t });
            node.on_time(t, &mut fx);
            fx.frames.clear();
            node.on_frame(t + 10, &feedback(k, [0, 0]), &mut fx);
            fx.frames.clear();
            fx.cycle_done = false;
            node.cycle_sent(t + 1000, &mut fx);
        }
        assert_eq!(node.outcome(), Some(&Outcome::Finished));
        assert!(matches!(
            messages(&mut fx)[..],
            [Message::Command(c), Message::NodeControl(nc)]
                if !c.enable && nc.request == protocol::ControlRequest::Disable
        ));
    }

    #[test]
    fn a_daq_that_never_becomes_operational_is_disabled_again() {
        let mut node = ControllerNode::native(ControllerConfig::default()).unwrap();
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        node.on_frame(0, &daq_heartbeat(NodeState::Ready, 0), &mut fx);
        fx.frames.clear();
        node.on_time(999_999_999, &mut fx);
        assert_eq!(node.outcome(), None);
        node.on_time(1_000_000_000, &mut fx);
        assert_eq!(node.outcome(), Some(&Outcome::NotEnabled { waited_s: 1.0 }));
        assert!(matches!(
            messages(&mut fx)[..],
            [Message::Command(c), Message::NodeControl(nc)]
                if !c.enable && nc.request == protocol::ControlRequest::Disable
        ));
    }

    #[test]
    fn a_daq_that_leaves_operational_between_cycles_stops_the_next_one() {
        let (mut node, mut fx) = started(ControllerConfig::default());
        node.on_frame(5, &daq_heartbeat(NodeState::Ready, 2), &mut fx);
        node.on_time(10, &mut fx);
        fx.frames.clear();
        node.on_frame(20, &feedback(0, [0, 0]), &mut fx);
        assert!(matches!(messages(&mut fx)[..], [Message::Command(c)] if !c.enable));
        node.cycle_sent(30, &mut fx);
        assert!(matches!(
            node.outcome(),
            Some(Outcome::SafetyStop { cycle: 0, stop }) if stop.detail.contains("no longer operational")
        ));
    }

    #[test]
    fn a_bus_off_ends_the_run_at_once_and_says_the_daq_watchdog_stops_the_motors() {
        let (mut node, mut fx) = started(realtime(1.0));
        node.on_time(1_000_000, &mut fx);
        fx.frames.clear();
        node.on_bus_error(&[ErrorClass::BusOff], &mut fx);
        assert_eq!(node.wake(), Wake::Done, "no waiting for the next cycle");
        let outcome = node.outcome().unwrap().to_string();
        assert!(outcome.contains("bus-off"), "{outcome}");
        assert!(outcome.contains(BUS_LOST_CONSEQUENCE), "{outcome}");
        // 0 V and the e-stop are still tried.
        assert!(matches!(
            messages(&mut fx)[..],
            [Message::Command(c), Message::EStop(_)] if !c.enable
        ));
    }

    #[test]
    fn error_passive_is_a_warning_once_until_error_active_again() {
        let (mut node, mut fx) = started(realtime(1.0));
        fx.events.clear();
        node.on_bus_error(
            &[ErrorClass::ErrorWarning, ErrorClass::ErrorPassive],
            &mut fx,
        );
        node.on_bus_error(&[ErrorClass::ErrorPassive], &mut fx);
        node.on_bus_error(&[ErrorClass::NoAck], &mut fx);
        node.on_bus_error(&[ErrorClass::ErrorActive], &mut fx);
        let kinds: Vec<&str> = fx.events.iter().map(|e| e.kind).collect();
        assert_eq!(kinds, ["bus_error_passive", "bus_error_active"]);
        assert_eq!(node.outcome(), None, "the run goes on");
    }

    #[test]
    fn sending_that_fails_beyond_the_stale_feedback_limit_loses_the_bus() {
        let (mut node, mut fx) = started(realtime(1.0));
        // The default limit: 5 cycles of 1 ms.
        let limit_ns = 5 * 1_000_000;
        let t0 = 10_000_000;
        assert!(!node.on_send_failed(t0, &mut fx));
        assert_eq!(fx.events.last().unwrap().kind, "send_failed");
        assert!(!node.on_send_failed(t0 + limit_ns, &mut fx));
        // A frame that goes out ends the streak.
        node.on_send_ok();
        assert!(!node.on_send_failed(t0 + limit_ns + 1, &mut fx));
        assert!(!node.on_send_failed(t0 + 2 * limit_ns + 1, &mut fx));
        assert!(node.on_send_failed(t0 + 2 * limit_ns + 2, &mut fx));
        assert!(matches!(node.outcome(), Some(Outcome::BusLost { .. })));
        assert!(node
            .outcome()
            .unwrap()
            .to_string()
            .contains("longer than the stale-feedback limit"));
    }

    #[test]
    fn an_abort_sends_zero_and_an_estop_even_after_the_end() {
        let (mut node, mut fx) = started(ControllerConfig {
            duration_s: 0.001,
            ..Default::default()
        });
        node.on_time(0, &mut fx);
        node.on_frame(1, &feedback(0, [0, 0]), &mut fx);
        fx.cycle_done = false;
        node.cycle_sent(2, &mut fx);
        assert_eq!(node.outcome(), Some(&Outcome::Finished));
        // Say the finish could not be sent: the abort replaces what was left unsent.
        node.abort("the bus failed".into(), &mut fx);
        assert!(matches!(
            messages(&mut fx)[..],
            [Message::Command(c), Message::EStop(e)]
                if !c.enable && e.reason == EStopReason::InternalFault
        ));
    }
}
