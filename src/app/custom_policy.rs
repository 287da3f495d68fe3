//! A user's policy for Table I (docs/model.md, "Anyone's policy"): an ONNX file with the
//! contract of the trained policies' exports, input `observation` `[batch, 7]` (the
//! normalised observation) and output `[batch, actions]` (a score per action; the greedy
//! action is taken), checked when it is loaded.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};
use ndarray::{Array2, ArrayView2};

use crate::eval::PolicyLabel;
use crate::nav::env::OBSERVATION;
use crate::nav::{NavSettings, QFunction};
use crate::onnx::OnnxMlp;

/// The input's name in the contract: the trained policies' exports'.
pub use crate::artifact::policy_artifact::INPUT;

/// The largest policy file read [bytes].
pub const MAX_BYTES: u64 = 256 << 20;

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
    /// The file it was read from.
    pub path: PathBuf,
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

/// The file `path` names below one of `roots` (symlinks resolved): a relative path is taken
/// relative to each root in turn, an absolute one as it is.
pub fn below_import_roots(path: &str, roots: &[PathBuf]) -> Option<PathBuf> {
    let given = Path::new(path);
    let candidates: Vec<PathBuf> =
        if given.is_absolute() { vec![given.to_owned()] } else { roots.iter().map(|r| r.join(given)).collect() };
    candidates.iter().find_map(|c| super::import::below_roots(c, roots).filter(|p| p.is_file()))
}

impl CustomPolicy {
    /// Reads `path` as the policy `name`; an error says what is wrong with the name, the
    /// file or the model (which part of the contract it breaks).
    pub fn load(name: &str, path: &Path, nav: &NavSettings) -> Result<Self> {
        use std::io::Read as _;
        let label = PolicyLabel::new(name).map_err(anyhow::Error::msg)?;
        let reading = || format!("policy {name}: reading {}", path.display());
        let file = std::fs::File::open(path).with_context(reading)?;
        if !file.metadata().with_context(reading)?.is_file() {
            bail!("policy {name}: {} is not a regular file", path.display());
        }
        // Read at most one byte past the limit from the file opened, whatever its size says.
        let mut bytes = Vec::new();
        file.take(MAX_BYTES + 1).read_to_end(&mut bytes).with_context(reading)?;
        if bytes.len() as u64 > MAX_BYTES {
            bail!("policy {name}: {} has more than {MAX_BYTES} bytes, the most a policy file may have", path.display());
        }
        let actions = nav.actions.len();
        let model = OnnxMlp::with_contract(&bytes, INPUT, OBSERVATION, actions).map_err(|e| {
            anyhow::anyhow!(
                "policy {name}: {} does not meet the policy contract (input `{INPUT}` [batch, {OBSERVATION}] float32, \
                 output [batch, {actions}] float32): {e}",
                path.display(),
            )
        })?;
        let q = CheckedQ { name: name.to_owned(), model, actions };
        Ok(Self { label, path: path.to_owned(), sha256: crate::artifact::sha256_hex(&bytes), q })
    }

    /// Loads every `(name, path)`; a name given twice, or more than [`MAX_POLICIES`], is an
    /// error.
    pub fn load_all<'a>(named: impl IntoIterator<Item = (&'a str, &'a Path)>, nav: &NavSettings) -> Result<Vec<Self>> {
        let mut out: Vec<Self> = Vec::new();
        for (name, path) in named {
            if out.iter().any(|p| p.label.as_str() == name) {
                bail!("policy {name} is given twice");
            }
            if out.len() == MAX_POLICIES {
                bail!("at most {MAX_POLICIES} policies per evaluation");
            }
            out.push(Self::load(name, path, nav)?);
        }
        Ok(out)
    }

    /// The policies of an evaluation job (name -> path, below one of `roots`), each file
    /// resolved there and checked against the contract: what the service checks when the
    /// job is submitted and the job's body (on its own machine's roots) when it runs.
    pub fn load_below_roots(
        policies: &std::collections::BTreeMap<String, String>,
        roots: &[PathBuf],
        nav: &NavSettings,
    ) -> Result<Vec<Self>, PolicyError> {
        if policies.len() > MAX_POLICIES {
            return Err(PolicyError::Invalid(format!("at most {MAX_POLICIES} policies per evaluation")));
        }
        let mut files = Vec::with_capacity(policies.len());
        for (name, path) in policies {
            let file = below_import_roots(path, roots).ok_or_else(|| PolicyError::NotFound(name.clone()))?;
            files.push((name.as_str(), file));
        }
        Self::load_all(files.iter().map(|(n, p)| (*n, p.as_path())), nav)
            .map_err(|e| PolicyError::Invalid(format!("{e:#}")))
    }

    /// What a stored run records of the users' policies: name -> file and sha256.
    pub fn recorded(policies: &[Self]) -> serde_json::Value {
        policies
            .iter()
            .map(|p| {
                let entry = serde_json::json!({ "file": p.path.display().to_string(), "sha256": p.sha256 });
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
