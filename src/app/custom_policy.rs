//! A user's policy for Table I (docs/model.md, "Anyone's policy"): an ONNX file with the
//! contract of the trained policies' exports, input `observation` `[batch, 7]` (the
//! normalised observation) and output `[batch, actions]` (a score per action; the greedy
//! action is taken), checked when it is loaded: first from its bytes alone (`onnx::check`:
//! a plain MLP of that shape, no external data), then by ONNX Runtime in a child process
//! within `service.policy_probe`, and only then loaded here (docs/security.md).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context as _, Result, bail};
use ndarray::{Array2, ArrayView2};

use super::child::Limits;
use super::user_files::{ImportRoots, UserFileError};
use crate::eval::PolicyLabel;
use crate::nav::env::OBSERVATION;
use crate::nav::{NavSettings, QFunction};
use crate::onnx::OnnxMlp;

/// The input's name in the contract: the trained policies' exports'.
pub use crate::artifact::policy_artifact::INPUT;

/// The largest policy file read [bytes] (room for `onnx::check::MAX_WEIGHTS` float32 weights
/// and their names).
pub const MAX_BYTES: u64 = 32 << 20;

/// The most observations a user's model is run on at once: with `onnx::check::MAX_WIDTH`,
/// what one of its tensors may take (64 MiB).
pub const MAX_ROWS: usize = 256;

/// The most users' policies one evaluation takes.
pub const MAX_POLICIES: usize = 8;

/// A user's model as a Q-function that checks every answer: `[n, actions]` finite scores
/// for `n` observations, or an error naming the policy (never a panic or a silent choice).
pub struct CheckedQ {
    name: String,
    model: OnnxMlp,
    actions: usize,
}

impl QFunction for CheckedQ {
    fn q_values(&self, observations: ArrayView2<'_, f32>) -> Result<Array2<f32>> {
        if observations.nrows() > MAX_ROWS {
            let parts: Vec<Array2<f32>> = observations
                .axis_chunks_iter(ndarray::Axis(0), MAX_ROWS)
                .map(|chunk| self.q_values(chunk))
                .collect::<Result<_>>()?;
            let views: Vec<ArrayView2<'_, f32>> = parts.iter().map(|p| p.view()).collect();
            return Ok(ndarray::concatenate(ndarray::Axis(0), &views)?);
        }
        let q = self.model.run(observations).with_context(|| format!("policy {}", self.name))?;
        if q.dim() != (observations.nrows(), self.actions) {
            bail!(
                "policy {}: {} observations gave scores of shape {:?}; the contract is [{}, {}]",
                self.name,
                observations.nrows(),
                q.shape(),
                observations.nrows(),
                self.actions
            );
        }
        if let Some((k, _)) = q.rows().into_iter().enumerate().find(|(_, r)| r.iter().any(|v| !v.is_finite())) {
            bail!("policy {}: non-finite scores for observation {:?}", self.name, observations.row(k).to_vec());
        }
        Ok(q)
    }
}

/// A user's policy, loaded and checked.
pub struct CustomPolicy {
    /// Its name in the table.
    pub label: PolicyLabel,
    /// The file as the user named it.
    pub path: String,
    /// sha256 of the file, hex.
    pub sha256: String,
    /// The model.
    pub q: CheckedQ,
}

impl std::fmt::Debug for CustomPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CustomPolicy").field("label", &self.label).field("path", &self.path).finish()
    }
}

/// Why a user's policy of a job could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// No regular file below an import root (one answer for "not there" and "not allowed").
    #[error("policies.{0}: no file there: it must exist below one of the import roots (service.import_roots)")]
    NotFound(String),
    /// The name, the file or the model is wrong; the message says what.
    #[error("{0}")]
    Invalid(String),
}

/// A user's policy file, read and checked from its bytes alone (nothing runs it): its name,
/// the path as given, and its bytes.
pub struct PolicyFile {
    label: PolicyLabel,
    given: String,
    bytes: Vec<u8>,
}

impl PolicyFile {
    /// Reads `file` (opened by [`ImportRoots`], so that it is none of the store's files),
    /// named `given` by the user, as the policy `name`: at most [`MAX_BYTES`], and a plain
    /// MLP of the contract's shape (`onnx::check`). The error names the path as given.
    pub fn read(name: &str, given: &str, file: std::fs::File, actions: usize) -> Result<Self, String> {
        use std::io::Read as _;
        let label = PolicyLabel::new(name)?;
        let mut bytes = Vec::new();
        // At most one byte past the limit from the file opened, whatever its size says.
        file.take(MAX_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| format!("policy {name}: reading {given}: {}", e.kind()))?;
        if bytes.len() as u64 > MAX_BYTES {
            return Err(format!(
                "policy {name}: {given} has more than {MAX_BYTES} bytes, the most a policy file may have"
            ));
        }
        crate::onnx::check::check_mlp(&bytes, INPUT, OBSERVATION, actions).map_err(|e| {
            format!(
                "policy {name}: {given} does not meet the policy contract (input `{INPUT}` [batch, {OBSERVATION}] float32, \
                 output [batch, {actions}] float32, an MLP of Gemm, MatMul, elementwise operators and activations): {e}"
            )
        })?;
        Ok(Self { label, given: given.to_owned(), bytes })
    }

    /// The files an evaluation job names (name -> path below one of `roots`), each resolved
    /// there, opened by `roots` and read (what the service checks when the job is
    /// submitted, and the job's body on its own machine's roots when it runs).
    pub fn read_below_roots(
        policies: &BTreeMap<String, String>,
        roots: &ImportRoots,
        actions: usize,
    ) -> Result<Vec<Self>, PolicyError> {
        if policies.len() > MAX_POLICIES {
            return Err(PolicyError::Invalid(format!("at most {MAX_POLICIES} policies per evaluation")));
        }
        let mut out = Vec::with_capacity(policies.len());
        for (name, given) in policies {
            let not_found = |_| PolicyError::NotFound(name.clone());
            let path = roots.file(given).map_err(not_found)?;
            let file = roots.open(&path, given).map_err(|e| match e {
                UserFileError::NotFound(_) => PolicyError::NotFound(name.clone()),
                other => PolicyError::Invalid(format!("policy {name}: {other}")),
            })?;
            out.push(Self::read(name, given, file, actions).map_err(PolicyError::Invalid)?);
        }
        Ok(out)
    }

    /// Probes the model in a child process within `limits` (ONNX Runtime loads it and runs
    /// the contract's probe batches), then loads it here: a model that fails, spins or
    /// allocates past the limits fails only its job.
    pub async fn load(self, nav: &NavSettings, bounds: Limits) -> Result<CustomPolicy, String> {
        let actions = nav.actions.len();
        let name = self.label.as_str().to_owned();
        let given = self.given.clone();
        let broke = move |e: String| {
            format!(
                "policy {name}: {given} does not meet the policy contract (input `{INPUT}` [batch, {OBSERVATION}] float32, \
                 output [batch, {actions}] float32): {e}"
            )
        };
        let name = self.label.as_str().to_owned();
        match crate::app::child::probe_policy(&self.bytes, actions, bounds).await {
            Ok(Ok(())) => {}
            Ok(Err(reason)) => return Err(broke(reason)),
            Err(e) => return Err(format!("policy {name}: {}: probing the model failed: {e}", self.given)),
        }
        let (bytes, given, label) = (self.bytes, self.given, self.label);
        let model = tokio::task::spawn_blocking(move || {
            OnnxMlp::with_contract(&bytes, INPUT, OBSERVATION, actions).map(|m| (m, bytes))
        })
        .await
        .map_err(|e| format!("policy {name}: loading panicked: {e}"))?
        .map_err(|e| broke(e.to_string()))?;
        let (model, bytes) = model;
        let q = CheckedQ { name: name.clone(), model, actions };
        Ok(CustomPolicy { label, path: given, sha256: crate::artifact::sha256_hex(&bytes), q })
    }
}

impl CustomPolicy {
    /// Loads every file (read and checked), probing each in a child first; a name given
    /// twice is an error.
    pub async fn load_all(files: Vec<PolicyFile>, nav: &NavSettings, limits: Limits) -> Result<Vec<Self>, String> {
        if files.len() > MAX_POLICIES {
            return Err(format!("at most {MAX_POLICIES} policies per evaluation"));
        }
        let mut out: Vec<Self> = Vec::with_capacity(files.len());
        for file in files {
            if out.iter().any(|p| p.label == file.label) {
                return Err(format!("policy {} is given twice", file.label.as_str()));
            }
            out.push(file.load(nav, limits).await?);
        }
        Ok(out)
    }

    /// What a stored run records of the users' policies: name -> file (as named) and sha256.
    pub fn recorded(policies: &[Self]) -> serde_json::Value {
        policies
            .iter()
            .map(|p| {
                let entry = serde_json::json!({ "file": p.path, "sha256": p.sha256 });
                (p.label.as_str().to_owned(), entry)
            })
            .collect::<serde_json::Map<_, _>>()
            .into()
    }
}

/// `NAME=FILE` of `--policy`.
pub fn parse_named_file(s: &str) -> Result<(String, PathBuf), String> {
    let (name, file) = s.split_once('=').ok_or_else(|| format!("{s:?}: give NAME=FILE, e.g. mine=policy.onnx"))?;
    PolicyLabel::new(name)?;
    if file.is_empty() {
        return Err(format!("{s:?}: the file after `=` is empty"));
    }
    Ok((name.to_owned(), PathBuf::from(file)))
}
