//! The DQN training curves of the policies: validation and training return, TD loss,
//! exploration rate, and the validation collision and goal rates, against environment steps.

use std::path::Path;

use anyhow::{Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FAMILY, ImageFormat, ensure_font};
use crate::nav::dqn::CurvePoint;

/// Draws the curves of every named policy to `path` (PNG or SVG).
pub fn render_training_curves(path: &Path, curves: &[(&str, &[CurvePoint])]) -> Result<()> {
    if curves.iter().all(|(_, c)| c.is_empty()) {
        bail!("no training curves to plot");
    }
    ensure_font();
    let size = (1200, 700);
    match ImageFormat::from_path(path) {
        Some(ImageFormat::Png) => super::write_png(path, size, |root| draw(root, curves)),
        Some(ImageFormat::Svg) => draw(SVGBackend::new(path, size).into_drawing_area(), curves),
        None => bail!("{}: the file name must end in .png or .svg", path.display()),
    }
}

type Metric = (&'static str, fn(&CurvePoint) -> f64, bool);

const METRICS: [Metric; 6] = [
    ("validation return (greedy)", |c| c.validation_return, false),
    ("training return (exploring)", |c| c.train_return, false),
    ("TD loss", |c| c.loss, true),
    ("epsilon", |c| c.epsilon, false),
    ("validation collision rate", |c| c.collision_rate, false),
    ("validation goal rate", |c| c.goal_rate, false),
];

const COLOURS: [RGBColor; 4] =
    [RGBColor(33, 102, 172), RGBColor(178, 24, 43), RGBColor(27, 120, 55), RGBColor(90, 90, 90)];

/// A curve's group: its name up to ` seed` (`fisac19 seed 21` is in `fisac19`).
fn group(name: &str) -> &str {
    name.split(" seed").next().unwrap_or(name)
}

/// The colour of a curve's group, in order of first appearance.
fn group_colour(curves: &[(&str, &[CurvePoint])], name: &str) -> RGBColor {
    let mut groups: Vec<&str> = Vec::new();
    for (n, _) in curves {
        if !groups.contains(&group(n)) {
            groups.push(group(n));
        }
    }
    COLOURS[groups.iter().position(|g| *g == group(name)).unwrap_or(0) % COLOURS.len()]
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, curves: &[(&str, &[CurvePoint])]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let root = root
        .titled("DQN training, every seed (validation split; each run keeps its best validation return)", (FAMILY, 20))
        .map_err(err)?;
    let max_step = curves.iter().flat_map(|(_, c)| c.iter().map(|p| p.step)).max().unwrap_or(1).max(1) as f64;
    for (panel, (title, metric, log)) in root.split_evenly((2, 3)).iter().zip(METRICS) {
        let values: Vec<f64> = curves
            .iter()
            .flat_map(|(_, c)| c.iter().map(metric))
            .filter(|v| v.is_finite() && (!log || *v > 0.0))
            .collect();
        let (mut lo, mut hi) =
            values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            (lo, hi) = (lo - 0.5, hi + 0.5);
        }
        let pad = 0.05 * (hi - lo);
        let mut builder = ChartBuilder::on(panel);
        builder.caption(title, (FAMILY, 15)).margin(8).x_label_area_size(30).y_label_area_size(55);
        if log {
            let (lo, hi) = (lo.max(1e-9) * 0.8, hi * 1.25);
            let mut chart = builder.build_cartesian_2d(0.0..max_step, (lo..hi).log_scale()).map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("environment steps")
                .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
                .x_labels(6)
                .y_labels(6)
                .y_label_formatter(&|y| format!("{y:.2}"))
                .light_line_style(WHITE)
                .label_style((FAMILY, 11))
                .draw()
                .map_err(err)?;
            for (name, c) in curves {
                let pts = c.iter().filter(|p| metric(p) > 0.0).map(|p| (p.step as f64, metric(p)));
                chart.draw_series(LineSeries::new(pts, group_colour(curves, name).stroke_width(1))).map_err(err)?;
            }
        } else {
            let mut chart = builder.build_cartesian_2d(0.0..max_step, (lo - pad)..(hi + pad)).map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("environment steps")
                .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
                .x_labels(6)
                .label_style((FAMILY, 11))
                .draw()
                .map_err(err)?;
            let mut labelled = Vec::new();
            for (name, c) in curves {
                let colour = group_colour(curves, name);
                let pts: Vec<(f64, f64)> =
                    c.iter().filter(|p| metric(p).is_finite()).map(|p| (p.step as f64, metric(p))).collect();
                let series = chart.draw_series(LineSeries::new(pts.clone(), colour.stroke_width(1))).map_err(err)?;
                // One legend entry per group (a policy's seeds share a colour).
                let g = group(name);
                if !labelled.contains(&g) {
                    labelled.push(g);
                    series
                        .label(g)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
                }
                chart.draw_series(pts.iter().map(|&p| Circle::new(p, 2, colour.filled()))).map_err(err)?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font((FAMILY, 11))
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}
