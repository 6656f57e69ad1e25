//! The `controller` command line: drives the pantograph over CAN, against the plant emulator
//! or a real DAQ.

use crate::live::LiveServer;
use crate::run::{run_live, ProcessSignals, RunError, RunOptions, RunSummary};
use anyhow::{anyhow, bail, Context, Result};
use bus::BusSpec;
use canopen::select::DaqSelection;
use clap::Parser;
use controller::canopen::CanopenProfile;
use controller::cia402::Cia402Profile;
use controller::config::{ControllerConfig, ErrorAngle, Mode};
use controller::daq::{DaqProfile, NativeProfile};
use controller::estimator::EstimatorConfig;
use controller::kinematics::Geometry;
use controller::laws::{Gains, LawKind, LAWS};
use controller::schedule::OverrunPolicy;
use std::path::PathBuf;

/// Drives the two-servo pantograph over CAN: produces SYNC, reads the encoder feedback,
/// runs a control law and sends voltage commands, under a safety supervisor. The same binary
/// drives the plant emulator (socketcan:vcan0, local) or a real DAQ (socketcan:can0).
/// Options override the TOML file given with --config, which overrides the defaults.
#[derive(Parser, Debug)]
#[command(version)]
struct Cli {
    /// Bus: socketcan:IFACE (e.g. socketcan:can0) or local[:NAME]; not needed with
    /// --print-config.
    #[arg(long, required_unless_present = "print_config")]
    bus: Option<String>,
    /// TOML file with any ControllerConfig fields (see `--print-config`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Control law (pantograph-model.md §3).
    #[arg(long, value_parser = LawParser)]
    law: Option<LawKind>,
    /// Parameter set: table1 or table2 (pantograph-model.md §3).
    #[arg(long)]
    params: Option<String>,
    #[arg(long = "gain", value_name = "NAME=VALUE", help = gain_help())]
    gains: Vec<String>,
    /// case1, case2, case3, or a scenario TOML file ([trajectory] or waypoints_csv).
    #[arg(long)]
    scenario: Option<String>,
    /// Run length, s (default: the scenario's).
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// lockstep (next SYNC as soon as a cycle is done) or realtime.
    #[arg(long)]
    mode: Option<Mode>,
    /// Control period, ms (0.5-10).
    #[arg(long, allow_negative_numbers = true)]
    period_ms: Option<f64>,
    /// MCAP log of the bus traffic and every cycle's internals.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Commands are limited to ±this many volts.
    #[arg(long, allow_negative_numbers = true)]
    max_voltage: Option<f64>,
    /// Speed estimator: observer or filtered-difference.
    #[arg(long)]
    estimator: Option<String>,
    /// Observer poles in Hz, P1,P2 (default 25,25).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    observer_poles_hz: Option<Vec<f64>>,
    /// The angle the tracking error is taken from: measured (the encoder counts, as the
    /// paper) or estimated (the speed estimator's filtered angle).
    #[arg(long)]
    error_angle: Option<ErrorAngle>,
    /// Cut-off of the filtered difference, Hz (default 50).
    #[arg(long)]
    cutoff_hz: Option<f64>,
    /// Geometry preset: paper (d = 2L) or parallelogram (d = 0).
    #[arg(long)]
    geometry: Option<String>,
    /// Real-time mode: try SCHED_FIFO at this priority and lock memory.
    #[arg(long)]
    rt_priority: Option<i32>,
    /// Real-time mode: spin on the clock for the last this many µs before each SYNC instead of
    /// sleeping through them (less jitter, a busy core).
    #[arg(long)]
    rt_spin_us: Option<f64>,
    /// Real-time mode: pin the control thread to this CPU (an isolated core: see the
    /// README); it must be one this process may run on.
    #[arg(long)]
    cpu: Option<usize>,
    /// Real-time mode, after a stall: skip (default) passes over the slots slept through,
    /// counts them as missed and runs the slot it woke in, so the trajectory keeps the
    /// schedule's time; catch-up sends the missed SYNCs back to back, the trajectory behind
    /// the wall clock until they are done.
    #[arg(long, value_name = "POLICY")]
    overrun: Option<OverrunPolicy>,
    /// The DAQ's wire protocol: native (this project's), canopen (a CiA 401 I/O module and
    /// two CiA 406 encoders, the stock device map) or canopen:MAP.toml.
    #[arg(long, default_value = "native", value_name = "PROFILE")]
    daq: String,
    /// The DAQ's command watchdog to set at enable, ms.
    #[arg(long)]
    watchdog_ms: Option<u16>,
    #[command(flatten)]
    busy_poll: bus::busy_poll::BusyPollArg,
    #[command(flatten)]
    live: LiveArgs,
    /// Print the resolved configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

/// The live view's options, shared by `controller` and `hil run`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct LiveArgs {
    /// Serve a Foxglove live view (WebSocket) on HOST:PORT while the run goes (default
    /// 127.0.0.1:8765). Whoever reaches the port can change gains: bind elsewhere than
    /// loopback only on a trusted network, or add --live-read-only.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR)]
    pub live: Option<String>,
    /// Messages per second per live channel; `full` or 0: every cycle.
    #[arg(long, value_name = "HZ", default_value = "100", requires = "live")]
    pub live_rate: String,
    /// Refuse gain changes from the live view.
    #[arg(long, requires = "live")]
    pub live_read_only: bool,
}

impl LiveArgs {
    /// The server's options, when one is asked for.
    pub fn options(&self) -> Result<Option<crate::live::LiveOptions>> {
        self.live
            .as_deref()
            .map(|addr| crate::live::LiveOptions::parse(addr, &self.live_rate, self.live_read_only))
            .transpose()
            .map_err(|e| anyhow!(e))
    }

    /// The same options as command-line arguments, for a process to pass on.
    pub fn to_args(&self) -> Vec<String> {
        let Some(addr) = &self.live else {
            return vec![];
        };
        let mut args = vec![
            format!("--live={addr}"),
            format!("--live-rate={}", self.live_rate),
        ];
        if self.live_read_only {
            args.push("--live-read-only".into());
        }
        args
    }
}

/// A law by its name (the registry's error when there is none); `--help` lists every law with
/// its description.
#[derive(Debug, Clone, Copy, Default)]
pub struct LawParser;

impl clap::builder::TypedValueParser for LawParser {
    type Value = LawKind;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> std::result::Result<LawKind, clap::Error> {
        clap::builder::StringValueParser::new()
            .try_map(|name| name.parse::<LawKind>())
            .parse_ref(cmd, arg, value)
    }

    fn possible_values(
        &self,
    ) -> Option<Box<dyn Iterator<Item = clap::builder::PossibleValue> + '_>> {
        Some(Box::new(LAWS.iter().map(|l| {
            clap::builder::PossibleValue::new(l.name).help(l.description)
        })))
    }
}

fn gain_help() -> String {
    let names: Vec<&str> = Gains::specs().iter().map(|s| s.name).collect();
    format!(
        "Override one gain, NAME=VALUE (e.g. hsf.c1=10); repeatable. Gains: {}",
        names.join(", ")
    )
}

fn config(cli: &Cli) -> Result<ControllerConfig> {
    let mut c = match &cli.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            toml::from_str(&text)
                .map_err(|e| anyhow!("bad config {}: {}", path.display(), e.message()))?
        }
        None => ControllerConfig::default(),
    };
    if let Some(name) = &cli.scenario {
        let m = controller::scenario::load(name).map_err(|e| anyhow!(e))?;
        c.trajectory = m.trajectory;
        c.duration_s = m.duration_s;
        c.start_in = m.start_in;
        c.scenario = m.name;
    }
    if let Some(p) = &cli.params {
        c.gains = Gains::preset(p)
            .ok_or_else(|| anyhow!("unknown parameter set '{p}': expected table1 or table2"))?;
        c.params = p.clone();
    }
    for g in &cli.gains {
        let (name, value) = g
            .split_once('=')
            .ok_or_else(|| anyhow!("--gain takes NAME=VALUE, got '{g}'"))?;
        let v: f64 = value
            .parse()
            .map_err(|_| anyhow!("--gain {name}: '{value}' is not a number"))?;
        c.gains.set(name, v).map_err(|e| anyhow!(e))?;
        c.params = format!("{}+{name}={value}", c.params);
    }
    if let Some(l) = cli.law {
        c.law = l;
    }
    if let Some(d) = cli.duration {
        c.duration_s = d;
    }
    if let Some(m) = cli.mode {
        c.mode = m;
    }
    if let Some(p) = cli.period_ms {
        c.period_ms = p;
    }
    if let Some(v) = cli.max_voltage {
        c.max_voltage = v;
    }
    if let Some(g) = &cli.geometry {
        c.geometry = Geometry::preset(g)
            .ok_or_else(|| anyhow!("unknown geometry '{g}': expected paper or parallelogram"))?;
    }
    match cli.estimator.as_deref() {
        None => {}
        Some("observer") => {
            c.estimator = EstimatorConfig::Observer {
                poles_hz: [25.0, 25.0],
            }
        }
        Some("filtered-difference") => {
            c.estimator = EstimatorConfig::FilteredDifference { cutoff_hz: 50.0 }
        }
        Some(other) => {
            bail!("unknown estimator '{other}': expected observer or filtered-difference")
        }
    }
    if let Some(p) = &cli.observer_poles_hz {
        c.estimator = EstimatorConfig::Observer {
            poles_hz: [p[0], p[1]],
        };
    }
    if let Some(f) = cli.cutoff_hz {
        c.estimator = EstimatorConfig::FilteredDifference { cutoff_hz: f };
    }
    if let Some(a) = cli.error_angle {
        c.error_angle = a;
    }
    if let Some(spin) = cli.rt_spin_us {
        c.rt_spin_us = spin;
    }
    if cli.rt_priority.is_some() {
        c.rt_priority = cli.rt_priority;
    }
    if cli.cpu.is_some() {
        c.cpu = cli.cpu;
    }
    if let Some(o) = cli.overrun {
        c.overrun = o;
    }
    if let Some(cpu) = c.cpu {
        bus::affinity::check_cpu(cpu)?;
    }
    if let Some(w) = cli.watchdog_ms {
        c.safety.daq_watchdog_ms = w;
    }
    // The kinematic guard runs in `run` itself, before anything is sent or logged.
    c.validate().map_err(|e| anyhow!(e))?;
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
    // Bad input: exit 2 before anything is sent or logged.
    let parsed = config(&cli).and_then(|c| {
        let daq = DaqSelection::parse(&cli.daq)?;
        // Only --print-config goes without a bus, and it stops before one is opened.
        let bus = match &cli.bus {
            Some(b) => Some(BusSpec::parse(b)?),
            None => None,
        };
        Ok((c, bus, daq, cli.live.options()?))
    });
    let (cfg, spec, daq, live) = match parsed {
        Ok(x) => x,
        Err(e) => {
            eprintln!("controller: {e:#}");
            return 2;
        }
    };
    if cli.print_config {
        print!("{}", toml::to_string(&cfg).expect("config serialises"));
        return 0;
    }
    let Some(spec) = spec else {
        eprintln!("controller: --bus is required");
        return 2;
    };
    // Listen before the bus opens: a taken port is bad input, and nothing has moved.
    let live = match live.map(|o| LiveServer::start(&o, &cfg)).transpose() {
        Ok(l) => l,
        Err(e) => {
            eprintln!("controller: {e}");
            return 2;
        }
    };
    if let Some(l) = &live {
        eprintln!("controller: live view on ws://{}", l.addr());
    }
    let opts = RunOptions {
        config: cfg,
        log: cli.log.clone(),
    };
    let tap = live.as_ref().map(LiveServer::tap);
    let result = match daq {
        DaqSelection::Native => open_and_run(&cli, &spec, opts, NativeProfile::new(), tap),
        DaqSelection::Canopen { map, .. } => {
            let period_ns = (opts.config.period_ms * 1e6).round() as u64;
            open_and_run(&cli, &spec, opts, CanopenProfile::new(map, period_ns), tap)
        }
        DaqSelection::Cia402 { map, .. } => {
            let period_ns = (opts.config.period_ms * 1e6).round() as u64;
            open_and_run(&cli, &spec, opts, Cia402Profile::new(map, period_ns), tap)
        }
    };
    if let Some(l) = live {
        l.finish();
    }
    let result = match result {
        Ok(r) => r,
        Err(e) => {
            eprintln!("controller: {e:#}");
            return 2;
        }
    };
    match result {
        Ok(s) => {
            eprintln!(
                "controller: {} cycles, {} feedback frames missing, {} rejected; transport: {} send retries, {} dropped",
                s.cycles,
                s.feedback_missing,
                s.rejected.values().sum::<u64>(),
                s.transport.retries,
                s.transport.dropped
            );
            0
        }
        Err(e) => {
            eprintln!("controller: {e}");
            match e {
                RunError::Interrupted { .. } => 130,
                RunError::Config(_) | RunError::Rejected(_) | RunError::DaqRefused { .. } => 2,
                _ => 1,
            }
        }
    }
}

/// Open the bus with the profile's filter (the kernel filters the rest on SocketCAN) and run.
fn open_and_run<P: DaqProfile + Send>(
    cli: &Cli,
    spec: &BusSpec,
    opts: RunOptions,
    profile: P,
    live: Option<&crate::live::LiveTap>,
) -> Result<std::result::Result<RunSummary, RunError>> {
    // The kernel filters the rest on SocketCAN.
    let bus = cli.busy_poll.wrap(spec.open(&profile.receive_ids())?);
    bus::shutdown::install();
    Ok(run_live(opts, profile, bus, &ProcessSignals, live))
}
