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
use crate::reach::{Axis, Encounter, Model, ValueFunction};

/// The lateral range of the paper's Figure 1 [m]: the cyclist 1.25 m to the right of the
/// vehicle. Under the paper's model the nominal unsafe set is empty there (its vehicle
/// out-swerves a nominal cyclist at `|dy| >= 1 m`), so its figure shows [`FIGURE_DYS`].
pub const FIGURE_DY: f64 = -1.25;

/// The slices of the paper's game's default Figure 1 [m]: the paper's, and one where both
/// zero levels show.
pub const FIGURE_DYS: [f64; 2] = [FIGURE_DY, -0.5];

/// The vehicle's speeds of the game with speed's default Figure 1 [m/s], at the paper's
/// lateral range.
pub const FIGURE_SPEEDS: [f64; 3] = [5.0, 10.0, 15.0];

/// One slice: a lateral range and, in the game with the vehicle's speed, that speed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slice {
    /// The lateral range `dy` [m].
    pub dy: f64,
    /// The vehicle's speed `v` [m/s] (the game with speed needs it; the paper's ignores it).
    pub speed: Option<f64>,
}

impl Slice {
    /// "dy = -1.25 m, v = 10 m/s".
    pub fn label(&self) -> String {
        match self.speed {
            Some(v) => format!("dy = {} m, v = {v} m/s", self.dy),
            None => format!("dy = {} m", self.dy),
        }
    }
}

/// The slices of Figure 1 of `model`'s game: each lateral range of `dys` (default: the
/// paper's two, or the paper's alone in the game with speed) at each speed of `speeds`
/// (default [`FIGURE_SPEEDS`]; the paper's game has no speed axis and ignores them), a row each.
pub fn figure_slices(model: &Model, dys: Option<&[f64]>, speeds: Option<&[f64]>) -> Vec<Slice> {
    match model {
        Model::Paper { .. } => dys.unwrap_or(&FIGURE_DYS).iter().map(|&dy| Slice { dy, speed: None }).collect(),
        Model::Speed { .. } => {
            let speeds = speeds.unwrap_or(&FIGURE_SPEEDS);
            let dys = dys.unwrap_or(&[FIGURE_DY]);
            dys.iter().flat_map(|&dy| speeds.iter().map(move |&v| Slice { dy, speed: Some(v) })).collect()
        }
    }
}

/// Why a value function cannot be sliced there.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum SliceError {
    /// `dy` lies off the grid.
    #[error("dy = {dy} m lies outside the grid's dy axis [{min}, {max}] m")]
    Dy {
        /// What was asked [m].
        dy: f64,
        /// The axis's first node [m].
        min: f64,
        /// Its last node [m].
        max: f64,
    },
    /// The game with speed slices at a speed.
    #[error("the value function is of the game with the vehicle's speed: give the speed of the slice")]
    MissingSpeed,
    /// The speed lies off the grid.
    #[error("the speed {speed} m/s lies outside the grid's v axis [{min}, {max}] m/s")]
    Speed {
        /// What was asked [m/s].
        speed: f64,
        /// The axis's first node [m/s].
        min: f64,
        /// Its last node [m/s].
        max: f64,
    },
}

/// The `(dx, dv)` plane of a slice, a cell per node: the grid's `dx` axis and its `dv` axis
/// (the paper's game), or the `dv = v_c - v` its `v_c` nodes give at the slice's speed (the
/// game with speed: the relative speeds that exist there).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Longitudinal range [m].
    pub dx: Axis,
    /// Range rate [m/s].
    pub dv: Axis,
    /// The slice.
    pub slice: Slice,
}

impl Plane {
    /// The plane of `value` at `slice`.
    pub fn of(value: &ValueFunction, slice: Slice) -> Result<Self, SliceError> {
        let g = value.grid();
        let dy = g.axes[2];
        if !(slice.dy >= dy.min && slice.dy <= dy.max) {
            return Err(SliceError::Dy { dy: slice.dy, min: dy.min, max: dy.max });
        }
        match value.model() {
            Model::Paper { .. } => Ok(Self { dx: g.axes[0], dv: g.axes[1], slice: Slice { speed: None, ..slice } }),
            Model::Speed { .. } => {
                let v = slice.speed.ok_or(SliceError::MissingSpeed)?;
                let speeds = g.axes[3];
                if !(v >= speeds.min && v <= speeds.max) {
                    return Err(SliceError::Speed { speed: v, min: speeds.min, max: speeds.max });
                }
                let vc = g.axes[1];
                Ok(Self { dx: g.axes[0], dv: Axis::new(vc.min - v, vc.max - v, vc.nodes), slice })
            }
        }
    }

    /// Its nodes.
    pub fn len(&self) -> usize {
        self.dx.nodes * self.dv.nodes
    }

    /// Whether it has no nodes (never: axes have at least two).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The state at node `m` (row-major, `dx` fastest).
    pub fn encounter(&self, m: usize) -> Encounter {
        let (x, v) = (self.dx.coordinate(m % self.dx.nodes), self.dv.coordinate(m / self.dx.nodes));
        Encounter { dx: x, dv: v, dy: self.slice.dy, speed: self.slice.speed, yaw: 0.0 }
    }
}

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

/// The panels of Figure 1: the nominal value function, then the comfort-aware one (with the
/// nominal one as its baseline) when there is one.
pub fn value_panels<'a>(nominal: &'a ValueFunction, comfort: Option<&'a ValueFunction>) -> Vec<SlicePanel<'a>> {
    let mut panels = vec![SlicePanel { title: "nominal (Fisac '19)".into(), value: nominal, baseline: None }];
    if let Some(c) = comfort {
        panels.push(SlicePanel { title: "comfort-aware".into(), value: c, baseline: Some(nominal) });
    }
    panels
}

/// `V` at the plane's nodes (row-major, `dx` fastest).
fn slice(value: &ValueFunction, plane: &Plane) -> Result<Vec<f64>> {
    (0..plane.len()).map(|m| Ok(value.at(&plane.encounter(m)).with_context(|| plane.slice.label())?.value)).collect()
}

/// Polylines of the zero level set in `(dx, dv)` coordinates, cut where the marching-squares
/// rings run along the outside of the grid.
fn zero_level(plane: &Plane, values: &[f64]) -> Result<Vec<Vec<(f64, f64)>>> {
    level_lines(plane, values, 0.0)
}

/// Polylines of the level set `values = level` over `plane` (row-major, `dx` fastest) in
/// `(dx, dv)` coordinates, cut where the marching-squares rings run along the outside of the
/// plane.
pub(super) fn level_lines(plane: &Plane, values: &[f64], level: f64) -> Result<Vec<Vec<(f64, f64)>>> {
    let (a0, a1) = (plane.dx, plane.dv);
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

/// The cell of node `m` of `plane` (row-major, `dx` fastest): its corners in `(dx, dv)`, half
/// a spacing to each side.
pub(super) fn node_cell(plane: &Plane, m: usize) -> [(f64, f64); 2] {
    let (a0, a1) = (plane.dx, plane.dv);
    let (x, y) = (a0.coordinate(m % a0.nodes), a1.coordinate(m / a0.nodes));
    let (h0, h1) = (0.5 * a0.spacing(), 0.5 * a1.spacing());
    [(x - h0, y - h1), (x + h0, y + h1)]
}

/// A chart over the `(dx, dv)` plane in metres and metres per second.
pub(super) type SliceChart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// A panel's chart over `plane`, each node a cell, with its axes described.
pub(super) fn slice_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    plane: &Plane,
    caption: &str,
) -> Result<SliceChart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let (a0, a1) = (plane.dx, plane.dv);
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

/// Draws the figure to `path` (`.png` or `.svg`): a row of `panels` per slice of `slices`.
pub fn render_value_slice(path: &Path, slices: &[Slice], panels: &[SlicePanel<'_>]) -> Result<()> {
    if panels.is_empty() {
        bail!("no value function to plot");
    }
    if slices.is_empty() {
        bail!("no slice to draw");
    }
    ensure_font();
    let size = (620 * panels.len() as u32 + 110, 560 * slices.len() as u32);
    match ImageFormat::from_path(path) {
        Some(ImageFormat::Png) => super::write_png(path, size, |root| draw(root, slices, panels)),
        Some(ImageFormat::Svg) => draw(SVGBackend::new(path, size).into_drawing_area(), slices, panels),
        None => bail!("{}: the file name must end in .png or .svg", path.display()),
    }
    .with_context(|| format!("drawing {}", path.display()))
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, rows: &[Slice], panels: &[SlicePanel<'_>]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let (body, bar) = root.split_horizontally(root.dim_in_pixel().0 - 110);
    let cells: Vec<(Plane, &SlicePanel<'_>)> = rows
        .iter()
        .flat_map(|&s| panels.iter().map(move |p| Ok((Plane::of(p.value, s)?, p))))
        .collect::<Result<_>>()?;
    let slices: Vec<Vec<f64>> = cells.iter().map(|(plane, p)| slice(p.value, plane)).collect::<Result<_>>()?;
    // One colour scale for all panels, with zero white: the unsafe side scaled to the
    // deepest value (about -r), the safe side to at most 10 m so that the region near the
    // zero level keeps its contrast.
    let scale = ColourScale {
        unsafe_depth: slices.iter().flatten().fold(0.0f64, |m, &v| m.max(-v)).max(0.1),
        safe_height: slices.iter().flatten().fold(0.0f64, |m, &v| m.max(v)).clamp(0.1, 10.0),
    };
    let areas = body.split_evenly((rows.len(), panels.len()));
    for (((plane, panel), values), area) in cells.iter().zip(&slices).zip(&areas) {
        let caption = format!("{}  ({})", panel.title, plane.slice.label());
        let mut chart = slice_chart(area, plane, &caption).map_err(err)?;
        chart
            .draw_series(
                values.iter().enumerate().map(|(m, v)| Rectangle::new(node_cell(plane, m), scale.colour(*v).filled())),
            )
            .map_err(err)?;
        if let Some(base) = panel.baseline {
            let base_plane = Plane::of(base, plane.slice)?;
            anyhow::ensure!(base_plane == *plane, "the baseline's grid differs from the panel's");
            let base_values = slice(base, plane)?;
            let extra = ShapeStyle::from(&RGBAColor(110, 0, 150, 0.55)).filled();
            chart
                .draw_series(
                    values
                        .iter()
                        .zip(&base_values)
                        .enumerate()
                        .filter(|(_, (v, b))| **v <= 0.0 && **b > 0.0)
                        .map(|(m, _)| Rectangle::new(node_cell(plane, m), extra)),
                )
                .map_err(err)?
                .label("unsafe here, safe for the baseline")
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], extra));
            let dashed = ShapeStyle::from(&BLACK).stroke_width(2);
            let mut first = true;
            for run in zero_level(plane, &base_values)? {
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
        for run in zero_level(plane, values)? {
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
