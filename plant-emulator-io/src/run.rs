//! The emulator's I/O loop: one bus, the clock, the MCAP log around the sans-IO node.

use bus::clock::{monotonic_ns, wall_ns};
use bus::log::{EventRecord, LogError, LogWriter, SharedLog, EVENTS_TOPIC};
use bus::recorder::RecordingBus;
use bus::{BusError, BusEvent, CanBus};
use fmu::plant::FmuPlant;
use plant_emulator::canopen::canopen_node;
use plant_emulator::canopen::canopen_node_with;
use plant_emulator::config::{EmulatorConfig, EmulatorConfigError, Mode};
use plant_emulator::daq::DaqNode;
use plant_emulator::lockstep::LockstepWatch;
use plant_emulator::node::native_node;
use plant_emulator::node::EmulatorNode;
use plant_emulator::plant::Plant;
use plant_emulator::profile::WireProfile;
use plant_emulator::truth::{TruthRecord, TRUTH_TOPIC};
use protocol::CanFrame;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

/// Why a run stopped short.
#[derive(Debug, Error)]
pub enum EmulatorRunError {
    #[error(transparent)]
    Config(#[from] EmulatorConfigError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error("cannot write the run's configuration or summary as JSON")]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Fmu(#[from] fmu::FmuError),
    /// The plant stopped computing.
    #[error("{0}")]
    Plant(String),
}

/// Counters of a finished run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct EmulatorRunSummary {
    pub syncs_answered: u64,
    pub rejected: BTreeMap<String, u64>,
    pub ignored: BTreeMap<String, u64>,
    pub lost_by_id: BTreeMap<u16, u64>,
    pub injected: BTreeMap<String, u64>,
    pub frames_sent: u64,
    pub node_time_s: f64,
}

#[derive(Debug)]
pub struct EmulatorRunOptions {
    pub log: Option<PathBuf>,
    pub config: EmulatorConfig,
    /// Stop after this much wall time (none: until SIGINT/SIGTERM).
    pub max_wall: Option<Duration>,
    /// A stop flag of the caller's, besides SIGINT/SIGTERM (tests, in-process runs).
    pub stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// Pin the serving loop to this CPU (none: wherever the scheduler puts it).
    pub cpu: Option<usize>,
    /// The DAQ's wire profile.
    pub daq: Daq,
}

/// Which DAQ the emulator is on the bus.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum Daq {
    /// The pantograph protocol.
    #[default]
    Native,
    /// The CANopen plant of a device map: a CiA 401 I/O module and two CiA 406 encoders.
    Canopen(canopen::DeviceMap),
    /// Two CiA 402 servo drives in cyclic synchronous torque mode.
    Cia402(canopen::drives::DriveMap),
}

struct Io {
    bus: Box<dyn CanBus>,
    log: Option<(SharedLog, bus::log::ChannelId, bus::log::ChannelId)>,
    sent: u64,
}

impl Io {
    fn send_all(&mut self, frames: Vec<CanFrame>) -> Result<(), EmulatorRunError> {
        for f in frames {
            self.bus.send(&f)?;
            self.sent += 1;
        }
        Ok(())
    }

    fn log_node<P: Plant, W: WireProfile>(
        &mut self,
        node: &mut DaqNode<P, W>,
    ) -> Result<(), EmulatorRunError> {
        let truth = node.drain_truth();
        let events = node.drain_events();
        if let Some((log, truth_ch, events_ch)) = &self.log {
            let mut l = log.lock().expect("log lock");
            let now = wall_ns();
            for t in &truth {
                l.write::<TruthRecord>(*truth_ch, now, t)?;
            }
            for e in events {
                let rec = EventRecord {
                    timestamp_ns: now,
                    time_s: e.time_ns as f64 / 1e9,
                    kind: e.kind.to_owned(),
                    detail: e.detail,
                };
                l.write(*events_ch, now, &rec)?;
            }
        }
        Ok(())
    }
}

/// Run the emulator until a stop is requested ([`bus::shutdown`]) or `max_wall` passes.
/// The bus should be opened without a receive filter, so foreign frames are counted too.
pub fn run(
    opts: EmulatorRunOptions,
    raw: Box<dyn CanBus>,
) -> Result<EmulatorRunSummary, EmulatorRunError> {
    if let Some(path) = &opts.config.fmu {
        let map = match &opts.config.fmu_map {
            Some(m) => fmu::plant::FmuMap::read(m)?,
            None => fmu::plant::FmuMap::default(),
        };
        let map = &map;
        // The command line's check opened it already: the same unpacked copy.
        let fmu = fmu::Fmu::open_shared(path)?;
        return match &opts.daq {
            Daq::Native => {
                let plant = FmuPlant::new(fmu, map, &opts.config)?;
                run_node(native_node(&opts.config, plant)?, &opts, raw)
            }
            Daq::Canopen(m) => {
                let plant = FmuPlant::new(fmu, map, &opts.config)?;
                run_node(canopen_node_with(&opts.config, m, plant)?, &opts, raw)
            }
            Daq::Cia402(m) => {
                let cfg = plant_emulator::cia402::drive_config(&opts.config, m)?;
                let plant = FmuPlant::new(fmu, map, &cfg)?;
                let node = plant_emulator::cia402::cia402_node_with(&cfg, m, plant)?;
                run_node(node, &opts, raw)
            }
        };
    }
    match &opts.daq {
        Daq::Native => {
            let node = EmulatorNode::new(opts.config.clone())?;
            run_node(node, &opts, raw)
        }
        Daq::Canopen(map) => {
            let node = canopen_node(&opts.config, map)?;
            run_node(node, &opts, raw)
        }
        Daq::Cia402(map) => {
            let node = plant_emulator::cia402::cia402_node(&opts.config, map)?;
            run_node(node, &opts, raw)
        }
    }
}

fn run_node<P: Plant, W: WireProfile>(
    mut node: DaqNode<P, W>,
    opts: &EmulatorRunOptions,
    raw: Box<dyn CanBus>,
) -> Result<EmulatorRunSummary, EmulatorRunError> {
    let mut io = match &opts.log {
        Some(path) => {
            let config_json = serde_json::to_string(&opts.config)?;
            let log = LogWriter::create(path, "plant-emulator", &config_json)?.into_shared();
            let (truth_ch, events_ch) = {
                let mut l = log.lock().expect("log lock");
                (
                    l.channel::<TruthRecord>(TRUTH_TOPIC)?,
                    l.channel::<EventRecord>(EVENTS_TOPIC)?,
                )
            };
            let bus: Box<dyn CanBus> = Box::new(RecordingBus::new(raw, log.clone())?);
            Io {
                bus,
                log: Some((log, truth_ch, events_ch)),
                sent: 0,
            }
        }
        None => Io {
            bus: raw,
            log: None,
            sent: 0,
        },
    };
    tracing::info!(bus = io.bus.name(), mode = ?opts.config.mode, "plant emulator up");
    let result = serve(&mut node, &mut io, opts);
    node.shutdown();
    let logged = io.log_node(&mut node);
    // Whatever happened: outputs off in the truth log, counters written, log finished.
    let summary = EmulatorRunSummary {
        syncs_answered: node.syncs_seen(),
        rejected: node.rejected(),
        ignored: node.ignored().clone(),
        lost_by_id: node.lost_by_id().clone(),
        injected: node.injected_faults().clone(),
        frames_sent: io.sent,
        node_time_s: node.now_ns() as f64 / 1e9,
    };
    if let Some((log, _, _)) = &io.log {
        let mut l = log.lock().expect("log lock");
        let mut meta = BTreeMap::new();
        meta.insert("summary".to_owned(), serde_json::to_string(&summary)?);
        l.metadata("plant-emulator-summary", meta)?;
        l.finish()?;
    }
    result.and(logged).map(|()| summary)
}

fn serve<P: Plant, W: WireProfile>(
    node: &mut DaqNode<P, W>,
    io: &mut Io,
    opts: &EmulatorRunOptions,
) -> Result<(), EmulatorRunError> {
    // Here, not before the log: its flusher thread stays free to run on another CPU.
    if let Some(cpu) = opts.cpu {
        if let Err(e) = bus::affinity::pin_current_thread(cpu) {
            tracing::warn!("{e}: running unpinned");
        }
    }
    let start = monotonic_ns();
    let node_now = || monotonic_ns() - start;
    let first = node.startup();
    io.send_all(first)?;
    let mut watch = LockstepWatch::new(&opts.config, monotonic_ns());
    let poll = Duration::from_millis(2);
    let stopped = || {
        opts.stop
            .as_ref()
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst))
    };
    while !bus::shutdown::requested() && !stopped() {
        if opts
            .max_wall
            .is_some_and(|m| monotonic_ns() - start > m.as_nanos() as u64)
        {
            break;
        }
        let timeout = match node.mode() {
            Mode::Realtime => {
                Duration::from_nanos(node.next_deadline_ns().saturating_sub(node_now())).min(poll)
            }
            Mode::Lockstep => poll,
        };
        match io.bus.recv(Some(timeout))? {
            Some(BusEvent::Frame(rx)) => {
                watch.heard(node, &rx.frame, monotonic_ns());
                let t = match node.mode() {
                    Mode::Realtime => node_now(),
                    Mode::Lockstep => node.now_ns(),
                };
                let out = node.on_frame(&rx.frame, t);
                io.send_all(out)?;
            }
            Some(BusEvent::Error(e)) => tracing::warn!("CAN error frame: {}", e.description),
            None => {}
        }
        let out = match node.mode() {
            Mode::Realtime => node.on_tick(node_now()),
            Mode::Lockstep => {
                let mut out = node.on_tick(node.now_ns());
                out.extend(watch.poll(node, monotonic_ns()));
                out
            }
        };
        io.send_all(out)?;
        io.log_node(node)?;
        if let Some(fault) = node.plant().fault() {
            return Err(EmulatorRunError::Plant(fault));
        }
    }
    // Frames already received are still handled (a controller's last command and disable
    // arrive just before the stop request of a supervisor that saw it exit).
    for _ in 0..10_000 {
        match io.bus.recv(Some(Duration::ZERO))? {
            Some(BusEvent::Frame(rx)) => {
                let t = match node.mode() {
                    Mode::Realtime => node_now(),
                    Mode::Lockstep => node.now_ns(),
                };
                let out = node.on_frame(&rx.frame, t);
                io.send_all(out)?;
            }
            Some(BusEvent::Error(_)) => {}
            None => break,
        }
    }
    io.log_node(node)?;
    Ok(())
}

/// The emulator on a thread of its own, until [`EmulatorThread::stop`]: the plant side of an
/// in-process run (tests, benchmarks, campaigns), as `run` would serve it in its own process.
#[derive(Debug)]
pub struct EmulatorThread {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    handle: std::thread::JoinHandle<Result<EmulatorRunSummary, EmulatorRunError>>,
}

impl EmulatorThread {
    /// Serve `bus` with `config`, logging to `log` when given.
    pub fn spawn(config: EmulatorConfig, log: Option<PathBuf>, bus: Box<dyn CanBus>) -> Self {
        Self::spawn_daq(config, Daq::Native, log, bus)
    }

    /// As [`Self::spawn`], as the DAQ `daq`.
    pub fn spawn_daq(
        config: EmulatorConfig,
        daq: Daq,
        log: Option<PathBuf>,
        bus: Box<dyn CanBus>,
    ) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let opts = EmulatorRunOptions {
            log,
            config,
            max_wall: None,
            stop: Some(stop.clone()),
            cpu: None,
            daq,
        };
        Self {
            stop,
            handle: std::thread::spawn(move || run(opts, bus)),
        }
    }

    /// Stop it (outputs to 0 V, its log finished) and wait for it.
    pub fn stop(self) -> Result<EmulatorRunSummary, EmulatorRunError> {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        self.handle.join().expect("the emulator thread panicked")
    }
}
