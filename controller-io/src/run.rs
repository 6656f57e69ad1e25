//! The controller's I/O edge: one loop that drives the [`ControllerNode`] over one bus, with
//! the clock and the stop request, logging everything to MCAP.
//!
//! Real-time mode runs on a dedicated thread that sleeps to absolute deadlines
//! (clock_nanosleep, TIMER_ABSTIME), optionally SCHED_FIFO with locked memory. Lock-step mode
//! sends the next SYNC as soon as a cycle is done.

use crate::live::LiveTap;
use bus::clock::{monotonic_ns, wait_until_monotonic, wall_ns};
use bus::log::{ChannelId, EventRecord, LogWriter, SharedLog, EVENTS_TOPIC};
use bus::recorder::RecordingBus;
use bus::{BusEvent, CanBus};
use controller::config::{ControllerConfig, Mode};
use controller::daq::{DaqProfile, NativeProfile};
use controller::edge::{self, Edge, Input, LoopEdge, SendFailure};
use controller::error::ConfigError;
use controller::kinematics::GuardError;
use controller::node::{ControllerNode, Effects, NodeEvent, Outcome, Wake};
use controller::record::{CycleRecord, RECORD_TOPIC};
use protocol::EStopReason;
use std::collections::BTreeMap;
use std::path::Path;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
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
    #[error("the DAQ did not become operational within {waited_s} s of the enable request (0 V and a disable sent)")]
    NotEnabled { waited_s: f64 },
    /// The DAQ cannot be used as configured: bad input, like a bad configuration.
    #[error("{detail} (0 V and stop sent)")]
    DaqRefused { detail: String },
    #[error(
        "bus lost at cycle {cycle}: {detail}; {} (0 V and e-stop tried)",
        controller::node::BUS_LOST_CONSEQUENCE
    )]
    BusLost { cycle: u64, detail: String },
    #[error("bad configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("trajectory rejected by the kinematic guard: {0}")]
    Rejected(#[from] GuardError),
    #[error(transparent)]
    Bus(#[from] bus::BusError),
    #[error("{detail}; {unsent} frame(s) of the stop (0 V, e-stop) could not be sent: the DAQ's watchdog is now what stops the motors")]
    StopUnsent { detail: String, unsent: usize },
    #[error(transparent)]
    Log(#[from] bus::log::LogError),
}

pub use controller::node::{RunSummary, TransportStats};

#[derive(Debug)]
pub struct RunOptions {
    pub config: ControllerConfig,
    pub log: Option<PathBuf>,
}

/// Where the loop learns that it must stop, polled once per pass: the process's signals by
/// default, a flag for runs inside a larger program.
pub trait StopRequest: Sync {
    /// The signal that asks for a stop (0 when asked from inside), none while running.
    fn requested(&self) -> Option<i32>;
}

/// SIGINT and SIGTERM, as routed by `bus::shutdown::install`.
#[derive(Debug, Clone, Copy, Default)]
pub struct ProcessSignals;

impl StopRequest for ProcessSignals {
    fn requested(&self) -> Option<i32> {
        bus::shutdown::requested().then(bus::shutdown::signal)
    }
}

impl StopRequest for AtomicBool {
    fn requested(&self) -> Option<i32> {
        self.load(Ordering::SeqCst).then_some(0)
    }
}

/// The controller's MCAP log: its configuration up front, cycle records and events as they
/// come, the run's summary at the end. Frames go in through a [`RecordingBus`] over
/// [`ControllerLog::shared`] (or are written there by a loop without a bus).
#[derive(Debug)]
pub struct ControllerLog {
    log: SharedLog,
    cycles: ChannelId,
    events: ChannelId,
}

impl ControllerLog {
    /// A new log at `path` for a run of `config`.
    pub fn create(path: &Path, config: &ControllerConfig) -> Result<Self, bus::log::LogError> {
        Self::create_with(path, config, None)
    }

    /// A new log with a metadata record (name, text) of the DAQ profile's up front, where a
    /// reader of the front matter finds it.
    pub fn create_with(
        path: &Path,
        config: &ControllerConfig,
        profile: Option<(String, String)>,
    ) -> Result<Self, bus::log::LogError> {
        let json = serde_json::to_string(config).expect("config serialises");
        let log = LogWriter::create(path, "controller", &json)?.into_shared();
        let (cycles, events) = {
            let mut l = log.lock().expect("log lock");
            if let Some((name, text)) = profile {
                l.metadata(&name, BTreeMap::from([("text".to_owned(), text)]))?;
            }
            (
                l.channel::<CycleRecord>(RECORD_TOPIC)?,
                l.channel::<EventRecord>(EVENTS_TOPIC)?,
            )
        };
        Ok(Self {
            log,
            cycles,
            events,
        })
    }

    pub fn shared(&self) -> &SharedLog {
        &self.log
    }

    /// An event, logged at `now` (ns, the log's time base: the wall clock of a run on a bus,
    /// the simulated clock of an in-process one).
    pub fn event(&self, now: u64, e: &NodeEvent) {
        let rec = EventRecord {
            timestamp_ns: now,
            time_s: e.t_s,
            kind: e.kind.into(),
            detail: e.detail.clone(),
        };
        if let Err(err) = self
            .log
            .lock()
            .expect("log lock")
            .write(self.events, now, &rec)
        {
            tracing::error!("cannot log event: {err}");
        }
    }

    /// A cycle's record, logged at `now` (as [`Self::event`]).
    pub fn cycle(&self, now: u64, r: &CycleRecord) {
        if let Err(e) = self
            .log
            .lock()
            .expect("log lock")
            .write(self.cycles, now, r)
        {
            tracing::error!("cannot log cycle {}: {e}", r.cycle);
        }
    }

    /// The run's counters as the log's last metadata, then the footer.
    pub fn finish(&self, summary: &RunSummary) -> Result<(), bus::log::LogError> {
        let mut w = self.log.lock().expect("log lock");
        let mut meta = BTreeMap::new();
        meta.insert(
            "summary".to_owned(),
            serde_json::to_string(summary).expect("summary serialises"),
        );
        w.metadata("controller-summary", meta)?;
        w.finish()
    }
}

/// Run the controller over `bus` (already open), stopped by SIGINT or SIGTERM.
pub fn run(opts: RunOptions, bus: Box<dyn CanBus>) -> Result<RunSummary, RunError> {
    run_with(opts, bus, &ProcessSignals)
}

/// Run the controller over `bus` (already open) until the run ends or `stop` asks. The
/// configuration and the whole motion are checked before anything is sent; the log, when
/// asked for, is finished on every path out, errors included.
pub fn run_with(
    opts: RunOptions,
    bus: Box<dyn CanBus>,
    stop: &dyn StopRequest,
) -> Result<RunSummary, RunError> {
    run_profile(opts, NativeProfile::new(), bus, stop)
}

/// [`run_with`] over any DAQ profile.
pub fn run_profile<P: DaqProfile + Send>(
    opts: RunOptions,
    profile: P,
    bus: Box<dyn CanBus>,
    stop: &dyn StopRequest,
) -> Result<RunSummary, RunError> {
    run_live(opts, profile, bus, stop, None)
}

/// [`run_profile`], watched live: cycles, frames and events go to `live` too, and the gain
/// changes its clients ask for are handed to the node.
pub fn run_live<P: DaqProfile + Send>(
    opts: RunOptions,
    profile: P,
    bus: Box<dyn CanBus>,
    stop: &dyn StopRequest,
    live: Option<&LiveTap>,
) -> Result<RunSummary, RunError> {
    let node = ControllerNode::new(opts.config.clone(), profile)?;
    opts.config.check_motion()?;
    let (mut bus, log): (Box<dyn CanBus>, Option<ControllerLog>) = match &opts.log {
        Some(path) => {
            let log =
                ControllerLog::create_with(path, &opts.config, node.profile().log_metadata())?;
            (
                Box::new(RecordingBus::new(bus, log.shared().clone())?),
                Some(log),
            )
        }
        None => (bus, None),
    };
    let spin_ns = (opts.config.rt_spin_us * 1e3).round() as u64;
    let (result, summary) = match opts.config.mode {
        Mode::Realtime => {
            // A dedicated thread for the timed loop.
            std::thread::scope(|s| {
                s.spawn(|| {
                    set_realtime(opts.config.rt_priority, opts.config.cpu);
                    drive(node, bus.as_mut(), log.as_ref(), live, stop, spin_ns)
                })
                .join()
                .expect("control thread panicked")
            })
        }
        Mode::Lockstep => drive(node, bus.as_mut(), log.as_ref(), live, stop, spin_ns),
    };
    if let Some(l) = &log {
        l.finish(&summary)?;
    }
    result.map(|()| summary)
}

/// The control thread's timing: a 1 ns timer slack always (the default 50 µs slack of an
/// ordinary thread delays every absolute-deadline wake-up), and SCHED_FIFO with locked memory
/// when asked for and permitted, pinned to one CPU when asked; a warning otherwise.
fn set_realtime(priority: Option<i32>, cpu: Option<usize>) {
    // SAFETY: prctl(PR_SET_TIMERSLACK) on the calling thread with a valid value.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
    if let Some(cpu) = cpu {
        if let Err(e) = bus::affinity::pin_current_thread(cpu) {
            tracing::warn!("{e}: running unpinned");
        }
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

/// The loop's edge: the bus, the monotonic clock, the log and the live view, the stop
/// request. Frames received and sent reach the live view here; the log takes them from the
/// [`RecordingBus`] under the bus.
struct BusEdge<'a> {
    bus: &'a mut dyn CanBus,
    log: Option<&'a ControllerLog>,
    live: Option<&'a LiveTap>,
    stop: &'a dyn StopRequest,
    spin_ns: u64,
}

impl Edge for BusEdge<'_> {
    type Error = RunError;

    fn now_ns(&mut self) -> u64 {
        monotonic_ns()
    }

    fn send(
        &mut self,
        frame: &protocol::CanFrame,
        _cycle: u64,
    ) -> Result<(), SendFailure<RunError>> {
        match self.bus.send(frame) {
            Ok(()) => {
                if let Some(tap) = self.live {
                    tap.frame(frame, true);
                }
                Ok(())
            }
            Err(e @ bus::BusError::TxQueueFull { .. }) => Err(SendFailure::QueueFull(e.into())),
            Err(e) => Err(SendFailure::Failed(e.into())),
        }
    }

    fn event(&mut self, e: &NodeEvent) {
        if let Some(l) = self.log {
            l.event(wall_ns(), e);
        }
        if let Some(l) = self.live {
            l.event(e);
        }
    }

    fn cycle(&mut self, r: &CycleRecord) {
        if let Some(l) = self.log {
            l.cycle(wall_ns(), r);
        }
        if let Some(l) = self.live {
            l.cycle(r);
        }
    }
}

impl LoopEdge for BusEdge<'_> {
    fn wait(&mut self, wake: Wake) -> Result<Option<Input>, RunError> {
        match wake {
            Wake::Done => Ok(None),
            Wake::Sleep { until_ns } => {
                wait_until_monotonic(until_ns, self.spin_ns);
                Ok(Some(Input::Time {
                    now_ns: monotonic_ns(),
                }))
            }
            Wake::Listen { until_ns } => {
                // At most 20 ms at a time, so that a stop request is seen.
                let left = until_ns.saturating_sub(monotonic_ns()).min(20_000_000);
                let ev = if left == 0 {
                    None
                } else {
                    self.bus.recv(Some(Duration::from_nanos(left)))?
                };
                Ok(Some(match ev {
                    Some(BusEvent::Frame(f)) => {
                        if let Some(tap) = self.live {
                            tap.frame(&f.frame, false);
                        }
                        Input::Frame {
                            now_ns: monotonic_ns(),
                            frame: f.frame,
                        }
                    }
                    Some(BusEvent::Error(e)) => Input::BusError(e.classes()),
                    None => Input::Time {
                        now_ns: monotonic_ns(),
                    },
                }))
            }
        }
    }

    fn between<P: DaqProfile>(
        &mut self,
        node: &mut ControllerNode<P>,
        fx: &mut Effects,
    ) -> Result<(), RunError> {
        if let Some(signal) = self.stop.requested() {
            node.request_stop(signal, fx);
        }
        if let Some(tap) = self.live {
            while let Some(g) = tap.next_gain() {
                if let Err(e) = node.set_gain(&g.name, g.value) {
                    tracing::warn!("live gain change {} = {} refused: {e}", g.name, g.value);
                }
            }
        }
        Ok(())
    }
}

/// The one loop of the controller, over the bus: the node driven by [`edge::drive`]; on an
/// error, the stop the DAQ is still owed.
fn drive<P: DaqProfile>(
    mut node: ControllerNode<P>,
    bus: &mut dyn CanBus,
    log: Option<&ControllerLog>,
    live: Option<&LiveTap>,
    stop: &dyn StopRequest,
    spin_ns: u64,
) -> (Result<(), RunError>, RunSummary) {
    let bus_name = bus.name().to_owned();
    let mut fx = Effects::default();
    let mut edge = BusEdge {
        bus,
        log,
        live,
        stop,
        spin_ns,
    };
    let result = edge::drive(&mut node, &mut fx, &mut edge);
    let BusEdge { bus, .. } = edge;
    let result = result.map_err(|e| {
        // A failing bus must not leave the DAQ driving: 0 V and an e-stop, each frame tried
        // on its own, whatever was left unsent.
        node.abort(e.to_string(), &mut fx);
        let unsent = fx
            .frames
            .drain(..)
            .filter(|f| {
                let sent = bus.send(f).is_ok();
                if let (true, Some(tap)) = (sent, live) {
                    tap.frame(f, true);
                }
                !sent
            })
            .count();
        if unsent > 0 {
            RunError::StopUnsent {
                detail: e.to_string(),
                unsent,
            }
        } else {
            e
        }
    });
    let mut summary = node.summary();
    let tx = bus.tx_stats();
    summary.transport = TransportStats {
        retries: tx.retries,
        dropped: tx.dropped,
    };
    let result = result.and_then(|()| match node.outcome() {
        Some(Outcome::Finished) => Ok(()),
        Some(Outcome::SafetyStop { cycle, stop }) => Err(RunError::SafetyStop {
            cycle: *cycle,
            reason: stop.reason,
            detail: stop.detail.clone(),
        }),
        Some(Outcome::Interrupted { cycle, signal }) => Err(RunError::Interrupted {
            cycle: *cycle,
            signal: *signal,
        }),
        Some(Outcome::NoDaq { waited_ms }) => Err(RunError::NoDaq {
            bus: bus_name.clone(),
            ms: *waited_ms,
        }),
        Some(Outcome::NotEnabled { waited_s }) => Err(RunError::NotEnabled {
            waited_s: *waited_s,
        }),
        Some(Outcome::Refused { detail }) => Err(RunError::DaqRefused {
            detail: detail.clone(),
        }),
        Some(Outcome::BusLost { cycle, detail }) => Err(RunError::BusLost {
            cycle: *cycle,
            detail: detail.clone(),
        }),
        Some(Outcome::Aborted { .. }) => unreachable!("an abort comes with its error"),
        None => unreachable!("the loop returns only when the node is done"),
    });
    if let Err(e) = &result {
        summary.stop = Some(e.to_string());
    }
    // The events of the ending (the abort's among them).
    for e in fx.events.drain(..) {
        if let Some(l) = log {
            l.event(wall_ns(), &e);
        }
        if let Some(l) = live {
            l.event(&e);
        }
    }
    (result, summary)
}
