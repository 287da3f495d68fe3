//! The paper's Figure 1: `V` over `(dx, dv)` at one or more lateral ranges (a row each), one
//! panel per value function, with the zero level set (the boundary of the unsafe set) drawn
//! and, on a panel compared with a baseline, the baseline's zero level dashed and the extra
//! unsafe region shaded.

use std::path::Path;

use anyhow::{Context, Result, bail};
use contour::ContourBuilder;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FAMILY, ImageFormat, diverging, ensure_font};
use crate::reach::ValueFunction;

/// The lateral range of the paper's Figure 1 [m]: the cyclist 1.25 m to the right of the
/// vehicle. Under this model the nominal unsafe set is empty there (the vehicle out-swerves
/// a nominal cyclist at `|dy| >= 1 m`), so the figure shows [`FIGURE_DYS`].
pub const FIGURE_DY: f64 = -1.25;

/// The slices of the default Figure 1 [m]: the paper's, and one where both zero levels show.
pub const FIGURE_DYS: [f64; 2] = [FIGURE_DY, -0.5];

/// One panel of the figure.
pub struct SlicePanel<'a> {
    /// Panel title, e.g. "nominal (Fisac '19)".
    pub title: String,
    /// The value function drawn.
    pub value: &'a ValueFunction,
    /// A baseline whose zero level is drawn dashed and whose safe-but-here-unsafe region is
    /// shaded.
    pub baseline: Option<&'a ValueFunction>,
}

/// `V(dx_i, dv_j, dy)` at the grid's `(dx, dv)` nodes, row-major with `dx` fastest.
fn slice(value: &ValueFunction, dy: f64) -> Result<Vec<f64>> {
    let g = value.grid();
    let [n0, n1, _] = g.shape();
    let mut out = Vec::with_capacity(n0 * n1);
    for j in 0..n1 {
        for i in 0..n0 {
            let s = [g.axes[0].coordinate(i), g.axes[1].coordinate(j), dy];
            out.push(value.value(s).with_context(|| format!("dy = {dy} m is outside the grid's dy axis"))?);
        }
    }
    Ok(out)
}

/// Polylines of the zero level set in `(dx, dv)` coordinates, cut where the marching-squares
/// rings run along the outside of the grid.
fn zero_level(value: &ValueFunction, values: &[f64]) -> Result<Vec<Vec<(f64, f64)>>> {
    level_lines(value.grid(), values, 0.0)
}

/// Polylines of the level set `values = level` of a `(dx, dv)` slice of `grid` (row-major,
/// `dx` fastest) in `(dx, dv)` coordinates, cut where the marching-squares rings run along
/// the outside of the grid.
pub(super) fn level_lines(grid: &crate::reach::Grid, values: &[f64], level: f64) -> Result<Vec<Vec<(f64, f64)>>> {
    let [a0, a1, _] = grid.axes;
    let (h0, h1) = (a0.spacing(), a1.spacing());
    // Marching squares puts node m at m + 0.5 in its own units.
    let builder = ContourBuilder::new(a0.nodes, a1.nodes, false)
        .x_origin(a0.min - 0.5 * h0)
        .x_step(h0)
        .y_origin(a1.min - 0.5 * h1)
        .y_step(h1);
    let lines = builder.lines(values, &[level]).map_err(|e| anyhow::anyhow!("contouring failed: {e:?}"))?;
    let inside = |x: f64, y: f64| {
        x >= a0.min - 0.25 * h0 && x <= a0.max + 0.25 * h0 && y >= a1.min - 0.25 * h1 && y <= a1.max + 0.25 * h1
    };
    let mut out = Vec::new();
    for line in &lines {
        for ls in line.geometry().0.iter() {
            let mut run = Vec::new();
            for p in ls.0.iter() {
                if inside(p.x, p.y) {
                    run.push((p.x, p.y));
                } else if run.len() > 1 {
                    out.push(std::mem::take(&mut run));
                } else {
                    run.clear();
                }
            }
            if run.len() > 1 {
                out.push(run);
            }
        }
    }
    Ok(out)
}

/// The cell of node `m` of a `(dx, dv)` slice of `grid` (row-major, `dx` fastest): its
/// corners in `(dx, dv)`, half a spacing to each side.
pub(super) fn node_cell(grid: &crate::reach::Grid, m: usize) -> [(f64, f64); 2] {
    let [a0, a1, _] = grid.axes;
    let (x, y) = (a0.coordinate(m % a0.nodes), a1.coordinate(m / a0.nodes));
    let (h0, h1) = (0.5 * a0.spacing(), 0.5 * a1.spacing());
    [(x - h0, y - h1), (x + h0, y + h1)]
}

/// A chart over the `(dx, dv)` plane in metres and metres per second.
pub(super) type SliceChart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// A panel's chart over the `(dx, dv)` plane of `grid`, each node a cell, with its axes
/// described.
pub(super) fn slice_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    grid: &crate::reach::Grid,
    caption: &str,
) -> Result<SliceChart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let [a0, a1, _] = grid.axes;
    let (h0, h1) = (a0.spacing(), a1.spacing());
    let mut chart = ChartBuilder::on(area)
        .caption(caption, (FAMILY, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(a0.min - 0.5 * h0..a0.max + 0.5 * h0, a1.min - 0.5 * h1..a1.max + 0.5 * h1)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("dx: longitudinal range [m] (cyclist ahead > 0)")
        .y_desc("dv: range rate [m/s] (closing < 0)")
        .label_style((FAMILY, 14))
        .draw()?;
    Ok(chart)
}

/// Draws the figure to `path` (`.png` or `.svg`): a row of `panels` per lateral range of `dys`.
pub fn render_value_slice(path: &Path, dys: &[f64], panels: &[SlicePanel<'_>]) -> Result<()> {
    if panels.is_empty() {
        bail!("no value function to plot");
    }
    if dys.is_empty() {
        bail!("no lateral range to slice at");
    }
    ensure_font();
    let size = (620 * panels.len() as u32 + 110, 560 * dys.len() as u32);
    match ImageFormat::from_path(path) {
        Some(ImageFormat::Png) => draw(BitMapBackend::new(path, size).into_drawing_area(), dys, panels),
        Some(ImageFormat::Svg) => draw(SVGBackend::new(path, size).into_drawing_area(), dys, panels),
        None => bail!("{}: the file name must end in .png or .svg", path.display()),
    }
    .with_context(|| format!("drawing {}", path.display()))
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, dys: &[f64], panels: &[SlicePanel<'_>]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let (body, bar) = root.split_horizontally(root.dim_in_pixel().0 - 110);
    let cells: Vec<(f64, &SlicePanel<'_>)> = dys.iter().flat_map(|&dy| panels.iter().map(move |p| (dy, p))).collect();
    let slices: Vec<Vec<f64>> = cells.iter().map(|(dy, p)| slice(p.value, *dy)).collect::<Result<_>>()?;
    // One colour scale for all panels, with zero white: the unsafe side scaled to the
    // deepest value (about -r), the safe side to at most 10 m so that the region near the
    // zero level keeps its contrast.
    let scale = ColourScale {
        unsafe_depth: slices.iter().flatten().fold(0.0f64, |m, &v| m.max(-v)).max(0.1),
        safe_height: slices.iter().flatten().fold(0.0f64, |m, &v| m.max(v)).clamp(0.1, 10.0),
    };
    let areas = body.split_evenly((dys.len(), panels.len()));
    for (((dy, panel), values), area) in cells.iter().zip(&slices).zip(&areas) {
        let dy = *dy;
        let g = panel.value.grid();
        let mut chart = slice_chart(area, g, &format!("{}  (dy = {dy} m)", panel.title)).map_err(err)?;
        chart
            .draw_series(
                values.iter().enumerate().map(|(m, v)| Rectangle::new(node_cell(g, m), scale.colour(*v).filled())),
            )
            .map_err(err)?;
        if let Some(base) = panel.baseline {
            let base_values = slice(base, dy)?;
            let extra = ShapeStyle::from(&RGBAColor(110, 0, 150, 0.55)).filled();
            chart
                .draw_series(
                    values
                        .iter()
                        .zip(&base_values)
                        .enumerate()
                        .filter(|(_, (v, b))| **v <= 0.0 && **b > 0.0)
                        .map(|(m, _)| Rectangle::new(node_cell(g, m), extra)),
                )
                .map_err(err)?
                .label("unsafe here, safe for the baseline")
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], extra));
            let dashed = ShapeStyle::from(&BLACK).stroke_width(2);
            let mut first = true;
            for run in zero_level(base, &base_values)? {
                let series = chart.draw_series(DashedLineSeries::new(run, 6, 5, dashed)).map_err(err)?;
                if std::mem::take(&mut first) {
                    series.label("baseline V = 0").legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 14, y)], ShapeStyle::from(&BLACK).stroke_width(1))
                    });
                }
            }
        }
        let solid = ShapeStyle::from(&BLACK).stroke_width(3);
        let mut first = true;
        let mut labelled = panel.baseline.is_some();
        for run in zero_level(panel.value, values)? {
            let series = chart.draw_series(LineSeries::new(run, solid)).map_err(err)?;
            if std::mem::take(&mut first) {
                labelled = true;
                series
                    .label("V = 0 (unsafe inside)")
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], solid));
            }
        }
        if !labelled {
            continue;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 13))
            .draw()
            .map_err(err)?;
    }
    draw_colour_bar(&bar, &scale).map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Maps values to the diverging colours, zero white.
struct ColourScale {
    unsafe_depth: f64,
    safe_height: f64,
}

impl ColourScale {
    fn colour(&self, v: f64) -> RGBColor {
        diverging(if v < 0.0 { v / self.unsafe_depth } else { v / self.safe_height })
    }
}

fn draw_colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scale: &ColourScale,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (lo, hi) = (-scale.unsafe_depth, scale.safe_height);
    let mut chart = ChartBuilder::on(area)
        .caption("V [m]", (FAMILY, 16))
        .margin_top(40)
        .margin_bottom(57)
        .margin_right(10)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..1.0, lo..hi)?;
    chart.configure_mesh().disable_mesh().disable_x_axis().label_style((FAMILY, 13)).draw()?;
    let steps = 200;
    chart.draw_series((0..steps).map(|s| {
        let a = lo + (hi - lo) * s as f64 / steps as f64;
        let b = a + (hi - lo) / steps as f64;
        Rectangle::new([(0.0, a), (1.0, b)], scale.colour((a + b) / 2.0).filled())
    }))?;
    Ok(())
}
