//! Reconstruction-error distributions of safe and dangerous test states, with the threshold:
//! how well the comfort autoencoder separates the classes.

use std::path::Path;

use anyhow::{Result, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FAMILY, ImageFormat, ensure_font};

/// Draws the two histograms (as shares of each class, log-spaced bins) to `path`.
pub fn render_comfort_errors(path: &Path, errors: &[(f32, bool)], threshold: f32) -> Result<()> {
    if errors.is_empty() {
        bail!("no reconstruction errors to plot");
    }
    ensure_font();
    let size = (900, 520);
    match ImageFormat::from_path(path) {
        Some(ImageFormat::Png) => super::write_png(path, size, |root| draw(root, errors, threshold)),
        Some(ImageFormat::Svg) => draw(SVGBackend::new(path, size).into_drawing_area(), errors, threshold),
        None => bail!("{}: the file name must end in .png or .svg", path.display()),
    }
}

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, errors: &[(f32, bool)], threshold: f32) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(err)?;
    let positive: Vec<f64> = errors.iter().map(|(e, _)| f64::from(*e).max(1e-6)).collect();
    let lo = positive.iter().copied().fold(f64::INFINITY, f64::min).log10().floor();
    let hi = positive.iter().copied().fold(f64::NEG_INFINITY, f64::max).log10().ceil().max(lo + 1.0);
    let bins = 40;
    let width = (hi - lo) / bins as f64;
    let mut counts = [vec![0usize; bins], vec![0usize; bins]];
    for ((_, dangerous), e) in errors.iter().zip(&positive) {
        let b = (((e.log10() - lo) / width) as usize).min(bins - 1);
        counts[usize::from(*dangerous)][b] += 1;
    }
    let totals = [counts[0].iter().sum::<usize>().max(1), counts[1].iter().sum::<usize>().max(1)];
    let share = |class: usize, b: usize| counts[class][b] as f64 / totals[class] as f64;
    let top = (0..bins).flat_map(|b| [share(0, b), share(1, b)]).fold(0.0, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption("Comfort autoencoder: reconstruction error of test states", (FAMILY, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d((10f64.powf(lo)..10f64.powf(hi)).log_scale(), 0.0..top.max(0.01))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("reconstruction error (mean squared, normalised features)")
        .y_desc("share of the class")
        .label_style((FAMILY, 14))
        .draw()
        .map_err(err)?;
    let colours = [RGBAColor(33, 102, 172, 0.55), RGBAColor(178, 24, 43, 0.55)];
    let names = [
        format!("safe (V_nominal > 0), {} states", totals[0]),
        format!("dangerous (V_nominal <= 0), {} states", counts[1].iter().sum::<usize>()),
    ];
    for class in 0..2 {
        let colour = colours[class];
        chart
            .draw_series((0..bins).map(|b| {
                let x0 = 10f64.powf(lo + b as f64 * width);
                let x1 = 10f64.powf(lo + (b + 1) as f64 * width);
                Rectangle::new([(x0, 0.0), (x1, share(class, b))], colour.filled())
            }))
            .map_err(err)?
            .label(names[class].clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], colour.filled()));
    }
    let t = f64::from(threshold).max(1e-6);
    chart
        .draw_series(LineSeries::new(vec![(t, 0.0), (t, top)], ShapeStyle::from(&BLACK).stroke_width(2)))
        .map_err(err)?
        .label(format!("threshold {threshold:.4}: above is `outlier`"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], ShapeStyle::from(&BLACK).stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 13))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}
