//! Artifact sets as versions (docs/architecture.md, "Artifact sets"): a set is the value
//! functions, comfort model and policies that `Artifacts::load` checked against each other;
//! its id is the sha256 over their hashes. Publishing a set freezes a copy of its files in
//! `sets/<id>/` below the artifacts, with a manifest `set.json`, shares that folder through the artifact storage and records the set
//! in the store. A replica switches to a set by loading its frozen folder: what the live
//! folder holds later (a new precompute) never changes a published set.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use super::{ArtifactSet, Artifacts};
use crate::artifact::storage::ArtifactStorage;
use crate::config::Config;
use crate::store::Store;
use crate::store::artifact_sets::{self, PublishedSet};

/// The folder below the artifacts' root that holds the published sets.
pub const SETS: &str = "sets";

/// The manifest a frozen set carries.
pub const MANIFEST: &str = "set.json";

/// A set's manifest: its id, its members, what published it.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    /// The set's id.
    pub id: String,
    /// Each artifact's name and sha256.
    pub parts: Vec<(String, String)>,
    /// The files frozen with it.
    pub files: Vec<String>,
    /// What published it.
    pub produced_by: String,
}

/// Where set `id` is frozen, relative to the artifacts' root.
pub fn relative(id: &str) -> PathBuf {
    Path::new(SETS).join(id)
}

/// The configuration that loads set `id`: `config` with its artifacts in the set's folder.
pub fn config_of(config: &Config, id: &str) -> Result<Config> {
    anyhow::ensure!(
        !id.is_empty() && id.len() <= 64 && id.bytes().all(|b| b.is_ascii_hexdigit()),
        "`{id}` is not an artifact set id (64 hex digits)"
    );
    let dir = config.artifacts_dir().join(relative(id));
    let dir = toml::Value::String(dir.display().to_string());
    Ok(config.with_overrides(&[&format!("artifacts.dir={dir}")])?)
}

/// Whether file `name` belongs to the artifact `part` (its data, sidecar or curve).
fn belongs(name: &str, part: &str) -> bool {
    name.strip_prefix(part).is_some_and(|rest| rest.starts_with('.') || rest.starts_with('_'))
}

/// Freezes the member files of `set` from `dir` into `<dir>/sets/<id>/` (copies), manifest last, through a temporary folder and a rename:
/// a frozen folder is whole or absent. Nothing is done when it exists.
fn freeze(dir: &Path, set: &ArtifactSet, produced_by: &str) -> Result<PathBuf> {
    let target = dir.join(relative(&set.id));
    if target.join(MANIFEST).exists() {
        return Ok(target);
    }
    let sets = dir.join(SETS);
    std::fs::create_dir_all(&sets).with_context(|| format!("creating {}", sets.display()))?;
    let tmp = tempfile::Builder::new().prefix(".freezing").tempdir_in(&sets)?;
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !entry.file_type()?.is_file() || !set.parts.iter().any(|(part, _)| belongs(&name, part)) {
            continue;
        }
        // Copies, not hard links: a file overwritten in place in the live folder (by hand)
        // would change a linked set behind its id.
        let to = tmp.path().join(&name);
        std::fs::copy(entry.path(), &to).with_context(|| format!("copying {}", entry.path().display()))?;
        files.push(name);
    }
    files.sort();
    let manifest = Manifest { id: set.id.clone(), parts: set.parts.clone(), files, produced_by: produced_by.into() };
    std::fs::write(tmp.path().join(MANIFEST), serde_json::to_vec_pretty(&manifest)?)?;
    let tmp = tmp.keep();
    match std::fs::rename(&tmp, &target) {
        Ok(()) => Ok(target),
        // Another process froze the same set meanwhile: the same bytes.
        Err(_) if target.join(MANIFEST).exists() => {
            let _ = std::fs::remove_dir_all(&tmp);
            Ok(target)
        }
        Err(e) => Err(e).with_context(|| format!("renaming into {}", target.display())),
    }
}

/// Publishes what the artifacts folder of `config` holds: loads and checks it as a server
/// would (an error if it does not load), freezes it, shares it and records it as the newest
/// set (a set published before keeps its record). The record, and whether it is new.
pub async fn publish(
    config: &Config,
    storage: &ArtifactStorage,
    store: &Store,
    produced_by: &str,
) -> Result<(PublishedSet, bool)> {
    let (c, by) = (config.clone(), produced_by.to_owned());
    let (set, frozen) = tokio::task::spawn_blocking(move || -> Result<(ArtifactSet, PathBuf)> {
        let set = Artifacts::load(&c, None).context("the artifacts do not make a set")?.set();
        let frozen = freeze(c.artifacts_dir(), &set, &by)?;
        Ok((set, frozen))
    })
    .await??;
    storage.push(&frozen, &relative(&set.id)).await?;
    let (published, new) = artifact_sets::publish(store, &set.id, &set.parts, produced_by).await?;
    if new {
        tracing::info!(set = %set.id, %produced_by, "artifact set published");
    }
    Ok((published, new))
}

/// Brings set `id`'s frozen folder up to date from the storage; the configuration that
/// loads it.
pub async fn fetch(config: &Config, storage: &ArtifactStorage, id: &str) -> Result<Config> {
    let of = config_of(config, id)?;
    storage.pull(of.artifacts_dir(), &relative(id)).await?;
    anyhow::ensure!(
        of.artifacts_dir().join(MANIFEST).exists(),
        "artifact set {id} is not frozen in {} (nor in the artifact store)",
        of.artifacts_dir().display()
    );
    Ok(of)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_belongs_to_its_artifact_only() {
        assert!(belongs("policy_ours_seed21.onnx", "policy_ours_seed21"));
        assert!(belongs("policy_ours_seed21_curve.csv", "policy_ours_seed21"));
        assert!(!belongs("policy_ours_seed21.onnx", "policy_ours_seed2"));
        assert!(belongs("value_nominal_cyclist.npy", "value_nominal"));
        assert!(!belongs("value_nominalx.npy", "value_nominal"));
    }

    #[test]
    fn set_ids_are_checked_before_they_name_a_folder() {
        let config = Config::quick();
        assert!(config_of(&config, "../../etc").is_err());
        assert!(config_of(&config, "").is_err());
        let id = "ab".repeat(32);
        assert!(config_of(&config, &id).unwrap().artifacts_dir().ends_with(format!("sets/{id}")));
    }
}
