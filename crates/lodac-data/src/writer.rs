//! Writing datasets so that a killed generation never leaves a folder that looks complete.
//!
//! [`DatasetWriter`] writes every episode into `{dest}.partial-{pid}` and renames that folder to `dest`
//! only in [`DatasetWriter::finish`], after `manifest.json` is written and synced. So `dest` either does
//! not exist or holds every episode and the manifest; the loader refuses `.partial-` folders.

use std::fs;
use std::path::{Path, PathBuf};

use crate::episode::Episode;
use crate::error::DataError;
use crate::manifest::{MANIFEST_FILE, Manifest};
use crate::npz::{Compression, write_episode_file};

/// The file name of our episode `index` with `len` rows: `{index:06}-{len}.npz` (sorts by index; the
/// length suffix follows Dreamer's naming).
pub fn episode_file_name(index: usize, len: usize) -> String {
    format!("{index:06}-{len}.npz")
}

/// Write `episode` as `dir/{index:06}-{T}.npz` (atomically) and return its path.
pub fn write_episode(dir: &Path, index: usize, episode: &Episode) -> Result<PathBuf, DataError> {
    let path = dir.join(episode_file_name(index, episode.len()));
    write_episode_file(&path, episode, Compression::default())?;
    Ok(path)
}

/// The temporary folder used while `dest` is generated: `{dest}.partial-{pid}`.
pub fn partial_dir(dest: &Path) -> PathBuf {
    dest.with_file_name(format!("{}{}", partial_prefix(dest), std::process::id()))
}

/// The name of `dest`'s temporary folders up to the process id: `{dest's name}.partial-`.
fn partial_prefix(dest: &Path) -> String {
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    format!("{name}.partial-")
}

/// Remove the temporary folders (`{dest}.partial-{pid}`, any pid) that killed generations of `dest`
/// left, and return them. Only for a caller that holds the claim on `dest` which every generation
/// holds (`lodac dataset make`, the pipeline's dataset stage): then no live writer owns one of them.
/// A folder whose name merely starts alike (`{dest}.partial-x`) is left alone.
pub fn remove_stale_partials(dest: &Path) -> Result<Vec<PathBuf>, DataError> {
    // The folder `partial_dir` puts them in.
    let ours = partial_dir(dest);
    let parent = match ours.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let prefix = partial_prefix(dest);
    let entries = match fs::read_dir(parent) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(DataError::io(parent, e)),
    };
    let mut removed = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| DataError::io(parent, e))?;
        let file_name = entry.file_name();
        let file_name = file_name.to_string_lossy();
        let is_stale = file_name
            .strip_prefix(&prefix)
            .is_some_and(|pid| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()));
        if is_stale {
            let path = entry.path();
            fs::remove_dir_all(&path).map_err(|e| DataError::io(&path, e))?;
            removed.push(path);
        }
    }
    removed.sort();
    Ok(removed)
}

/// True if `dir`'s name marks an unfinished generation (`*.partial-*`).
pub fn is_partial(dir: &Path) -> bool {
    dir.file_name()
        .is_some_and(|n| n.to_string_lossy().contains(".partial-"))
}

/// Shapes every episode of a dataset must share.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Layout {
    height: usize,
    width: usize,
    action_dim: usize,
    state_dim: Option<usize>,
    physics_dim: Option<usize>,
    reward_clean: bool,
}

impl Layout {
    fn of(e: &Episode) -> Self {
        Self {
            height: e.height,
            width: e.width,
            action_dim: e.action_dim,
            state_dim: e.state.as_ref().map(|_| e.state_dim),
            physics_dim: e.physics.as_ref().map(|_| e.physics_dim),
            reward_clean: e.reward_clean.is_some(),
        }
    }
}

/// Writes a dataset folder episode by episode; see the module docs for the crash guarantee.
///
/// Dropping the writer without [`DatasetWriter::finish`] removes the temporary folder; a killed process
/// leaves it behind under its `.partial-` name, which the loader refuses.
#[derive(Debug)]
pub struct DatasetWriter {
    dest: PathBuf,
    partial: PathBuf,
    compression: Compression,
    episodes: usize,
    transitions: usize,
    layout: Option<Layout>,
    done: bool,
}

impl DatasetWriter {
    /// Start a dataset at `dest`, which must not exist. A stale temporary folder of this same process id
    /// (from an earlier crash) is removed.
    pub fn create(dest: impl AsRef<Path>) -> Result<Self, DataError> {
        let dest = dest.as_ref().to_path_buf();
        if dest.exists() {
            return Err(DataError::Exists { path: dest });
        }
        let partial = partial_dir(&dest);
        if partial.exists() {
            fs::remove_dir_all(&partial).map_err(|e| DataError::io(&partial, e))?;
        }
        fs::create_dir_all(&partial).map_err(|e| DataError::io(&partial, e))?;
        Ok(Self {
            dest,
            partial,
            compression: Compression::default(),
            episodes: 0,
            transitions: 0,
            layout: None,
            done: false,
        })
    }

    /// Use `compression` for the episodes written from now on.
    pub fn with_compression(mut self, compression: Compression) -> Self {
        self.compression = compression;
        self
    }

    /// The temporary folder being filled.
    pub fn partial_dir(&self) -> &Path {
        &self.partial
    }

    /// The final destination.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Episodes written so far.
    pub fn episodes(&self) -> usize {
        self.episodes
    }

    /// Transitions written so far, `sum(T - 1)`.
    pub fn transitions(&self) -> usize {
        self.transitions
    }

    /// Write the next episode (index = number written so far). Its shapes must match the first episode's.
    pub fn push(&mut self, episode: &Episode) -> Result<PathBuf, DataError> {
        let path = self
            .partial
            .join(episode_file_name(self.episodes, episode.len()));
        let layout = Layout::of(episode);
        if let Some(first) = self.layout
            && first != layout
        {
            return Err(DataError::Inconsistent {
                path,
                message: format!(
                    "episode layout {layout:?} differs from the first episode's {first:?}"
                ),
            });
        }
        write_episode_file(&path, episode, self.compression)?;
        self.layout = Some(layout);
        self.episodes += 1;
        self.transitions += episode.transitions();
        Ok(path)
    }

    /// Write `manifest.json` and move the folder to its destination. The manifest's counts and shapes must
    /// match what was written.
    pub fn finish(mut self, manifest: &Manifest) -> Result<PathBuf, DataError> {
        let manifest_path = self.partial.join(MANIFEST_FILE);
        let bad = |message: String| DataError::Manifest {
            path: manifest_path.clone(),
            message,
        };
        let Some(layout) = self.layout else {
            return Err(bad("no episode was written".into()));
        };
        if manifest.episodes != self.episodes || manifest.transitions != self.transitions {
            return Err(bad(format!(
                "says {} episodes / {} transitions but {} / {} were written",
                manifest.episodes, manifest.transitions, self.episodes, self.transitions
            )));
        }
        if manifest.image_size != [layout.height, layout.width]
            || manifest.action_dim != layout.action_dim
            || manifest.state_dim != layout.state_dim
        {
            return Err(bad(format!(
                "image_size {:?} / action_dim {} / state_dim {:?} do not match the episodes ({layout:?})",
                manifest.image_size, manifest.action_dim, manifest.state_dim
            )));
        }
        lodac_core::fs::atomic_write(&manifest_path, manifest.to_json()?)
            .map_err(|e| DataError::io(&manifest_path, e))?;
        sync_dir(&self.partial)?;
        // rename(2) would silently replace an empty folder created meanwhile: refuse instead.
        if self.dest.exists() {
            return Err(DataError::Exists {
                path: self.dest.clone(),
            });
        }
        fs::rename(&self.partial, &self.dest).map_err(|e| DataError::io(&self.dest, e))?;
        if let Some(parent) = self.dest.parent().filter(|p| !p.as_os_str().is_empty()) {
            sync_dir(parent)?;
        }
        self.done = true;
        Ok(self.dest.clone())
    }

    /// Give up: remove the temporary folder.
    pub fn abort(mut self) -> Result<(), DataError> {
        self.done = true;
        fs::remove_dir_all(&self.partial).map_err(|e| DataError::io(&self.partial, e))
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if !self.done {
            // Best effort: an error path that forgot to abort should not leave gigabytes behind. The
            // folder's name already marks it incomplete if this fails.
            let _ = fs::remove_dir_all(&self.partial);
        }
    }
}

/// fsync a folder so a rename or a new entry in it survives a power loss.
fn sync_dir(dir: &Path) -> Result<(), DataError> {
    fs::File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(|e| DataError::io(dir, e))
}
