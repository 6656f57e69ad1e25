//! `hil`: the pantograph HIL tool. Parses the command line and hands it to its command
//! (`cmd/`), which calls the `hil` library; an error becomes one line on stderr and the
//! command's exit status.

mod cmd;

use clap::{Parser, Subcommand};
use std::ffi::OsString;

#[derive(Parser)]
#[command(version, about = "Pantograph hardware-in-the-loop harness")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario: the plant emulator and the controller as two processes on one bus, one
    /// run per case and law, then a comparison like the paper's Table 3.
    Run(cmd::run::Args),
    /// Check whatever answers on the bus against the protocol (as a lab checks a new DAQ):
    /// one pass/fail line per rule with its figure; exit 1 when any rule fails.
    Conformance(cmd::conformance::Args),
    /// The metrics of runs (controller logs, or run directories).
    Report(cmd::report::Args),
    /// One table across runs, laid out like the paper's Table 3.
    Compare(cmd::compare::Args),
    /// The paper's figures (tracking, joint errors, control inputs, sliding surfaces) as PNG
    /// and SVG, several runs overlaid.
    Plot(cmd::plot::Args),
    /// Decoded signals as CSV (controller logs), raw frames as a candump -L or a Vector ASC or
    /// BLF log (any log).
    Export(cmd::export::Args),
    /// Another CAN tool's log (Vector ASC or BLF, ASAM MDF4, candump -L) as an MCAP log of this harness, the DBC
    /// attached.
    Convert(cmd::convert::Args),
    /// Re-run a fresh controller from the configuration in the log on the logged feedback and
    /// check its commands equal the logged ones bit for bit.
    Resim(cmd::resim::Args),
    /// Put a log's frames back on a bus with their original timing (an MCAP log of this
    /// harness, a Vector ASC or BLF log, an MDF4 bus log, or a candump -L log).
    Play(cmd::play::Args),
    /// Is this machine ready for a bench? Kernel CAN, the interface's state and settings,
    /// real-time limits, preemption, isolated CPUs, the timer wake-up latency, and the
    /// controller options that follow; exit 1 when a check fails.
    Doctor(cmd::doctor::Args),
    /// The figures of BENCHMARKS.md: lock-step throughput, round trips, real-time timing,
    /// bus load, report speed.
    Bench(cmd::bench::Args),
    /// Optimise named gains within bounds for an objective over cases and plant variations;
    /// writes a scenario with the best gains.
    Tune(cmd::tune::Args),
    /// One shard of a `hil tune --slurm` evaluation (run by the array's tasks).
    #[command(name = "tune-worker", hide = true)]
    TuneWorker(cmd::tune::WorkerArgs),
    /// Km, Tm and the Coulomb band of each axis from excitation logs (`hil run ident-chirp`),
    /// with confidence intervals and a verdict; plots; a plant profile for the emulator and
    /// the controller. Exit 2 when an axis is not identifiable.
    Identify(cmd::identify::Args),
    /// A scenario over a grid or a Monte-Carlo draw of its configuration, on every core:
    /// `hil campaign FILE.toml` (= `run FILE.toml`), `collect DIR`, `report DIR`.
    Campaign(cmd::campaign::Args),
    /// FMUs for other tools: `hil fmu export controller -o controller.fmu` (the controller in
    /// your model), `hil fmu export plant -o srv02.fmu` (the built-in plant).
    Fmu(cmd::fmu::Args),
    /// List the built-in scenarios.
    Scenarios,
    /// Bus load of a DAQ profile's frame plan (native or CANopen), without stuffing and with
    /// worst-case stuffing.
    Busload(cmd::busload::Args),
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

fn main() {
    let cli = Cli::parse();
    // The prefix of the error line: the command's own where it has always had one.
    let (prefix, outcome) = match cli.command {
        Cmd::Controller { args } => (
            "hil",
            Ok(controller_io::cli::main_with_args(
                std::iter::once(OsString::from("controller")).chain(args),
            )),
        ),
        Cmd::PlantEmulator { args } => (
            "hil",
            Ok(plant_emulator_io::cli::main_with_args(
                std::iter::once(OsString::from("plant-emulator")).chain(args),
            )),
        ),
        Cmd::Run(a) => ("hil run", cmd::run::run(a)),
        Cmd::Conformance(a) => ("hil conformance", cmd::conformance::run(a)),
        Cmd::Report(a) => ("hil", cmd::report::run(a)),
        Cmd::Compare(a) => ("hil", cmd::compare::run(a)),
        Cmd::Plot(a) => ("hil", cmd::plot::run(a)),
        Cmd::Export(a) => ("hil", cmd::export::run(a)),
        Cmd::Convert(a) => ("hil", cmd::convert::run(a)),
        Cmd::Resim(a) => ("hil", cmd::resim::run(a)),
        Cmd::Play(a) => ("hil", cmd::play::run(a)),
        Cmd::Bench(a) => ("hil", cmd::bench::run(a)),
        Cmd::Tune(a) => ("hil tune", cmd::tune::run(a)),
        Cmd::TuneWorker(a) => ("hil tune-worker", cmd::tune::worker(a)),
        Cmd::Doctor(a) => ("hil doctor", cmd::doctor::run(a)),
        Cmd::Identify(a) => ("hil identify", cmd::identify::run(a)),
        Cmd::Campaign(a) => ("hil campaign", cmd::campaign::run(a)),
        Cmd::Fmu(a) => ("hil fmu", cmd::fmu::run(a)),
        Cmd::Scenarios => ("hil", cmd::scenarios::run()),
        Cmd::Busload(a) => ("hil", cmd::busload::run(a)),
    };
    let code = outcome.unwrap_or_else(|e| {
        eprintln!("{prefix}: {e:#}");
        cmd::exit_status(&e)
    });
    std::process::exit(code);
}
