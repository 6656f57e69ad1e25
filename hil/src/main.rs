//! `hil`: the pantograph HIL tool.

mod analysis;
mod bench;
mod conformance;
mod plot;
mod replay;
mod runner;
mod scenario;
mod table;

use anyhow::{bail, Context, Result};
use bus::BusSpec;
use clap::{Parser, Subcommand};
use protocol::busload::{bus_load, frame_bits_unstuffed, frame_bits_worst_case, frame_plan};
use std::ffi::OsString;
use std::path::PathBuf;

#[derive(Parser)]
#[command(version, about = "Pantograph hardware-in-the-loop harness")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

/// The options of `hil run`.
#[derive(clap::Args)]
struct RunArgs {
    /// case1, case2 (default), case3, sim-4.1, sim-4.2, or a scenario TOML file.
    #[arg(default_value = "case2")]
    scenario: String,
    /// socketcan:IFACE or local[:NAME]; default: vcan0 when it works here, else the
    /// user-space bus.
    #[arg(long)]
    bus: Option<String>,
    /// Run everything on real vcan inside a User-Mode Linux guest (kernels without CAN).
    #[arg(long)]
    uml: bool,
    /// Where run directories go.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Run only these laws (comma-separated), overriding the scenario's.
    #[arg(long, value_delimiter = ',')]
    laws: Option<Vec<controller::laws::LawKind>>,
    /// Override every case's duration, s.
    #[arg(long)]
    duration: Option<f64>,
    /// lockstep or realtime, overriding the scenario's.
    #[arg(long)]
    mode: Option<controller::config::Mode>,
    /// Both processes poll the bus this many microseconds before blocking: lock-step runs
    /// about 4x faster, with the same results, when each process has a core of its own
    /// (0: never). Default: 100 on a machine with at least 4 cores, else 0.
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=100_000))]
    busy_poll_us: Option<u64>,
}

/// Cores from which `hil run` busy-polls by default: one per process and two to spare.
const BUSY_POLL_MIN_CORES: usize = 4;

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario: the plant emulator and the controller as two processes on one bus, one
    /// run per case and law, then a comparison like the paper's Table 3.
    Run(RunArgs),
    /// Check whatever answers on the bus against the protocol (as a lab checks a new DAQ):
    /// one pass/fail line per rule with its figure; exit 1 when any rule fails.
    Conformance {
        /// socketcan:IFACE or local[:NAME].
        #[arg(long)]
        bus: String,
        /// SYNC period, ms.
        #[arg(long, default_value_t = 1.0)]
        period_ms: f64,
        /// Feedback must answer SYNC within this many µs (p99).
        #[arg(long, default_value_t = 200.0)]
        latency_bound_us: f64,
        /// Watchdog time to configure and check, ms.
        #[arg(long, default_value_t = 20)]
        watchdog_ms: u16,
    },
    /// The metrics of runs (controller logs, or run directories).
    Report {
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        /// Leave out t < T0 seconds (the start transient).
        #[arg(long, default_value_t = 0.0)]
        t0: f64,
        /// Bit rate for the bus-load figure, bit/s.
        #[arg(long, default_value_t = 1_000_000.0)]
        bitrate: f64,
        /// One JSON object per run instead of text (a list when several).
        #[arg(long)]
        json: bool,
    },
    /// One table across runs, laid out like the paper's Table 3.
    Compare {
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        #[arg(long, default_value_t = 0.0)]
        t0: f64,
    },
    /// The paper's figures (tracking, joint errors, control inputs, sliding surfaces) as PNG
    /// and SVG, several runs overlaid.
    Plot {
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        /// Output directory.
        #[arg(short, long)]
        out: PathBuf,
        /// Only this time window, T0:T1 seconds.
        #[arg(long)]
        zoom: Option<String>,
        /// TrueType font for the labels (default: DejaVu Sans from the system).
        #[arg(long)]
        font: Option<PathBuf>,
    },
    /// Decoded signals as CSV (controller logs), raw frames as a candump -L log (any log).
    Export {
        log: PathBuf,
        #[arg(long)]
        csv: Option<PathBuf>,
        #[arg(long)]
        candump: Option<PathBuf>,
    },
    /// Re-run a fresh controller from the configuration in the log on the logged feedback and
    /// check its commands equal the logged ones bit for bit.
    Resim { log: PathBuf },
    /// Put a log's frames back on a bus with their original timing (an MCAP log of this
    /// harness, or a candump -L log).
    Play {
        log: PathBuf,
        #[arg(long)]
        bus: String,
        /// Playback speed (2 = twice as fast).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Only these IDs (hex, comma-separated, e.g. 080,180).
        #[arg(long, value_delimiter = ',')]
        only: Option<Vec<String>>,
    },
    /// The figures of BENCHMARKS.md: lock-step throughput, round trips, real-time timing,
    /// bus load, report speed.
    Bench {
        /// The bus of the two-process figures.
        #[arg(long, default_value = "local")]
        bus: String,
        /// Length of each real-time run (1, 2 and 5 kHz), s.
        #[arg(long, default_value_t = 60.0)]
        realtime_seconds: f64,
        /// Length of the log the report is timed on, minutes (0 skips it).
        #[arg(long, default_value_t = 10.0)]
        report_minutes: f64,
        /// Run only these sections (comma-separated); all of them by default.
        #[arg(long, value_enum, value_delimiter = ',')]
        only: Vec<bench::Section>,
    },
    /// List the built-in scenarios.
    Scenarios,
    /// Bus load of the protocol's frame plan, without stuffing and with worst-case stuffing.
    Busload {
        /// Control loop rates in Hz.
        #[arg(long = "loop-hz", value_delimiter = ',', default_values_t = vec![1000.0, 2000.0])]
        loop_hz: Vec<f64>,
        /// Bit rates in bit/s.
        #[arg(long, value_delimiter = ',', default_values_t = vec![1_000_000.0, 500_000.0])]
        bitrate: Vec<f64>,
    },
    /// The controller process (as the `controller` binary; `hil controller --help`).
    #[command(disable_help_flag = true)]
    Controller {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
    /// The plant emulator process (as the `plant-emulator` binary).
    #[command(name = "plant-emulator", disable_help_flag = true)]
    PlantEmulator {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
}

fn busload(loop_hz: &[f64], bitrates: &[f64]) -> Result<()> {
    if let Some(bad) = loop_hz
        .iter()
        .chain(bitrates)
        .find(|v| !(v.is_finite() && **v > 0.0))
    {
        bail!("rates must be positive numbers, got {bad}");
    }
    println!("Frame plan (classic CAN, 11-bit IDs; bits per frame without stuffing / worst case):");
    println!(
        "  {:<22} {:>5} {:>5} {:>8} {:>12}",
        "frame", "ID", "bytes", "bits", "rate"
    );
    for f in frame_plan(1.0) {
        let rate = if f.per_second == 1.0 {
            "1 per cycle".to_owned()
        } else {
            format!("{} Hz", f.per_second)
        };
        println!(
            "  {:<22} 0x{:03X} {:>5} {:>3}-{:<3} {:>12}",
            f.name,
            f.id,
            f.len,
            frame_bits_unstuffed(f.len),
            frame_bits_worst_case(f.len),
            rate
        );
    }
    println!();
    println!(
        "  {:>9} {:>11} {:>16} {:>11}",
        "loop", "bit rate", "no stuffing", "worst case"
    );
    for &hz in loop_hz {
        for &br in bitrates {
            let (lo, hi) = bus_load(&frame_plan(hz), br);
            println!(
                "  {:>6} Hz {:>6} kbit/s {:>14.1} % {:>9.1} %{}",
                hz,
                br / 1000.0,
                lo * 100.0,
                hi * 100.0,
                if hi > 1.0 { "  (does not fit)" } else { "" }
            );
        }
    }
    Ok(())
}

/// Errors of input: exit status 2 and nothing created.
struct BadInput(anyhow::Error);

fn run_cmd(args: RunArgs) -> Result<i32, BadInput> {
    let RunArgs {
        scenario,
        bus,
        uml,
        out,
        laws,
        duration,
        mode,
        busy_poll_us,
    } = args;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let busy_poll_us = busy_poll_us.unwrap_or(if cores >= BUSY_POLL_MIN_CORES { 100 } else { 0 });
    let options = runner::ProcessOptions { busy_poll_us };
    if uml {
        return uml_rerun().map_err(BadInput);
    }
    let mut sc = scenario::load(&scenario).map_err(BadInput)?;
    if laws.is_some() || duration.is_some() || mode.is_some() {
        let mut file = sc.source.clone();
        if let Some(l) = laws {
            file.laws = l;
        }
        file.duration_s = duration.or(file.duration_s);
        file.mode = mode.or(file.mode);
        let tmp = std::env::temp_dir().join(format!("hil-scenario-{}.toml", std::process::id()));
        std::fs::write(
            &tmp,
            toml::to_string(&file).map_err(|e| BadInput(e.into()))?,
        )
        .map_err(|e| BadInput(e.into()))?;
        let r = scenario::load(tmp.to_str().expect("temp path is UTF-8"));
        let _ = std::fs::remove_file(&tmp);
        sc = r.map_err(BadInput)?;
        sc.name = file.name.unwrap_or(sc.name);
    }
    let (spec, why) = match bus {
        Some(b) => (
            BusSpec::parse(&b).map_err(|e| BadInput(e.into()))?,
            "as asked",
        ),
        None => runner::best_bus(),
    };
    runner::check_bus(&spec).map_err(BadInput)?;
    eprintln!(
        "hil run: scenario {}, {} run(s), on {spec} ({why}){}",
        sc.name,
        sc.runs.len(),
        if busy_poll_us > 0 {
            format!(", busy-polling {busy_poll_us} us")
        } else {
            String::new()
        }
    );
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let (dir, outcomes, interrupted) = rt
        .block_on(runner::run_scenario(&sc, &spec, &out, options))
        .map_err(BadInput)?;
    let metrics: Vec<&analysis::RunMetrics> =
        outcomes.iter().filter_map(|o| o.metrics.as_ref()).collect();
    let mut report = format!(
        "Scenario {} on {spec}; logs in {}\n\n",
        sc.name,
        dir.display()
    );
    report += &table::render(&metrics);
    for o in outcomes.iter().filter(|o| o.controller_exit != Some(0)) {
        report += &format!(
            "\n{} {}: the controller did not finish (exit {:?}): {}\n",
            o.case,
            o.law,
            o.controller_exit,
            o.controller_message.as_deref().unwrap_or("no message")
        );
    }
    println!("{report}");
    let _ = std::fs::write(dir.join("report.txt"), &report);
    Ok(if interrupted {
        130
    } else if outcomes.iter().all(|o| o.controller_exit == Some(0)) {
        0
    } else {
        1
    })
}

/// `hil run --uml`: the same command again inside a UML guest, on its vcan0.
fn uml_rerun() -> Result<i32> {
    let exe = std::env::current_exe()?;
    let setup = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../vcan-setup.sh");
    if !setup.exists() {
        bail!(
            "--uml needs vcan-setup.sh of the source tree ({} is missing)",
            setup.display()
        );
    }
    let mut args: Vec<OsString> = vec![];
    let mut skip = false;
    for a in std::env::args_os().skip(1) {
        if skip {
            skip = false;
            continue;
        }
        match a.to_str() {
            Some("--uml") => continue,
            Some("--bus") => {
                skip = true;
                continue;
            }
            Some(s) if s.starts_with("--bus=") => continue,
            _ => args.push(a),
        }
    }
    let status = std::process::Command::new(setup)
        .arg("--uml")
        .arg("--")
        .arg(exe)
        .args(args)
        .arg("--bus")
        .arg("socketcan:vcan0")
        .status()
        .context("cannot start vcan-setup.sh --uml")?;
    Ok(status.code().unwrap_or(1))
}

/// Run a log tool: its errors are bad input (exit 2); a failed check returns 1 itself.
fn tool(f: impl FnOnce() -> Result<i32>) -> i32 {
    match f() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("hil: {e:#}");
            2
        }
    }
}

fn all_controller_logs(args: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut v = vec![];
    for a in args {
        v.extend(analysis::controller_logs(a)?);
    }
    Ok(v)
}

fn report_cmd(logs: &[PathBuf], t0: f64, bitrate: f64, json: bool) -> Result<i32> {
    if !(t0.is_finite() && t0 >= 0.0 && bitrate.is_finite() && bitrate >= 1000.0) {
        bail!("--t0 must be zero or positive and --bitrate at least 1000, got {t0} and {bitrate}");
    }
    let paths = all_controller_logs(logs)?;
    let mut all = vec![];
    for p in &paths {
        let m = analysis::analyse_controller_log(p, t0, bitrate)?;
        if !json {
            println!("{}", analysis::render_report(p, &m));
        }
        all.push(m);
    }
    if json {
        let v = if all.len() == 1 {
            serde_json::to_value(&all[0])?
        } else {
            serde_json::to_value(&all)?
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(0)
}

fn compare_cmd(logs: &[PathBuf], t0: f64) -> Result<i32> {
    let paths = all_controller_logs(logs)?;
    let metrics = paths
        .iter()
        .map(|p| analysis::analyse_controller_log(p, t0, 1e6))
        .collect::<Result<Vec<_>>>()?;
    let refs: Vec<&analysis::RunMetrics> = metrics.iter().collect();
    print!("{}", table::render(&refs));
    Ok(0)
}

fn plot_cmd(
    logs: &[PathBuf],
    out: &std::path::Path,
    zoom: Option<&str>,
    font: Option<&std::path::Path>,
) -> Result<i32> {
    let zoom = zoom
        .map(|z| {
            let (a, b) = z
                .split_once(':')
                .ok_or_else(|| anyhow::anyhow!("--zoom takes T0:T1, got '{z}'"))?;
            let p = |v: &str| {
                v.parse::<f64>()
                    .map_err(|_| anyhow::anyhow!("--zoom: '{v}' is not a number"))
            };
            Ok::<_, anyhow::Error>((p(a)?, p(b)?))
        })
        .transpose()?;
    let files = plot::plot(&all_controller_logs(logs)?, out, zoom, font)?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(0)
}

fn export_cmd(
    log: &std::path::Path,
    csv: Option<&std::path::Path>,
    candump: Option<&std::path::Path>,
) -> Result<i32> {
    if csv.is_none() && candump.is_none() {
        bail!("nothing to export: give --csv FILE and/or --candump FILE");
    }
    let (kind, _) = analysis::check_front(log, &["controller", "plant-emulator"])?;
    if let Some(c) = csv {
        if kind != "controller" {
            bail!(
                "--csv needs a controller log; {} is a {kind} log",
                log.display()
            );
        }
        let n = replay::export_csv(log, c)?;
        eprintln!("{n} cycles to {}", c.display());
    }
    if let Some(c) = candump {
        let n = replay::export_candump(log, c)?;
        eprintln!("{n} frames to {}", c.display());
    }
    Ok(0)
}

fn resim_cmd(log: &std::path::Path) -> Result<i32> {
    let (_, front) = analysis::check_front(log, &["controller"])?;
    match replay::resim(log, &front)? {
        replay::Resim::Identical { cycles } => {
            println!("resim: {cycles} cycles, every command identical to the log, bit for bit");
            Ok(0)
        }
        replay::Resim::Diverged {
            cycle,
            logged,
            resimulated,
        } => {
            println!(
                "resim: commands diverge first at cycle {cycle}: logged {:?} mV, re-simulated {}",
                logged,
                resimulated.map_or("no command".into(), |m| format!("{m:?} mV"))
            );
            Ok(1)
        }
    }
}

fn play_cmd(log: &std::path::Path, bus: &str, speed: f64, only: Option<&[String]>) -> Result<i32> {
    if !(speed.is_finite() && speed > 0.0) {
        bail!("--speed must be positive, got {speed}");
    }
    let ids = only
        .map(|v| {
            v.iter()
                .map(|s| {
                    u16::from_str_radix(s.trim_start_matches("0x"), 16)
                        .map_err(|_| anyhow::anyhow!("--only: '{s}' is not a hex CAN ID"))
                })
                .collect::<Result<Vec<u16>>>()
        })
        .transpose()?;
    let frames = replay::playable_frames(log)?;
    let mut b = BusSpec::parse(bus)?.open(&[])?;
    let r = replay::play(&frames, b.as_mut(), speed, ids.as_deref())?;
    println!(
        "played {} frames on {bus} at {speed}x: timing error against the log p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        r.frames, r.error_us.p50, r.error_us.p99, r.error_us.max
    );
    Ok(0)
}

fn conformance_cmd(bus: &str, period_ms: f64, latency_bound_us: f64, watchdog_ms: u16) -> i32 {
    let valid = (0.5..=10.0).contains(&period_ms)
        && (1.0..=1e6).contains(&latency_bound_us)
        && watchdog_ms > 0;
    if !valid {
        eprintln!("hil conformance: period must be 0.5-10 ms and the bounds positive, got {period_ms} ms, {latency_bound_us} us, {watchdog_ms} ms");
        return 2;
    }
    let mut b = match BusSpec::parse(bus).and_then(|s| s.open(&[])) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("hil conformance: {:#}", anyhow::Error::from(e));
            return 2;
        }
    };
    let opts = conformance::Options {
        period_ms,
        latency_bound_us,
        watchdog_ms,
    };
    match conformance::check(b.as_mut(), &opts) {
        Ok(verdicts) => {
            for v in &verdicts {
                println!(
                    "{} {:<44} {}",
                    if v.pass { "PASS" } else { "FAIL" },
                    v.rule,
                    v.figure
                );
            }
            let failed = verdicts.iter().filter(|v| !v.pass).count();
            println!("{} rules, {failed} failed", verdicts.len());
            i32::from(failed > 0)
        }
        Err(e) => {
            eprintln!("hil conformance: {e:#}");
            1
        }
    }
}

fn main() {
    let cli = Cli::parse();
    let code = match cli.command {
        Cmd::Controller { args } => controller::cli::main_with_args(
            std::iter::once(OsString::from("controller")).chain(args),
        ),
        Cmd::PlantEmulator { args } => plant_emulator::cli::main_with_args(
            std::iter::once(OsString::from("plant-emulator")).chain(args),
        ),
        Cmd::Busload { loop_hz, bitrate } => match busload(&loop_hz, &bitrate) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("hil: {e:#}");
                2
            }
        },
        Cmd::Conformance {
            bus,
            period_ms,
            latency_bound_us,
            watchdog_ms,
        } => conformance_cmd(&bus, period_ms, latency_bound_us, watchdog_ms),
        Cmd::Report {
            logs,
            t0,
            bitrate,
            json,
        } => tool(|| report_cmd(&logs, t0, bitrate, json)),
        Cmd::Compare { logs, t0 } => tool(|| compare_cmd(&logs, t0)),
        Cmd::Plot {
            logs,
            out,
            zoom,
            font,
        } => tool(|| plot_cmd(&logs, &out, zoom.as_deref(), font.as_deref())),
        Cmd::Export { log, csv, candump } => {
            tool(|| export_cmd(&log, csv.as_deref(), candump.as_deref()))
        }
        Cmd::Resim { log } => tool(|| resim_cmd(&log)),
        Cmd::Play {
            log,
            bus,
            speed,
            only,
        } => tool(|| play_cmd(&log, &bus, speed, only.as_deref())),
        Cmd::Bench {
            bus,
            realtime_seconds,
            report_minutes,
            only,
        } => tool(|| {
            bench::run(&bench::BenchOptions {
                bus,
                realtime_seconds,
                report_minutes,
                only,
            })
            .map(|()| 0)
        }),
        Cmd::Scenarios => {
            for (n, d) in scenario::BUILTIN {
                println!("{n:<10} {d}");
            }
            0
        }
        Cmd::Run(args) => match run_cmd(args) {
            Ok(c) => c,
            Err(BadInput(e)) => {
                eprintln!("hil run: {e:#}");
                2
            }
        },
    };
    std::process::exit(code);
}
