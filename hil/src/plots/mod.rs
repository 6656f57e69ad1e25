//! The plots, drawn with plotters in one style: `hil plot`'s here, a campaign report's in
//! [`campaign_report`], `hil identify`'s (`crate::identify_rig`) with the drawing below.
//!
//! `hil plot`: the paper's figures from logs: x and y tracking against the desired path, joint
//! errors, control inputs and sliding surfaces, several runs overlaid, as PNG and SVG.

pub mod campaign_report;

use crate::logs::{check_front, note_recovered_cycles, scan_log_with, stored_config};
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

pub fn register_font(explicit: Option<&Path>) -> Result<()> {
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

#[derive(Debug)]
pub(crate) struct Series {
    pub label: String,
    pub color: RGBColor,
    pub dashed: bool,
    pub points: Vec<(f64, f64)>,
}

#[derive(Debug)]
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

/// How a backend strokes a path wider than a pixel.
pub(crate) trait Stroke {
    /// plotters' bitmap backend fills a thick path as one polygon whose inner corners are not
    /// capped: at a dense series' sharp reversals (a chattering u) they reach tens of pixels
    /// beyond the data. Such a backend gets every segment drawn on its own, without joins.
    const JOINS_OVERSHOOT: bool;
}

/// A PNG of `size` pixels at `path`, drawn by `draw` into a pixel buffer and encoded with the
/// png crate (plotters' own file encoder would build the whole image crate for it).
pub(crate) fn png<T>(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend<'_>, Shift>) -> Result<T>,
) -> Result<T> {
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    let drawn = draw(BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area())?;
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut encoder = ::png::Encoder::new(std::io::BufWriter::new(file), size.0, size.1);
    encoder.set_color(::png::ColorType::Rgb);
    encoder.set_depth(::png::BitDepth::Eight);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(&pixels))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(drawn)
}

impl Stroke for BitMapBackend<'_> {
    const JOINS_OVERSHOOT: bool = true;
}

impl Stroke for SVGBackend<'_> {
    const JOINS_OVERSHOOT: bool = false;
}

/// Where a panel went in the picture: the pixel columns the window's start and end map to,
/// the pixel rows of the top and the bottom of its value range, and those values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PanelFrame {
    pub x_px: (i32, i32),
    pub y_px: (i32, i32),
    pub x: (f64, f64),
    pub y: (f64, f64),
}

/// Draw `panels` one above the other over the time `window`; where each panel went.
pub(crate) fn draw<DB: DrawingBackend + Stroke>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel],
    window: (f64, f64),
) -> Result<Vec<PanelFrame>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let root = root
        .titled(title, ("sans-serif", 26))
        .map_err(|e| anyhow!("{e}"))?;
    let areas = root.split_evenly((panels.len(), 1));
    let mut frames = vec![];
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
        let y_range = (lo - pad, hi + pad);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d(window.0..window.1, y_range.0..y_range.1)
            .map_err(|e| anyhow!("{e}"))?;
        // plotters maps the ranges onto the plotting area's first to last pixel.
        let (xp, yp) = chart.plotting_area().get_pixel_range();
        frames.push(PanelFrame {
            x_px: (xp.start, xp.end - 1),
            y_px: (yp.start, yp.end - 1),
            x: window,
            y: y_range,
        });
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
            let drawn = (if s.dashed {
                chart.draw_series(DashedLineSeries::new(pts, 6, 4, style))
            } else if DB::JOINS_OVERSHOOT {
                chart.draw_series(
                    pts.windows(2)
                        .map(|w| PathElement::new(vec![w[0], w[1]], style)),
                )
            } else {
                chart.draw_series(LineSeries::new(pts, style))
            })
            .map_err(|e| anyhow!("{e}"))?;
            if !s.label.is_empty() {
                let width = style.stroke_width;
                drawn.label(s.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(width))
                });
            }
        }
        if panel.series.iter().any(|s| !s.label.is_empty()) {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 15))
                .draw()
                .map_err(|e| anyhow!("{e}"))?;
        }
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(frames)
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
        note_recovered_cycles(p, &summary, records.len() as u64, cfg.period_s());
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
        self::png(&png, (1200, 900), |root| draw(root, &title, panels, window))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A case-2-like SMC command: a slow part under a switching term that flips sign every
    /// sample (chattering at the sampling rate), 10 s at 1 kHz: about 12 samples per pixel
    /// column of a 1200-pixel-wide figure.
    fn chattering(n: usize) -> Vec<(f64, f64)> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let slow = 0.5 * (2.0 * std::f64::consts::PI * 0.4 * t).sin();
                let sw = if k % 2 == 0 { 0.23 } else { -0.23 };
                // An amplitude that varies, so that reversals are sharp at every angle.
                (t, slow + sw * (1.0 + 0.5 * (7.0 * t).sin()))
            })
            .collect()
    }

    /// How far a pixel of a 2-pixel line may lie from the line itself: its half width, and
    /// the rounding of the corners of each segment's polygon to whole pixels.
    const LINE_REACH_PX: f64 = 2.0;

    /// Pixel x (column) and y (row) of a value in a panel, as the chart maps it: linear, y up.
    fn to_px(f: &PanelFrame, (x, y): (f64, f64)) -> (f64, f64) {
        let (w, h) = (
            f64::from(f.x_px.1 - f.x_px.0),
            f64::from(f.y_px.1 - f.y_px.0),
        );
        (
            f64::from(f.x_px.0) + (x - f.x.0) / (f.x.1 - f.x.0) * w,
            f64::from(f.y_px.1) - (y - f.y.0) / (f.y.1 - f.y.0) * h,
        )
    }

    /// Rows the polyline through `px` (pixel points, x increasing) covers within columns
    /// [c - reach, c + reach]: the data's own extent there, interpolated between samples.
    fn data_rows(px: &[(f64, f64)], c: f64) -> Option<(f64, f64)> {
        let (lo_x, hi_x) = (c - LINE_REACH_PX, c + LINE_REACH_PX);
        let mut rows: Option<(f64, f64)> = None;
        for w in px.windows(2) {
            let ((x0, y0), (x1, y1)) = (w[0], w[1]);
            let (a, b) = (x0.max(lo_x), x1.min(hi_x));
            if a > b {
                continue;
            }
            let at = |x: f64| {
                if x1 > x0 {
                    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
                } else {
                    y0
                }
            };
            for y in [at(a), at(b)] {
                rows = Some(rows.map_or((y, y), |(l, h)| (l.min(y), h.max(y))));
            }
        }
        rows
    }

    #[test]
    fn a_dense_trace_in_the_png_stays_within_the_data_at_every_column() {
        register_font(None).expect("a TrueType font for the labels, as hil plot needs");
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("u.png");
        // A colour per panel, so that each panel's trace is told apart in the picture.
        let colors = [COLORS[1], COLORS[2]];
        let series = |points, color| Panel {
            y_label: "u [V]",
            series: vec![Series {
                // No label: no legend box over the trace for this check.
                label: String::new(),
                color,
                dashed: false,
                points,
            }],
        };
        let u1 = chattering(10_000);
        // The second joint's command: the same chattering mirrored, reaching the panel's foot.
        let u2: Vec<(f64, f64)> = u1.iter().map(|&(t, u)| (t, -u)).collect();
        let panels = [series(u1.clone(), colors[0]), series(u2.clone(), colors[1])];
        let frames = super::png(&png, (1200, 900), |root| {
            draw(root, "test", &panels, (0.0, 10.0))
        })
        .unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        let (width, height) = (info.width as i32, info.height as i32);
        let is_trace = |x: i32, y: i32, c: RGBColor| {
            let i = ((y * width + x) * 3) as usize;
            buf[i..i + 3] == [c.0, c.1, c.2]
        };
        let tolerance = LINE_REACH_PX;
        for ((frame, data), color) in frames.iter().zip([&u1, &u2]).zip(colors) {
            let px: Vec<(f64, f64)> = data.iter().map(|&p| to_px(frame, p)).collect();
            let (mut columns, mut strays) = (0, vec![]);
            for x in frame.x_px.0..=frame.x_px.1 {
                let Some((top, bottom)) = data_rows(&px, f64::from(x)) else {
                    continue;
                };
                columns += 1;
                for y in 0..height {
                    if is_trace(x, y, color) {
                        let off = (top - f64::from(y)).max(f64::from(y) - bottom);
                        if off > tolerance {
                            strays.push((x, y, off));
                        }
                    }
                }
            }
            assert!(columns > 1000, "{columns} columns checked of {frame:?}");
            assert!(
                strays.is_empty(),
                "{} trace pixels beyond the data (column, row, pixels off), first {:?}, worst {:?}",
                strays.len(),
                strays.first(),
                strays.iter().map(|s| s.2).fold(0.0, f64::max)
            );
        }
    }
}
