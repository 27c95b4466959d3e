//! Atomic file replacement: write a temporary file in the target's directory, flush it to
//! disk, then rename it over the target. A reader sees the old file or the new one, never
//! a half-written one; the temporary file is removed when anything fails.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::error::{FileError, IoOp};

/// How many temporary names to try before giving up (they collide only with leftovers of
/// another process with the same pid, or with a concurrent writer of this one).
const MAX_TEMP_ATTEMPTS: u32 = 64;

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Replaces `path` with `bytes` atomically (temp file in the same directory + fsync +
/// rename). On failure the previous content of `path`, if any, is left as it was. A file
/// being replaced keeps its permissions; a symbolic link is followed (its target is
/// replaced, the link stays).
///
/// # Errors
/// The OS error, naming `path` and the step that failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// [`write_atomic`] with the content produced by `fill`, which writes into the temporary
/// file; an error from `fill` aborts the save (and is reported as a write error).
pub(crate) fn write_atomic_with<F>(path: &Path, fill: F) -> Result<(), FileError>
where
    F: FnOnce(&mut File) -> io::Result<()>,
{
    let name = path.display().to_string();
    // Replace what a symbolic link points to, not the link itself.
    let resolved;
    let path = if fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink()) {
        resolved = fs::canonicalize(path).map_err(|e| FileError::io(&name, IoOp::Write, e))?;
        resolved.as_path()
    } else {
        path
    };
    // A file being replaced keeps its permissions.
    let permissions = fs::metadata(path)
        .ok()
        .filter(|m| m.is_file())
        .map(|m| m.permissions());
    let Some(file_name) = path.file_name() else {
        return Err(FileError::io(
            &name,
            IoOp::Write,
            io::Error::new(io::ErrorKind::InvalidInput, "not a file path"),
        ));
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let (tmp_path, mut file) = create_temp(&dir, &file_name.to_string_lossy())
        .map_err(|e| FileError::io(&name, IoOp::Write, e))?;
    let result = permissions
        .map_or(Ok(()), |p| file.set_permissions(p))
        .and_then(|()| fill(&mut file))
        .map_err(|e| FileError::io(&name, IoOp::Write, e))
        .and_then(|()| {
            file.sync_all()
                .map_err(|e| FileError::io(&name, IoOp::Sync, e))
        });
    drop(file);
    let result = result.and_then(|()| {
        fs::rename(&tmp_path, path).map_err(|e| FileError::io(&name, IoOp::Rename, e))
    });
    match result {
        Ok(()) => {
            sync_dir(&dir);
            Ok(())
        }
        Err(e) => {
            // Best effort: the save already failed, and that error is what we report.
            fs::remove_file(&tmp_path).ok();
            Err(e)
        }
    }
}

/// Creates a new temporary file `.NAME.PID.N.tmp` in `dir`, never reusing an existing one.
fn create_temp(dir: &Path, file_name: &str) -> io::Result<(PathBuf, File)> {
    let pid = std::process::id();
    let mut last_err = None;
    for _ in 0..MAX_TEMP_ATTEMPTS {
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{file_name}.{pid}.{n}.tmp"));
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last_err = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last_err.unwrap_or_else(|| io::Error::other("no free temporary file name")))
}

/// Flushes the directory entry of the rename to disk (Unix); best effort, since the data
/// itself is already safe and the rename has happened.
#[cfg_attr(not(unix), allow(unused_variables))]
fn sync_dir(dir: &Path) {
    #[cfg(unix)]
    if let Ok(d) = File::open(dir) {
        // Ignored on purpose: some file systems refuse fsync on directories.
        d.sync_all().ok();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    }

    #[test]
    fn files_atomic_failed_fill_keeps_old_content_and_removes_temp() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("s.json");
        fs::write(&target, b"old content").unwrap();
        let err = write_atomic_with(&target, |f| {
            f.write_all(b"half of the new")?;
            Err(io::Error::other("interrupted"))
        })
        .unwrap_err();
        assert!(
            matches!(
                err,
                FileError::Io {
                    op: IoOp::Write,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("s.json"), "{err}");
        assert!(err.to_string().contains("interrupted"), "{err}");
        assert_eq!(fs::read(&target).unwrap(), b"old content");
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }

    #[test]
    fn files_atomic_failed_rename_removes_temp() {
        let dir = tempfile::tempdir().unwrap();
        // A non-empty directory where the file should go: the rename fails.
        let target = dir.path().join("taken");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("inside"), b"x").unwrap();
        let err = write_atomic(&target, b"new").unwrap_err();
        assert!(
            matches!(
                err,
                FileError::Io {
                    op: IoOp::Rename,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }

    #[cfg(unix)]
    #[test]
    fn files_atomic_keeps_permissions_and_follows_symlinks() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("real.json");
        fs::write(&target, b"old").unwrap();
        fs::set_permissions(&target, fs::Permissions::from_mode(0o640)).unwrap();
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(
            fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink(),
            "link kept"
        );
        assert_eq!(fs::read(&target).unwrap(), b"new");
        let mode = fs::metadata(&target).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o640);
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }

    #[test]
    fn files_atomic_overwrites_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("plain.txt");
        write_atomic(&target, b"a").unwrap();
        write_atomic(&target, b"bb").unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"bb");
        assert_eq!(leftovers(dir.path()), Vec::<String>::new());
    }
}
