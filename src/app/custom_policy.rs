//! A user's policy for Table I (docs/model.md, "Anyone's policy"): an ONNX file with the
//! contract of the trained policies' exports, input `observation` `[batch, 7]` (the
//! normalised observation) and output `[batch, actions]` (a score per action; the greedy
//! action is taken), checked when it is loaded.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, Result, bail};

use crate::eval::PolicyLabel;
use crate::nav::NavSettings;
use crate::nav::env::OBSERVATION;
use crate::onnx::OnnxMlp;

/// The input's name in the contract: the trained policies' exports'.
pub use crate::artifact::policy_artifact::INPUT;

/// The largest policy file read [bytes].
pub const MAX_BYTES: u64 = 256 << 20;

/// A user's policy, loaded and checked.
pub struct CustomPolicy {
    /// Its name in the table.
    pub label: PolicyLabel,
    /// The file it was read from.
    pub path: PathBuf,
    /// sha256 of the file, hex.
    pub sha256: String,
    /// The model.
    pub q: OnnxMlp,
}

impl std::fmt::Debug for CustomPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CustomPolicy").field("label", &self.label).field("path", &self.path).finish()
    }
}

impl CustomPolicy {
    /// Reads `path` as the policy `name`; an error says what is wrong with the name, the
    /// file or the model (which part of the contract it breaks).
    pub fn load(name: &str, path: &Path, nav: &NavSettings) -> Result<Self> {
        let label = PolicyLabel::new(name).map_err(anyhow::Error::msg)?;
        let size = std::fs::metadata(path).with_context(|| format!("policy {name}: reading {}", path.display()))?.len();
        if size > MAX_BYTES {
            bail!("policy {name}: {} has {size} bytes; a policy file may have at most {MAX_BYTES}", path.display());
        }
        let bytes = std::fs::read(path).with_context(|| format!("policy {name}: reading {}", path.display()))?;
        let q = OnnxMlp::with_contract(&bytes, INPUT, OBSERVATION, nav.actions.len()).map_err(|e| {
            anyhow::anyhow!(
                "policy {name}: {} does not meet the policy contract (input `{INPUT}` [batch, {OBSERVATION}] float32, \
                 output [batch, {}] float32): {e}",
                path.display(),
                nav.actions.len()
            )
        })?;
        Ok(Self { label, path: path.to_owned(), sha256: crate::artifact::sha256_hex(&bytes), q })
    }

    /// Loads every `(name, path)`; a name given twice is an error.
    pub fn load_all<'a>(named: impl IntoIterator<Item = (&'a str, &'a Path)>, nav: &NavSettings) -> Result<Vec<Self>> {
        let mut out: Vec<Self> = Vec::new();
        for (name, path) in named {
            if out.iter().any(|p| p.label.as_str() == name) {
                bail!("policy {name} is given twice");
            }
            out.push(Self::load(name, path, nav)?);
        }
        Ok(out)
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
