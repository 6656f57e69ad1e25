//! `hil identify`: Km, Tm and the Coulomb band of each axis from excitation logs (or any
//! controller log), with confidence intervals, the fit's residual and a verdict; the measured
//! and fitted responses and, for chirp and multisine logs, the Bode plot; a plant profile the
//! emulator and the controller load.

use anyhow::{bail, Context, Result};
use hil::identify_rig::{plot_axis, render, write_profile, AxisResult, LogRun, TorqueFit};
use hil::logs::{all_controller_logs, read_cycle_series};
use hil::plots::register_font;
use hil_analysis::identify::{fit_axis, AxisData, FitOptions};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Controller logs, or run directories holding them (e.g. a `hil run ident-chirp` run).
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// The result as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Write the measured and fitted responses (and Bode plots of chirp and multisine logs)
    /// here, PNG and SVG.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Write the plant profile (the emulator's [plant] axes and the controller's model) here.
    #[arg(long, value_name = "FILE.toml")]
    profile_out: Option<PathBuf>,
    /// Also fit an input delay of 0-5 whole periods.
    #[arg(long)]
    delay: bool,
    /// Also fit an encoder offset.
    #[arg(long)]
    offset: bool,
    /// Identify this axis only (1 or 2).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    axis: Option<u8>,
    /// A TrueType font for the plots' labels.
    #[arg(long)]
    font: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<i32> {
    let paths = all_controller_logs(&args.logs)?;
    let mut runs = vec![];
    for path in paths {
        let (series, cfg) = read_cycle_series(&path)?;
        runs.push(LogRun { path, series, cfg });
    }
    let period_ms = runs[0].cfg.period_ms;
    if let Some(r) = runs.iter().find(|r| r.cfg.period_ms != period_ms) {
        bail!(
            "{} runs at {} ms, {} at {period_ms} ms: identify logs of one control period together",
            r.path.display(),
            r.cfg.period_ms,
            runs[0].path.display()
        );
    }
    // Volts and a drive's torque are not fitted together, nor two drives of different scales.
    for j in 0..2 {
        let first = runs[0].nm_per_volt(j);
        if let Some(r) = runs.iter().find(|r| r.nm_per_volt(j) != first) {
            let unit = |k: Option<f64>| {
                k.map_or("volts".to_string(), |k| {
                    format!("a drive's torque at {k} N·m per model volt")
                })
            };
            bail!(
                "{} commands joint {} in {}, {} in {}: identify logs of one command unit together",
                r.path.display(),
                j + 1,
                unit(r.nm_per_volt(j)),
                runs[0].path.display(),
                unit(first)
            );
        }
    }
    let period_s = period_ms / 1e3;
    // The model is stepped at 0.1 ms, as the emulator steps its plant.
    let substeps = ((period_ms / 0.1).round() as u32).max(1);
    let opts = FitOptions {
        delay: args.delay,
        offset: args.offset,
        substeps,
    };
    let axes: Vec<usize> = match args.axis {
        Some(a) => vec![usize::from(a) - 1],
        None => vec![0, 1],
    };
    let mut results = vec![];
    for &j in &axes {
        // The logs that excite this axis; without any, every log (a closed-loop run, say).
        let mut logs: Vec<usize> = (0..runs.len())
            .filter(|&i| runs[i].cfg.excitation.program(j).is_some())
            .collect();
        if logs.is_empty() {
            logs = (0..runs.len()).collect();
        }
        let data = AxisData {
            period_s,
            rad_per_count: runs[logs[0]].rad_per_count(),
            segments: logs.iter().map(|&i| runs[i].segment(j)).collect(),
        };
        results.push(AxisResult {
            axis: j,
            fit: fit_axis(&data, opts).map_err(|e| e.to_string()),
            nm_per_volt: runs[logs[0]].nm_per_volt(j),
            logs,
        });
    }
    if args.json {
        let axes: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                let logs: Vec<String> = r.logs.iter().map(|&i| runs[i].name()).collect();
                match &r.fit {
                    Ok(f) => {
                        // A drive's axis in its torque units too.
                        let torque = r.nm_per_volt.map(|k| TorqueFit::of(f, k));
                        serde_json::json!({"axis": r.axis + 1, "logs": logs, "fit": f, "torque": torque})
                    }
                    Err(e) => {
                        serde_json::json!({"axis": r.axis + 1, "logs": logs, "not_identifiable": e})
                    }
                }
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "period_ms": period_ms, "axes": axes })
            )?
        );
    } else {
        print!("{}", render(&results, &runs, opts));
    }
    if let Some(dir) = &args.plots {
        register_font(args.font.as_deref())?;
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        for r in &results {
            if let Ok(f) = &r.fit {
                plot_axis(dir, r, f, &runs, period_s)?;
            }
        }
    }
    let failed: Vec<String> = results
        .iter()
        .filter_map(|r| {
            r.fit
                .as_ref()
                .err()
                .map(|e| format!("axis {}: not identifiable: {e}", r.axis + 1))
        })
        .collect();
    if let Some(first) = failed.first() {
        // No profile from a plant half measured.
        bail!("{first}");
    }
    if let Some(out) = &args.profile_out {
        write_profile(out, &results, &runs)?;
        eprintln!("hil identify: plant profile written to {}", out.display());
    }
    Ok(0)
}
