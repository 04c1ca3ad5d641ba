//! Replacing a file so that a crash or a power loss leaves the old or the new one
//! whole: the new bytes go to a temp file of a unique name created exclusively (never
//! through a planted symlink), are synced, renamed over the old name, and the
//! directory is synced so the rename itself survives.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// A temp file beside `path`, of a name no other writer uses, created exclusively
/// (O_EXCL: never through a planted symlink).
fn create_aside(path: &Path) -> anyhow::Result<(PathBuf, File)> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().with_context(|| format!("{} names no file", path.display()))?.to_string_lossy();
    let aside = tempfile::Builder::new()
        .prefix(&format!(".{name}.{}.", std::process::id()))
        .suffix(".tmp")
        .tempfile_in(dir)
        .with_context(|| format!("cannot create a temp file beside {}", path.display()))?;
    // Kept on disk: `replace` renames it into place or removes it itself.
    let (file, aside) = aside.keep().with_context(|| format!("cannot keep a temp file beside {}", path.display()))?;
    Ok((aside, file))
}

/// Syncs a directory, so that a rename or a new entry in it is durable.
pub fn sync_dir(dir: &Path) -> anyhow::Result<()> {
    let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
    File::open(dir).and_then(|d| d.sync_all()).with_context(|| format!("cannot sync directory {}", dir.display()))
}

/// Replaces `path` with `bytes`, durably and atomically.
pub fn write(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    replace(path, bytes, None)
}

/// Like [`write`], and the file `path` held before is kept as `previous` (for a
/// reader to fall back on when the newest is unreadable).
pub fn write_keeping_previous(path: &Path, bytes: &[u8], previous: &Path) -> anyhow::Result<()> {
    replace(path, bytes, Some(previous))
}

fn replace(path: &Path, bytes: &[u8], previous: Option<&Path>) -> anyhow::Result<()> {
    let (aside, mut file) = create_aside(path)?;
    let written = file.write_all(bytes).and_then(|()| file.sync_all());
    if let Err(e) = written {
        let _ = std::fs::remove_file(&aside);
        return Err(e).with_context(|| format!("cannot write {}", aside.display()));
    }
    // A replaced file keeps who may read it (the temp file is created 0600).
    if let Ok(meta) = std::fs::metadata(path) {
        if let Err(e) = file.set_permissions(meta.permissions()) {
            let _ = std::fs::remove_file(&aside);
            return Err(e).with_context(|| format!("cannot set the mode of {}", aside.display()));
        }
    }
    drop(file);
    if let Some(previous) = previous {
        // A hard link keeps `path` in place throughout: no moment without it.
        if path.exists() {
            let _ = std::fs::remove_file(previous);
            if let Err(e) = std::fs::hard_link(path, previous) {
                let _ = std::fs::remove_file(&aside);
                return Err(e).with_context(|| format!("cannot keep {} as {}", path.display(), previous.display()));
            }
        }
    }
    if let Err(e) = std::fs::rename(&aside, path) {
        let _ = std::fs::remove_file(&aside);
        return Err(e).with_context(|| format!("cannot move {} into place as {}", aside.display(), path.display()));
    }
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_and_keeps_the_previous() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("checkpoint.json");
        let prev = dir.path().join("checkpoint.prev.json");
        write_keeping_previous(&path, b"one", &prev).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"one");
        assert!(!prev.exists(), "nothing before the first");
        write_keeping_previous(&path, b"two", &prev).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read(&prev).unwrap(), b"one");
        // No temp file is left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn a_replaced_file_keeps_its_mode() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, b"old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        write(&path, b"new").unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o644);
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }

    #[test]
    fn a_planted_symlink_is_never_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, b"precious").unwrap();
        let path = dir.path().join("archive.csv");
        // An attacker links the target name to the victim: the rename replaces the
        // link itself, the victim is untouched.
        std::os::unix::fs::symlink(&victim, &path).unwrap();
        write(&path, b"new").unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert!(!std::fs::symlink_metadata(&path).unwrap().file_type().is_symlink());
    }
}
