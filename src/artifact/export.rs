//! A value function in the formats other tools read: NumPy `.npz` (the values and the tube
//! beside the grid's axes and the tube's horizons), MATLAB `.mat` (level 5, as the level set
//! toolbox and helperOC users load it, the tube as helperOC's `data(:,...,:,k)`), and long CSV
//! (one row per grid node, with its time to unsafe). The axes are the game's: `dx, dv, dy` in
//! the paper's game, `dx, vc, dy, v` in the game with the vehicle's speed (docs/model.md).

use std::io::Write;

use ndarray::Array1;
use ndarray_npy::WriteNpyExt;

use crate::reach::{Grid, TimeToUnsafe, ValueFunction};

/// An export format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// NumPy `.npz`: `V` (float32, shaped like the grid), one vector per axis (`dx`, `dv`,
    /// `dy`, or `dx`, `vc`, `dy`, `v`), and the tube: `V_tube` (float32, tau x grid) at the
    /// horizons `tau` [s].
    Npz,
    /// MATLAB level 5 `.mat`: `V` (double, shaped like the grid), the grid vectors (columns),
    /// and the tube: `V_tube` (single, grid x tau, helperOC's layout: `data(:,...,:,k)` is `V`
    /// at `tau(k)`, the first at one tube step, `V_0 = g` not stored) at the horizons `tau` (a
    /// column) [s].
    Mat,
    /// CSV: the axes, then `value,time_to_unsafe`, one row per node, the first axis slowest;
    /// the time to unsafe [s] is empty where the node stays safe for the whole horizon.
    Csv,
}

impl ExportFormat {
    /// The file extension.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Npz => "npz",
            Self::Mat => "mat",
            Self::Csv => "csv",
        }
    }
}

/// Each axis by name with its coordinates.
fn axes(vf: &ValueFunction) -> Vec<(&'static str, Vec<f64>)> {
    let grid: &Grid = vf.grid();
    let names = vf.model().axis_names();
    names.iter().zip(&grid.axes).map(|(&name, a)| (name, (0..a.nodes).map(|i| a.coordinate(i)).collect())).collect()
}

/// Writes `vf` in `format` to `out`.
pub fn export(vf: &ValueFunction, format: ExportFormat, out: &mut dyn Write) -> std::io::Result<()> {
    match format {
        ExportFormat::Npz => write_npz(vf, out),
        ExportFormat::Mat => write_mat(vf, out),
        ExportFormat::Csv => write_csv(vf, out),
    }
}

fn npy_bytes(write: impl FnOnce(&mut Vec<u8>) -> Result<(), ndarray_npy::WriteNpyError>) -> std::io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    write(&mut bytes).map_err(std::io::Error::other)?;
    Ok(bytes)
}

fn write_npz(vf: &ValueFunction, out: &mut dyn Write) -> std::io::Result<()> {
    let mut buffer = std::io::Cursor::new(Vec::new());
    {
        let mut zip = zip::ZipWriter::new(&mut buffer);
        let options = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
        let mut entries = vec![("V.npy".to_owned(), npy_bytes(|b| vf.values().write_npy(b))?)];
        for (name, coords) in axes(vf) {
            entries.push((format!("{name}.npy"), npy_bytes(|b| Array1::from(coords).write_npy(b))?));
        }
        if let Some(tube) = vf.tube() {
            entries.push(("V_tube.npy".to_owned(), npy_bytes(|b| tube.slices.write_npy(b))?));
            entries.push(("tau.npy".to_owned(), npy_bytes(|b| Array1::from(tube.horizons.clone()).write_npy(b))?));
        }
        for (name, bytes) in entries {
            zip.start_file(name, options).map_err(std::io::Error::other)?;
            zip.write_all(&bytes)?;
        }
        zip.finish().map_err(std::io::Error::other)?;
    }
    out.write_all(&buffer.into_inner())
}

fn write_csv(vf: &ValueFunction, out: &mut dyn Write) -> std::io::Result<()> {
    let grid = vf.grid();
    let dim = grid.dim();
    let values = vf.values();
    let mut w = std::io::BufWriter::new(out);
    writeln!(w, "{},value,time_to_unsafe", vf.model().axis_names().join(","))?;
    for n in grid.nodes() {
        let s = grid.state(&n[..dim]);
        for x in &s[..dim] {
            write!(w, "{x},")?;
        }
        let time = vf.time_to_unsafe_at(&s[..dim]).and_then(TimeToUnsafe::seconds);
        let time = time.map_or(String::new(), |t| t.to_string());
        writeln!(w, "{},{time}", values[&n[..dim]])?;
    }
    w.flush()
}

// MAT-file level 5 (MathWorks, "MAT-File Format"): a 128-byte header, then one miMATRIX
// element per variable, each sub-element padded to 8 bytes; data in column-major order.
const MI_INT8: u32 = 1;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_MATRIX: u32 = 14;
const MX_DOUBLE_CLASS: u32 = 6;
const MX_SINGLE_CLASS: u32 = 7;

fn element(kind: u32, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + data.len() + 7);
    out.extend(kind.to_le_bytes());
    out.extend((data.len() as u32).to_le_bytes());
    out.extend(data);
    out.resize(out.len().next_multiple_of(8), 0);
    out
}

/// One double matrix of `dims` with `data` in column-major order.
fn mat_variable(name: &str, dims: &[usize], data: &[f64]) -> Vec<u8> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    mat_matrix(name, dims, MX_DOUBLE_CLASS, MI_DOUBLE, &bytes)
}

/// One matrix of class `class` and `dims` with the bytes of its `kind` elements in
/// column-major order.
fn mat_matrix(name: &str, dims: &[usize], class: u32, kind: u32, data: &[u8]) -> Vec<u8> {
    let mut body = element(MI_UINT32, &[class.to_le_bytes(), 0u32.to_le_bytes()].concat());
    body.extend(element(MI_INT32, &dims.iter().flat_map(|d| (*d as i32).to_le_bytes()).collect::<Vec<u8>>()));
    body.extend(element(MI_INT8, name.as_bytes()));
    body.extend(element(kind, data));
    element(MI_MATRIX, &body)
}

fn write_mat(vf: &ValueFunction, out: &mut dyn Write) -> std::io::Result<()> {
    let mut header = format!(
        "MATLAB 5.0 MAT-file, Platform: cyclesafe {}, Created by: cyclesafe export value",
        env!("CARGO_PKG_VERSION")
    )
    .into_bytes();
    header.resize(116, b' ');
    header.extend([0u8; 8]); // no subsystem data
    header.extend(0x0100u16.to_le_bytes());
    header.extend(b"IM");
    out.write_all(&header)?;
    let values = vf.values();
    let shape = values.shape().to_vec();
    // Column-major: the first index runs fastest.
    let column_major: Vec<f64> = values.t().iter().map(|&v| f64::from(v)).collect();
    out.write_all(&mat_variable("V", &shape, &column_major))?;
    for (name, coords) in axes(vf) {
        out.write_all(&mat_variable(name, &[coords.len(), 1], &coords))?;
    }
    if let Some(tube) = vf.tube() {
        // (tau, grid...) in row-major order is (...grid, tau) reversed in column-major order;
        // MATLAB wants (grid..., tau) column-major, so the first axis runs fastest and tau
        // slowest.
        let mut dims = shape.clone();
        dims.push(tube.horizons.len());
        let bytes: Vec<u8> = tube
            .slices
            .outer_iter()
            .flat_map(|slice| slice.t().iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())
            .collect();
        out.write_all(&mat_matrix("V_tube", &dims, MX_SINGLE_CLASS, MI_SINGLE, &bytes))?;
        out.write_all(&mat_variable("tau", &[tube.horizons.len(), 1], &tube.horizons))?;
    }
    Ok(())
}
