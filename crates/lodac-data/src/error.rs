//! The one error type of lodac-data. Every variant that concerns a file names the file, and every
//! variant that concerns an array names its key, so a bad dataset can be fixed without a debugger.

use std::io;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// Why a dataset could not be written, loaded, validated or sampled.
#[derive(Debug, Error)]
pub enum DataError {
    /// A file or folder could not be read or written.
    #[error("{}: {error}", .path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error (shown in the message, so not also a `source`: a `{:#}` chain would
        /// print it twice).
        error: io::Error,
    },
    /// The file is not a readable zip archive (truncated, corrupt central directory, not a zip).
    #[error("{}: not a valid .npz archive: {message}", .path.display())]
    Archive {
        /// The episode file.
        path: PathBuf,
        /// What the zip reader said.
        message: String,
    },
    /// An array's entry exists but its bytes could not be decoded (corrupt compressed data, CRC
    /// mismatch, truncated data, bad `.npy` header, trailing bytes).
    #[error("{}: key `{key}`: corrupt array: {message}", .path.display())]
    Corrupt {
        /// The episode file.
        path: PathBuf,
        /// The array.
        key: String,
        /// What went wrong.
        message: String,
    },
    /// A required array is absent.
    #[error("{}: missing key `{key}`", .path.display())]
    MissingKey {
        /// The episode file.
        path: PathBuf,
        /// The array.
        key: String,
    },
    /// An array has a dtype this loader does not accept for that key.
    #[error("{}: key `{key}` has dtype `{found}`, expected {expected}", .path.display())]
    Dtype {
        /// The episode file.
        path: PathBuf,
        /// The array.
        key: String,
        /// The accepted dtypes, e.g. `float32 (<f4) or float64 (<f8)`.
        expected: String,
        /// The dtype in the file, as numpy's type string.
        found: String,
    },
    /// An array has the wrong rank or the wrong fixed dimensions.
    #[error("{}: key `{key}` has shape {found:?}, expected {expected}", .path.display())]
    Shape {
        /// The episode file.
        path: PathBuf,
        /// The array.
        key: String,
        /// The expected shape, e.g. `(T, H, W, 3)`.
        expected: String,
        /// The shape in the file.
        found: Vec<u64>,
    },
    /// Two per-step arrays of one episode disagree on the number of steps `T`.
    #[error(
        "{}: key `{key}` has {found} steps but `{reference}` has {expected}",
        .path.display()
    )]
    Length {
        /// The episode file.
        path: PathBuf,
        /// The array whose length is wrong.
        key: String,
        /// The array that sets `T` (`image`).
        reference: String,
        /// `T` of the reference.
        expected: usize,
        /// The length found.
        found: usize,
    },
    /// A float entry is NaN or infinite.
    #[error("{}: key `{key}` entry {index} is {value}, not finite", .path.display())]
    NonFinite {
        /// The episode file.
        path: PathBuf,
        /// The array.
        key: String,
        /// Flat index of the entry.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The episode flags or values break the episode convention (e.g. `is_first[0]` false).
    #[error("{}: key `{key}`: {message}", .path.display())]
    Invalid {
        /// The episode file.
        path: PathBuf,
        /// The array.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// An episode disagrees with the others of its folder (image size, action dimension, optional keys).
    #[error("{}: {message}", .path.display())]
    Inconsistent {
        /// The episode file.
        path: PathBuf,
        /// What differs.
        message: String,
    },
    /// The folder exists but holds nothing.
    #[error("{}: empty dataset folder", .dir.display())]
    EmptyFolder {
        /// The folder.
        dir: PathBuf,
    },
    /// The folder holds files but no `.npz` episode.
    #[error("{}: no .npz episode files (found {found} other entries, e.g. `{example}`)", .dir.display())]
    NoEpisodes {
        /// The folder.
        dir: PathBuf,
        /// How many other entries it holds.
        found: usize,
        /// One of them.
        example: String,
    },
    /// The folder is a dataset writer's temporary folder: its generation never finished.
    #[error(
        "{}: incomplete dataset (a `.partial-` folder of an unfinished generation); regenerate it",
        .dir.display()
    )]
    Incomplete {
        /// The folder.
        dir: PathBuf,
    },
    /// `manifest.json` is unreadable or disagrees with the episodes.
    #[error("{}: manifest: {message}", .path.display())]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The destination of a new dataset already exists.
    #[error("{}: already exists; remove it or choose another destination", .path.display())]
    Exists {
        /// The destination folder.
        path: PathBuf,
    },
    /// A caller passed an unusable argument (batch size 0, sequence longer than every episode, ...).
    #[error("{0}")]
    InvalidArgument(String),
}

impl DataError {
    pub(crate) fn io(path: &Path, source: io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            error: source,
        }
    }

    pub(crate) fn invalid(path: &Path, key: &str, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            key: key.to_string(),
            message: message.into(),
        }
    }
}
