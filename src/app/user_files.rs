//! Files a request names (docs/security.md): an SPMD folder to import, a user's policy to
//! score. They lie below the import roots (`service.import_roots`), symlinks resolved, and
//! are opened so that this process never opens the store's own files.
//!
//! Why the last rule: SQLite holds POSIX advisory locks on its database, and POSIX drops
//! every lock a process holds on a file when the process closes *any* descriptor of it. A
//! request that made the server open and close `cyclesafe.sqlite` (or its `-wal`/`-shm`)
//! would silently unlock the live store, and the next process to open it would delete the
//! write-ahead log under the server's feet. So a named file is first opened with `O_PATH |
//! O_NOFOLLOW` (a descriptor that reads nothing, and whose close drops no lock), its device
//! and inode are compared with the store's files, its real path with the roots, and only
//! then is it opened for reading, through that very descriptor (`/proc/self/fd/N`), so that
//! nothing can be swapped in between.

use std::fs::File;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use crate::config::Config;

/// Why a named file cannot be read. Messages name the path as the user gave it, never the
/// server's absolute path.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum UserFileError {
    /// No regular file below an import root: not there, not allowed and the store's own
    /// files get this one answer, so that a client learns nothing of the server's files.
    #[error("{0}: no file there: it must exist below one of the import roots (service.import_roots)")]
    NotFound(String),
    /// There, allowed, but not a regular file.
    #[error("{0}: not a regular file")]
    NotRegular(String),
    /// Reading failed.
    #[error("{given}: {message}")]
    Io {
        /// The path as given.
        given: String,
        /// What failed (the kind of error, without the server's path).
        message: String,
    },
}

/// The import roots of a process and the store they must never hand out.
#[derive(Clone, Debug, Default)]
pub struct ImportRoots {
    /// The roots, symlinks resolved (those that exist).
    roots: Vec<PathBuf>,
    /// The SQLite store's file (its `-wal`, `-shm` and `-journal` lie beside it).
    store: Option<PathBuf>,
}

/// The folder below the store's that holds the default import root.
pub const DEFAULT_ROOT: &str = "imports";

impl ImportRoots {
    /// The roots of `config`: `service.import_roots`, or by default the folder
    /// [`DEFAULT_ROOT`] beside an SQLite store's file (`data/imports`; `./imports` with
    /// PostgreSQL), made if missing. The store's folder itself is no root: it holds the
    /// store.
    pub fn from_config(config: &Config) -> Self {
        let store = config.store.url.sqlite_path().map(Path::to_path_buf);
        let configured: Vec<PathBuf> = if config.service.import_roots.is_empty() {
            let beside = store.as_deref().and_then(Path::parent).unwrap_or(Path::new(""));
            let root = beside.join(DEFAULT_ROOT);
            if let Err(e) = std::fs::create_dir_all(&root) {
                tracing::warn!("the default import root {} cannot be made: {e}", root.display());
            }
            vec![root]
        } else {
            config.service.import_roots.iter().map(Into::into).collect()
        };
        let roots = configured
            .iter()
            .filter_map(|r| match r.canonicalize() {
                Ok(c) => Some(c),
                Err(e) => {
                    tracing::warn!("import root {} is not usable: {e}", r.display());
                    None
                }
            })
            .collect();
        Self::new(roots, store)
    }

    /// No roots, only the store of `config` to keep clear of: for files the operator names
    /// on the command line ([`ImportRoots::open_anywhere`]).
    pub fn store_only(config: &Config) -> Self {
        Self { roots: Vec::new(), store: config.store.url.sqlite_path().map(Path::to_path_buf) }
    }

    /// Roots as given (already resolved) and the store's file, if it is SQLite.
    pub fn new(roots: Vec<PathBuf>, store: Option<PathBuf>) -> Self {
        let this = Self { roots, store };
        if let Some(root) =
            this.roots.iter().find(|r| this.store_files().any(|s| s.canonicalize().is_ok_and(|s| s.starts_with(r))))
        {
            tracing::warn!(
                "import root {} holds the store; its files are never opened for a request, but a root without it is safer",
                root.display()
            );
        }
        this
    }

    /// The roots, resolved.
    pub fn roots(&self) -> &[PathBuf] {
        &self.roots
    }

    /// The store's files: the database, its write-ahead log, shared memory and journal.
    fn store_files(&self) -> impl Iterator<Item = PathBuf> + '_ {
        const SUFFIXES: [&str; 4] = ["", "-wal", "-shm", "-journal"];
        self.store.iter().flat_map(|db| {
            SUFFIXES.iter().map(move |s| {
                let mut name = db.as_os_str().to_owned();
                name.push(s);
                PathBuf::from(name)
            })
        })
    }

    /// Whether `(dev, ino)` is one of the store's files as they are now (`stat`, which opens
    /// nothing).
    fn is_store(&self, dev: u64, ino: u64) -> bool {
        self.store_files().filter_map(|p| std::fs::metadata(p).ok()).any(|m| m.dev() == dev && m.ino() == ino)
    }

    /// Whether `path`, symlinks resolved, lies below a root; the resolved path.
    pub fn below(&self, path: &Path) -> Option<PathBuf> {
        let resolved = path.canonicalize().ok()?;
        self.roots.iter().any(|r| resolved.starts_with(r)).then_some(resolved)
    }

    /// The path `given` names below a root: an absolute one as it is; a relative one from the
    /// working directory first (as the process would open it), then relative to each root in
    /// turn; `keep` says which kind of entry will do.
    fn resolve(&self, given: &str, keep: impl Fn(&Path) -> bool) -> Option<PathBuf> {
        if given.is_empty() {
            return None;
        }
        let path = Path::new(given);
        let candidates: Vec<PathBuf> = if path.is_absolute() {
            vec![path.to_owned()]
        } else {
            std::iter::once(path.to_owned()).chain(self.roots.iter().map(|r| r.join(path))).collect()
        };
        candidates.iter().find_map(|c| self.below(c).filter(|p| keep(p)))
    }

    /// The regular file `given` names below a root, resolved (nothing is opened).
    pub fn file(&self, given: &str) -> Result<PathBuf, UserFileError> {
        self.resolve(given, Path::is_file).ok_or_else(|| UserFileError::NotFound(given.to_owned()))
    }

    /// The folder `given` names below a root, resolved (nothing is opened).
    pub fn folder(&self, given: &str) -> Option<PathBuf> {
        self.resolve(given, Path::is_dir)
    }

    /// Opens `path` (a resolved path below a root) for reading, `given` being how the user
    /// named it: refused unless it is a regular file below a root and none of the store's
    /// files, checked on the one descriptor that is then read (module docs).
    pub fn open(&self, path: &Path, given: &str) -> Result<File, UserFileError> {
        open_checked(path, given, Some(&self.roots), self)
    }

    /// Opens a file the operator named (the command line: any path), with the one rule that
    /// is about this process rather than about trust: never the store's own files.
    pub fn open_anywhere(&self, path: &Path) -> Result<File, UserFileError> {
        open_checked(path, &path.display().to_string(), None, self)
    }
}

/// The module's rule: an `O_PATH | O_NOFOLLOW` descriptor first, checked, then reopened.
fn open_checked(
    path: &Path,
    given: &str,
    roots: Option<&[PathBuf]>,
    guard: &ImportRoots,
) -> Result<File, UserFileError> {
    let not_found = || UserFileError::NotFound(given.to_owned());
    let io = |e: std::io::Error| UserFileError::Io { given: given.to_owned(), message: e.kind().to_string() };
    // A descriptor of the file itself (of a final symlink itself: no follow), which reads
    // nothing and whose close releases no lock.
    let handle = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_PATH | libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| if e.kind() == std::io::ErrorKind::NotFound { not_found() } else { io(e) })?;
    let meta = handle.metadata().map_err(io)?;
    if guard.is_store(meta.dev(), meta.ino()) {
        return Err(not_found());
    }
    if meta.file_type().is_symlink() {
        return Err(not_found());
    }
    if !meta.is_file() {
        return Err(UserFileError::NotRegular(given.to_owned()));
    }
    use std::os::fd::AsRawFd as _;
    let by_descriptor = PathBuf::from(format!("/proc/self/fd/{}", handle.as_raw_fd()));
    if let Some(roots) = roots {
        // Where the descriptor really is, whatever was renamed along the path meanwhile.
        let real = std::fs::read_link(&by_descriptor).map_err(io)?;
        if !roots.iter().any(|r| real.starts_with(r)) {
            return Err(not_found());
        }
    }
    let file = File::open(&by_descriptor).map_err(io)?;
    let opened = file.metadata().map_err(io)?;
    if (opened.dev(), opened.ino()) != (meta.dev(), meta.ino()) {
        return Err(not_found());
    }
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> (tempfile::TempDir, ImportRoots, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("imports");
        std::fs::create_dir(&root).unwrap();
        let store = dir.path().join("store.sqlite");
        std::fs::write(&store, b"SQLite format 3\0").unwrap();
        std::fs::write(dir.path().join("store.sqlite-wal"), b"wal").unwrap();
        let roots = ImportRoots::new(vec![root.canonicalize().unwrap()], Some(store.clone()));
        (dir, roots, root)
    }

    #[test]
    fn files_below_a_root_open_and_nothing_else_does() {
        let (dir, roots, root) = fixture();
        std::fs::write(root.join("policy.onnx"), b"model").unwrap();
        let path = roots.file("policy.onnx").unwrap();
        let mut text = String::new();
        use std::io::Read as _;
        roots.open(&path, "policy.onnx").unwrap().read_to_string(&mut text).unwrap();
        assert_eq!(text, "model");
        // Outside the roots, absent, or a folder.
        std::fs::write(dir.path().join("outside.onnx"), b"x").unwrap();
        assert_eq!(roots.file("../outside.onnx"), Err(UserFileError::NotFound("../outside.onnx".into())));
        assert_eq!(roots.file("absent.onnx"), Err(UserFileError::NotFound("absent.onnx".into())));
        std::fs::create_dir(root.join("folder")).unwrap();
        assert_eq!(roots.open(&root.join("folder"), "folder").unwrap_err(), UserFileError::NotRegular("folder".into()));
        // The error names the path as given, not where the server keeps it.
        let message = roots.file("absent.onnx").unwrap_err().to_string();
        assert!(!message.contains(&dir.path().display().to_string()), "{message}");
    }

    #[test]
    fn the_store_is_never_opened_whatever_names_it() {
        let (dir, roots, root) = fixture();
        // A link to the store, a hard link to its log, and the store itself by its own path.
        std::os::unix::fs::symlink(dir.path().join("store.sqlite"), root.join("DataFrontTargets.csv")).unwrap();
        std::fs::hard_link(dir.path().join("store.sqlite-wal"), root.join("wal.onnx")).unwrap();
        for (path, given) in [
            (root.join("DataFrontTargets.csv").canonicalize().unwrap(), "DataFrontTargets.csv"),
            (root.join("wal.onnx"), "wal.onnx"),
        ] {
            assert_eq!(roots.open(&path, given).unwrap_err(), UserFileError::NotFound(given.into()), "{given}");
        }
        assert!(roots.open_anywhere(&dir.path().join("store.sqlite")).is_err());
        assert!(roots.open_anywhere(&dir.path().join("store.sqlite-wal")).is_err());
        // A symlink as the last component is refused, not followed.
        std::fs::write(dir.path().join("outside.onnx"), b"x").unwrap();
        std::os::unix::fs::symlink(dir.path().join("outside.onnx"), root.join("link.onnx")).unwrap();
        assert!(roots.open(&root.join("link.onnx"), "link.onnx").is_err());
    }
}
