//! The time-to-unsafe map of a slice: over `(dx, dv)` at one lateral range (and, in the game
//! with speed, one vehicle speed), how long the cyclist needs at worst to force a collision
//! (docs/model.md section 2), one panel per value function, with contours every 0.5 s (every
//! 2.5 s past 5 s); states that stay safe for the whole horizon are left white, and the
//! outermost contour (at `T`) is the zero level of `V_T`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::value_slice::{Plane, Slice, level_lines, node_cell, slice_chart};
use super::{FAMILY, ImageFormat, ensure_font};
use crate::reach::{TimeToUnsafe, ValueFunction};

/// The default slice's lateral range [m]: the cyclist 0.5 m to the right, where both unsafe
/// sets show.
pub const DEFAULT_DY: f64 = -0.5;

/// The default slice's vehicle speed in the game with speed [m/s].
pub const DEFAULT_SPEED: f64 = 10.0;

/// The contours' spacing [s] up to [`FINE_UNTIL`], and five times it after.
pub const CONTOUR_STEP: f64 = 0.5;

/// Where the contours thin out [s].
pub const FINE_UNTIL: f64 = 5.0;

/// One panel: a title and the value function whose tube it draws.
pub struct TimePanel<'a> {
    /// Panel title, e.g. "nominal (Fisac '19)".
    pub title: String,
    /// The value function (with its tube).
    pub value: &'a ValueFunction,
}

/// A panel per value function: the nominal one, then the comfort-aware one when there is one.
pub fn time_panels<'a>(nominal: &'a ValueFunction, comfort: Option<&'a ValueFunction>) -> Vec<TimePanel<'a>> {
    let mut panels = vec![TimePanel { title: "nominal (Fisac '19)".into(), value: nominal }];
    if let Some(c) = comfort {
        panels.push(TimePanel { title: "comfort-aware".into(), value: c });
    }
    panels
}

/// The time to unsafe at the nodes of `value`'s plane at `slice` (row-major, `dx` fastest),
/// `None` where the node stays safe for the whole horizon, the plane and the horizon `T`.
pub fn time_slice(value: &ValueFunction, slice: Slice) -> Result<(Vec<Option<f64>>, Plane, f64)> {
    let plane = Plane::of(value, slice)?;
    let mut out = Vec::with_capacity(plane.len());
    for m in 0..plane.len() {
        let t = value.time_to_unsafe(&plane.encounter(m))?.context("the value function keeps no times to unsafe")?;
        out.push(match t {
            TimeToUnsafe::Within(t) => Some(t),
            TimeToUnsafe::Beyond => None,
        });
    }
    Ok((out, plane, value.horizon()))
}

/// The contour levels up to `horizon` [s], `horizon` itself last.
fn levels(horizon: f64) -> Vec<f64> {
    let mut levels: Vec<f64> = (1..)
        .map(|k| k as f64 * CONTOUR_STEP)
        .take_while(|l| *l < horizon - 1e-9)
        .filter(|l| {
            *l <= FINE_UNTIL + 1e-9 || ((l / (5.0 * CONTOUR_STEP)) - (l / (5.0 * CONTOUR_STEP)).round()).abs() < 1e-9
        })
        .collect();
    levels.push(horizon);
    levels
}

/// Draws the map to `path` (`.png` or `.svg`): one panel per value function at `slice`.
pub fn render_time_to_unsafe(path: &Path, slice: Slice, panels: &[TimePanel<'_>]) -> Result<()> {
    if panels.is_empty() {
        bail!("no value function to plot");
    }
    ensure_font();
    let size = (620 * panels.len() as u32 + 110, 560);
    match ImageFormat::from_path(path) {
        Some(ImageFormat::Png) => super::write_png(path, size, |root| draw(root, slice, panels)),
        Some(ImageFormat::Svg) => draw(SVGBackend::new(path, size).into_drawing_area(), slice, panels),
        None => bail!("{}: the file name must end in .png or .svg", path.display()),
    }
    .with_context(|| format!("drawing {}", path.display()))
}

/// Dark red at 0 s through orange to pale yellow at `T`, on a square-root scale so that the
/// first seconds (where a planner must act) spread over most of it when `T` is long.
fn colour(t: f64, horizon: f64) -> RGBColor {
    let s = (t / horizon).clamp(0.0, 1.0).sqrt();
    let stops = [(103.0, 0.0, 13.0), (239.0, 101.0, 72.0), (255.0, 237.0, 160.0)];
    let (a, b, f) = if s < 0.5 { (stops[0], stops[1], 2.0 * s) } else { (stops[1], stops[2], 2.0 * s - 1.0) };
    let mix = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, slice: Slice, panels: &[TimePanel<'_>]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let (body, bar) = root.split_horizontally(root.dim_in_pixel().0 - 110);
    let slices: Vec<(Vec<Option<f64>>, Plane, f64)> =
        panels.iter().map(|p| time_slice(p.value, slice)).collect::<Result<_>>()?;
    let horizon = slices.iter().map(|s| s.2).fold(0.0, f64::max);
    let areas = body.split_evenly((1, panels.len()));
    for ((panel, (times, plane, panel_horizon)), area) in panels.iter().zip(&slices).zip(&areas) {
        let a1 = plane.dv;
        let caption = format!("{}  ({})", panel.title, plane.slice.label());
        let mut chart = slice_chart(area, plane, &caption).map_err(err)?;
        chart
            .draw_series(
                times
                    .iter()
                    .enumerate()
                    .filter_map(|(m, t)| t.map(|t| (m, t)))
                    .map(|(m, t)| Rectangle::new(node_cell(plane, m), colour(t, horizon).filled())),
            )
            .map_err(err)?;
        // Contours of the time field, the states safe for the whole horizon a step beyond it.
        let field: Vec<f64> = times.iter().map(|t| t.unwrap_or(*panel_horizon + CONTOUR_STEP)).collect();
        for level in levels(*panel_horizon) {
            let outer = (level - *panel_horizon).abs() < 1e-9;
            let style = ShapeStyle::from(&BLACK).stroke_width(if outer { 3 } else { 1 });
            let lines = level_lines(plane, &field, level)?;
            for run in &lines {
                chart.draw_series(LineSeries::new(run.iter().copied(), style)).map_err(err)?;
            }
            // The level's label on its longest line, a tenth of the chart's height above the
            // bottom: the levels run side by side there, where the labels do not overlap.
            if let Some(longest) = lines.iter().max_by_key(|r| r.len()) {
                let low = a1.min + 0.1 * (a1.max - a1.min);
                let at = longest
                    .iter()
                    .copied()
                    .fold(longest[0], |a, b| if (b.1 - low).abs() < (a.1 - low).abs() { b } else { a });
                let text = format!("{} s", (level * 1000.0).round() / 1000.0);
                chart
                    .draw_series(std::iter::once(Text::new(text, at, (FAMILY, 12).into_font().color(&BLACK))))
                    .map_err(err)?;
            }
        }
    }
    draw_time_bar(&bar, horizon).map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

fn draw_time_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    horizon: f64,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let mut chart = ChartBuilder::on(area)
        .caption("time to unsafe [s]", (FAMILY, 13))
        .margin_top(40)
        .margin_bottom(57)
        .margin_right(10)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..1.0, 0.0..horizon)?;
    chart.configure_mesh().disable_mesh().disable_x_axis().label_style((FAMILY, 13)).draw()?;
    let steps = 200;
    chart.draw_series((0..steps).map(|s| {
        let a = horizon * s as f64 / steps as f64;
        let b = a + horizon / steps as f64;
        Rectangle::new([(0.0, a), (1.0, b)], colour((a + b) / 2.0, horizon).filled())
    }))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_thin_out_after_five_seconds_and_end_at_the_horizon() {
        assert_eq!(levels(3.0), vec![0.5, 1.0, 1.5, 2.0, 2.5, 3.0]);
        assert_eq!(levels(8.0), vec![0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 7.5, 8.0]);
    }

    #[test]
    fn colours_run_from_dark_to_pale_and_saturate() {
        assert_eq!(colour(0.0, 3.0), RGBColor(103, 0, 13));
        assert_eq!(colour(3.0, 3.0), RGBColor(255, 237, 160));
        assert_eq!(colour(9.0, 3.0), colour(3.0, 3.0));
        let brightness = |c: RGBColor| u32::from(c.0) + u32::from(c.1) + u32::from(c.2);
        assert!(brightness(colour(1.0, 3.0)) < brightness(colour(2.0, 3.0)));
    }
}
