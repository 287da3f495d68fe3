//! Where artifacts are shared (docs/architecture.md, "Artifacts"): `artifacts.url`, a local
//! folder (the default: `artifacts.dir` itself, nothing shared) or an object store that
//! every replica and worker reads and writes through the `object_store` crate
//! (`s3://bucket/prefix`, endpoint and credentials from the standard `AWS_*` variables;
//! `file:///path` for a shared folder). Each process works in its local folder, which is
//! then a cache of the store:
//!
//! - **Upload** ([`ArtifactStorage::push`]): the files of an artifact folder that changed
//!   since they were last synchronised, data files first and sidecars (`.json`) last. Each
//!   object is written whole (an S3 PUT, a rename on a file system), and a sidecar names
//!   the sha256 of its data files: a reader never takes a half-written artifact for a
//!   whole one, because loading checks those hashes.
//! - **Download** ([`ArtifactStorage::pull`]): sidecars first, then data files, each
//!   through a temporary file and a rename; a file whose object (its ETag) is unchanged
//!   since the last download is not fetched again.
//!
//! Both retry with exponential backoff, so a store that is away for a while (a restart)
//! delays the work instead of failing it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload};
use sha2::{Digest, Sha256};

/// The synchronisation record of a local folder: for each file, the sha256 of what was last
/// uploaded or downloaded, and the ETag of its object.
const INDEX: &str = ".synced.json";

/// How long uploads and downloads keep retrying a store that does not answer.
const RETRY_FOR: Duration = Duration::from_secs(120);

/// Why artifacts could not be shared.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// `artifacts.url` cannot be used.
    #[error("artifacts.url `{url}`: {message}")]
    Url {
        /// The URL.
        url: String,
        /// What is wrong.
        message: String,
    },
    /// The store failed (after the retries).
    #[error("artifact store {url}, {what}: {source}")]
    Store {
        /// The store's URL.
        url: String,
        /// What was being done.
        what: String,
        /// The cause.
        source: object_store::Error,
    },
    /// A local file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// The shared store behind the local folders, if any.
#[derive(Clone)]
pub struct ArtifactStorage {
    remote: Option<Remote>,
}

#[derive(Clone)]
struct Remote {
    store: Arc<dyn ObjectStore>,
    prefix: ObjectPath,
    url: String,
    /// One transfer at a time per process: jobs running side by side share a folder's
    /// synchronisation record, read, changed and written whole.
    transfers: Arc<tokio::sync::Mutex<()>>,
}

impl std::fmt::Debug for ArtifactStorage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.remote {
            Some(r) => write!(f, "ArtifactStorage({})", r.url),
            None => write!(f, "ArtifactStorage(local)"),
        }
    }
}

impl ArtifactStorage {
    /// Only the local folder: nothing is shared.
    pub fn local() -> Self {
        Self { remote: None }
    }

    /// The storage of `url`: `None` (or empty) for the local folder alone, `s3://bucket/prefix`
    /// or `file:///absolute/path`.
    pub fn open(url: Option<&str>) -> Result<Self, StorageError> {
        let Some(url) = url.map(str::trim).filter(|u| !u.is_empty()) else { return Ok(Self::local()) };
        let bad = |message: String| StorageError::Url { url: url.to_owned(), message };
        let parsed = url::Url::parse(url).map_err(|e| bad(e.to_string()))?;
        let (store, prefix): (Arc<dyn ObjectStore>, &str) = match parsed.scheme() {
            "s3" => {
                let bucket =
                    parsed.host_str().filter(|b| !b.is_empty()).ok_or_else(|| bad("names no bucket".into()))?;
                // The client's own retries stay short; `retrying` below is the one that waits
                // out a store that is away.
                let retry = object_store::RetryConfig {
                    max_retries: 3,
                    retry_timeout: Duration::from_secs(10),
                    ..Default::default()
                };
                let s3 = object_store::aws::AmazonS3Builder::from_env()
                    .with_bucket_name(bucket)
                    .with_retry(retry)
                    .build()
                    .map_err(|e| bad(e.to_string()))?;
                (Arc::new(s3), parsed.path())
            }
            "file" => {
                let root = parsed.to_file_path().map_err(|()| bad("not an absolute path".into()))?;
                std::fs::create_dir_all(&root).map_err(|e| bad(e.to_string()))?;
                let fs =
                    object_store::local::LocalFileSystem::new_with_prefix(&root).map_err(|e| bad(e.to_string()))?;
                (Arc::new(fs), "")
            }
            other => return Err(bad(format!("unknown scheme `{other}`; use s3://bucket/prefix or file:///path"))),
        };
        let prefix = ObjectPath::from(prefix.trim_matches('/'));
        let transfers = Arc::default();
        Ok(Self { remote: Some(Remote { store, prefix, url: url.to_owned(), transfers }) })
    }

    /// Whether artifacts are shared through a store.
    pub fn is_shared(&self) -> bool {
        self.remote.is_some()
    }

    /// Uploads the files of `local` (one artifact folder, `relative` below the root of the
    /// artifacts) that changed since they were last synchronised; how many.
    pub async fn push(&self, local: &Path, relative: &Path) -> Result<usize, StorageError> {
        let Some(remote) = &self.remote else { return Ok(0) };
        let _one_at_a_time = remote.transfers.lock().await;
        let mut index = Index::read(local)?;
        let mut changed = Vec::new();
        for name in artifact_files(local)? {
            let path = local.join(&name);
            // A file replaced or removed since the listing is the next push's business.
            let Ok(sha) = sha256_of(&path) else { continue };
            if index.0.get(&name).is_none_or(|e| e.sha256 != sha) {
                changed.push((name, path, sha));
            }
        }
        // Data first, sidecars last: a sidecar in the store names data that is already there.
        changed.sort_by_key(|(name, _, _)| name.ends_with(".json"));
        for (name, path, _) in &changed {
            let Ok(bytes) = std::fs::read(path) else { continue };
            // What is uploaded is what is recorded, whatever happened to the file meanwhile.
            let sha = super::sha256_hex(&bytes);
            let location = remote.location(relative, name);
            let put = retrying(&remote.url, &format!("uploading {location}"), || {
                remote.store.put(&location, PutPayload::from(bytes.clone()))
            })
            .await?;
            index.0.insert(name.clone(), Synced { sha256: sha, e_tag: put.e_tag });
            index.write(local)?;
        }
        Ok(changed.len())
    }

    /// Downloads into `local` the objects of the artifact folder `relative` that are new or
    /// changed since the last download; how many.
    pub async fn pull(&self, local: &Path, relative: &Path) -> Result<usize, StorageError> {
        let Some(remote) = &self.remote else { return Ok(0) };
        let _one_at_a_time = remote.transfers.lock().await;
        std::fs::create_dir_all(local).map_err(|source| StorageError::Io { path: local.to_owned(), source })?;
        let folder = remote.location(relative, "");
        let listed =
            retrying(&remote.url, &format!("listing {folder}"), || remote.store.list_with_delimiter(Some(&folder)))
                .await?;
        let mut index = Index::read(local)?;
        let mut wanted: Vec<(String, object_store::ObjectMeta)> = listed
            .objects
            .into_iter()
            .filter_map(|o| o.location.filename().map(str::to_owned).map(|n| (n, o)))
            .filter(|(name, o)| {
                let known = index.0.get(name);
                !local.join(name).exists()
                    || known.is_none()
                    || known.and_then(|k| k.e_tag.as_ref()) != o.e_tag.as_ref()
            })
            .collect();
        // Sidecars first: the data a sidecar names is at least as new as the sidecar.
        wanted.sort_by_key(|(name, _)| !name.ends_with(".json"));
        for (name, meta) in &wanted {
            let bytes = retrying(&remote.url, &format!("downloading {}", meta.location), || async {
                remote.store.get(&meta.location).await?.bytes().await
            })
            .await?;
            let path = local.join(name);
            write_atomically(&path, &bytes)?;
            let sha256 = super::sha256_hex(&bytes);
            index.0.insert(name.clone(), Synced { sha256, e_tag: meta.e_tag.clone() });
            index.write(local)?;
        }
        Ok(wanted.len())
    }
}

impl Remote {
    fn location(&self, relative: &Path, name: &str) -> ObjectPath {
        let mut parts: Vec<String> = self.prefix.parts().map(|p| p.as_ref().to_owned()).collect();
        parts.extend(relative.components().map(|c| c.as_os_str().to_string_lossy().into_owned()));
        if !name.is_empty() {
            parts.push(name.to_owned());
        }
        ObjectPath::from_iter(parts)
    }
}

/// Calls `attempt` until it succeeds, waiting 0.5 s, 1 s, 2 s, ... (at most 10 s) between
/// tries, for at most [`RETRY_FOR`]; what another try cannot change (a missing object,
/// refused credentials or permissions) is not retried.
async fn retrying<T, F, Fut>(url: &str, what: &str, attempt: F) -> Result<T, StorageError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = object_store::Result<T>>,
{
    let policy = crate::retry::Policy {
        first: Duration::from_millis(500),
        longest: Duration::from_secs(10),
        patience: RETRY_FOR,
    };
    crate::retry::retrying(&format!("artifact store {url}, {what}"), policy, |e| !is_permanent(e), attempt)
        .await
        .map_err(|source| StorageError::Store { url: url.to_owned(), what: what.to_owned(), source })
}

fn is_permanent(e: &object_store::Error) -> bool {
    use object_store::Error;
    matches!(
        e,
        Error::NotFound { .. }
            | Error::PermissionDenied { .. }
            | Error::Unauthenticated { .. }
            | Error::InvalidPath { .. }
    )
}

/// The artifact files of a folder: regular files, not hidden, not being written (the
/// artifact writers' `.partial` files, downloads' `.tmp` files).
fn artifact_files(dir: &Path) -> Result<Vec<String>, StorageError> {
    let io = |source| StorageError::Io { path: dir.to_owned(), source };
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let temporary = name.contains(".tmp") || name.ends_with(".partial");
        if entry.file_type().map_err(io)?.is_file() && !name.starts_with('.') && !temporary {
            names.push(name);
        }
    }
    names.sort();
    Ok(names)
}

#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
struct Synced {
    sha256: String,
    e_tag: Option<String>,
}

#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct Index(BTreeMap<String, Synced>);

impl Index {
    /// The folder's record (empty when there is none or it cannot be read: then everything
    /// counts as changed, which costs a transfer, never a wrong file).
    fn read(dir: &Path) -> Result<Self, StorageError> {
        Ok(std::fs::read(dir.join(INDEX)).ok().and_then(|b| serde_json::from_slice(&b).ok()).unwrap_or_default())
    }

    fn write(&self, dir: &Path) -> Result<(), StorageError> {
        write_atomically(&dir.join(INDEX), &serde_json::to_vec_pretty(self).expect("an index serialises"))
    }
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), StorageError> {
    let io = |source| StorageError::Io { path: path.to_owned(), source };
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut tmp = tempfile::Builder::new().prefix(".download").suffix(".tmp").tempfile_in(dir).map_err(io)?;
    std::io::Write::write_all(&mut tmp, bytes).map_err(io)?;
    tmp.persist(path).map_err(|e| io(e.error))?;
    Ok(())
}

fn sha256_of(path: &Path) -> Result<String, StorageError> {
    let io = |source| StorageError::Io { path: path.to_owned(), source };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(io)?;
    Ok(format!("{:x}", hasher.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two local folders sharing one `file://` store: what one pushes the other pulls, byte for
    /// byte; unchanged files are not transferred again; a changed one is.
    #[tokio::test]
    async fn two_folders_share_artifacts_through_a_store() {
        let shared = tempfile::tempdir().unwrap();
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let storage = ArtifactStorage::open(Some(&format!("file://{}", shared.path().display()))).unwrap();
        std::fs::write(a.path().join("value_nominal.npy"), b"data").unwrap();
        std::fs::write(a.path().join("value_nominal.json"), b"{}").unwrap();
        std::fs::write(a.path().join(".hidden"), b"x").unwrap();
        let rel = Path::new("configurations/abc");
        assert_eq!(storage.push(a.path(), rel).await.unwrap(), 2);
        assert_eq!(storage.push(a.path(), rel).await.unwrap(), 0, "nothing changed");
        assert!(shared.path().join("configurations/abc/value_nominal.npy").exists());
        assert_eq!(storage.pull(b.path(), rel).await.unwrap(), 2);
        assert_eq!(std::fs::read(b.path().join("value_nominal.npy")).unwrap(), b"data");
        assert!(!b.path().join(".hidden").exists());
        assert_eq!(storage.pull(b.path(), rel).await.unwrap(), 0, "unchanged objects are not fetched again");
        std::fs::write(a.path().join("value_nominal.npy"), b"new data").unwrap();
        assert_eq!(storage.push(a.path(), rel).await.unwrap(), 1);
        assert_eq!(storage.pull(b.path(), rel).await.unwrap(), 1);
        assert_eq!(std::fs::read(b.path().join("value_nominal.npy")).unwrap(), b"new data");
    }

    #[test]
    fn bad_urls_say_what_is_wrong() {
        let e = ArtifactStorage::open(Some("ftp://x/y")).unwrap_err().to_string();
        assert!(e.contains("unknown scheme `ftp`"), "{e}");
        assert!(!ArtifactStorage::open(Some("  ")).unwrap().is_shared());
    }
}
