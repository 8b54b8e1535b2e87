//! The bytes of a checkpoint file (the layout is described in `lodac_nn::checkpoint`): a
//! safetensors file whose `__metadata__` holds `format_version`, `step`, `config` and optionally
//! `param_ids`, with f32 tensors and 1-D `U8` byte blobs. [`parse_checkpoint`] validates all of it
//! (header JSON, offsets, dtypes, each shape times its dtype size against the data, the metadata)
//! without the tensor backend, so the `checkpoint` fuzz target exercises the very parser
//! `lodac_nn::CheckpointReader` uses. It allocates nothing beyond what the bytes hold: the header is
//! parsed from the buffer, and every tensor's values are a copy of its own bytes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};

/// Version of the checkpoint file layout; bumped on incompatible changes.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;

/// Metadata stored with the tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointMeta {
    /// Layout version the file was written with.
    pub format_version: u32,
    /// Training step (gradient updates) at which it was written.
    pub step: u64,
    /// The run's configuration.
    pub config: serde_json::Value,
}

/// Why a checkpoint could not be written or read. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing the file failed.
    #[error("checkpoint {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error (shown in the message, so not also a `source`: a `{:#}` chain would print it
        /// twice).
        error: std::io::Error,
    },
    /// The bytes are not a valid safetensors file (truncated, corrupt header, bad offsets).
    #[error("checkpoint {path}: not a valid safetensors file ({message}); truncated or corrupt?")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The parser's complaint.
        message: String,
    },
    /// The `__metadata__` entries are missing or malformed, or the version is not this build's.
    #[error("checkpoint {path}: metadata: {message}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A tensor the module needs is not in the file.
    #[error("checkpoint {path}: tensor `{name}` is missing (different model architecture?)")]
    Missing {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
    },
    /// The file has a tensor under the module's prefix that the module has no parameter for.
    #[error(
        "checkpoint {path}: tensor `{name}` has no matching parameter in the module (different model architecture?)"
    )]
    Unexpected {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
    },
    /// A tensor's shape differs from the module's parameter.
    #[error(
        "checkpoint {path}: tensor `{name}` has shape {found:?} in the file but the module expects {expected:?}"
    )]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// The module's shape.
        expected: Vec<usize>,
        /// The file's shape.
        found: Vec<usize>,
    },
    /// A tensor has another rank than asked for.
    #[error(
        "checkpoint {path}: tensor `{name}` has shape {found:?} in the file but a rank-{expected_rank} tensor was asked for"
    )]
    RankMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// The rank asked for.
        expected_rank: usize,
        /// The file's shape.
        found: Vec<usize>,
    },
    /// A tensor is stored in a dtype other than f32.
    #[error("checkpoint {path}: tensor `{name}` has dtype {dtype}, expected F32")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// The stored dtype.
        dtype: String,
    },
    /// An optimizer state could not be serialised or restored.
    #[error("checkpoint {path}: optimizer state `{name}`: {message}")]
    Optimizer {
        /// The file.
        path: PathBuf,
        /// The blob name.
        name: String,
        /// What went wrong.
        message: String,
    },
    /// Two tensors were added under the same name.
    #[error("checkpoint {path}: tensor `{name}` added twice")]
    Duplicate {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
    },
}

/// A checkpoint file parsed and validated, before any tensor goes to a device.
#[derive(Clone, Debug, PartialEq)]
pub struct ParsedCheckpoint {
    /// Step, config and format version.
    pub meta: CheckpointMeta,
    /// The f32 tensors by name: shape (outermost first) and row-major values (as many as the shape
    /// holds).
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    /// The 1-D `U8` tensors (byte blobs) by name.
    pub blobs: BTreeMap<String, Vec<u8>>,
    /// The `param_ids` metadata: burn parameter ids by tensor name (empty if absent).
    pub param_ids: BTreeMap<String, u64>,
}

/// Parse checkpoint bytes; `path` is only used in error messages.
///
/// # Errors
/// [`CheckpointError::Corrupt`] if the bytes are not a valid safetensors file (truncated, corrupt
/// header, bad offsets, a shape whose size is not its data's or whose nonzero dimensions multiply
/// past 2^64), [`CheckpointError::Metadata`] if
/// the `__metadata__` entries are missing, malformed or of another format version, and
/// [`CheckpointError::Dtype`] for a tensor that is neither f32 nor a 1-D `U8` blob.
pub fn parse_checkpoint(path: &Path, bytes: &[u8]) -> Result<ParsedCheckpoint, CheckpointError> {
    let corrupt = |e: safetensors::SafeTensorError| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let st = SafeTensors::deserialize(bytes).map_err(corrupt)?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
    let meta_err = |message: String| CheckpointError::Metadata {
        path: path.to_path_buf(),
        message,
    };
    let entries = header
        .metadata()
        .as_ref()
        .ok_or_else(|| meta_err("no __metadata__ (not written by lodac?)".into()))?;
    let get = |key: &str| {
        entries
            .get(key)
            .ok_or_else(|| meta_err(format!("no `{key}` entry (not written by lodac?)")))
    };
    let format_version: u32 = get("format_version")?
        .parse()
        .map_err(|e| meta_err(format!("format_version: {e}")))?;
    if format_version != CHECKPOINT_FORMAT_VERSION {
        return Err(meta_err(format!(
            "format version {format_version}, this build reads version {CHECKPOINT_FORMAT_VERSION}"
        )));
    }
    let step: u64 = get("step")?
        .parse()
        .map_err(|e| meta_err(format!("step: {e}")))?;
    let config: serde_json::Value = serde_json::from_str(get("config")?)
        .map_err(|e| meta_err(format!("config is not JSON: {e}")))?;

    let param_ids: BTreeMap<String, u64> = match entries.get("param_ids") {
        None => BTreeMap::new(),
        Some(text) => {
            let raw: BTreeMap<String, String> = serde_json::from_str(text)
                .map_err(|e| meta_err(format!("param_ids is not a JSON object: {e}")))?;
            raw.into_iter()
                .map(|(k, v)| {
                    v.parse::<u64>()
                        .map(|id| (k.clone(), id))
                        .map_err(|e| meta_err(format!("param_ids[{k}]: {e}")))
                })
                .collect::<Result<_, _>>()?
        }
    };

    let mut tensors = BTreeMap::new();
    let mut blobs = BTreeMap::new();
    for (name, view) in st.iter() {
        // safetensors multiplies the dimensions with a zero among them, which hides the others: a
        // shape like [0, 2^40, 2^40] would pass, and the backend's strides overflow on it.
        let nonzero = view.shape().iter().filter(|&&d| d != 0);
        if nonzero
            .copied()
            .try_fold(1usize, usize::checked_mul)
            .is_none()
        {
            return Err(CheckpointError::Corrupt {
                path: path.to_path_buf(),
                message: format!(
                    "tensor `{name}` has shape {:?}, whose dimensions multiply past 2^64",
                    view.shape()
                ),
            });
        }
        if view.dtype() == Dtype::U8 && view.shape().len() == 1 {
            blobs.insert(name.to_string(), view.data().to_vec());
            continue;
        }
        if view.dtype() != Dtype::F32 {
            return Err(CheckpointError::Dtype {
                path: path.to_path_buf(),
                name: name.to_string(),
                dtype: format!("{:?}", view.dtype()),
            });
        }
        // safetensors checked that the data is exactly the shape's element count times 4 bytes.
        let data = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.insert(name.to_string(), (view.shape().to_vec(), data));
    }
    Ok(ParsedCheckpoint {
        meta: CheckpointMeta {
            format_version,
            step,
            config,
        },
        tensors,
        blobs,
        param_ids,
    })
}
