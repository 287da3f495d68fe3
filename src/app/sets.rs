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

/// The file below the artifacts' root that records the set this process was switched to: a
/// hidden file, which the artifact storage does not share (another replica's switch is not
/// this one's).
pub const SERVED: &str = ".served.json";

/// What a switch recorded: the set switched to, and the newest published set then.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Served {
    /// The set switched to.
    pub artifact_set: String,
    /// The newest published set at the switch: the record holds while nothing newer is
    /// published (a precompute since then makes the live folder what a restart serves).
    pub newest: Option<String>,
}

/// Records that this process switched to set `to` while `newest` was the newest published
/// set (written whole: a temporary file, then a rename); `newest` unknown (the store did
/// not answer): the record is removed, so that a restart serves the live folder.
pub fn record_served(config: &Config, to: &str, newest: Option<Option<&str>>) -> Result<()> {
    let dir = config.artifacts_dir();
    let Some(newest) = newest else {
        return match std::fs::remove_file(dir.join(SERVED)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e.into()),
            _ => Ok(()),
        };
    };
    let record = Served { artifact_set: to.to_owned(), newest: newest.map(str::to_owned) };
    let mut file = tempfile::NamedTempFile::new_in(dir).with_context(|| format!("writing in {}", dir.display()))?;
    serde_json::to_writer_pretty(&mut file, &record)?;
    file.persist(dir.join(SERVED)).with_context(|| format!("writing {}", dir.join(SERVED).display()))?;
    Ok(())
}

/// The set a restart serves instead of the live folder's: the one this process was last
/// switched to, while `newest` is still the newest published set; `None` to serve the live
/// folder (no switch recorded, or a set was published since). Read before anything is
/// loaded, so that a restart loads one set, not the live folder's and then this one.
pub fn recorded_served(config: &Config, newest: Option<&str>) -> Result<Option<String>> {
    let path = config.artifacts_dir().join(SERVED);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let record: Served = serde_json::from_str(&text).with_context(|| format!("reading {}", path.display()))?;
    Ok((record.newest.as_deref() == newest).then_some(record.artifact_set))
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
    with_dir(config, &config.artifacts_dir().join(relative(id)))
}

fn with_dir(config: &Config, dir: &Path) -> Result<Config> {
    let dir = toml::Value::String(dir.display().to_string());
    Ok(config.with_overrides(&[&format!("artifacts.dir={dir}")])?)
}

/// Whether file `name` belongs to the artifact `part` (its data, sidecar or curve).
fn belongs(name: &str, part: &str) -> bool {
    name.strip_prefix(part).is_some_and(|rest| rest.starts_with('.') || rest.starts_with('_'))
}

/// Whether file `name` of an artifacts folder may belong to a set: a value function, the
/// comfort model or a policy run, not one being written.
fn candidate(name: &str) -> bool {
    let artifact = ["value_", "comfort_model", "policy_"].iter().any(|p| name.starts_with(p));
    artifact && !name.ends_with(".partial") && !name.contains(".tmp")
}

/// Freezes what the artifacts folder of `config` holds: copies its artifact files into a
/// temporary folder below `sets/`, loads and checks the copy as a server would (so the set is
/// what the copied files make, whatever happens to the live folder meanwhile), keeps its
/// members' files, writes the manifest and renames the folder to `sets/<id>/`: a frozen
/// folder is whole or absent, and never changes behind its id (copies, not links). A set
/// frozen before is kept as it is.
fn freeze(config: &Config, produced_by: &str) -> Result<(ArtifactSet, PathBuf)> {
    let dir = config.artifacts_dir();
    let sets = dir.join(SETS);
    std::fs::create_dir_all(&sets).with_context(|| format!("creating {}", sets.display()))?;
    let tmp = tempfile::Builder::new().prefix(".freezing").tempdir_in(&sets)?;
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if entry.file_type()?.is_file() && candidate(&name) {
            let to = tmp.path().join(&name);
            std::fs::copy(entry.path(), &to).with_context(|| format!("copying {}", entry.path().display()))?;
        }
    }
    let copy = with_dir(config, tmp.path())?;
    let set = Artifacts::load(&copy, None).context("the artifacts do not make a set")?.set();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(tmp.path())? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if set.parts.iter().any(|(part, _)| belongs(&name, part)) {
            files.push(name);
        } else {
            std::fs::remove_file(entry.path())?;
        }
    }
    files.sort();
    let manifest = Manifest { id: set.id.clone(), parts: set.parts.clone(), files, produced_by: produced_by.into() };
    std::fs::write(tmp.path().join(MANIFEST), serde_json::to_vec_pretty(&manifest)?)?;
    let target = dir.join(relative(&set.id));
    if target.join(MANIFEST).exists() {
        return Ok((set, target));
    }
    let tmp = tmp.keep();
    match std::fs::rename(&tmp, &target) {
        Ok(()) => Ok((set, target)),
        // Another process froze the same set meanwhile: the same bytes.
        Err(_) if target.join(MANIFEST).exists() => {
            let _ = std::fs::remove_dir_all(&tmp);
            Ok((set, target))
        }
        Err(e) => Err(e).with_context(|| format!("renaming into {}", target.display())),
    }
}

/// Publishes what the artifacts folder of `config` holds: freezes it (an error if it does
/// not make a set), shares the frozen folder and records it as the newest set (a set
/// published before keeps its record). The record, and whether it is new.
pub async fn publish(
    config: &Config,
    storage: &ArtifactStorage,
    store: &Store,
    produced_by: &str,
) -> Result<(PublishedSet, bool)> {
    let (c, by) = (config.clone(), produced_by.to_owned());
    let (set, frozen) = tokio::task::spawn_blocking(move || freeze(&c, &by)).await??;
    storage.push(&frozen, &relative(&set.id)).await?;
    let (published, new) = artifact_sets::publish(store, &set.id, &set.parts, produced_by).await?;
    if new {
        tracing::info!(set = %set.id, %produced_by, "artifact set published");
    }
    Ok((published, new))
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
        assert!(candidate("value_nominal_tube.npy") && candidate("policy_ours_seed21_curve.csv"));
        assert!(!candidate("value_nominal.npy.partial") && !candidate("plots") && !candidate(".synced.json"));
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
