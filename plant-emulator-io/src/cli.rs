//! The `plant-emulator` command line: two SRV02 servos answering the pantograph protocol.

use crate::run::{run, Daq, EmulatorRunError, EmulatorRunOptions};
use bus::{BusError, BusSpec};
use canopen::select::{DaqSelection, SelectionError};
use clap::Parser;
use plant_emulator::config::{EmulatorConfig, EmulatorConfigError, Mode, ScheduledDisturbance};
use plant_emulator::disturbance::Disturbance;
use std::path::PathBuf;
use std::time::Duration;
use thiserror::Error;

/// Why the command line could not run.
#[derive(Debug, Error)]
enum CliError {
    #[error("cannot read config {}", path.display())]
    ReadConfig {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("bad config {}: {problem}", path.display())]
    BadConfig {
        path: PathBuf,
        problem: EmulatorConfigError,
    },
    #[error(transparent)]
    Config(#[from] EmulatorConfigError),
    #[error(transparent)]
    Daq(#[from] SelectionError),
    #[error("--max-seconds must be positive, got {0}")]
    MaxSeconds(f64),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Cpu(#[from] bus::affinity::CpuError),
    #[error(transparent)]
    Run(#[from] EmulatorRunError),
    #[error(transparent)]
    Fmu(#[from] fmu::FmuError),
    #[error("--fmu-map maps an FMU's variables: give the FMU with --plant-fmu")]
    MapWithoutFmu,
}

/// An error and its sources on one line, `outer: inner: ...`.
fn with_sources(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut next = e.source();
    while let Some(s) = next {
        text.push_str(": ");
        text.push_str(&s.to_string());
        next = s.source();
    }
    text
}

/// Two Quanser SRV02 servos (quantised encoders, amplifier saturation, friction, hard stops,
/// disturbances, a command watchdog) behind the pantograph CAN protocol. Options override the
/// TOML file given with --config, which overrides the defaults.
#[derive(Parser, Debug)]
#[command(version)]
struct Cli {
    /// Bus to serve: socketcan:IFACE (e.g. socketcan:vcan0) or local[:NAME].
    #[arg(long)]
    bus: String,
    /// The DAQ on the bus: native (the pantograph protocol), or canopen[:MAP.toml] (a CiA 401
    /// I/O module and two CiA 406 encoders; the device map's defaults without a file).
    #[arg(long, default_value = "native")]
    daq: String,
    /// The plant as an FMI 2.0 co-simulation FMU instead of the built-in servos: its inputs
    /// take the amplifiers' volts, its outputs are the shaft angles the encoders read.
    #[arg(long, value_name = "FILE.fmu")]
    plant_fmu: Option<PathBuf>,
    /// Which of the FMU's variables are the inputs, angles, speeds and parameters (default:
    /// u1/u2 in, theta1/theta2 out).
    #[arg(long, value_name = "MAP.toml")]
    fmu_map: Option<PathBuf>,
    /// TOML configuration file (same fields as the options, plus per-axis overrides in
    /// [axis1]/[axis2], [[disturbances]] and [faults]).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Plant profile: nominal (the paper), with-links, realistic, six-volt.
    #[arg(long)]
    profile: Option<String>,
    /// lockstep (one period per SYNC, deterministic) or realtime (follows the wall clock).
    #[arg(long)]
    mode: Option<Mode>,
    /// MCAP log of the bus traffic and the plant's truth.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Control period in ms (lock-step: how far one SYNC advances time).
    #[arg(long)]
    period_ms: Option<f64>,
    /// Integration sub-step in ms.
    #[arg(long)]
    substep_ms: Option<f64>,
    /// Command watchdog in ms.
    #[arg(long)]
    watchdog_ms: Option<f64>,
    /// Absolute joint angles at power-up, rad, as THETA1,THETA2 (default: IK of (5, 5) in).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    initial_angles: Option<Vec<f64>>,
    /// The paper's case 3 disturbance: +0.2 V on both inputs for t in [4.0, 4.1) s.
    #[arg(long)]
    case3_impulse: bool,
    /// Seed of the fault injection.
    #[arg(long)]
    fault_seed: Option<u64>,
    /// Probability of dropping each outgoing feedback frame.
    #[arg(long)]
    drop_probability: Option<f64>,
    /// Probability of sending a feedback frame twice.
    #[arg(long)]
    duplicate_probability: Option<f64>,
    /// Probability of flipping one bit of a feedback frame.
    #[arg(long)]
    corrupt_probability: Option<f64>,
    /// Probability of holding a feedback frame back by --delay-ms.
    #[arg(long)]
    delay_probability: Option<f64>,
    #[arg(long)]
    delay_ms: Option<f64>,
    /// Probability of replaying an old feedback frame after a feedback frame.
    #[arg(long)]
    replay_probability: Option<f64>,
    /// Drop the feedback of these SYNC cycles (comma-separated).
    #[arg(long, value_delimiter = ',')]
    drop_feedback_at: Option<Vec<u32>>,
    /// Deliberately wrong DAQ, for the conformance check: the watchdog never trips.
    #[arg(long)]
    ignore_watchdog: bool,
    /// Deliberately wrong DAQ: ESTOP frames are ignored.
    #[arg(long)]
    ignore_estop: bool,
    /// Deliberately wrong DAQ: frames with a bad CRC are acted on.
    #[arg(long)]
    accept_bad_crc: bool,
    /// Deliberately wrong DAQ: a watchdog trip or an e-stop is reported (flags, state) but the
    /// last command keeps driving the outputs.
    #[arg(long)]
    flag_but_keep_driving: bool,
    /// Stop after this many seconds of wall time (default: until SIGINT/SIGTERM).
    #[arg(long)]
    max_seconds: Option<f64>,
    /// Pin the emulator's loop to this CPU (an isolated core, apart from the controller's);
    /// it must be one this process may run on.
    #[arg(long)]
    cpu: Option<usize>,
    #[command(flatten)]
    busy_poll: bus::busy_poll::BusyPollArg,
}

fn config(cli: &Cli) -> Result<EmulatorConfig, CliError> {
    let mut c = match &cli.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|source| CliError::ReadConfig {
                path: path.clone(),
                source,
            })?;
            EmulatorConfig::from_file_text(&text).map_err(|problem| CliError::BadConfig {
                path: path.clone(),
                problem,
            })?
        }
        None => EmulatorConfig::default(),
    };
    macro_rules! set {
        ($field:expr, $opt:expr) => {
            if let Some(v) = $opt.clone() {
                $field = v;
            }
        };
    }
    set!(c.profile, cli.profile);
    set!(c.mode, cli.mode);
    set!(c.period_ms, cli.period_ms);
    set!(c.substep_ms, cli.substep_ms);
    set!(c.watchdog_ms, cli.watchdog_ms);
    set!(c.faults.seed, cli.fault_seed);
    set!(c.faults.drop_probability, cli.drop_probability);
    set!(c.faults.duplicate_probability, cli.duplicate_probability);
    set!(c.faults.corrupt_probability, cli.corrupt_probability);
    set!(c.faults.delay_probability, cli.delay_probability);
    set!(c.faults.delay_ms, cli.delay_ms);
    set!(c.faults.replay_probability, cli.replay_probability);
    set!(c.faults.drop_feedback_at_cycles, cli.drop_feedback_at);
    if let Some(a) = &cli.initial_angles {
        c.initial_angles_rad = [a[0], a[1]];
    }
    if cli.plant_fmu.is_some() {
        c.fmu = cli.plant_fmu.clone();
    }
    if cli.fmu_map.is_some() {
        c.fmu_map = cli.fmu_map.clone();
    }
    if cli.case3_impulse {
        c.disturbances.push(ScheduledDisturbance {
            axis: None,
            disturbance: Disturbance::PAPER_CASE3,
        });
    }
    c.faults.ignore_watchdog |= cli.ignore_watchdog;
    c.faults.ignore_estop |= cli.ignore_estop;
    c.faults.accept_bad_crc |= cli.accept_bad_crc;
    c.faults.flag_but_keep_driving |= cli.flag_but_keep_driving;
    c.validate()?;
    Ok(c)
}

/// Run the command line `args` (program name first); returns the exit status.
pub fn main_with_args<I, T>(args: I) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli: Cli = match bus::parse_args(args) {
        Ok(c) => c,
        Err(code) => return code,
    };
    bus::init_tracing();
    match real_main(cli) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("plant-emulator: {}", with_sources(&e));
            2
        }
    }
}

/// The DAQ of `--daq`.
fn daq(spec: &str) -> Result<Daq, CliError> {
    Ok(match DaqSelection::parse(spec)? {
        DaqSelection::Native => Daq::Native,
        DaqSelection::Canopen { map, .. } => Daq::Canopen(map),
        DaqSelection::Cia402 { map, .. } => Daq::Cia402(map),
    })
}

fn real_main(cli: Cli) -> Result<(), CliError> {
    let config = config(&cli)?;
    let daq = daq(&cli.daq)?;
    if config.fmu_map.is_some() && config.fmu.is_none() {
        return Err(CliError::MapWithoutFmu);
    }
    if let Some(path) = &config.fmu {
        // Refused before anything moves: an archive that is no FMU, a map that does not parse.
        fmu::Fmu::open_shared(path)?;
        if let Some(m) = &config.fmu_map {
            fmu::plant::FmuMap::read(m)?;
        }
    }
    let bus = BusSpec::parse(&cli.bus)?;
    let max_wall = match cli.max_seconds {
        Some(s) if !(s.is_finite() && s > 0.0) => return Err(CliError::MaxSeconds(s)),
        Some(s) => Some(Duration::from_secs_f64(s)),
        None => None,
    };
    if let Some(cpu) = cli.cpu {
        bus::affinity::check_cpu(cpu)?;
    }
    bus::shutdown::install();
    // Opened before the log is created: a bus that cannot be opened leaves no log behind.
    let raw = cli.busy_poll.wrap(bus.open(&[])?);
    let result = run(
        EmulatorRunOptions {
            log: cli.log.clone(),
            config,
            max_wall,
            stop: None,
            cpu: cli.cpu,
            daq,
        },
        raw,
    );
    match result {
        Ok(summary) => {
            eprintln!(
                "plant-emulator: answered {} SYNCs, rejected {} frames, {:.3} s simulated",
                summary.syncs_answered,
                summary.rejected.values().sum::<u64>(),
                summary.node_time_s
            );
            Ok(())
        }
        Err(e) => Err(e.into()),
    }
}
