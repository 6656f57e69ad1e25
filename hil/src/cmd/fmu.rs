//! `hil fmu export controller|plant`: the controller, or the built-in plant, as an FMI 3.0 or
//! 2.0 co-simulation FMU for another tool's model.

use anyhow::{anyhow, bail, Result};
use controller::laws::LawKind;
use fmu_export::{Exported, Fmi, Names};
use hil::runs::scenario::{self, Overrides};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Write an FMU: the controller (inputs the two measured joint angles, outputs the two
    /// commands, parameters the law's gains, a step of one control period) or the plant
    /// (inputs the two motor voltages, outputs the two shaft angles and speeds).
    Export(ExportArgs),
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum What {
    Controller,
    Plant,
}

#[derive(clap::Args)]
struct ExportArgs {
    what: What,
    /// The FMU to write.
    #[arg(short, long, value_name = "FILE.fmu")]
    out: PathBuf,
    /// FMI version: 3 (3.0) or 2 (2.0).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
    fmi: u8,
    /// The scenario whose configuration the FMU carries (built-in name or TOML file): the
    /// controller's trajectory, period and limits; the plant's parameters.
    #[arg(long, default_value = "case2")]
    scenario: String,
    /// Which of the scenario's cases (default: its first).
    #[arg(long)]
    case: Option<String>,
    /// The law (default: the scenario's first).
    #[arg(long, value_parser = controller_io::cli::LawParser)]
    law: Option<LawKind>,
    /// A gain's start value, by its dotted name (`hsf.c1=10`); repeatable.
    #[arg(long = "gain", value_name = "NAME=VALUE")]
    gains: Vec<String>,
    /// A plant profile (`hil identify --profile-out`) for the plant's parameters.
    #[arg(long, value_name = "FILE.toml")]
    plant: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<i32> {
    let Command::Export(a) = args.command;
    let overrides = Overrides {
        laws: a.law.map(|l| vec![l]),
        plant_profile: a
            .plant
            .as_deref()
            .map(scenario::PlantProfile::read)
            .transpose()?,
        ..Default::default()
    };
    let sc = scenario::load(&a.scenario, &overrides)?;
    let run = match &a.case {
        None => sc.runs.first(),
        Some(c) => sc.runs.iter().find(|r| &r.case == c),
    }
    .ok_or_else(|| {
        let mut cases: Vec<&str> = sc.runs.iter().map(|r| r.case.as_str()).collect();
        cases.dedup();
        anyhow!(
            "--case {:?}: scenario {} has the cases {cases:?}",
            a.case.as_deref().unwrap_or(""),
            sc.name
        )
    })?;
    if a.what == What::Plant && !a.gains.is_empty() {
        bail!("--gain: the plant FMU has no gains (its parameters are the servos')");
    }
    let mut controller = run.controller.clone();
    for g in &a.gains {
        let (name, value) = g
            .split_once('=')
            .ok_or_else(|| anyhow!("--gain {g:?}: expected NAME=VALUE"))?;
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| anyhow!("--gain {g:?}: {value:?} is not a number"))?;
        controller.gains.set(name.trim(), value)?;
    }
    let fmi = if a.fmi == 2 { Fmi::V2 } else { Fmi::V3 };
    let (exported, names) = match a.what {
        What::Controller => (
            Exported::controller(&controller, &run.plant),
            Names {
                model_identifier: "pantograph_controller".into(),
                model_name: format!("pantograph controller, {} on {}", run.law.label(), run.case),
                description: format!(
                    "The pantograph HIL harness's controller node: {} on {} ({} s), one cycle of {} ms a step",
                    run.law.label(),
                    run.case,
                    controller.duration_s,
                    controller.period_ms
                ),
            },
        ),
        What::Plant => (
            Exported::plant(&run.plant)?,
            Names {
                model_identifier: "srv02_plant".into(),
                model_name: "two SRV02 servos".into(),
                description: format!(
                    "The pantograph HIL harness's plant: two Quanser SRV02 servos (profile {}), motor volts in, shaft angles out",
                    run.plant.profile
                ),
            },
        ),
    };
    let library = fmu_export::find_library()?;
    fmu_export::write_fmu(&a.out, &exported, fmi, &names, &library)?;
    let model = exported.model()?;
    let list = |c: fmu_export::model::Causality| -> String {
        let v: Vec<String> = model
            .variables()
            .into_iter()
            .filter(|v| v.causality == c)
            .map(|v| v.name)
            .collect();
        v.join(" ")
    };
    use fmu_export::model::Causality as C;
    let step = model.experiment().step_s;
    if a.what == What::Plant && !run.plant.disturbances.is_empty() {
        eprintln!(
            "hil fmu: the scenario's input disturbances are not in the plant FMU: its inputs are the motor voltages, to which an importer adds them"
        );
    }
    println!(
        "wrote {}: FMI {} co-simulation, {}; inputs {}; outputs {}; parameters {}; step {}",
        a.out.display(),
        fmi.version(),
        names.model_name,
        list(C::Input),
        list(C::Output),
        list(C::Parameter),
        if model.variable_step() {
            format!("any (default {step} s)")
        } else {
            format!("{step} s")
        }
    );
    Ok(0)
}
