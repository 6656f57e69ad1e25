//! The plots of `hil campaign report`, as PNG and SVG, drawn as `hil plot` draws (plotters,
//! its fonts and colours), one set per case:
//! - `metrics_vs_<axis>_<case>`: each main metric against one axis, the median and the p5–p95
//!   band per law (over the grid's values, or over ten bins of a random axis);
//! - `rms_<axis1>_<axis2>_<case>`: per law, the RMS after t0 over two axes: a heatmap of the
//!   median per cell when both are grids, a scatter of the runs otherwise;
//! - `beats_<a>_vs_<b>_<axis1>_<axis2>_<case>`: where law a beats law b over those axes,
//!   coloured by the margin (b's RMS after t0 minus a's; blue where a is better).

use crate::campaign::report::{rms_by_point, AxisDraw, CampaignResults, METRICS, RMS};
use crate::plots::{register_font, COLORS};
use anyhow::{anyhow, Context, Result};
use hil_analysis::stats::{median, Spread};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Bins of a random axis in the metric plots.
const BINS: usize = 10;

fn slug(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

fn e<E: std::fmt::Display>(err: E) -> anyhow::Error {
    anyhow!("{err}")
}

/// A range around `lo..hi` with a margin, never empty.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06)
        .max(hi.abs().max(lo.abs()) * 1e-3)
        .max(1e-12);
    (lo - pad, hi + pad)
}

/// Viridis, from `t` in [0, 1].
fn sequential(t: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Blue (`t` = 1) through white (0) to red (−1).
fn diverging(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let (towards, f) = if t >= 0.0 {
        (COLORS[0], t)
    } else {
        (COLORS[1], -t)
    };
    let mix = |c: u8| (255.0 + (f64::from(c) - 255.0) * f).round() as u8;
    RGBColor(mix(towards.0), mix(towards.1), mix(towards.2))
}

/// Draw `draw` on a PNG and an SVG of `name` in `out`; the two files go to `written`.
macro_rules! png_and_svg {
    ($written:expr, $out:expr, $name:expr, $size:expr, $draw:expr) => {{
        let png = $out.join(format!("{}.png", $name));
        let svg = $out.join(format!("{}.svg", $name));
        crate::plots::png(&png, $size, |root| $draw(root))?;
        $draw(SVGBackend::new(&svg, $size).into_drawing_area())?;
        $written.push(png);
        $written.push(svg);
    }};
}

/// One law's median and band at each x.
struct Band {
    law: String,
    color: RGBColor,
    /// (x, p5, p50, p95)
    points: Vec<(f64, f64, f64, f64)>,
}

fn draw_metrics<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    panels: &[(&str, Vec<Band>)],
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(e)?;
    let areas = root.split_evenly((panels.len().div_ceil(2), 2));
    for (area, (y_label, bands)) in areas.iter().zip(panels) {
        let all = || bands.iter().flat_map(|b| b.points.iter());
        let (x0, x1) = padded(
            all().map(|p| p.0).fold(f64::INFINITY, f64::min),
            all().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
        );
        let (y0, y1) = padded(
            all().map(|p| p.1).fold(f64::INFINITY, f64::min),
            all().map(|p| p.3).fold(f64::NEG_INFINITY, f64::max),
        );
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(*y_label)
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        for b in bands {
            let color = b.color;
            let mut outline: Vec<(f64, f64)> = b.points.iter().map(|p| (p.0, p.1)).collect();
            outline.extend(b.points.iter().rev().map(|p| (p.0, p.3)));
            chart
                .draw_series(std::iter::once(Polygon::new(outline, color.mix(0.18))))
                .map_err(e)?;
            let medians: Vec<(f64, f64)> = b.points.iter().map(|p| (p.0, p.2)).collect();
            chart
                .draw_series(LineSeries::new(medians.clone(), color.stroke_width(2)))
                .map_err(e)?
                .label(format!("{} (median, p5-p95)", b.law))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            chart
                .draw_series(medians.iter().map(|&p| Circle::new(p, 3, color.filled())))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// What a map shows over two axes: cells of grid values, or scattered points.
enum Layer {
    /// (x index, y index, value) over the grids `xs` × `ys`.
    Cells {
        xs: Vec<f64>,
        ys: Vec<f64>,
        cells: Vec<(usize, usize, f64)>,
    },
    Points(Vec<(f64, f64, f64)>),
}

impl Layer {
    fn values(&self) -> Vec<f64> {
        match self {
            Layer::Cells { cells, .. } => cells.iter().map(|c| c.2).collect(),
            Layer::Points(p) => p.iter().map(|c| c.2).collect(),
        }
    }
}

/// The label of grid index `x` (the chart's coordinates are the indices).
fn grid_label(values: &[f64], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() > 1e-6 || i < 0.0 || i as usize >= values.len() {
        return String::new();
    }
    crate::campaign::spec::show(values[i as usize])
}

/// Maps side by side, one per (title, layer), coloured by `color` of the value over
/// `range`, with a colour bar labelled `bar_label`.
fn draw_maps<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    axes: (&str, &str),
    maps: &[(String, Layer)],
    range: (f64, f64),
    bar_label: &str,
    color: &dyn Fn(f64) -> RGBColor,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(e)?;
    let (w, _) = root.dim_in_pixel();
    let (maps_area, bar_area) = root.split_horizontally(w.saturating_sub(130));
    let areas = maps_area.split_evenly((1, maps.len().max(1)));
    for (area, (name, layer)) in areas.iter().zip(maps) {
        let caption = (name.as_str(), ("sans-serif", 17));
        match layer {
            Layer::Cells { xs, ys, cells } => {
                let mut chart = ChartBuilder::on(area)
                    .caption(caption.0, caption.1)
                    .margin(10)
                    .x_label_area_size(40)
                    .y_label_area_size(70)
                    .build_cartesian_2d(-0.5..xs.len() as f64 - 0.5, -0.5..ys.len() as f64 - 0.5)
                    .map_err(e)?;
                chart
                    .configure_mesh()
                    .disable_mesh()
                    .x_desc(axes.0)
                    .y_desc(axes.1)
                    .x_labels(xs.len().min(12))
                    .y_labels(ys.len().min(12))
                    .x_label_formatter(&|x| grid_label(xs, *x))
                    .y_label_formatter(&|y| grid_label(ys, *y))
                    .label_style(("sans-serif", 13))
                    .axis_desc_style(("sans-serif", 14))
                    .draw()
                    .map_err(e)?;
                // Grey where a cell has no figure.
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(-0.5, -0.5), (xs.len() as f64 - 0.5, ys.len() as f64 - 0.5)],
                        RGBColor(200, 200, 200).filled(),
                    )))
                    .map_err(e)?;
                chart
                    .draw_series(cells.iter().map(|&(i, j, v)| {
                        let (x, y) = (i as f64, j as f64);
                        Rectangle::new([(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)], color(v).filled())
                    }))
                    .map_err(e)?;
            }
            Layer::Points(points) => {
                let (x0, x1) = padded(
                    points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
                    points.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
                );
                let (y0, y1) = padded(
                    points.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
                    points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max),
                );
                let mut chart = ChartBuilder::on(area)
                    .caption(caption.0, caption.1)
                    .margin(10)
                    .x_label_area_size(40)
                    .y_label_area_size(70)
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(e)?;
                chart
                    .configure_mesh()
                    .x_desc(axes.0)
                    .y_desc(axes.1)
                    .label_style(("sans-serif", 13))
                    .axis_desc_style(("sans-serif", 14))
                    .light_line_style(RGBColor(235, 235, 235))
                    .draw()
                    .map_err(e)?;
                chart
                    .draw_series(
                        points
                            .iter()
                            .map(|&(x, y, v)| Circle::new((x, y), 4, color(v).filled())),
                    )
                    .map_err(e)?;
            }
        }
    }
    // The colour bar.
    let (lo, hi) = if range.0 < range.1 {
        range
    } else {
        padded(range.0, range.1)
    };
    let mut bar = ChartBuilder::on(&bar_area)
        .margin_top(40)
        .margin_bottom(50)
        .margin_right(10)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(e)?;
    bar.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(bar_label)
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .draw()
        .map_err(e)?;
    let steps = 100;
    bar.draw_series((0..steps).map(|k| {
        let (a, b) = (
            lo + (hi - lo) * k as f64 / steps as f64,
            lo + (hi - lo) * (k + 1) as f64 / steps as f64,
        );
        Rectangle::new([(0.0, a), (1.0, b)], color((a + b) / 2.0).filled())
    }))
    .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// The distinct values of a grid axis, in order.
fn distinct(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_unstable_by(f64::total_cmp);
    v.dedup();
    v
}

/// Which x group each value falls in, and the groups' x: the values themselves on a grid,
/// ten bins of the range otherwise (log-spaced for a log-uniform axis).
fn groups_of(kind: AxisDraw, values: &[f64]) -> (Vec<usize>, Vec<f64>) {
    if kind == AxisDraw::Grid {
        let xs = distinct(values.iter().copied());
        let at = values
            .iter()
            .map(|v| xs.partition_point(|x| x < v))
            .collect();
        return (at, xs);
    }
    let log = kind == AxisDraw::LogUniform && values.iter().all(|&v| v > 0.0);
    let f = |v: f64| if log { v.ln() } else { v };
    let lo = values.iter().map(|&v| f(v)).fold(f64::INFINITY, f64::min);
    let hi = values
        .iter()
        .map(|&v| f(v))
        .fold(f64::NEG_INFINITY, f64::max);
    let width = (hi - lo) / BINS as f64;
    let bin = |v: f64| {
        if width > 0.0 {
            (((f(v) - lo) / width) as usize).min(BINS - 1)
        } else {
            0
        }
    };
    let centre = |b: usize| {
        let c = lo + width * (b as f64 + 0.5);
        if log {
            c.exp()
        } else {
            c
        }
    };
    (
        values.iter().map(|&v| bin(v)).collect(),
        (0..BINS).map(centre).collect(),
    )
}

/// Write every plot of `c` into `out`; returns the files written.
pub fn write_all(c: &CampaignResults, out: &Path) -> Result<Vec<PathBuf>> {
    let (m, r) = (&c.manifest, &c.runs);
    let mut written = vec![];
    if m.axes.is_empty() {
        return Ok(written);
    }
    register_font(None)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    for (ci, case) in m.cases.iter().enumerate() {
        let rows: Vec<usize> = (0..r.index.len()).filter(|&k| r.case[k] == ci).collect();
        if rows.is_empty() {
            continue;
        }
        // Each metric against each axis.
        for (ai, axis) in m.axes.iter().enumerate() {
            let values: Vec<f64> = rows.iter().map(|&k| r.params[k][ai]).collect();
            let (group, xs) = groups_of(axis.draw, &values);
            let panels: Vec<(&str, Vec<Band>)> = METRICS
                .iter()
                .enumerate()
                .map(|(mi, (_, label))| {
                    let bands = m
                        .laws
                        .iter()
                        .enumerate()
                        .map(|(li, law)| {
                            let mut by_x: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
                            for (n, &k) in rows.iter().enumerate() {
                                let v = r.metrics[k][mi];
                                if r.law[k] == li && !v.is_nan() {
                                    by_x.entry(group[n]).or_default().push(v);
                                }
                            }
                            let points = by_x
                                .into_iter()
                                .map(|(g, v)| {
                                    let s = Spread::of(&v);
                                    (xs[g], s.p5, s.p50, s.p95)
                                })
                                .collect();
                            Band {
                                law: law.clone(),
                                color: COLORS[li % COLORS.len()],
                                points,
                            }
                        })
                        .collect();
                    (*label, bands)
                })
                .collect();
            let title = format!("{}, {case}: the main metrics against {}", m.name, axis.name);
            let name = format!("metrics_vs_{}_{}", slug(&axis.name), slug(case));
            png_and_svg!(written, out, name, (1400, 1500), |root| draw_metrics(
                root, &title, &axis.name, &panels
            ));
        }
        // Every pair of axes: the RMS per law, and each pair of laws against each other.
        let by_point = rms_by_point(c, ci);
        let point_row: BTreeMap<u64, usize> = rows.iter().map(|&k| (r.point[k], k)).collect();
        for i in 0..m.axes.len() {
            for j in i + 1..m.axes.len() {
                let (ax, ay) = (&m.axes[i], &m.axes[j]);
                let grids = ax.draw == AxisDraw::Grid && ay.draw == AxisDraw::Grid;
                let xs = distinct(rows.iter().map(|&k| r.params[k][i]));
                let ys = distinct(rows.iter().map(|&k| r.params[k][j]));
                let cell = |k: usize| {
                    (
                        xs.partition_point(|x| *x < r.params[k][i]),
                        ys.partition_point(|y| *y < r.params[k][j]),
                    )
                };
                // From (row, value) pairs to a layer: medians per cell, or the points.
                let layer = |values: Vec<(usize, f64)>| {
                    if grids {
                        let mut per: BTreeMap<(usize, usize), Vec<f64>> = BTreeMap::new();
                        for (k, v) in values {
                            per.entry(cell(k)).or_default().push(v);
                        }
                        Layer::Cells {
                            xs: xs.clone(),
                            ys: ys.clone(),
                            cells: per
                                .into_iter()
                                .map(|((a, b), v)| (a, b, median(v)))
                                .collect(),
                        }
                    } else {
                        Layer::Points(
                            values
                                .into_iter()
                                .map(|(k, v)| (r.params[k][i], r.params[k][j], v))
                                .collect(),
                        )
                    }
                };
                let how = if grids { "median per cell" } else { "each run" };
                let axes_slug = format!("{}_{}", slug(&ax.name), slug(&ay.name));
                let maps: Vec<(String, Layer)> = m
                    .laws
                    .iter()
                    .enumerate()
                    .map(|(li, law)| {
                        let values = rows
                            .iter()
                            .filter(|&&k| r.law[k] == li && !r.metrics[k][RMS].is_nan())
                            .map(|&k| (k, r.metrics[k][RMS]))
                            .collect();
                        (law.clone(), layer(values))
                    })
                    .collect();
                let all: Vec<f64> = maps.iter().flat_map(|(_, l)| l.values()).collect();
                let range = (
                    all.iter().copied().fold(f64::INFINITY, f64::min),
                    all.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                );
                let span = (range.1 - range.0).max(1e-300);
                let shade = |v: f64| sequential((v - range.0) / span);
                let title = format!("{}, {case}: RMS after t0, sqrt(e1² + e2²), {how}", m.name);
                let name = format!("rms_{axes_slug}_{}", slug(case));
                png_and_svg!(
                    written,
                    out,
                    name,
                    (600 * maps.len() as u32 + 130, 620),
                    |root| draw_maps(
                        root,
                        &title,
                        (&ax.name, &ay.name),
                        &maps,
                        range,
                        "RMS after t0 [rad]",
                        &shade
                    )
                );
                for a in 0..m.laws.len() {
                    for b in a + 1..m.laws.len() {
                        let margins: Vec<(usize, f64)> = by_point
                            .iter()
                            .filter(|(_, v)| !v[a].is_nan() && !v[b].is_nan())
                            .map(|(p, v)| (point_row[p], v[b] - v[a]))
                            .collect();
                        if margins.is_empty() {
                            continue;
                        }
                        let map = layer(margins);
                        let reach = map
                            .values()
                            .iter()
                            .fold(0.0f64, |acc, v| acc.max(v.abs()))
                            .max(1e-300);
                        let shade = |v: f64| diverging(v / reach);
                        let (la, lb) = (&m.laws[a], &m.laws[b]);
                        let title = format!("{}, {case}: where {la} beats {lb}", m.name);
                        let name = format!(
                            "beats_{}_vs_{}_{axes_slug}_{}",
                            slug(la),
                            slug(lb),
                            slug(case)
                        );
                        let label = format!("{lb} − {la} [rad]");
                        let maps = [(
                            format!("RMS after t0, {lb} − {la}, {how} (blue: {la} better)"),
                            map,
                        )];
                        png_and_svg!(written, out, name, (1000, 700), |root| draw_maps(
                            root,
                            &title,
                            (&ax.name, &ay.name),
                            &maps,
                            (-reach, reach),
                            &label,
                            &shade
                        ));
                    }
                }
            }
        }
    }
    Ok(written)
}
