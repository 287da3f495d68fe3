//! Navigation policies on disk: `policy_<name>.onnx` (the Q-network), its sidecar
//! `policy_<name>.json` (observation scale, action table, training summary, the value
//! function and events it was trained with, the configuration, the `.onnx` hash) and the
//! training curves `policy_<name>_curve.csv`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::value_artifact::{ArtifactError, config_json, differences, io_error, mismatch, write_atomically};
use crate::config::{Config, ValueFunctionName};
use crate::nav::actions::Action;
use crate::nav::dqn::{CurvePoint, TrainingSummary};
use crate::nav::env::{OBSERVATION, OBSERVATION_SCALE};
use crate::nav::{ActionSet, PolicyName};
use crate::onnx::OnnxMlp;

/// Sidecar format version (2: off-grid values in the reward are extrapolated, not clamped;
/// policies of version 1 are retrained).
pub const POLICY_FORMAT_VERSION: u32 = 2;
/// The ONNX input name.
pub const INPUT: &str = "observation";
/// The ONNX output name.
pub const OUTPUT: &str = "q_values";

/// The sidecar of a policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyMeta {
    /// Format version.
    pub format_version: u32,
    /// Always `"policy"`.
    pub kind: String,
    /// Which policy.
    pub name: PolicyName,
    /// Version of cyclesafe that trained it.
    pub version: String,
    /// sha256 of the `.onnx` file.
    pub onnx_sha256: String,
    /// Input name and shape.
    pub input: String,
    /// Output name and shape.
    pub output: String,
    /// What each observation entry is divided by.
    pub observation_scale: [f64; OBSERVATION],
    /// The actions, by output column.
    pub actions: Vec<Action>,
    /// The value function of the reward.
    pub value_function: ValueFunctionName,
    /// sha256 of that value function's `.npy` file.
    pub value_sha256: String,
    /// sha256 over the natural keys of the train, validation and test events.
    pub data_fingerprint: String,
    /// What training measured.
    pub training: TrainingSummary,
    /// The configuration (JSON).
    pub config: serde_json::Value,
}

/// Paths of the model, its sidecar and its curves.
pub fn policy_paths(dir: &Path, name: PolicyName) -> [PathBuf; 3] {
    let n = name.as_str();
    [
        dir.join(format!("policy_{n}.onnx")),
        dir.join(format!("policy_{n}.json")),
        dir.join(format!("policy_{n}_curve.csv")),
    ]
}

fn relevant(config: &serde_json::Value) -> serde_json::Value {
    serde_json::json!({
        "dynamics": config["dynamics"],
        "navigation": config["navigation"],
        "dqn": config["dqn"],
    })
}

/// What a trained policy brings to be written.
pub struct PolicyToWrite<'a> {
    /// Which policy.
    pub name: PolicyName,
    /// The serialised ONNX model.
    pub onnx: &'a [u8],
    /// The actions.
    pub actions: &'a ActionSet,
    /// sha256 of the reward's value function.
    pub value_sha256: &'a str,
    /// The events' fingerprint.
    pub data_fingerprint: &'a str,
    /// The summary.
    pub training: &'a TrainingSummary,
    /// The curves.
    pub curve: &'a [CurvePoint],
}

/// Writes the model, its sidecar and its curves.
pub fn write_policy(dir: &Path, config: &Config, p: &PolicyToWrite<'_>) -> Result<PolicyMeta, ArtifactError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let [onnx_path, json_path, csv_path] = policy_paths(dir, p.name);
    let meta = PolicyMeta {
        format_version: POLICY_FORMAT_VERSION,
        kind: "policy".into(),
        name: p.name,
        version: env!("CARGO_PKG_VERSION").into(),
        onnx_sha256: format!("{:x}", Sha256::digest(p.onnx)),
        input: format!(
            "{INPUT} float32 [batch, {OBSERVATION}]: (dx, dv, dy, speed, lane_left, lane_right, goal_distance) / observation_scale"
        ),
        output: format!("{OUTPUT} float32 [batch, {}]", p.actions.len()),
        observation_scale: OBSERVATION_SCALE,
        actions: p.actions.all().collect(),
        value_function: p.name.value_function(),
        value_sha256: p.value_sha256.to_owned(),
        data_fingerprint: p.data_fingerprint.to_owned(),
        training: p.training.clone(),
        config: config_json(config),
    };
    let mut csv = csv::Writer::from_writer(Vec::new());
    for point in p.curve {
        csv.serialize(point).map_err(|e| ArtifactError::Invalid { path: csv_path.clone(), message: e.to_string() })?;
    }
    let csv =
        csv.into_inner().map_err(|e| ArtifactError::Invalid { path: csv_path.clone(), message: e.to_string() })?;
    write_atomically(&onnx_path, p.onnx)?;
    write_atomically(&csv_path, &csv)?;
    write_atomically(&json_path, &serde_json::to_vec_pretty(&meta).expect("the sidecar serialises"))?;
    Ok(meta)
}

/// Reads the sidecar.
pub fn read_policy_meta(dir: &Path, name: PolicyName) -> Result<PolicyMeta, ArtifactError> {
    let [_, json_path, _] = policy_paths(dir, name);
    let bytes = std::fs::read(&json_path).map_err(io_error(&json_path))?;
    let meta: PolicyMeta = serde_json::from_slice(&bytes)
        .map_err(|e| ArtifactError::Invalid { path: json_path.clone(), message: e.to_string() })?;
    if meta.format_version != POLICY_FORMAT_VERSION || meta.name != name {
        return Err(ArtifactError::Invalid {
            path: json_path,
            message: format!("format version {} of policy {}", meta.format_version, meta.name.as_str()),
        });
    }
    Ok(meta)
}

/// Checks the sidecar against the configuration, the value function's hash and, when
/// given, the events.
pub fn check_policy_meta(
    meta: &PolicyMeta,
    config: &Config,
    value_sha256: &str,
    data_fingerprint: Option<&str>,
    dir: &Path,
) -> Result<(), ArtifactError> {
    let [_, json_path, _] = policy_paths(dir, meta.name);
    let mut diffs = Vec::new();
    differences("", &relevant(&meta.config), &relevant(&config_json(config)), &mut diffs);
    if meta.value_sha256 != value_sha256 {
        diffs.push(format!("{} value function: {} -> {value_sha256}", meta.value_function.as_str(), meta.value_sha256));
    }
    mismatch(json_path, diffs, &meta.data_fingerprint, data_fingerprint)
}

/// A policy loaded for ONNX Runtime inference.
#[derive(Debug)]
pub struct LoadedPolicy {
    /// The Q-network.
    pub q: OnnxMlp,
    /// Its sidecar.
    pub meta: PolicyMeta,
}

/// Loads a policy, verifying the hash, the configuration and the value function it was
/// trained with and, when given, the fingerprint of the events (the evaluation passes it, so
/// that no policy is scored on events it may have been trained on).
pub fn load_policy(
    dir: &Path,
    name: PolicyName,
    config: &Config,
    value_sha256: &str,
    data_fingerprint: Option<&str>,
) -> Result<LoadedPolicy, ArtifactError> {
    let [onnx_path, _, _] = policy_paths(dir, name);
    let meta = read_policy_meta(dir, name)?;
    check_policy_meta(&meta, config, value_sha256, data_fingerprint, dir)?;
    let bytes = std::fs::read(&onnx_path).map_err(io_error(&onnx_path))?;
    let actual = format!("{:x}", Sha256::digest(&bytes));
    if actual != meta.onnx_sha256 {
        return Err(ArtifactError::HashMismatch { path: onnx_path, actual, recorded: meta.onnx_sha256 });
    }
    let q = OnnxMlp::from_bytes(&bytes, OBSERVATION)
        .map_err(|e| ArtifactError::Invalid { path: onnx_path, message: e.to_string() })?;
    Ok(LoadedPolicy { q, meta })
}

/// Reads the training curves.
pub fn read_curve(dir: &Path, name: PolicyName) -> Result<Vec<CurvePoint>, ArtifactError> {
    let [_, _, csv_path] = policy_paths(dir, name);
    let mut reader = csv::Reader::from_path(&csv_path).map_err(|e| match e.into_kind() {
        csv::ErrorKind::Io(io) => io_error(&csv_path)(io),
        other => ArtifactError::Invalid { path: csv_path.clone(), message: format!("{other:?}") },
    })?;
    reader
        .deserialize()
        .collect::<Result<Vec<CurvePoint>, _>>()
        .map_err(|e| ArtifactError::Invalid { path: csv_path.clone(), message: e.to_string() })
}
