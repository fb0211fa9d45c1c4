//! Crash-safe file writes, the one helper every crate uses: nothing a run needs is ever
//! half-written.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The suffix of the temporary file [`write_atomic`] writes beside its target (a leftover one is
/// a write that died before its rename; the replay loader reports those).
pub const TEMP_SUFFIX: &str = ".tmp";

/// The temporary file [`write_atomic`] writes for `path`: `NAME.tmp` in the same directory.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(TEMP_SUFFIX);
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically: to [`temp_path`] (its directory is created if needed),
/// fsynced, renamed over `path`, then the directory fsynced so the rename itself is durable. A
/// crash at any point leaves the old file or the new one, never a mix; readers never see the
/// temporary name as `path`.
///
/// # Errors
/// The I/O error of the step that failed, with the file it concerned in its message.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |file| file.write_all(bytes))
}

/// [`write_atomic`] for a writer that streams into the file (an encoder): `write` fills the
/// temporary file, which is then synced and renamed over `path`.
///
/// # Errors
/// As [`write_atomic`], and whatever `write` returns.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&mut File) -> std::io::Result<()>) -> std::io::Result<()> {
    let with_path = |what: &str, file: &Path| {
        let file = file.to_owned();
        let what = what.to_owned();
        move |e: std::io::Error| std::io::Error::new(e.kind(), format!("{what} {}: {e}", file.display()))
    };
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(with_path("creating", dir))?;
    let temp = temp_path(path);
    let mut file = File::create(&temp).map_err(with_path("creating", &temp))?;
    write(&mut file).map_err(with_path("writing", &temp))?;
    file.sync_all().map_err(with_path("syncing", &temp))?;
    drop(file);
    std::fs::rename(&temp, path)
        .map_err(|e| std::io::Error::new(e.kind(), format!("renaming {} to {}: {e}", temp.display(), path.display())))?;
    sync_dir(dir)
}

/// Fsyncs a directory, so that the entries just renamed or created in it survive a crash (a
/// no-op where directories cannot be opened as files).
///
/// # Errors
/// The I/O error, naming the directory.
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| std::io::Error::new(e.kind(), format!("syncing directory {}: {e}", dir.display())))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub").join("state.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(temp_path(&path), dir.path().join("sub").join("state.json.tmp"));
        assert!(!temp_path(&path).exists());

        // A writer that fails leaves the old file in place, and says which file it was writing.
        let err = write_atomic_with(&path, |_| Err(std::io::Error::other("encoder broke"))).unwrap_err();
        assert!(err.to_string().contains("state.json.tmp") && err.to_string().contains("encoder broke"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
    }
}
