//! Navigation policies on disk, one set of files per training run (a policy and a seed):
//! `policy_<name>_seed<seed>.onnx` (the Q-network), its sidecar `.json` (observation scale,
//! action table, training summary, the value function and events it was trained with, the
//! configuration, the `.onnx` hash) and the training curves `..._curve.csv`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::Configuration;
use super::value_artifact::{ArtifactError, differences, io_error, mismatch, write_atomically};
use crate::nav::actions::Action;
use crate::nav::dqn::{CurvePoint, TrainingSummary};
use crate::nav::env::{OBSERVATION, OBSERVATION_SCALE};
use crate::nav::{ActionSet, PolicyId, PolicyName};
use crate::onnx::OnnxMlp;
use crate::reach::ValueFunctionName;

/// Sidecar format version (3: one artifact per seed; older policies are retrained).
pub const POLICY_FORMAT_VERSION: u32 = 3;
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
    /// The seed of its training run.
    pub seed: u64,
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
pub fn policy_paths(dir: &Path, id: PolicyId) -> [PathBuf; 3] {
    let stem = policy_part(id);
    [dir.join(format!("{stem}.onnx")), dir.join(format!("{stem}.json")), dir.join(format!("{stem}_curve.csv"))]
}

/// The name of run `id` among a set's artifacts, and its files' stem (`policy_ours_seed21`).
pub fn policy_part(id: PolicyId) -> String {
    format!("policy_{}_seed{}", id.name.as_str(), id.seed)
}

/// What a run's network depends on: the dynamics, the navigation settings but the safety
/// filter's (training never filters) and the DQN settings with the run's own seed (how many
/// seeds there are does not matter to one run).
fn relevant(config: &serde_json::Value, seed: u64) -> serde_json::Value {
    let mut dqn = config["dqn"].clone();
    if let Some(d) = dqn.as_object_mut() {
        d.remove("seeds");
        d.insert("seed".into(), seed.into());
    }
    let mut navigation = config["navigation"].clone();
    if let Some(n) = navigation.as_object_mut() {
        n.remove("filter");
    }
    serde_json::json!({
        "dynamics": config["dynamics"],
        "navigation": navigation,
        "dqn": dqn,
    })
}

/// What a trained policy brings to be written.
pub struct PolicyToWrite<'a> {
    /// Which policy and run.
    pub id: PolicyId,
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
pub fn write_policy(
    dir: &Path,
    config: &impl Configuration,
    p: &PolicyToWrite<'_>,
) -> Result<PolicyMeta, ArtifactError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let [onnx_path, json_path, csv_path] = policy_paths(dir, p.id);
    let meta = PolicyMeta {
        format_version: POLICY_FORMAT_VERSION,
        kind: "policy".into(),
        name: p.id.name,
        seed: p.id.seed,
        version: env!("CARGO_PKG_VERSION").into(),
        onnx_sha256: format!("{:x}", Sha256::digest(p.onnx)),
        input: format!(
            "{INPUT} float32 [batch, {OBSERVATION}]: (dx, dv, dy, speed, lane_left, lane_right, goal_distance) / observation_scale"
        ),
        output: format!("{OUTPUT} float32 [batch, {}]", p.actions.len()),
        observation_scale: OBSERVATION_SCALE,
        actions: p.actions.all().collect(),
        value_function: p.id.name.value_function(),
        value_sha256: p.value_sha256.to_owned(),
        data_fingerprint: p.data_fingerprint.to_owned(),
        training: p.training.clone(),
        config: config.recorded(),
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
pub fn read_policy_meta(dir: &Path, id: PolicyId) -> Result<PolicyMeta, ArtifactError> {
    let [_, json_path, _] = policy_paths(dir, id);
    let bytes = std::fs::read(&json_path).map_err(io_error(&json_path))?;
    let version = serde_json::from_slice::<serde_json::Value>(&bytes)
        .map_err(|e| ArtifactError::Invalid { path: json_path.clone(), message: e.to_string() })?["format_version"]
        .as_u64();
    if version != Some(u64::from(POLICY_FORMAT_VERSION)) {
        return Err(ArtifactError::Invalid {
            path: json_path,
            message: format!(
                "format version {version:?}, expected {POLICY_FORMAT_VERSION}: rerun `cyclesafe precompute`"
            ),
        });
    }
    let meta: PolicyMeta = serde_json::from_slice(&bytes)
        .map_err(|e| ArtifactError::Invalid { path: json_path.clone(), message: e.to_string() })?;
    if meta.name != id.name || meta.seed != id.seed {
        return Err(ArtifactError::Invalid {
            path: json_path,
            message: format!("holds policy {} seed {}", meta.name.as_str(), meta.seed),
        });
    }
    Ok(meta)
}

/// Checks the sidecar against the configuration, the value function's hash and, when
/// given, the events.
pub fn check_policy_meta(
    meta: &PolicyMeta,
    config: &impl Configuration,
    value_sha256: &str,
    data_fingerprint: Option<&str>,
    dir: &Path,
) -> Result<(), ArtifactError> {
    let [_, json_path, _] = policy_paths(dir, PolicyId { name: meta.name, seed: meta.seed });
    let mut diffs = Vec::new();
    differences("", &relevant(&meta.config, meta.seed), &relevant(&config.recorded(), meta.seed), &mut diffs);
    if meta.value_sha256 != value_sha256 {
        diffs.push(format!("{} value function: {} -> {value_sha256}", meta.value_function.as_str(), meta.value_sha256));
    }
    mismatch(json_path, diffs, &meta.data_fingerprint, data_fingerprint)
}

/// A policy loaded for ONNX Runtime inference, and as `nn::Mlp`.
#[derive(Debug)]
pub struct LoadedPolicy {
    /// The Q-network through ONNX Runtime (the service's answers).
    pub q: OnnxMlp,
    /// The same network run by `nn::Mlp`, whose results do not depend on the CPU (what Table
    /// I and the studies score).
    pub native: crate::nn::Mlp,
    /// Its sidecar.
    pub meta: PolicyMeta,
}

/// The run with the best validation return of its kept network; ties go to the first (the
/// lowest seed when `runs` are in seed order). The rule the recommendation endpoint and
/// Figure 2 use to pick a policy's run.
pub fn best_run<'a>(runs: impl IntoIterator<Item = &'a PolicyMeta>) -> Option<&'a PolicyMeta> {
    runs.into_iter().fold(None, |best: Option<&PolicyMeta>, m| match best {
        Some(b) if b.training.best_validation_return >= m.training.best_validation_return => Some(b),
        _ => Some(m),
    })
}

/// Loads a policy, verifying the hash, the configuration and the value function it was
/// trained with and, when given, the fingerprint of the events (the evaluation passes it, so
/// that no policy is scored on events it may have been trained on).
pub fn load_policy(
    dir: &Path,
    id: PolicyId,
    config: &impl Configuration,
    value_sha256: &str,
    data_fingerprint: Option<&str>,
) -> Result<LoadedPolicy, ArtifactError> {
    let [onnx_path, _, _] = policy_paths(dir, id);
    let meta = read_policy_meta(dir, id)?;
    check_policy_meta(&meta, config, value_sha256, data_fingerprint, dir)?;
    let bytes = std::fs::read(&onnx_path).map_err(io_error(&onnx_path))?;
    let actual = format!("{:x}", Sha256::digest(&bytes));
    if actual != meta.onnx_sha256 {
        return Err(ArtifactError::HashMismatch { path: onnx_path, actual, recorded: meta.onnx_sha256 });
    }
    let native = crate::nn::Mlp::from_onnx(&bytes)
        .map_err(|message| ArtifactError::Invalid { path: onnx_path.clone(), message })?;
    let q = OnnxMlp::from_bytes(&bytes, OBSERVATION)
        .map_err(|e| ArtifactError::Invalid { path: onnx_path, message: e.to_string() })?;
    Ok(LoadedPolicy { q, native, meta })
}

/// Reads the training curves.
pub fn read_curve(dir: &Path, id: PolicyId) -> Result<Vec<CurvePoint>, ArtifactError> {
    let [_, _, csv_path] = policy_paths(dir, id);
    let mut reader = csv::Reader::from_path(&csv_path).map_err(|e| match e.into_kind() {
        csv::ErrorKind::Io(io) => io_error(&csv_path)(io),
        other => ArtifactError::Invalid { path: csv_path.clone(), message: format!("{other:?}") },
    })?;
    reader
        .deserialize()
        .collect::<Result<Vec<CurvePoint>, _>>()
        .map_err(|e| ArtifactError::Invalid { path: csv_path.clone(), message: e.to_string() })
}
