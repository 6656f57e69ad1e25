//! The controller's I/O loop: it produces SYNC, waits for the DAQ's feedback, runs the core
//! and sends the command, on one bus, logging everything to MCAP.
//!
//! Real-time mode runs on a dedicated thread that sleeps to absolute deadlines
//! (clock_nanosleep, TIMER_ABSTIME), optionally SCHED_FIFO with locked memory. Lock-step mode
//! sends the next SYNC as soon as a cycle is done.

use crate::config::{ControllerConfig, Mode};
use crate::core::{ControllerCore, CycleOutput, Stop};
use crate::record::{CycleRecord, RECORD_TOPIC};
use bus::clock::{monotonic_ns, wait_until_monotonic, wall_ns};
use bus::log::{ChannelId, EventRecord, LogWriter, SharedLog, EVENTS_TOPIC};
use bus::recorder::RecordingBus;
use bus::{BusEvent, CanBus};
use protocol::e2e::CounterSource;
use protocol::messages::{ControlRequest, EStop, Heartbeat, NodeControl, PROTOCOL_VERSION};
use protocol::{
    encode, id, Command, EStopReason, FaultBits, Message, NodeId, NodeState, Receiver, SkipPolicy,
    Sync,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

/// How a run ended, when it did not complete.
#[derive(Debug, Error)]
pub enum RunError {
    #[error("safety stop at cycle {cycle}: {detail} (0 V and e-stop sent)")]
    SafetyStop {
        cycle: u64,
        reason: EStopReason,
        detail: String,
    },
    #[error("interrupted by signal {signal} at cycle {cycle} (0 V and e-stop sent)")]
    Interrupted { cycle: u64, signal: i32 },
    #[error("no heartbeat from the DAQ on {bus} within {ms} ms: is the plant emulator (or the DAQ) running on that bus?")]
    NoDaq { bus: String, ms: f64 },
    #[error("the DAQ did not become operational after the enable request (its state: {state:?})")]
    NotEnabled { state: Option<NodeState> },
    #[error("bad configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    #[error(transparent)]
    Log(#[from] bus::log::LogError),
}

/// Counts of a finished (or stopped) run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub cycles: u64,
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
    pub stop: Option<String>,
}

#[derive(Debug)]
pub struct RunOptions {
    pub config: ControllerConfig,
    pub log: Option<PathBuf>,
}

struct Link<'a> {
    bus: &'a mut dyn CanBus,
    rx: Receiver,
    alive: BTreeMap<u16, CounterSource>,
    sent: u64,
}

impl Link<'_> {
    fn send(&mut self, m: Message) -> Result<(), bus::BusError> {
        let a = self.alive.entry(m.id()).or_default().next_value();
        self.bus.send(&encode(&m, a))?;
        self.sent += 1;
        Ok(())
    }

    /// Best effort on the way out: a failing bus must not hide the reason for stopping.
    fn send_safe_stop(&mut self, reason: EStopReason) {
        let _ = self.send(Message::Command(Command::zero()));
        let _ = self.send(Message::EStop(EStop {
            source: NodeId::Controller as u8,
            reason,
        }));
    }
}

fn heartbeat(state: NodeState) -> Message {
    Message::Heartbeat(Heartbeat {
        node: NodeId::Controller,
        state,
        faults: FaultBits::default(),
        rejected_frames: 0,
        protocol_version: PROTOCOL_VERSION,
    })
}

struct Log {
    log: SharedLog,
    cycles: ChannelId,
    events: ChannelId,
}

impl Log {
    fn event(&self, t: f64, kind: &str, detail: &str) {
        let now = wall_ns();
        let rec = EventRecord {
            timestamp_ns: now,
            time_s: t,
            kind: kind.into(),
            detail: detail.into(),
        };
        if let Err(e) = self
            .log
            .lock()
            .expect("log lock")
            .write(self.events, now, &rec)
        {
            tracing::error!("cannot log event: {e}");
        }
    }
}

/// Run the controller over `bus` (already open). The log, when asked for, is finished on
/// every path out, errors included.
pub fn run(opts: RunOptions, bus: Box<dyn CanBus>) -> Result<RunSummary, RunError> {
    let core = ControllerCore::new(opts.config.clone()).map_err(RunError::Config)?;
    let (mut bus, log): (Box<dyn CanBus>, Option<Log>) = match &opts.log {
        Some(path) => {
            let json = serde_json::to_string(&opts.config).expect("config serialises");
            let log = LogWriter::create(path, "controller", &json)?.into_shared();
            let (cycles, events) = {
                let mut l = log.lock().expect("log lock");
                (
                    l.channel::<CycleRecord>(RECORD_TOPIC)?,
                    l.channel::<EventRecord>(EVENTS_TOPIC)?,
                )
            };
            (
                Box::new(RecordingBus::new(bus, log.clone())?),
                Some(Log {
                    log,
                    cycles,
                    events,
                }),
            )
        }
        None => (bus, None),
    };
    let mut summary = RunSummary::default();
    let result = match opts.config.mode {
        Mode::Realtime => {
            // A dedicated thread for the timed loop.
            std::thread::scope(|s| {
                s.spawn(|| {
                    set_realtime(opts.config.rt_priority);
                    control(core, bus.as_mut(), log.as_ref(), &mut summary)
                })
                .join()
                .expect("control thread panicked")
            })
        }
        Mode::Lockstep => control(core, bus.as_mut(), log.as_ref(), &mut summary),
    };
    if let Some(l) = &log {
        let mut w = l.log.lock().expect("log lock");
        let mut meta = BTreeMap::new();
        meta.insert(
            "summary".to_owned(),
            serde_json::to_string(&summary).expect("summary serialises"),
        );
        w.metadata("controller-summary", meta)?;
        w.finish()?;
    }
    result.map(|()| summary)
}

/// The control thread's timing: a 1 ns timer slack always (the default 50 µs slack of an
/// ordinary thread delays every absolute-deadline wake-up), and SCHED_FIFO with locked memory
/// when asked for and permitted; a warning otherwise.
fn set_realtime(priority: Option<i32>) {
    // SAFETY: prctl(PR_SET_TIMERSLACK) on the calling thread with a valid value.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
    let Some(prio) = priority else { return };
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: plain system calls on the calling thread with valid arguments.
    unsafe {
        if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) != 0 {
            tracing::warn!(
                "SCHED_FIFO {prio} not permitted ({}): running with normal scheduling",
                std::io::Error::last_os_error()
            );
        }
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
            tracing::warn!(
                "mlockall not permitted ({}): memory may page",
                std::io::Error::last_os_error()
            );
        }
    }
}

fn control(
    mut core: ControllerCore,
    bus: &mut dyn CanBus,
    log: Option<&Log>,
    summary: &mut RunSummary,
) -> Result<(), RunError> {
    let cfg = core.config().clone();
    let bus_name = bus.name().to_owned();
    let mut link = Link {
        bus,
        rx: Receiver::new(SkipPolicy::AcceptAndCount),
        alive: BTreeMap::new(),
        sent: 0,
    };
    let result = control_inner(&mut core, &mut link, log, summary, &cfg, &bus_name);
    summary.rejected = link.rx.stats().rejected.clone();
    let late = link.rx.stats().rejected_for("stale");
    summary.feedback_lost = summary.feedback_missing.saturating_sub(late);
    summary.lost_by_id = link.rx.stats().lost_by_id.clone();
    summary.frames_sent = link.sent;
    if let Err(e) = &result {
        summary.stop = Some(e.to_string());
        if let Some(l) = log {
            l.event(
                summary.cycles as f64 * cfg.period_s(),
                "stopped",
                &e.to_string(),
            );
        }
    }
    result
}

fn control_inner(
    core: &mut ControllerCore,
    link: &mut Link,
    log: Option<&Log>,
    summary: &mut RunSummary,
    cfg: &ControllerConfig,
    bus_name: &str,
) -> Result<(), RunError> {
    // Start-up: the DAQ's heartbeat first, then the explicit enable.
    link.send(heartbeat(NodeState::Ready))?;
    let wait_state = |link: &mut Link,
                      timeout_ms: f64,
                      want: Option<NodeState>|
     -> Result<Option<NodeState>, RunError> {
        let end = monotonic_ns() + (timeout_ms * 1e6) as u64;
        let mut last = None;
        while monotonic_ns() < end {
            if bus::shutdown::requested() {
                return Ok(last);
            }
            let left = Duration::from_nanos(end.saturating_sub(monotonic_ns()))
                .min(Duration::from_millis(20));
            if let Some(BusEvent::Frame(f)) = link.bus.recv(Some(left))? {
                if let Ok(a) = link.rx.accept(&f.frame) {
                    if let Message::Heartbeat(h) = a.message {
                        if h.node == NodeId::Daq {
                            last = Some(h.state);
                            if want.is_none_or(|w| w == h.state) {
                                return Ok(last);
                            }
                        }
                    }
                }
            }
        }
        Ok(last)
    };
    let startup = cfg.safety.startup_timeout_ms;
    let interrupted = |link: &mut Link| {
        link.send_safe_stop(EStopReason::Operator);
        RunError::Interrupted {
            cycle: 0,
            signal: bus::shutdown::signal(),
        }
    };
    let first = wait_state(link, startup, None)?;
    if bus::shutdown::requested() {
        return Err(interrupted(link));
    }
    if first.is_none() {
        return Err(RunError::NoDaq {
            bus: bus_name.to_owned(),
            ms: startup,
        });
    }
    link.send(Message::NodeControl(NodeControl {
        request: ControlRequest::Enable,
        watchdog_ms: cfg.safety.daq_watchdog_ms,
    }))?;
    let state = wait_state(link, 1000.0, Some(NodeState::Operational))?;
    if bus::shutdown::requested() {
        return Err(interrupted(link));
    }
    if state != Some(NodeState::Operational) {
        return Err(RunError::NotEnabled { state });
    }
    if let Some(l) = log {
        l.event(
            0.0,
            "started",
            &format!("{} on {bus_name}, {:?}", cfg.law.label(), cfg.mode),
        );
    }

    let period_ns = (cfg.period_ms * 1e6).round() as u64;
    let spin_ns = (cfg.rt_spin_us * 1e3).round() as u64;
    let feedback_wait_ns = match cfg.mode {
        // Feedback not in by half a period is lost (protocol/README.md).
        Mode::Realtime => period_ns / 2,
        Mode::Lockstep => (cfg.safety.lockstep_feedback_timeout_ms * 1e6) as u64,
    };
    let heartbeat_every = (protocol::messages::HEARTBEAT_PERIOD_NS / period_ns).max(1);
    let start_ns = monotonic_ns() + period_ns;
    let mut last_sync_ns: Option<u64> = None;
    // One output for the whole run: its record's arrays are reused, cycle after cycle.
    let mut out = CycleOutput::default();
    for k in 0..cfg.cycles() {
        if bus::shutdown::requested() {
            link.send_safe_stop(EStopReason::Operator);
            return Err(RunError::Interrupted {
                cycle: k,
                signal: bus::shutdown::signal(),
            });
        }
        if cfg.mode == Mode::Realtime {
            wait_until_monotonic(start_ns + k * period_ns, spin_ns);
        }
        let t_sync = monotonic_ns();
        link.send(Message::Sync(Sync { cycle: k as u16 }))?;
        let mut feedback = None;
        let mut t_feedback = 0;
        let mut stop: Option<Stop> = None;
        let t_s = k as f64 * cfg.period_s();
        // Wait for this cycle's feedback; handle whatever else comes meanwhile.
        loop {
            let left = (t_sync + feedback_wait_ns).saturating_sub(monotonic_ns());
            if left == 0 {
                break;
            }
            let Some(ev) = link.bus.recv(Some(Duration::from_nanos(left)))? else {
                break;
            };
            let BusEvent::Frame(f) = ev else { continue };
            // Feedback counts only when it echoes this cycle's SYNC.
            let current =
                |m: &Message| !matches!(m, Message::Feedback(fb) if fb.sync_echo != k as u8);
            match link.rx.accept_where(&f.frame, current).map(|a| a.message) {
                Ok(Message::Feedback(fb)) => {
                    feedback = Some(fb);
                    t_feedback = monotonic_ns();
                    break;
                }
                Err(protocol::RxError::NotCurrent { .. }) => summary.stale_echo += 1,
                Ok(Message::Heartbeat(h)) if h.node == NodeId::Daq => {
                    if let Some(s) = core.on_daq_heartbeat(t_s, &h) {
                        stop.get_or_insert(s);
                    }
                }
                Ok(Message::EStop(e)) if e.source != NodeId::Controller as u8 => {
                    stop.get_or_insert(Stop {
                        reason: EStopReason::PeerFault,
                        detail: format!("e-stop from node {} ({:?})", e.source, e.reason),
                    });
                }
                _ => {}
            }
        }
        let t_compute = monotonic_ns();
        core.step_into(k, feedback.as_ref(), &mut out);
        if out.stop.is_none() {
            out.stop = stop;
        }
        if out.stop.is_some() {
            out.command = Command::zero();
            out.record.u = vec![0.0, 0.0];
        }
        link.send(Message::Command(out.command))?;
        let t_command = monotonic_ns();
        summary.cycles = k + 1;
        if feedback.is_some() {
            summary.feedback_received += 1;
        } else {
            summary.feedback_missing += 1;
        }
        let r = &mut out.record;
        r.period_ns = last_sync_ns.map_or(0, |p| t_sync - p);
        r.sync_to_feedback_ns = if feedback.is_some() {
            t_feedback - t_sync
        } else {
            0
        };
        r.compute_ns = t_command.saturating_sub(t_compute);
        r.sync_to_command_ns = t_command - t_sync;
        r.deadline_missed =
            cfg.mode == Mode::Realtime && t_command > start_ns + (k + 1) * period_ns;
        if r.deadline_missed {
            summary.deadline_misses += 1;
        }
        last_sync_ns = Some(t_sync);
        if let Some(l) = log {
            let now = wall_ns();
            if let Err(e) = l
                .log
                .lock()
                .expect("log lock")
                .write(l.cycles, now, &out.record)
            {
                tracing::error!("cannot log cycle {k}: {e}");
            }
        }
        if let Some(s) = out.stop.take() {
            link.send_safe_stop(s.reason);
            return Err(RunError::SafetyStop {
                cycle: k,
                reason: s.reason,
                detail: s.detail,
            });
        }
        if (k + 1) % heartbeat_every == 0 {
            link.send(heartbeat(NodeState::Operational))?;
        }
    }
    // A clean end: outputs off, the DAQ disabled (no fault latched).
    link.send(Message::Command(Command::zero()))?;
    link.send(Message::NodeControl(NodeControl {
        request: ControlRequest::Disable,
        watchdog_ms: 0,
    }))?;
    if let Some(l) = log {
        l.event(
            cfg.duration_s,
            "finished",
            &format!("{} cycles", summary.cycles),
        );
    }
    Ok(())
}

/// Every frame the controller needs to hear (the kernel filters the rest on SocketCAN).
pub const RECEIVE_IDS: [u16; 3] = [id::ESTOP, id::FEEDBACK, id::HEARTBEAT_DAQ];
