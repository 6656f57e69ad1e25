//! Identifying a rig from its logs (`hil identify`): the logs as read, one axis's result, the
//! report, the plant profile written for scenario files, and the plots (measured against
//! fitted angles, and the Bode plot of chirp and multisine logs). The fit itself is
//! `hil_analysis::identify`'s.

use crate::logs::CycleSeries;
use crate::plots::{draw, Panel, Series, COLORS};
use crate::runs::scenario::{PlantProfile, ProfilePlant};
use anyhow::{anyhow, Context, Result};
use controller::config::ControllerConfig;
use controller::excitation::{JointModel, Program};
use hil_analysis::identify::{
    frequency_response, model_response, AxisFit, Estimate, FitOptions, FrequencyPoint, Segment,
    MAX_DELAY,
};
use plant_emulator::config::AxisOverrides;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One log as read.
#[derive(Debug)]
pub struct LogRun {
    pub path: PathBuf,
    pub series: CycleSeries,
    pub cfg: ControllerConfig,
}

impl LogRun {
    /// The run's name: its directory (`chirp-axis1-hsf-smc`) or its file.
    pub fn name(&self) -> String {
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
    /// A drive's command is the torque it was sent (whole per mille), in the model's volts.
    pub fn segment(&self, j: usize) -> Segment {
        let rad = self.rad_per_count() * f64::from(self.cfg.encoder_direction[j]);
        let u = match &self.series.drives {
            Some(map) => {
                let d = &map.drives[j];
                let sent = |v: &f64| d.volts_of(d.per_mille_of(*v));
                self.series.u[j].iter().map(sent).collect()
            }
            None => self.series.u[j].clone(),
        };
        Segment {
            u,
            theta: self.series.counts[j]
                .iter()
                .map(|c| c.map(|c| f64::from(c) * rad))
                .collect(),
        }
    }

    /// The torque one model volt of joint `j`'s command stands for, N·m: none when the
    /// command went out as volts.
    pub fn nm_per_volt(&self, j: usize) -> Option<f64> {
        let d = &self.series.drives.as_ref()?.drives[j];
        Some(f64::from(d.rated_torque_mnm) / 1000.0 / d.volts_at_rated_torque)
    }

    pub fn rad_per_count(&self) -> f64 {
        2.0 * std::f64::consts::PI / f64::from(self.cfg.counts_per_rev)
    }
}

/// One axis's result.
#[derive(Debug)]
pub struct AxisResult {
    pub axis: usize,
    pub logs: Vec<usize>,
    pub fit: Result<AxisFit, String>,
    /// N·m per model volt when the axis was driven by a CiA 402 drive in torque.
    pub nm_per_volt: Option<f64>,
}

/// A fit in a drive's torque units: Km in rad/s per N·m, the Coulomb band in N·m.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct TorqueFit {
    pub km_rad_per_nm_s: Estimate,
    pub coulomb_nm: Estimate,
    pub nm_per_model_volt: f64,
}

impl TorqueFit {
    /// `f`, fitted in model volts, in torque units at `nm_per_volt`.
    pub fn of(f: &AxisFit, nm_per_volt: f64) -> Self {
        let scale = |e: Estimate, k: f64| Estimate {
            value: e.value * k,
            ci95: e.ci95 * k,
        };
        Self {
            km_rad_per_nm_s: scale(f.km, 1.0 / nm_per_volt),
            coulomb_nm: scale(f.coulomb_v, nm_per_volt),
            nm_per_model_volt: nm_per_volt,
        }
    }
}

pub fn render(results: &[AxisResult], runs: &[LogRun], opts: FitOptions) -> String {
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
                match r.nm_per_volt.map(|k| TorqueFit::of(f, k)) {
                    None => {
                        s += &format!(
                            "  Km   {:.4} ± {:.4} rad/(V·s)\n  Tm   {:.5} ± {:.5} s\n  u_c  {:.4} ± {:.4} V\n",
                            f.km.value, f.km.ci95, f.tm.value, f.tm.ci95, f.coulomb_v.value, f.coulomb_v.ci95
                        );
                    }
                    Some(t) => {
                        let (km, uc) = (t.km_rad_per_nm_s, t.coulomb_nm);
                        s += &format!(
                            "  Km   {:.4} ± {:.4} rad/(N·m·s) (the model's {:.4} rad/(V·s) at {} N·m per V)\n  Tm   {:.5} ± {:.5} s\n  u_c  {:.5} ± {:.5} N·m ({:.4} V)\n",
                            km.value, km.ci95, f.km.value, t.nm_per_model_volt, f.tm.value, f.tm.ci95, uc.value, uc.ci95, f.coulomb_v.value
                        );
                    }
                }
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
pub fn significant(x: f64, digits: i32) -> f64 {
    if x == 0.0 {
        return 0.0;
    }
    let scale = 10f64.powi(digits - 1 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

pub fn write_profile(out: &Path, results: &[AxisResult], runs: &[LogRun]) -> Result<()> {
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
    // A drive's axis is fitted in torque; the tables hold the model's volts, the unit the laws
    // and the emulator compute in, through the drive map's volts at rated torque.
    let mut torque = String::new();
    for r in results {
        if let (Ok(f), Some(k)) = (&r.fit, r.nm_per_volt) {
            let t = TorqueFit::of(f, k);
            torque += &format!(
                "# axis {}, in the drive's torque: Km {:.5} rad/(N·m·s), u_c {:.5} N·m; {k} N·m per model volt.\n",
                r.axis + 1,
                t.km_rad_per_nm_s.value,
                t.coulomb_nm.value
            );
        }
    }
    let text = format!(
        "# The plant measured by hil identify from {}.\n\
         # hil run SCENARIO --plant THIS: the emulator runs these axes (the rig's twin);\n\
         # hil run SCENARIO --model THIS: the controller's laws and observers assume `model`.\n\
         # Both tables also read as they are in a scenario file.\n{torque}{}",
        names.join(", "),
        toml::to_string(&profile)?
    );
    std::fs::write(out, text).with_context(|| format!("cannot write {}", out.display()))
}

/// The overlay of measured and fitted angles, and the Bode plot of chirp and multisine logs.
pub fn plot_axis(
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
    crate::plots::png(&png, (1200, height), |root| {
        draw(root, &title, &panels, (0.0, end))
    })?;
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
        crate::plots::png(&base.with_extension("png"), (1200, 1000), |root| {
            bode(root, &title, &points, band, &model)
        })?;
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
pub fn lagging(deg: f64) -> f64 {
    if deg > 0.0 {
        deg - 360.0
    } else {
        deg
    }
}

pub fn bode<DB: DrawingBackend>(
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
