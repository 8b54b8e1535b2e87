//! Atomic file writes: a reader sees the old file or the new one, never a partial one.
//!
//! Every file lodac writes that another process or a later run reads (configs, manifests, checkpoints,
//! metrics rewrites) goes through [`atomic_write`]: the bytes go to a temporary file in the same folder,
//! are flushed and synced, and the temporary file is renamed over the destination (rename is atomic on
//! POSIX file systems within one folder). A failure at any point leaves the destination untouched and
//! removes the temporary file.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Write `bytes` to `path` atomically (temp file in the same folder, fsync, rename).
pub fn atomic_write(path: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> io::Result<()> {
    atomic_write_with(path, |file| file.write_all(bytes.as_ref()))
}

/// Write `path` atomically with a closure that fills the temporary file. If the closure fails, the
/// destination is left as it was and the temporary file is removed.
pub fn atomic_write_with(
    path: impl AsRef<Path>,
    fill: impl FnOnce(&mut File) -> io::Result<()>,
) -> io::Result<()> {
    let path = path.as_ref();
    let tmp = temp_path(path);
    let result = (|| {
        let mut file = File::create(&tmp)?;
        fill(&mut file)?;
        file.flush()?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result.map_err(|e| io::Error::new(e.kind(), format!("writing {}: {e}", path.display())))
}

/// Whether a file name is an [`atomic_write`] temporary (`.{name}.{pid}.tmp`): what a writer killed
/// before its rename leaves behind.
pub fn is_temporary_name(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// The temporary sibling used while `path` is written: `.{name}.{pid}.tmp` in the same folder.
fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Remove `path` if it exists; a missing file is not an error (a stale pending checkpoint, say).
pub fn remove_if_present(path: impl AsRef<Path>) -> io::Result<()> {
    match fs::remove_file(path) {
        Err(e) if e.kind() != io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// Lower-case hex SHA-256 of `bytes` (content addresses of checkpoints and pipeline stages).
pub fn sha256_hex(bytes: impl AsRef<[u8]>) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes.as_ref())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// [`sha256_hex`] of a file's contents.
pub fn sha256_file(path: impl AsRef<Path>) -> io::Result<String> {
    Ok(sha256_hex(std::fs::read(path)?))
}

#[cfg(test)]
mod tests {
    #[test]
    fn sha256_of_abc_is_the_fips_180_value() {
        assert_eq!(
            super::sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    use super::*;

    #[test]
    fn writes_and_replaces() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a.txt");
        atomic_write(&path, "one").expect("write");
        atomic_write(&path, "two").expect("rewrite");
        assert_eq!(fs::read_to_string(&path).expect("read"), "two");
        assert_eq!(
            fs::read_dir(dir.path()).expect("ls").count(),
            1,
            "no temp file left"
        );
    }

    #[test]
    fn failure_leaves_old_file_and_no_temp() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a.txt");
        atomic_write(&path, "old").expect("write");
        let err = atomic_write_with(&path, |f| {
            f.write_all(b"partial new content")?;
            Err(io::Error::other("simulated crash mid-write"))
        })
        .expect_err("must fail");
        assert!(err.to_string().contains("a.txt"), "{err}");
        assert_eq!(fs::read_to_string(&path).expect("read"), "old");
        assert_eq!(
            fs::read_dir(dir.path()).expect("ls").count(),
            1,
            "temp file removed"
        );
    }

    #[test]
    fn missing_folder_is_an_error_naming_the_path() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("nope").join("a.txt");
        let err = atomic_write(&path, "x").expect_err("must fail");
        assert!(err.to_string().contains("nope"), "{err}");
    }
}
