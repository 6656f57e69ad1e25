//! `hil identify`: Km, Tm and the Coulomb band of each axis from excitation logs (or any
//! controller log), with confidence intervals, the fit's residual and a verdict; the measured
//! and fitted responses and, for chirp and multisine logs, the Bode plot; a plant profile the
//! emulator and the controller load.

use crate::logs::{all_controller_logs, read_cycle_series, CycleSeries};
use crate::plot::{draw, register_font, Panel, Series, COLORS};
use crate::scenario::{PlantProfile, ProfilePlant};
use anyhow::{anyhow, bail, Context, Result};
use controller::config::ControllerConfig;
use controller::excitation::{JointModel, Program};
use hil_analysis::identify::{
    fit_axis, frequency_response, model_response, AxisData, AxisFit, FitOptions, FrequencyPoint,
    Segment, MAX_DELAY,
};
use plant_emulator::config::AxisOverrides;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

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

/// One log as read.
struct LogRun {
    path: PathBuf,
    series: CycleSeries,
    cfg: ControllerConfig,
}

impl LogRun {
    /// The run's name: its directory (`chirp-axis1-hsf-smc`) or its file.
    fn name(&self) -> String {
        let p = if self
            .path
            .file_name()
            .is_some_and(|f| f == "controller.mcap")
        {
            self.path.parent().unwrap_or(&self.path)
        } else {
            &self.path
        };
        p.file_name().map_or_else(
            || p.display().to_string(),
            |f| f.to_string_lossy().into_owned(),
        )
    }

    /// Joint `j`'s segment: the commands and the angles of the counts, relative to power-up.
    fn segment(&self, j: usize) -> Segment {
        let rad = self.rad_per_count() * f64::from(self.cfg.encoder_direction[j]);
        Segment {
            u: self.series.u[j].clone(),
            theta: self.series.counts[j]
                .iter()
                .map(|c| c.map(|c| f64::from(c) * rad))
                .collect(),
        }
    }

    fn rad_per_count(&self) -> f64 {
        2.0 * std::f64::consts::PI / f64::from(self.cfg.counts_per_rev)
    }
}

/// One axis's result.
struct AxisResult {
    axis: usize,
    logs: Vec<usize>,
    fit: Result<AxisFit, String>,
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
            logs,
        });
    }
    if args.json {
        let axes: Vec<serde_json::Value> = results
            .iter()
            .map(|r| {
                let logs: Vec<String> = r.logs.iter().map(|&i| runs[i].name()).collect();
                match &r.fit {
                    Ok(f) => serde_json::json!({"axis": r.axis + 1, "logs": logs, "fit": f}),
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

fn render(results: &[AxisResult], runs: &[LogRun], opts: FitOptions) -> String {
    let mut s = String::new();
    for r in results {
        let names: Vec<String> = r.logs.iter().map(|&i| runs[i].name()).collect();
        s += &format!(
            "axis {} (joint {}), from {}:\n",
            r.axis + 1,
            if r.axis == 0 { "A" } else { "B" },
            names.join(", ")
        );
        match &r.fit {
            Err(e) => s += &format!("  not identifiable: {e}\n"),
            Ok(f) => {
                s += &format!(
                    "  Km   {:.4} ± {:.4} rad/(V·s)\n  Tm   {:.5} ± {:.5} s\n  u_c  {:.4} ± {:.4} V\n",
                    f.km.value, f.km.ci95, f.tm.value, f.tm.ci95, f.coulomb_v.value, f.coulomb_v.ci95
                );
                if opts.delay {
                    s += &format!(
                        "  input delay {} period(s) (searched 0-{MAX_DELAY})\n",
                        f.delay_periods
                    );
                }
                if let Some(o) = f.offset_rad {
                    s += &format!("  encoder offset {:.5} ± {:.5} rad\n", o.value, o.ci95);
                }
                s += &format!(
                    "  residual RMS {:.3e} rad ({:.2} x quantisation), R² {:.6}; {} samples used of {} cycles\n  {}\n",
                    f.rms_residual_rad,
                    f.residual_to_quantisation,
                    f.r_squared,
                    f.samples_used,
                    f.cycles,
                    f.verdict
                );
            }
        }
    }
    s += "(± are 95 % confidence half-widths from the Jacobian and the residual variance)\n";
    s
}

/// Round to `digits` significant digits (profile values read better, and lose nothing the fit
/// resolves).
fn significant(x: f64, digits: i32) -> f64 {
    if x == 0.0 {
        return 0.0;
    }
    let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

fn write_profile(out: &Path, results: &[AxisResult], runs: &[LogRun]) -> Result<()> {
    let cfg = &runs[0].cfg;
    let mut model = [cfg.joint_model(0), cfg.joint_model(1)];
    let mut axes = [AxisOverrides::default(), AxisOverrides::default()];
    for r in results {
        let Ok(f) = &r.fit else { continue };
        let (km, tm) = (significant(f.km.value, 5), significant(f.tm.value, 5));
        model[r.axis] = JointModel { km, tm };
        axes[r.axis] = AxisOverrides {
            km: Some(km),
            tm: Some(tm),
            coulomb_v: Some(significant(f.coulomb_v.value, 4)),
            counts_per_rev: Some(cfg.counts_per_rev),
            encoder_direction: Some(cfg.encoder_direction[r.axis]),
            ..AxisOverrides::default()
        };
    }
    let [axis1, axis2] = axes;
    let profile = PlantProfile {
        model: Some(model),
        plant: ProfilePlant {
            profile: "nominal".into(),
            axis1,
            axis2,
        },
    };
    let names: Vec<String> = runs.iter().map(LogRun::name).collect();
    let text = format!(
        "# The plant measured by hil identify from {}.\n\
         # hil run SCENARIO --plant THIS: the emulator runs these axes (the rig's twin);\n\
         # hil run SCENARIO --model THIS: the controller's laws and observers assume `model`.\n\
         # Both tables also read as they are in a scenario file.\n{}",
        names.join(", "),
        toml::to_string(&profile)?
    );
    std::fs::write(out, text).with_context(|| format!("cannot write {}", out.display()))
}

/// The overlay of measured and fitted angles, and the Bode plot of chirp and multisine logs.
fn plot_axis(
    dir: &Path,
    r: &AxisResult,
    f: &AxisFit,
    runs: &[LogRun],
    period_s: f64,
) -> Result<()> {
    let j = r.axis;
    let mut panels = vec![];
    let mut end = 0.0f64;
    for (n, &i) in r.logs.iter().enumerate() {
        let run = &runs[i];
        let seg = run.segment(j);
        let t = |k: usize| k as f64 * period_s;
        end = end.max(t(seg.u.len()));
        panels.push(Panel {
            y_label: "θ − θ(0) [rad]",
            series: vec![
                Series {
                    label: format!("{}: measured", run.name()),
                    color: COLORS[0],
                    dashed: false,
                    points: seg
                        .theta
                        .iter()
                        .enumerate()
                        .filter_map(|(k, th)| th.map(|th| (t(k), th)))
                        .collect(),
                },
                Series {
                    label: "fitted model".into(),
                    color: COLORS[1],
                    dashed: true,
                    points: f.fitted[n]
                        .iter()
                        .enumerate()
                        .map(|(k, th)| (t(k), *th))
                        .collect(),
                },
            ],
        });
    }
    let title = format!(
        "Axis {}: measured and fitted response (Km {:.4}, Tm {:.5} s, u_c {:.3} V)",
        j + 1,
        f.km.value,
        f.tm.value,
        f.coulomb_v.value
    );
    let name = format!("response_axis{}", j + 1);
    let (png, svg) = (
        dir.join(format!("{name}.png")),
        dir.join(format!("{name}.svg")),
    );
    let height = 300 * panels.len() as u32 + 100;
    draw(
        BitMapBackend::new(&png, (1200, height)).into_drawing_area(),
        &title,
        &panels,
        (0.0, end),
    )?;
    draw(
        SVGBackend::new(&svg, (1200, height)).into_drawing_area(),
        &title,
        &panels,
        (0.0, end),
    )?;
    // The Bode plot of the logs whose program sweeps frequencies.
    for &i in &r.logs {
        let run = &runs[i];
        let band = match run.cfg.excitation.program(j) {
            Some(Program::Chirp { f0_hz, f1_hz, .. } | Program::Multisine { f0_hz, f1_hz, .. }) => {
                (*f0_hz, *f1_hz)
            }
            _ => continue,
        };
        // Windows of about 4 s: a resolution of a quarter hertz, under the lowest 0.5 Hz.
        let nfft = ((4.0 / period_s) as usize).next_power_of_two();
        let points = frequency_response(&run.segment(j), period_s, nfft, band.0, band.1);
        if points.is_empty() {
            continue;
        }
        let base = dir.join(format!("bode_axis{}_{}", j + 1, run.name()));
        let title = format!(
            "Axis {}: frequency response θ/u of {} against the fitted model",
            j + 1,
            run.name()
        );
        let model = |fr: f64| model_response(f.km.value, f.tm.value, f.delay_periods, period_s, fr);
        bode(
            BitMapBackend::new(&base.with_extension("png"), (1200, 1000)).into_drawing_area(),
            &title,
            &points,
            band,
            &model,
        )?;
        bode(
            SVGBackend::new(&base.with_extension("svg"), (1200, 1000)).into_drawing_area(),
            &title,
            &points,
            band,
            &model,
        )?;
    }
    Ok(())
}

/// A phase in (−360°, 0]: this plant lags by 90° and more, so the principal value is unwrapped
/// once.
fn lagging(deg: f64) -> f64 {
    if deg > 0.0 {
        deg - 360.0
    } else {
        deg
    }
}

fn bode<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    points: &[FrequencyPoint],
    band: (f64, f64),
    model: &dyn Fn(f64) -> rustfft::num_complex::Complex64,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e}");
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(e)?;
    let areas = root.split_evenly((3, 1));
    let fs: Vec<f64> = (0..=200)
        .map(|i| band.0 * (band.1 / band.0).powf(f64::from(i) / 200.0))
        .collect();
    let db = |m: f64| 20.0 * m.log10();
    type Row<'a> = (&'a str, Vec<(f64, f64)>, Vec<(f64, f64)>);
    let rows: [Row; 3] = [
        (
            "|θ/u| [dB rad/V]",
            points.iter().map(|p| (p.f_hz, db(p.magnitude))).collect(),
            fs.iter().map(|&f| (f, db(model(f).norm()))).collect(),
        ),
        (
            "phase [deg]",
            points
                .iter()
                .map(|p| (p.f_hz, lagging(p.phase_deg)))
                .collect(),
            fs.iter()
                .map(|&f| (f, lagging(model(f).arg().to_degrees())))
                .collect(),
        ),
        (
            "coherence",
            points.iter().map(|p| (p.f_hz, p.coherence)).collect(),
            vec![],
        ),
    ];
    for (area, (label, measured, fitted)) in areas.iter().zip(rows) {
        let ys = measured.iter().chain(&fitted).map(|p| p.1);
        let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), y| {
            (l.min(y), h.max(y))
        });
        let (lo, hi) = if label == "coherence" {
            (0.0, 1.05)
        } else {
            let pad = ((hi - lo) * 0.08).max(1e-6);
            (lo - pad, hi + pad)
        };
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d((band.0..band.1).log_scale(), lo..hi)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_labels(8)
            .x_desc("f [Hz]")
            .y_desc(label)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        let c0 = COLORS[0];
        // Points where u and θ are less than 0.8 coherent (quantisation at the top of the
        // band) are drawn pale.
        let pale = c0.mix(0.25);
        chart
            .draw_series(measured.iter().zip(points).map(|(&p, fp)| {
                let style = if fp.coherence >= 0.8 {
                    c0.filled()
                } else {
                    pale.filled()
                };
                Circle::new(p, 3, style)
            }))
            .map_err(e)?
            .label("measured (Welch, Hann, 75 % overlap; pale: coherence < 0.8)")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, c0.filled()));
        if !fitted.is_empty() {
            let c1 = COLORS[1];
            chart
                .draw_series(LineSeries::new(fitted, c1.stroke_width(2)))
                .map_err(e)?
                .label("fitted model")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c1.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
