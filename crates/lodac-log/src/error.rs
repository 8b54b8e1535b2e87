//! One error type for every metrics sink, so a failed write always says which file it was.
//!
//! Logging failures are rarely fatal to a training run, but when they happen the user needs to know
//! *which* file (a full disk, a deleted run folder, a hand-edited `metrics.csv`), so every variant
//! carries the path it was working on.

use std::io;
use std::path::{Path, PathBuf};

/// An error from a metrics sink (TensorBoard, CSV, JSONL, PNG images).
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// Reading or writing `path` failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file or folder being accessed.
        path: PathBuf,
        /// The underlying I/O error (shown in the message, so not also a `source`: a `{:#}` chain
        /// would print it twice).
        error: io::Error,
    },
    /// An existing metrics file could not be parsed (e.g. a hand-edited or corrupt `metrics.csv`).
    #[error("{}: malformed: {message}", path.display())]
    Malformed {
        /// The file being read.
        path: PathBuf,
        /// What was wrong, with the line where known.
        message: String,
    },
    /// An image could not be logged to `path` (wrong buffer size or PNG encoding failure).
    #[error("{}: image {tag:?}: {message}", path.display())]
    Image {
        /// The file the image was going to.
        path: PathBuf,
        /// The metric tag of the image.
        tag: String,
        /// What was wrong.
        message: String,
    },
}

impl LogError {
    /// Wrap an I/O error with the path it concerns.
    pub(crate) fn io(path: impl AsRef<Path>, source: io::Error) -> Self {
        Self::Io {
            path: path.as_ref().to_path_buf(),
            error: source,
        }
    }

    /// A parse error in `path`.
    pub(crate) fn malformed(path: impl AsRef<Path>, message: impl Into<String>) -> Self {
        Self::Malformed {
            path: path.as_ref().to_path_buf(),
            message: message.into(),
        }
    }
}

/// Shorthand for results of this crate.
pub type Result<T, E = LogError> = std::result::Result<T, E>;
