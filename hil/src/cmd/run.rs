//! `hil run`: a scenario's runs, both processes on one bus each time, then the comparison.

use super::Failed;
use anyhow::{anyhow, bail, Context, Result};
use bus::BusSpec;
use hil::runs::runner::{self, ProcessOptions};
use hil::runs::scenario::{self, Overrides};
use std::ffi::OsString;
use std::path::PathBuf;

/// The options of `hil run`.
#[derive(clap::Args)]
pub struct Args {
    /// case1, case2 (default), case3, sim-4.1, sim-4.2, ident-step, ident-chirp (`hil
    /// scenarios` says what each runs), or a scenario TOML file.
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
    #[arg(long, value_delimiter = ',', value_parser = controller_io::cli::LawParser)]
    laws: Option<Vec<controller::laws::LawKind>>,
    /// Override every case's duration, s.
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// lockstep or realtime, overriding the scenario's.
    #[arg(long)]
    mode: Option<controller::config::Mode>,
    /// The angle the tracking error is taken from, overriding the scenario's: measured (the
    /// encoder counts, as the paper; the default) or estimated (the speed estimator's
    /// filtered angle).
    #[arg(long, value_name = "ANGLE")]
    error_angle: Option<controller::config::ErrorAngle>,
    /// Both processes poll the bus this many microseconds before blocking: lock-step runs
    /// about 4x faster, with the same results, when each process has a core of its own
    /// (0: never). Default: 100 on a machine with at least 4 cores, else 0.
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=100_000))]
    busy_poll_us: Option<u64>,
    /// A plant profile (`hil identify --profile-out`): the emulator runs its [plant] axes, the
    /// twin of the measured rig.
    #[arg(long, value_name = "FILE.toml")]
    plant: Option<PathBuf>,
    /// A plant profile whose `model` (Km, Tm per joint) the controller's laws and observers
    /// assume.
    #[arg(long, value_name = "FILE.toml")]
    model: Option<PathBuf>,
    /// The DAQ's wire protocol, for both processes: native (default), canopen (the stock
    /// CANopen plant) or canopen:MAP.toml (its device map).
    #[arg(long, value_name = "PROFILE")]
    daq: Option<String>,
    /// Real time, after a stall: skip (default) or catch-up (see `controller --help`).
    #[arg(long, value_name = "POLICY")]
    overrun: Option<controller::schedule::OverrunPolicy>,
    /// The controller serves a Foxglove live view of each run (see `controller --help`).
    #[command(flatten)]
    live: controller_io::cli::LiveArgs,
}

/// Cores from which `hil run` busy-polls by default: one per process and two to spare.
const BUSY_POLL_MIN_CORES: usize = 4;

/// 0 when every run finished and was analysed; errors of input before anything is created
/// (status 2), a failed run (a process, or the analysis of its log) after the report
/// (status 1).
pub fn run(args: Args) -> Result<i32> {
    let Args {
        scenario,
        bus,
        uml,
        out,
        laws,
        duration,
        mode,
        error_angle,
        busy_poll_us,
        plant,
        model,
        daq,
        overrun,
        live,
    } = args;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let busy_poll_us = busy_poll_us.unwrap_or(if cores >= BUSY_POLL_MIN_CORES { 100 } else { 0 });
    // Checked here, so that a bad map is one line before anything starts.
    if let Some(d) = &daq {
        canopen::select::DaqSelection::parse(d)?;
    }
    // A bad address, or a port that is taken, before anything starts.
    if let Some(o) = live.options()? {
        controller_io::live::check_free(&o)?;
    }
    let options = ProcessOptions {
        busy_poll_us,
        daq,
        controller_args: live
            .to_args()
            .into_iter()
            .chain(overrun.map(|o| format!("--overrun={}", o.label())))
            .collect(),
    };
    if uml {
        return uml_rerun();
    }
    let read = |p: Option<PathBuf>| p.map(|p| scenario::PlantProfile::read(&p)).transpose();
    let overrides = Overrides {
        laws,
        duration_s: duration,
        mode,
        error_angle,
        plant_profile: read(plant)?,
        model_profile: read(model)?,
    };
    let sc = scenario::load(&scenario, &overrides)?;
    let (spec, why) = match bus {
        Some(b) => (BusSpec::parse(&b)?, "as asked"),
        None => runner::best_bus(),
    };
    runner::check_bus(&spec)?;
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
    let (dir, outcomes, interrupted) =
        rt.block_on(runner::run_scenario(&sc, &spec, &out, &options))?;
    let metrics: Vec<_> = outcomes.iter().filter_map(|o| o.metrics.as_ref()).collect();
    let mut report = format!(
        "Scenario {} on {spec}; logs in {}\n\n",
        sc.name,
        dir.display()
    );
    report += &hil_analysis::table::render(&metrics);
    let failures: Vec<String> = outcomes.iter().flat_map(|o| o.failures()).collect();
    let cut_off = interrupted.then(|| interruption(&sc, &outcomes));
    if let Some(c) = &cut_off {
        report += &format!("\n{c}\n");
    }
    for f in &failures {
        report += &format!("\n{f}\n");
    }
    println!("{report}");
    let _ = std::fs::write(dir.join("report.txt"), &report);
    if let Some(c) = cut_off {
        eprintln!("hil run: {c}");
        return Ok(super::INTERRUPTED);
    }
    match failures.as_slice() {
        [] => Ok(0),
        [one] => Err(Failed(anyhow!("{one}")).into()),
        [first, rest @ ..] => Err(Failed(anyhow!(
            "{first} (and {} more failure(s), listed in {})",
            rest.len(),
            dir.join("report.txt").display()
        ))
        .into()),
    }
}

/// What Ctrl-C cut short: the run it stopped (how much of it ran, which the table's column
/// covers) and the runs it never started.
fn interruption(sc: &scenario::Scenario, outcomes: &[runner::RunOutcome]) -> String {
    let mut s = "interrupted (Ctrl-C):".to_owned();
    if let (Some(o), Some(plan)) = (outcomes.last(), sc.runs.get(outcomes.len().wrapping_sub(1))) {
        let planned = plan.controller.duration_s;
        match &o.metrics {
            Some(m) => {
                let ran = m.cycles as f64 * plan.controller.period_s();
                s += &format!(
                    " {} {} was cut off after {ran:.3} s of its {planned} s (its column covers that part)",
                    o.case, o.law
                );
            }
            None => s += &format!(" {} {} was cut off before it logged a cycle", o.case, o.law),
        }
    }
    let not_run: Vec<String> = sc.runs[outcomes.len().min(sc.runs.len())..]
        .iter()
        .map(|p| format!("{} {}", p.case, p.law.label()))
        .collect();
    if !not_run.is_empty() {
        s += &format!("; not run: {}", not_run.join(", "));
    }
    s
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
