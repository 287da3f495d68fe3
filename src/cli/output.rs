//! Where the command line writes a file it was told to (`--out PATH`, `--csv FILE`), as `cp`
//! would: `-` is standard output; a FIFO, a character device or another file that is not a
//! regular one (`/dev/stdout`, `/dev/null`, a pipe) is written through, never replaced; a
//! symbolic link is followed (its target is written, the link stays); a regular file, or a
//! new one, is written beside under a temporary name and renamed over it, so that a reader
//! never sees half of it and a failure leaves the old one whole. A folder that does not exist
//! is an error (nothing is created), as is a directory or a dangling link.

use std::fs::{self, File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// What was written where.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Written {
    /// To standard output.
    Stdout,
    /// Through to a file that is not a regular one (a FIFO, a device).
    Through(PathBuf),
    /// A regular file, replaced or made whole (the path written, links followed).
    File(PathBuf),
}

impl std::fmt::Display for Written {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Stdout => f.write_str("standard output"),
            Self::Through(p) | Self::File(p) => write!(f, "{}", p.display()),
        }
    }
}

/// Where `path` leads: the file to write and whether it is a regular one (or none yet).
fn resolve(path: &Path) -> Result<(PathBuf, bool)> {
    match fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            if !parent.is_dir() {
                bail!("cannot write {}: the folder {} does not exist", path.display(), parent.display());
            }
            Ok((path.to_owned(), true))
        }
        Err(e) => Err(e).with_context(|| format!("cannot write {}", path.display())),
        Ok(meta) if meta.file_type().is_symlink() => match fs::metadata(path) {
            Ok(_) => {
                let target =
                    fs::canonicalize(path).with_context(|| format!("following the link {}", path.display()))?;
                resolve(&target)
            }
            Err(_) => bail!("cannot write {}: it is a symbolic link to a file that does not exist", path.display()),
        },
        Ok(meta) if meta.is_dir() => bail!("cannot write {}: it is a directory", path.display()),
        Ok(meta) => Ok((path.to_owned(), meta.is_file())),
    }
}

/// Writes what `write` produces to `path` by the rules above.
pub fn write_output(path: &Path, write: impl FnOnce(&mut dyn Write) -> Result<()>) -> Result<Written> {
    if path.as_os_str() == "-" {
        let mut out = std::io::stdout().lock();
        write(&mut out)?;
        out.flush().context("writing to standard output")?;
        return Ok(Written::Stdout);
    }
    let (target, regular) = resolve(path)?;
    if !regular {
        // Written through: a pipe or a device is used as it is, not replaced by a file.
        let file =
            OpenOptions::new().write(true).open(&target).with_context(|| format!("opening {}", target.display()))?;
        let mut out = BufWriter::new(file);
        write(&mut out).with_context(|| format!("writing {}", target.display()))?;
        out.flush().with_context(|| format!("writing {}", target.display()))?;
        return Ok(Written::Through(target));
    }
    let dir = target.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let partial = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".partial")
        .tempfile_in(dir)
        .with_context(|| format!("creating a temporary file in {}", dir.display()))?;
    // An existing file keeps its permissions, as `cp` keeps them.
    if let Ok(meta) = fs::metadata(&target) {
        fs::set_permissions(partial.path(), meta.permissions())
            .with_context(|| format!("setting the permissions of {}", partial.path().display()))?;
    }
    {
        let mut out = BufWriter::new(partial.as_file());
        write(&mut out).with_context(|| format!("writing {}", target.display()))?;
        out.flush().with_context(|| format!("writing {}", target.display()))?;
    }
    partial.as_file().sync_all().with_context(|| format!("writing {}", target.display()))?;
    partial.persist(&target).map_err(|e| e.error).with_context(|| format!("replacing {}", target.display()))?;
    Ok(Written::File(target))
}

/// Copies the file at `from` to `path` by the rules above (for pictures, which their
/// library draws to a path).
pub fn copy_to_output(from: &Path, path: &Path) -> Result<Written> {
    write_output(path, |out| {
        let mut file = File::open(from).with_context(|| format!("reading {}", from.display()))?;
        std::io::copy(&mut file, out)?;
        Ok(())
    })
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;

    fn write_text(path: &Path, text: &str) -> Result<Written> {
        write_output(path, |out| Ok(out.write_all(text.as_bytes())?))
    }

    #[test]
    fn a_regular_file_is_replaced_whole_and_keeps_its_mode() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        assert_eq!(write_text(&path, "one").unwrap(), Written::File(path.clone()));
        fs::set_permissions(&path, fs::Permissions::from_mode(0o600)).unwrap();
        write_text(&path, "two").unwrap();
        assert_eq!(fs::read_to_string(&path).unwrap(), "two");
        assert_eq!(fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        // A failed write leaves the old file whole and no temporary file behind.
        let err = write_output(&path, |out| {
            out.write_all(b"half")?;
            bail!("interrupted")
        });
        assert!(err.is_err());
        assert_eq!(fs::read_to_string(&path).unwrap(), "two");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_missing_folder_is_an_error_and_nothing_is_created() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no/such/folder/out.png");
        let err = write_text(&path, "x").unwrap_err().to_string();
        assert!(err.contains("does not exist"), "{err}");
        assert!(!dir.path().join("no").exists());
        let err = write_text(dir.path(), "x").unwrap_err().to_string();
        assert!(err.contains("is a directory"), "{err}");
    }

    #[test]
    fn a_link_is_followed_and_a_dangling_one_refused() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target.svg");
        fs::write(&target, "old").unwrap();
        let link = dir.path().join("link.svg");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_text(&link, "new").unwrap();
        assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays a link");
        assert_eq!(fs::read_to_string(&target).unwrap(), "new");
        let dangling = dir.path().join("dangling.svg");
        std::os::unix::fs::symlink(dir.path().join("nowhere"), &dangling).unwrap();
        let err = write_text(&dangling, "x").unwrap_err().to_string();
        assert!(err.contains("symbolic link"), "{err}");
    }

    #[test]
    fn a_fifo_and_a_device_are_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
        assert!(made.success());
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || fs::read_to_string(fifo).unwrap())
        };
        assert_eq!(write_text(&fifo, "through").unwrap(), Written::Through(fifo.clone()));
        assert_eq!(reader.join().unwrap(), "through");
        use std::os::unix::fs::FileTypeExt;
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "still a FIFO");
        // /dev/null stays a device; /dev/full's error is reported, not swallowed.
        assert_eq!(write_text(Path::new("/dev/null"), "x").unwrap(), Written::Through("/dev/null".into()));
        let err = write_text(Path::new("/dev/full"), &"x".repeat(1 << 16)).unwrap_err();
        assert!(format!("{err:#}").contains("/dev/full"), "{err:#}");
        assert!(!fs::metadata("/dev/full").unwrap().is_file(), "the device is still a device");
    }
}
