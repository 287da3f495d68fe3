//! Value functions on disk: `value_<name>.npy` (float32, C order, one axis per grid axis:
//! `(dx, v_c, dy, v)` for the game with speed, `(dx, dv, dy)` for the paper's; loads with
//! `numpy.load`) and `value_<name>.json`, a sidecar with the game, the grid, the full
//! configuration, the scheme, the solver version, the horizon reached and whether the value
//! converged (with each comparison's change), timings, the unsafe volume and the sha256 of
//! the `.npy` file. Beside it, each hashed the same way: `value_<name>_ttu.npy` (float32,
//! each node's time to unsafe, `inf` where it stayed safe), `value_<name>_tube.npy`
//! (float32, axes `(tau, grid...)`, `V` at each horizon the sidecar lists) and, for a
//! cyclist's box per node, `value_<name>_cyclist.npy` (uint8, shaped like the grid; the
//! safety filter predicts the worst-case cyclist from them). Loading checks the hashes, the
//! shapes and the configuration.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use ndarray::ArrayD;
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::Configuration;
use crate::comfort::ComfortMapReport;
use crate::reach::grid::Grid;
use crate::reach::sets::InputBox;
use crate::reach::{DisturbanceField, Game, Model, ValueFunctionName};
use crate::reach::{Solution, ValueFunction};

/// Version of the sidecar format (3: the game's cyclist boxes and the tube are stored; 4:
/// the tube keeps the minimum over time, so it never rises with the horizon; 5: the game
/// with speed, 3 or 4 axes, solved to convergence, with each node's time to unsafe).
pub const FORMAT_VERSION: u32 = 5;

/// The sidecar of a value-function artifact.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueFunctionMeta {
    /// Sidecar format version.
    pub format_version: u32,
    /// Always `"value-function"`.
    pub kind: String,
    /// `nominal` or `comfort`.
    pub name: ValueFunctionName,
    /// Version of the cyclesafe solver that wrote it.
    pub solver_version: String,
    /// The game (`speed-4d` or `paper-3d`).
    pub game: String,
    /// Axis names in storage order.
    pub axis_order: Vec<String>,
    /// Element type of the array (`float32`).
    pub dtype: String,
    /// The grid.
    pub grid: Grid,
    /// Scheme summary, for people: spatial, time, dissipation, boundary, CFL.
    pub scheme: SchemeMeta,
    /// The horizon solved to [s]: the fixed one, or where the value settled (or the cap).
    pub horizon: f64,
    /// Whether the value settled before the cap (`null`: a fixed horizon).
    pub converged: Option<bool>,
    /// `(tau [s], max |V_tau - V_(tau - every)| [m])` at each comparison of the convergence
    /// check, over the nodes with `|V| <= band`.
    pub convergence: Vec<(f64, f64)>,
    /// Time steps taken.
    pub time_steps: usize,
    /// The longest step [s].
    pub dt: f64,
    /// The horizons of the tube's slices [s], ascending, at most `horizon`.
    pub tube_horizons: Vec<f64>,
    /// sha256 of `value_<name>_tube.npy`, hex.
    pub tube_npy_sha256: String,
    /// sha256 of `value_<name>_ttu.npy` (each node's time to unsafe), hex.
    pub ttu_npy_sha256: String,
    /// Wall time of the solve [s].
    pub wall_time_s: f64,
    /// Fraction of grid nodes with `V <= 0`.
    pub unsafe_volume_fraction: f64,
    /// Fraction of grid nodes with the startled disturbance box.
    pub startled_fraction: f64,
    /// sha256 of the `.npy` file, hex.
    pub npy_sha256: String,
    /// For a comfort value function from the learned map: the sha256 of the comfort model's
    /// `.onnx` file that made the map.
    #[serde(default)]
    pub comfort_model_sha256: Option<String>,
    /// For a comfort value function from the learned map: what the map does.
    #[serde(default)]
    pub comfort_map: Option<ComfortMapReport>,
    /// The cyclist's disturbance boxes of the game: one (the same at every node), or those
    /// that `value_<name>_cyclist.npy` indexes per node.
    pub cyclist_boxes: Vec<InputBox>,
    /// sha256 of `value_<name>_cyclist.npy`, hex, when the box varies per node.
    pub cyclist_npy_sha256: Option<String>,
    /// The full configuration the artifact was computed with (as JSON, so that keys added
    /// to the configuration later do not make old artifacts unreadable).
    pub config: serde_json::Value,
}

/// The numerical scheme, as recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SchemeMeta {
    /// Spatial derivatives.
    pub spatial: crate::reach::solver::SpatialScheme,
    /// Time integrator.
    pub time: crate::reach::time::TimeScheme,
    /// CFL number.
    pub cfl: f64,
    /// Numerical Hamiltonian.
    pub hamiltonian: String,
    /// Boundary condition.
    pub boundary: String,
    /// Post-processing after each step.
    pub postprocess: String,
}

/// Why an artifact could not be written or loaded.
#[derive(Debug, thiserror::Error)]
pub enum ArtifactError {
    /// A file is missing.
    #[error("{path} is missing; run `cyclesafe precompute` (with the same configuration) to create it")]
    Missing {
        /// The missing file.
        path: PathBuf,
    },
    /// A file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The `.npy` file's bytes do not match the sidecar's hash.
    #[error(
        "{path} is corrupt: its sha256 is {actual} but the sidecar records {recorded}; delete it and rerun `cyclesafe precompute`"
    )]
    HashMismatch {
        /// The file.
        path: PathBuf,
        /// Hash of the bytes on disk.
        actual: String,
        /// Hash in the sidecar.
        recorded: String,
    },
    /// The sidecar or the array cannot be parsed, or they disagree.
    #[error("{path} is not a valid value-function artifact: {message}; rerun `cyclesafe precompute --force`")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The artifact was computed with another configuration.
    #[error(
        "{path} was computed with a different configuration ({differences}); rerun `cyclesafe precompute` with the current configuration"
    )]
    ConfigMismatch {
        /// The sidecar.
        path: PathBuf,
        /// The differing keys, `key: artifact value -> current value`.
        differences: String,
    },
}

/// The name of value function `name` among a set's artifacts, and its files' stem
/// (`value_nominal`).
pub fn value_part(name: ValueFunctionName) -> String {
    format!("value_{}", name.as_str())
}

/// The first 12 hex digits of a hash or a set's id, for messages.
pub fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

/// Paths of the two files of a named value function in `dir`.
pub fn value_paths(dir: &Path, name: ValueFunctionName) -> (PathBuf, PathBuf) {
    let stem = value_part(name);
    (dir.join(format!("{stem}.npy")), dir.join(format!("{stem}.json")))
}

/// Path of the per-node cyclist boxes of a named value function in `dir`.
pub fn cyclist_path(dir: &Path, name: ValueFunctionName) -> PathBuf {
    dir.join(format!("value_{}_cyclist.npy", name.as_str()))
}

/// Path of the tube of a named value function in `dir`.
pub fn tube_path(dir: &Path, name: ValueFunctionName) -> PathBuf {
    dir.join(format!("value_{}_tube.npy", name.as_str()))
}

/// Path of the nodes' times to unsafe of a named value function in `dir`.
pub fn ttu_path(dir: &Path, name: ValueFunctionName) -> PathBuf {
    dir.join(format!("value_{}_ttu.npy", name.as_str()))
}

/// The sha256 of `bytes`, as lowercase hex (how every sidecar records a file).
pub fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}

pub(crate) fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> ArtifactError + '_ {
    move |source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            ArtifactError::Missing { path: path.to_owned() }
        } else {
            ArtifactError::Io { path: path.to_owned(), source }
        }
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so that a crash never
/// leaves a half-written artifact under the real name.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ArtifactError> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).map_err(io_error(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_error(path))
}

/// The parts of the configuration (as JSON) a value function depends on: the game's
/// dynamics and its solver's settings (the active game's section alone).
fn relevant_config(config: &serde_json::Value, name: ValueFunctionName) -> serde_json::Value {
    let r = &config["reachability"];
    let mut reachability = serde_json::json!({});
    for key in ["game", "spatial_scheme", "time_scheme", "cfl", "tube_step"] {
        reachability[key] = r[key].clone();
    }
    let section = if r["game"] == "paper-3d" { "paper" } else { "speed" };
    reachability[section] = r[section].clone();
    let mut v = serde_json::json!({
        "dynamics": config["dynamics"],
        "reachability": reachability,
    });
    if name == ValueFunctionName::Comfort {
        v["comfort"] = config["comfort"].clone();
    }
    v
}

/// Leaf paths where `a` and `b` differ, as `key: a -> b`.
/// The differences of a sidecar from the current state, with the training events' fingerprint
/// when both are known, as a `ConfigMismatch` naming `path` (none: `Ok`).
pub(crate) fn mismatch(
    path: PathBuf,
    mut diffs: Vec<String>,
    recorded_fingerprint: &str,
    current_fingerprint: Option<&str>,
) -> Result<(), ArtifactError> {
    if let Some(fp) = current_fingerprint.filter(|fp| *fp != recorded_fingerprint) {
        diffs.push(format!("training events: {recorded_fingerprint} -> {fp}"));
    }
    if diffs.is_empty() { Ok(()) } else { Err(ArtifactError::ConfigMismatch { path, differences: diffs.join("; ") }) }
}

pub(crate) fn differences(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                differences(&path, x.get(k).unwrap_or(&Value::Null), y.get(k).unwrap_or(&Value::Null), out);
            }
        }
        _ if a != b => out.push(format!("{prefix}: {a} -> {b}")),
        _ => {}
    }
}

/// Where a value function's disturbance field came from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FieldOrigin {
    /// Fraction of grid nodes with the startled box.
    pub startled_fraction: f64,
    /// The sha256 of the comfort model that made a learned map.
    pub comfort_model_sha256: Option<String>,
    /// What a learned map does.
    pub comfort_map: Option<ComfortMapReport>,
}

/// Writes `npy` arrays' bytes.
fn npy_bytes<T: ndarray_npy::WritableElement>(a: &ArrayD<T>, path: &Path) -> Result<Vec<u8>, ArtifactError> {
    let mut bytes = Vec::with_capacity(a.len() * std::mem::size_of::<T>() + 128);
    a.write_npy(&mut bytes).map_err(|e| ArtifactError::Invalid { path: path.to_owned(), message: e.to_string() })?;
    Ok(bytes)
}

/// Writes a solved value function of `game` (of `model`) on `grid`, and its sidecar;
/// returns the sidecar.
#[allow(clippy::too_many_arguments)]
pub fn write_value_function(
    dir: &Path,
    name: ValueFunctionName,
    config: &impl Configuration,
    grid: &Grid,
    model: &Model,
    solution: &Solution,
    game: &Game,
    origin: FieldOrigin,
) -> Result<ValueFunctionMeta, ArtifactError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let (npy_path, json_path) = value_paths(dir, name);
    let bytes = npy_bytes(&solution.values, &npy_path)?;
    let tube_file = tube_path(dir, name);
    let tube_bytes = npy_bytes(&solution.tube, &tube_file)?;
    let ttu_file = ttu_path(dir, name);
    let ttu_bytes = npy_bytes(&solution.time_to_unsafe, &ttu_file)?;
    let cyclist_file = cyclist_path(dir, name);
    let (cyclist_boxes, cyclist_bytes) = match game.cyclist() {
        DisturbanceField::Uniform(b) => (vec![*b], None),
        DisturbanceField::PerNode { boxes, index } => (boxes.clone(), Some(npy_bytes(index, &cyclist_file)?)),
    };
    let unsafe_nodes = solution.values.iter().filter(|&&v| v <= 0.0).count();
    let r = &config.reachability();
    let meta = ValueFunctionMeta {
        format_version: FORMAT_VERSION,
        kind: "value-function".into(),
        name,
        solver_version: env!("CARGO_PKG_VERSION").into(),
        game: model.game_name().into(),
        axis_order: model.axis_names().iter().map(|s| (*s).to_owned()).collect(),
        dtype: "float32".into(),
        grid: grid.clone(),
        scheme: SchemeMeta {
            spatial: r.spatial_scheme,
            time: r.time_scheme,
            cfl: r.cfl,
            hamiltonian: "local Lax-Friedrichs".into(),
            boundary: "linear extrapolation".into(),
            postprocess: "V = min(V, g) after every step (avoid tube); V_tau = min(V_tau, V_tau_prev) at every checkpoint (minimum over time)".into(),
        },
        horizon: solution.horizon,
        converged: solution.converged,
        convergence: solution.changes.clone(),
        time_steps: solution.steps,
        dt: solution.dt,
        tube_horizons: solution.slice_horizons.clone(),
        tube_npy_sha256: sha256_hex(&tube_bytes),
        ttu_npy_sha256: sha256_hex(&ttu_bytes),
        wall_time_s: solution.wall_time.as_secs_f64(),
        unsafe_volume_fraction: unsafe_nodes as f64 / solution.values.len() as f64,
        startled_fraction: origin.startled_fraction,
        npy_sha256: sha256_hex(&bytes),
        comfort_model_sha256: origin.comfort_model_sha256,
        comfort_map: origin.comfort_map,
        cyclist_boxes,
        cyclist_npy_sha256: cyclist_bytes.as_deref().map(sha256_hex),
        config: config.recorded(),
    };
    let json = serde_json::to_vec_pretty(&meta).expect("the sidecar always serialises");
    write_atomically(&npy_path, &bytes)?;
    write_atomically(&tube_file, &tube_bytes)?;
    write_atomically(&ttu_file, &ttu_bytes)?;
    match &cyclist_bytes {
        Some(b) => write_atomically(&cyclist_file, b)?,
        None => match std::fs::remove_file(&cyclist_file) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_error(&cyclist_file)(e)),
        },
    }
    // The sidecar last: it names the hashes of what was written before it.
    write_atomically(&json_path, &json)?;
    Ok(meta)
}

/// Reads the sidecar of a named value function.
pub fn read_meta(dir: &Path, name: ValueFunctionName) -> Result<ValueFunctionMeta, ArtifactError> {
    let (_, json_path) = value_paths(dir, name);
    let text = std::fs::read(&json_path).map_err(io_error(&json_path))?;
    serde_json::from_slice(&text)
        .map_err(|e| ArtifactError::Invalid { path: json_path.clone(), message: e.to_string() })
}

/// Checks that an artifact was computed with `config`'s dynamics, reachability settings and
/// (for `comfort`) comfort map.
pub fn check_config(
    meta: &ValueFunctionMeta,
    config: &impl Configuration,
    json_path: &Path,
) -> Result<(), ArtifactError> {
    let (recorded, current) =
        (relevant_config(&meta.config, meta.name), relevant_config(&config.recorded(), meta.name));
    let mut diffs = Vec::new();
    differences("", &recorded, &current, &mut diffs);
    if diffs.is_empty() {
        Ok(())
    } else {
        Err(ArtifactError::ConfigMismatch { path: json_path.to_owned(), differences: diffs.join("; ") })
    }
}

/// Reads a hashed `.npy` file of `T` that the sidecar describes, shaped `shape`.
fn read_npy<T: ndarray_npy::ReadableElement>(
    path: &Path,
    recorded: &str,
    shape: &[usize],
) -> Result<ArrayD<T>, ArtifactError> {
    let bytes = std::fs::read(path).map_err(io_error(path))?;
    let actual = sha256_hex(&bytes);
    if actual != recorded {
        return Err(ArtifactError::HashMismatch { path: path.to_owned(), actual, recorded: recorded.to_owned() });
    }
    let a = ArrayD::<T>::read_npy(Cursor::new(&bytes))
        .map_err(|e| ArtifactError::Invalid { path: path.to_owned(), message: e.to_string() })?;
    if a.shape() != shape {
        return Err(ArtifactError::Invalid {
            path: path.to_owned(),
            message: format!("array shape {:?} differs from {shape:?}", a.shape()),
        });
    }
    Ok(a)
}

/// The game of `config` as a value function's queries need it.
pub fn model_of(config: &impl Configuration) -> Model {
    let d = config.dynamics();
    match config.reachability().game {
        crate::reach::GameName::Paper3d => Model::Paper { vehicle: d.vehicle.input_box() },
        crate::reach::GameName::Speed4d => Model::Speed {
            vehicle: crate::reach::SpeedVehicle {
                accel: d.vehicle.accel,
                max_yaw: d.vehicle.max_yaw,
                max_speed: d.vehicle.max_speed,
            },
            cyclist_max_speed: d.cyclist_max_speed,
        },
    }
}

/// Loads a named value function, verifying the hashes, the shapes and the configuration.
pub fn load_value_function(
    dir: &Path,
    name: ValueFunctionName,
    config: &impl Configuration,
) -> Result<(ValueFunction, ValueFunctionMeta), ArtifactError> {
    let (npy_path, json_path) = value_paths(dir, name);
    let meta = read_meta(dir, name)?;
    if meta.format_version != FORMAT_VERSION || meta.name != name {
        return Err(ArtifactError::Invalid {
            path: json_path,
            message: format!(
                "format version {} for `{}`, expected version {FORMAT_VERSION} for `{}`",
                meta.format_version,
                meta.name.as_str(),
                name.as_str()
            ),
        });
    }
    check_config(&meta, config, &json_path)?;
    let model = model_of(config);
    let invalid = |path: &Path, message: String| ArtifactError::Invalid { path: path.to_owned(), message };
    if meta.game != model.game_name() || meta.grid.dim() != model.dim() {
        return Err(invalid(
            &json_path,
            format!("a value function of the game {}, not {}", meta.game, model.game_name()),
        ));
    }
    let shape = meta.grid.shape();
    let values: ArrayD<f32> = read_npy(&npy_path, &meta.npy_sha256, &shape)?;
    let cyclist = load_cyclist(dir, &meta)?;
    let ttu_file = ttu_path(dir, meta.name);
    let times: ArrayD<f32> = read_npy(&ttu_file, &meta.ttu_npy_sha256, &shape)?;
    let h = meta.horizon as f32;
    let inconsistent = times
        .iter()
        .zip(values.iter())
        .filter(|(t, v)| {
            t.is_nan() || **t < 0.0 || (t.is_finite() && **t > h + 1e-3) || (t.is_infinite() != (**v > 0.0))
        })
        .count();
    if inconsistent > 0 {
        return Err(invalid(
            &ttu_file,
            format!("{inconsistent} nodes' times disagree with their values (inf exactly where V > 0)"),
        ));
    }
    let (horizons, tube) = load_tube(dir, &meta, &values)?;
    let vf = ValueFunction::new(meta.grid.clone(), model, values, config.dynamics().collision_radius, meta.horizon)
        .with_cyclist(cyclist)
        .with_time_to_unsafe(times, meta.converged)
        .with_tube(horizons, tube);
    Ok((vf, meta))
}

/// The tube a sidecar describes, verified against its hash and the grid, never rising with
/// the horizon and never below the function's own values.
fn load_tube(
    dir: &Path,
    meta: &ValueFunctionMeta,
    values: &ArrayD<f32>,
) -> Result<(Vec<f64>, ArrayD<f32>), ArtifactError> {
    let path = tube_path(dir, meta.name);
    let invalid = |message: String| ArtifactError::Invalid { path: path.clone(), message };
    let h = &meta.tube_horizons;
    let mut shape = vec![h.len()];
    shape.extend(meta.grid.shape());
    let tube: ArrayD<f32> = read_npy(&path, &meta.tube_npy_sha256, &shape)?;
    let ascending = h.first().is_none_or(|&first| first > 0.0) && h.windows(2).all(|w| w[0] < w[1]);
    if !ascending || h.last().is_some_and(|&last| last > meta.horizon + 1e-9) {
        return Err(invalid(format!("horizons {h:?} are not ascending up to the horizon {}", meta.horizon)));
    }
    let bad = tube.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(invalid(format!("{bad} values are not finite")));
    }
    // The stored tube never rises with the horizon (docs/model.md section 2), down to the
    // function's own values.
    let last = values.clone().insert_axis(ndarray::Axis(0));
    let slices: Vec<ndarray::ArrayViewD<'_, f32>> =
        tube.axis_iter(ndarray::Axis(0)).chain(last.axis_iter(ndarray::Axis(0))).collect();
    let risen: usize = slices
        .windows(2)
        .map(|w| ndarray::Zip::from(&w[0]).and(&w[1]).fold(0usize, |n, &x, &y| n + usize::from(y > x)))
        .sum();
    if risen > 0 {
        return Err(invalid(format!("the tube rises with the horizon at {risen} node-horizons (it may only fall)")));
    }
    Ok((h.clone(), tube))
}

/// The cyclist's disturbance field a sidecar describes, verified against its hash.
fn load_cyclist(dir: &Path, meta: &ValueFunctionMeta) -> Result<DisturbanceField, ArtifactError> {
    let path = cyclist_path(dir, meta.name);
    let invalid = |message: String| ArtifactError::Invalid { path: path.clone(), message };
    let Some(recorded) = &meta.cyclist_npy_sha256 else {
        return match meta.cyclist_boxes.as_slice() {
            [b] => Ok(DisturbanceField::Uniform(*b)),
            other => Err(invalid(format!("{} cyclist boxes recorded without a per-node file", other.len()))),
        };
    };
    let index: ArrayD<u8> = read_npy(&path, recorded, &meta.grid.shape())?;
    let boxes = meta.cyclist_boxes.len();
    if boxes == 0 || boxes > 256 || index.iter().any(|&i| usize::from(i) >= boxes) {
        return Err(invalid(format!("indexes boxes beyond the {boxes} recorded")));
    }
    Ok(DisturbanceField::PerNode { boxes: meta.cyclist_boxes.clone(), index })
}
