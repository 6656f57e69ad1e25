//! The controller's I/O edge: one loop that drives the [`ControllerNode`] over one bus, with
//! the clock and the stop request, logging everything to MCAP.
//!
//! Real-time mode runs on a dedicated thread that sleeps to absolute deadlines
//! (clock_nanosleep, TIMER_ABSTIME), optionally SCHED_FIFO with locked memory. Lock-step mode
//! sends the next SYNC as soon as a cycle is done.

use crate::config::{ControllerConfig, Mode};
use crate::daq::{DaqProfile, NativeProfile};
use crate::error::ConfigError;
use crate::kinematics::GuardError;
use crate::live::{LiveBus, LiveTap};
use crate::node::{ControllerNode, Effects, NodeEvent, Outcome, Wake};
use crate::record::{CycleRecord, RECORD_TOPIC};
use bus::clock::{monotonic_ns, wait_until_monotonic, wall_ns};
use bus::log::{ChannelId, EventRecord, LogWriter, SharedLog, EVENTS_TOPIC};
use bus::recorder::RecordingBus;
use bus::{BusEvent, CanBus};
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
        crate::node::BUS_LOST_CONSEQUENCE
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

pub use crate::node::{RunSummary, TransportStats};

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

    pub fn event(&self, e: &NodeEvent) {
        let now = wall_ns();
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

    pub fn cycle(&self, r: &CycleRecord) {
        let now = wall_ns();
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

/// The one loop of the controller: it asks the node what to do next, does the I/O and the
/// waiting, and hands the node frames and the time.
fn drive<P: DaqProfile>(
    node: ControllerNode<P>,
    bus: &mut dyn CanBus,
    log: Option<&ControllerLog>,
    live: Option<&LiveTap>,
    stop: &dyn StopRequest,
    spin_ns: u64,
) -> (Result<(), RunError>, RunSummary) {
    match live {
        Some(tap) => drive_on(
            node,
            &mut LiveBus { inner: bus, tap },
            log,
            live,
            stop,
            spin_ns,
        ),
        None => drive_on(node, bus, log, None, stop, spin_ns),
    }
}

fn drive_on<P: DaqProfile>(
    mut node: ControllerNode<P>,
    bus: &mut dyn CanBus,
    log: Option<&ControllerLog>,
    live: Option<&LiveTap>,
    stop: &dyn StopRequest,
    spin_ns: u64,
) -> (Result<(), RunError>, RunSummary) {
    let log = Sinks { log, live };
    let bus_name = bus.name().to_owned();
    let mut fx = Effects::default();
    let mut sending = Vec::new();
    let result = (|| -> Result<(), RunError> {
        node.start(monotonic_ns(), &mut fx);
        loop {
            flush(bus, &mut node, &mut fx, &mut sending, log)?;
            if let Some(signal) = stop.requested() {
                node.request_stop(signal, &mut fx);
                flush(bus, &mut node, &mut fx, &mut sending, log)?;
            }
            if let Some(tap) = live {
                while let Some(g) = tap.next_gain() {
                    if let Err(e) = node.set_gain(&g.name, g.value) {
                        tracing::warn!("live gain change {} = {} refused: {e}", g.name, g.value);
                    }
                }
            }
            match node.wake() {
                Wake::Done => return Ok(()),
                Wake::Sleep { until_ns } => {
                    wait_until_monotonic(until_ns, spin_ns);
                    node.on_time(monotonic_ns(), &mut fx);
                }
                Wake::Listen { until_ns } => {
                    // At most 20 ms at a time, so that a stop request is seen.
                    let left = until_ns.saturating_sub(monotonic_ns()).min(20_000_000);
                    let ev = if left == 0 {
                        None
                    } else {
                        bus.recv(Some(Duration::from_nanos(left)))?
                    };
                    match ev {
                        Some(BusEvent::Frame(f)) => {
                            node.on_frame(monotonic_ns(), &f.frame, &mut fx)
                        }
                        Some(BusEvent::Error(e)) => node.on_bus_error(&e.classes(), &mut fx),
                        None => node.on_time(monotonic_ns(), &mut fx),
                    }
                }
            }
            if std::mem::take(&mut fx.cycle_done) {
                send_all(bus, &mut node, &mut fx, &mut sending)?;
                if node.outcome().is_some() {
                    // The command could not go out and the bus is lost: no cycle to finish.
                    continue;
                }
                let record = node.cycle_sent(monotonic_ns(), &mut fx);
                log.cycle(record);
            }
        }
    })();
    let result = result.map_err(|e| {
        // A failing bus must not leave the DAQ driving: 0 V and an e-stop, each frame tried
        // on its own, whatever was left unsent.
        node.abort(e.to_string(), &mut fx);
        let unsent = fx.frames.drain(..).filter(|f| bus.send(f).is_err()).count();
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
    log_events(&mut fx, log);
    (result, summary)
}

/// Send what the node produced, in order. A frame the full transmit queue refused is the
/// node's to judge (counted by the transport, never silent); any other failure ends the run.
/// `sending` is a spare buffer, so the loop allocates nothing.
fn send_all<P: DaqProfile>(
    bus: &mut dyn CanBus,
    node: &mut ControllerNode<P>,
    fx: &mut Effects,
    sending: &mut Vec<protocol::CanFrame>,
) -> Result<(), bus::BusError> {
    while !fx.frames.is_empty() {
        std::mem::swap(&mut fx.frames, sending);
        for f in sending.drain(..) {
            match bus.send(&f) {
                Ok(()) => node.on_send_ok(),
                Err(e @ bus::BusError::TxQueueFull { .. }) => {
                    // The frames of a stop or a finish (0 V, the e-stop, the disable) are not
                    // to be dropped: the loop's error path sends them again one by one. Once
                    // the bus is lost they are tried and counted, and the error says the DAQ's
                    // watchdog stops the motors.
                    match node.outcome() {
                        Some(Outcome::BusLost { .. }) => continue,
                        Some(_) => return Err(e),
                        None => {}
                    }
                    if node.on_send_failed(monotonic_ns(), fx) {
                        // The stop's frames replace the rest.
                        break;
                    }
                }
                Err(e) => return Err(e),
            }
        }
        sending.clear();
    }
    Ok(())
}

/// Where the loop's records and events go: the log, the live view, both or neither.
#[derive(Clone, Copy)]
struct Sinks<'a> {
    log: Option<&'a ControllerLog>,
    live: Option<&'a LiveTap>,
}

impl Sinks<'_> {
    fn cycle(&self, r: &CycleRecord) {
        if let Some(l) = self.log {
            l.cycle(r);
        }
        if let Some(l) = self.live {
            l.cycle(r);
        }
    }
}

/// Send what the node produced and log its events.
fn flush<P: DaqProfile>(
    bus: &mut dyn CanBus,
    node: &mut ControllerNode<P>,
    fx: &mut Effects,
    sending: &mut Vec<protocol::CanFrame>,
    log: Sinks<'_>,
) -> Result<(), bus::BusError> {
    send_all(bus, node, fx, sending)?;
    log_events(fx, log);
    Ok(())
}

fn log_events(fx: &mut Effects, sinks: Sinks<'_>) {
    for e in fx.events.drain(..) {
        if let Some(l) = sinks.log {
            l.event(&e);
        }
        if let Some(l) = sinks.live {
            l.event(&e);
        }
    }
}
