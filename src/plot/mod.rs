//! Pictures: PNG or SVG by file extension, drawn with plotters and a bundled font so that
//! nothing depends on the fonts of the machine.

pub mod comfort_errors;
pub mod event;
pub mod scene;
pub mod time_to_unsafe;
pub mod training_curves;
pub mod value_slice;

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::{BitMapBackend, DrawingArea, IntoDrawingArea};
use plotters::style::{FontStyle, register_font};

/// DejaVu Sans (Bitstream Vera license, see `assets/fonts/LICENSE-DejaVu.txt`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// The font family name every plot uses.
pub(crate) const FAMILY: &str = "sans-serif";

/// Registers the bundled font once per process.
pub(crate) fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font is a valid TrueType file; a failure here is a build defect.
        register_font(FAMILY, FontStyle::Normal, FONT).unwrap_or_else(|_| panic!("bundled font is invalid"));
    });
}

/// Draws a `size` RGB picture with `draw` and writes it to `path` as PNG (8-bit RGB).
pub(crate) fn write_png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl for<'a> FnOnce(DrawingArea<BitMapBackend<'a>, Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let mut buffer = vec![0u8; width as usize * height as usize * 3];
    draw(BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area())?;
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().with_context(|| format!("writing {}", path.display()))?;
    writer.write_image_data(&buffer).with_context(|| format!("writing {}", path.display()))?;
    writer.finish().with_context(|| format!("writing {}", path.display()))
}

/// Image formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    /// Raster PNG.
    Png,
    /// Vector SVG.
    Svg,
}

impl ImageFormat {
    /// The format named by a path's extension (`.png` or `.svg`).
    pub fn from_path(path: &Path) -> Option<Self> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "png" => Some(Self::Png),
            "svg" => Some(Self::Svg),
            _ => None,
        }
    }
}

/// A diverging colour for a value scaled to `[-1, 1]`: red for unsafe (negative), white at
/// zero, blue for safe (positive).
pub(crate) fn diverging(t: f64) -> plotters::style::RGBColor {
    let t = t.clamp(-1.0, 1.0);
    let (end, s) = if t < 0.0 { ((178.0, 24.0, 43.0), -t) } else { ((33.0, 102.0, 172.0), t) };
    let mix = |e: f64| (255.0 + (e - 255.0) * s).round() as u8;
    plotters::style::RGBColor(mix(end.0), mix(end.1), mix(end.2))
}
