//! `hil plot`: the paper's figures from logs: x and y tracking against the desired path, joint
//! errors, control inputs and sliding surfaces, several runs overlaid, as PNG and SVG.

use crate::logs::{check_front, note_recovery, scan_log_with, stored_config};
use anyhow::{anyhow, bail, Context, Result};
use bus::log::decode_into;
use controller::kinematics::INCH;
use controller::record::{CycleMetricsView, RECORD_TOPIC};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Where a TrueType font for the labels is looked for (Debian's fonts-dejavu-core first).
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

pub(crate) fn register_font(explicit: Option<&Path>) -> Result<()> {
    let path = match explicit {
        Some(p) => p.to_owned(),
        None => FONT_PATHS
            .iter()
            .map(PathBuf::from)
            .find(|p| p.exists())
            .ok_or_else(|| anyhow!("no TrueType font for the labels: install fonts-dejavu-core or give --font FILE.ttf"))?,
    };
    let bytes =
        std::fs::read(&path).with_context(|| format!("cannot read font {}", path.display()))?;
    // Registered once for the process; the bytes live as long as it.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| anyhow!("{} is not a usable TrueType font", path.display()))?;
    Ok(())
}

/// One run's signals.
struct Run {
    label: String,
    t: Vec<f64>,
    records: Vec<CycleMetricsView>,
}

pub(crate) struct Series {
    pub label: String,
    pub color: RGBColor,
    pub dashed: bool,
    pub points: Vec<(f64, f64)>,
}

pub(crate) struct Panel {
    pub y_label: &'static str,
    pub series: Vec<Series>,
}

pub(crate) const COLORS: [RGBColor; 6] = [
    RGBColor(0, 90, 181),
    RGBColor(220, 50, 32),
    RGBColor(0, 150, 60),
    RGBColor(150, 80, 190),
    RGBColor(230, 140, 0),
    RGBColor(60, 60, 60),
];

pub(crate) fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel],
    window: (f64, f64),
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| anyhow!("{e}"))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, panel) in areas.iter().zip(panels) {
        let in_window = |p: &&(f64, f64)| p.0 >= window.0 && p.0 <= window.1;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for s in &panel.series {
            for p in s.points.iter().filter(in_window) {
                lo = lo.min(p.1);
                hi = hi.max(p.1);
            }
        }
        if !lo.is_finite() {
            (lo, hi) = (-1.0, 1.0);
        }
        let pad = ((hi - lo) * 0.08).max(1e-6);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(window.0..window.1, (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(panel.y_label)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for s in &panel.series {
            let color = s.color;
            let style = ShapeStyle {
                color: color.to_rgba(),
                filled: false,
                stroke_width: if s.dashed { 1 } else { 2 },
            };
            let pts: Vec<(f64, f64)> = s.points.iter().filter(in_window).copied().collect();
            if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts, 6, 4, style))
                    .map_err(|e| anyhow!("{e}"))?
                    .label(s.label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            } else {
                chart
                    .draw_series(LineSeries::new(pts, style))
                    .map_err(|e| anyhow!("{e}"))?
                    .label(s.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

fn joint_panel(
    runs: &[Run],
    y_label: &'static str,
    f: fn(&CycleMetricsView) -> &Vec<f64>,
) -> Vec<Panel> {
    (0..2)
        .map(|j| Panel {
            y_label,
            series: runs
                .iter()
                .enumerate()
                .map(|(i, r)| Series {
                    label: format!(
                        "{}, joint {} ({})",
                        r.label,
                        j + 1,
                        if j == 0 { "A" } else { "B" }
                    ),
                    color: COLORS[i % COLORS.len()],
                    dashed: false,
                    points: r
                        .t
                        .iter()
                        .zip(&r.records)
                        .map(|(t, c)| (*t, f(c)[j]))
                        .collect(),
                })
                .collect(),
        })
        .collect()
}

/// Draw every figure of `logs` into `out` (PNG and SVG); returns the files written.
pub fn plot(
    logs: &[PathBuf],
    out: &Path,
    zoom: Option<(f64, f64)>,
    font: Option<&Path>,
) -> Result<Vec<PathBuf>> {
    register_font(font)?;
    let mut runs = vec![];
    for p in logs {
        let (_, front) = check_front(p, &["controller"])?;
        let cfg = stored_config(&front)?;
        let mut scratch = CycleMetricsView::default();
        let mut records = vec![];
        let summary = scan_log_with(
            p,
            move |m| {
                (m.channel.topic == RECORD_TOPIC).then(|| {
                    decode_into(&m.channel.topic, m.data, &mut scratch).map(|()| scratch.clone())
                })
            },
            |_, r| {
                match r.transpose()? {
                    Some(r) if r.e.len() == 2 => records.push(r),
                    _ => {}
                }
                Ok::<(), anyhow::Error>(())
            },
        )?;
        note_recovery(p, &summary);
        if records.is_empty() {
            bail!("{}: no control cycles to plot", p.display());
        }
        runs.push(Run {
            label: format!("{} ({})", cfg.law.label(), cfg.scenario),
            t: records.iter().map(|r| r.t_s).collect(),
            records,
        });
    }
    let end = runs
        .iter()
        .filter_map(|r| r.t.last().copied())
        .fold(0.0, f64::max);
    let window = zoom.unwrap_or((0.0, end));
    if window.0.partial_cmp(&window.1) != Some(std::cmp::Ordering::Less) {
        bail!("--zoom needs T0 < T1, got {}:{}", window.0, window.1);
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // Tracking: desired (dashed, from the first run) against measured, x and y in inches.
    let tracking: Vec<Panel> = (0..2)
        .map(|axis| {
            let mut series = vec![Series {
                label: "desired".into(),
                color: BLACK,
                dashed: true,
                points: runs[0]
                    .t
                    .iter()
                    .zip(&runs[0].records)
                    .map(|(t, c)| (*t, c.xy_desired_m[axis] / INCH))
                    .collect(),
            }];
            for (i, r) in runs.iter().enumerate() {
                series.push(Series {
                    label: r.label.clone(),
                    color: COLORS[i % COLORS.len()],
                    dashed: false,
                    points: r
                        .t
                        .iter()
                        .zip(&r.records)
                        .map(|(t, c)| (*t, c.xy_measured_m[axis] / INCH))
                        .collect(),
                });
            }
            Panel {
                y_label: if axis == 0 { "x [in]" } else { "y [in]" },
                series,
            }
        })
        .collect();
    let figures: Vec<(&str, String, Vec<Panel>)> = vec![
        (
            "tracking",
            "End-effector tracking: x and y against the desired path".into(),
            tracking,
        ),
        (
            "joint_errors",
            "Joint errors e = θd − θ̂".into(),
            joint_panel(&runs, "e [rad]", |c| &c.e),
        ),
        (
            "control_inputs",
            "Control inputs u (as sent)".into(),
            joint_panel(&runs, "u [V]", |c| &c.u),
        ),
        (
            "sliding_surfaces",
            "Sliding surfaces S = ė + λe".into(),
            joint_panel(&runs, "S [rad/s]", |c| &c.s),
        ),
    ];
    let suffix = if zoom.is_some() {
        format!("_zoom_{}-{}", window.0, window.1)
    } else {
        String::new()
    };
    let mut written = vec![];
    for (name, title, panels) in &figures {
        let title = if zoom.is_some() {
            format!("{title} (zoom {}-{} s)", window.0, window.1)
        } else {
            title.clone()
        };
        let png = out.join(format!("{name}{suffix}.png"));
        let svg = out.join(format!("{name}{suffix}.svg"));
        draw(
            BitMapBackend::new(&png, (1200, 900)).into_drawing_area(),
            &title,
            panels,
            window,
        )?;
        draw(
            SVGBackend::new(&svg, (1200, 900)).into_drawing_area(),
            &title,
            panels,
            window,
        )?;
        written.push(png);
        written.push(svg);
    }
    Ok(written)
}
