//! The comfort model on disk: `comfort_model.onnx` and its sidecar `comfort_model.json`
//! (features, normalisation, threshold, metrics with the reference detectors, loss curve, class balance, the configuration, the
//! fingerprint of the events it was trained on and of the nominal value that labelled them, and the sha256 of the `.onnx` file), so that
//! ONNX Runtime inference needs nothing else.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::Configuration;
use super::value_artifact::{ArtifactError, differences, io_error, mismatch, write_atomically};
use crate::comfort::{ComfortModel, InputMap, TrainedComfort, TrainingReport};

/// Sidecar format version.
pub const COMFORT_FORMAT_VERSION: u32 = 2;

/// The sidecar of the comfort model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComfortModelMeta {
    /// Format version.
    pub format_version: u32,
    /// Always `"comfort-model"`.
    pub kind: String,
    /// Version of cyclesafe that trained it.
    pub version: String,
    /// sha256 of the `.onnx` file.
    pub onnx_sha256: String,
    /// Input name and shape.
    pub input: String,
    /// Output name and shape.
    pub output: String,
    /// The features of `(dx, dv, dy, da)`, their z-score, and whether states are scored with
    /// their mirror images.
    pub inputs: InputMap,
    /// Errors above this are outliers.
    pub threshold: f32,
    /// What training measured.
    pub report: TrainingReport,
    /// sha256 over the natural keys of the train, validation and test events, and the
    /// sha256 of the nominal value function whose values labelled their states.
    pub data_fingerprint: String,
    /// The configuration (JSON).
    pub config: serde_json::Value,
}

/// Paths of the model and its sidecar.
pub fn comfort_paths(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join("comfort_model.onnx"), dir.join("comfort_model.json"))
}

fn relevant(config: &serde_json::Value) -> serde_json::Value {
    let mut comfort = config["comfort"].clone();
    // Where the map is used does not change the model.
    if let Some(c) = comfort.as_object_mut() {
        c.remove("map");
        c.remove("discomfort_boxes");
        c.remove("da_samples");
        c.remove("zone");
    }
    serde_json::json!({
        "dynamics": config["dynamics"],
        "reachability": config["reachability"],
        "comfort": comfort,
        "split": { "seed": config["data"]["split_seed"], "validation_fraction": config["data"]["validation_fraction"],
                   "test_events": config["evaluation"]["test_events"] },
    })
}

/// Writes the model and its sidecar.
pub fn write_comfort_model(
    dir: &Path,
    config: &impl Configuration,
    trained: &TrainedComfort,
    data_fingerprint: &str,
) -> Result<ComfortModelMeta, ArtifactError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let (onnx_path, json_path) = comfort_paths(dir);
    let mut report = trained.report.clone();
    // Keep the sidecar small: at most 5000 test errors, evenly spaced.
    let step = report.test_errors.len().div_ceil(5000).max(1);
    report.test_errors = report.test_errors.iter().step_by(step).copied().collect();
    let meta = ComfortModelMeta {
        format_version: COMFORT_FORMAT_VERSION,
        kind: "comfort-model".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        onnx_sha256: format!("{:x}", Sha256::digest(&trained.onnx)),
        input: format!(
            "{} float32 [batch, {}]: ({}) of (dx, dv, dy, da), z-scored",
            crate::comfort::training::INPUT,
            trained.inputs.width(),
            trained.inputs.features.iter().map(|f| f.as_str()).collect::<Vec<_>>().join(", ")
        ),
        output: format!("{} float32 [batch, {}]", crate::comfort::training::OUTPUT, trained.inputs.width()),
        inputs: trained.inputs.clone(),
        threshold: trained.threshold,
        report,
        data_fingerprint: data_fingerprint.to_owned(),
        config: config.recorded(),
    };
    write_atomically(&onnx_path, &trained.onnx)?;
    write_atomically(&json_path, &serde_json::to_vec_pretty(&meta).expect("the sidecar serialises"))?;
    Ok(meta)
}

/// Reads the sidecar.
pub fn read_comfort_meta(dir: &Path) -> Result<ComfortModelMeta, ArtifactError> {
    let (_, json_path) = comfort_paths(dir);
    let bytes = std::fs::read(&json_path).map_err(io_error(&json_path))?;
    serde_json::from_slice(&bytes).map_err(|e| ArtifactError::Invalid { path: json_path, message: e.to_string() })
}

/// Checks the sidecar against the configuration and, when given, the training data.
pub fn check_comfort_meta(
    meta: &ComfortModelMeta,
    config: &impl Configuration,
    data_fingerprint: Option<&str>,
    dir: &Path,
) -> Result<(), ArtifactError> {
    let (_, json_path) = comfort_paths(dir);
    let mut diffs = Vec::new();
    differences("", &relevant(&meta.config), &relevant(&config.recorded()), &mut diffs);
    mismatch(json_path, diffs, &meta.data_fingerprint, data_fingerprint)
}

/// Loads the model for ONNX Runtime inference, verifying the hash and the configuration.
pub fn load_comfort_model(
    dir: &Path,
    config: &impl Configuration,
) -> Result<(ComfortModel, ComfortModelMeta), ArtifactError> {
    let (onnx_path, json_path) = comfort_paths(dir);
    let meta = read_comfort_meta(dir)?;
    if meta.format_version != COMFORT_FORMAT_VERSION {
        return Err(ArtifactError::Invalid {
            path: json_path,
            message: format!("format version {}", meta.format_version),
        });
    }
    check_comfort_meta(&meta, config, None, dir)?;
    let bytes = std::fs::read(&onnx_path).map_err(io_error(&onnx_path))?;
    let actual = format!("{:x}", Sha256::digest(&bytes));
    if actual != meta.onnx_sha256 {
        return Err(ArtifactError::HashMismatch { path: onnx_path, actual, recorded: meta.onnx_sha256 });
    }
    let model = ComfortModel::new(&bytes, meta.inputs.clone(), meta.threshold)
        .map_err(|e| ArtifactError::Invalid { path: onnx_path, message: e.to_string() })?;
    Ok((model, meta))
}
