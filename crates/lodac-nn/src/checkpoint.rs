//! Checkpoints: named modules and tensors in one safetensors file.
//!
//! Layout: every float parameter of a module added under prefix `p` is stored as tensor `p.<path>`
//! (the module's field path, e.g. `actor.hidden.0.weight`), little-endian f32, in burn's layout
//! (linear weights `[d_input, d_output]`). The safetensors `__metadata__` holds three string entries:
//! `format_version` (see [`CHECKPOINT_FORMAT_VERSION`]), `step`, and `config` (a JSON document, the run's
//! config). Python reads it with `safetensors.numpy.load_file` and `safe_open(..).metadata()`.
//!
//! Two optional additions make a checkpoint resumable:
//! - `param_ids` metadata (a JSON object `{tensor name: burn ParamId as a decimal string}`), written for
//!   every module added; [`CheckpointReader::load_module_with_ids`] gives the loaded parameters these ids
//!   back, which the optimizer state is keyed by.
//! - byte blobs, stored as 1-D `U8` tensors: [`CheckpointWriter::add_optimizer`] stores an [`Adam`]'s
//!   moment state this way (burn's burnpack bytes; [`CheckpointReader::load_optimizer`] restores it).
//!   `safetensors.numpy.load_file` returns them as `uint8` arrays.
//!
//! Loading checks every tensor against the module it goes into: a missing tensor, an extra one under
//! the prefix, or a shape or dtype difference is a [`CheckpointError`] naming the tensor (and both
//! shapes), never a panic. Files are written atomically ([`lodac_core::fs::atomic_write`]), so a crash
//! mid-save leaves the previous checkpoint intact.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use safetensors::{Dtype, tensor::TensorView};

use crate::{Adam, Device, Module, Tensor, TensorData};

// The file's bytes are parsed without the tensor backend (lodac-core), so that the `checkpoint`
// fuzz target runs the same parser; the format version, metadata and error types live there too.
pub use lodac_core::checkpoint::{CHECKPOINT_FORMAT_VERSION, CheckpointError, CheckpointMeta};

/// A tensor held in host memory: row-major f32 values and their shape.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, row-major.
    pub data: Vec<f32>,
}

impl HostTensor {
    /// Read a device tensor back to the host (converted to f32).
    ///
    /// # Shapes
    /// - `t`: any; `shape` is `t.dims()`
    pub fn from_tensor<const D: usize>(t: Tensor<D>) -> Self {
        let shape = t.dims().to_vec();
        let data = t.into_data().convert::<f32>();
        let data = data
            .try_into_vec::<f32>()
            .unwrap_or_else(|e| panic!("f32 conversion of a tensor failed: {e:?}"));
        Self { shape, data }
    }

    /// Put on `device` as a rank-`D` tensor; the rank must match `shape.len()`.
    pub fn to_tensor<const D: usize>(&self, device: &Device) -> Option<Tensor<D>> {
        (self.shape.len() == D).then(|| {
            Tensor::from_data(
                TensorData::new(self.data.clone(), self.shape.clone()),
                device,
            )
        })
    }
}

/// Collects a checkpoint in memory; [`save`](Self::save) writes it.
#[derive(Clone, Debug)]
pub struct CheckpointWriter {
    meta: CheckpointMeta,
    tensors: BTreeMap<String, HostTensor>,
    blobs: BTreeMap<String, Vec<u8>>,
    param_ids: BTreeMap<String, u64>,
    duplicate: Option<String>,
    optimizer_error: Option<(String, String)>,
}

/// Visits a module's float parameters with their field paths.
struct NamedVisit<F> {
    path: Vec<String>,
    f: F,
}

impl<F: FnMut(String, HostTensor)> ModuleVisitor for NamedVisit<F> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // `transform_for_save` applies the parameter's save mapper (e.g. a column-layout Linear
        // stores its weight transposed), so the file always holds the canonical layout.
        let t = param.transform_for_save().val();
        (self.f)(self.path.join("."), HostTensor::from_tensor(t));
    }
}

fn join(prefix: &str, path: &str) -> String {
    match (prefix.is_empty(), path.is_empty()) {
        (true, _) => path.to_string(),
        (false, true) => prefix.to_string(),
        (false, false) => format!("{prefix}.{path}"),
    }
}

/// Visits a module's float parameters and records their ids by field path.
struct IdVisit {
    path: Vec<String>,
    ids: BTreeMap<String, u64>,
}

impl ModuleVisitor for IdVisit {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.ids.insert(self.path.join("."), param.id.val());
    }
}

/// A module's parameter ids (burn `ParamId` values) by field path.
pub fn module_param_ids<M: Module>(module: &M) -> BTreeMap<String, u64> {
    let mut v = IdVisit {
        path: Vec::new(),
        ids: BTreeMap::new(),
    };
    module.visit(&mut v);
    v.ids
}

/// A module's float parameters by field path (e.g. `hidden.0.weight`), read back to the host.
pub fn module_tensors<M: Module>(module: &M) -> BTreeMap<String, HostTensor> {
    let mut out = BTreeMap::new();
    let mut v = NamedVisit {
        path: Vec::new(),
        f: |name, t| {
            out.insert(name, t);
        },
    };
    module.visit(&mut v);
    out
}

impl CheckpointWriter {
    /// An empty checkpoint for training step `step` of a run with this config.
    pub fn new(step: u64, config: serde_json::Value) -> Self {
        Self {
            meta: CheckpointMeta {
                format_version: CHECKPOINT_FORMAT_VERSION,
                step,
                config,
            },
            tensors: BTreeMap::new(),
            blobs: BTreeMap::new(),
            param_ids: BTreeMap::new(),
            duplicate: None,
            optimizer_error: None,
        }
    }

    fn insert(&mut self, name: String, t: HostTensor) {
        let clash = self.blobs.contains_key(&name);
        if (self.tensors.insert(name.clone(), t).is_some() || clash) && self.duplicate.is_none() {
            self.duplicate = Some(name);
        }
    }

    /// Add a byte blob, stored as a 1-D `U8` tensor `name`.
    pub fn add_bytes(&mut self, name: &str, bytes: Vec<u8>) -> &mut Self {
        let clash = self.tensors.contains_key(name);
        if (self.blobs.insert(name.to_string(), bytes).is_some() || clash)
            && self.duplicate.is_none()
        {
            self.duplicate = Some(name.to_string());
        }
        self
    }

    /// Add an optimizer's moment state as blob `name` ([`Adam::state_bytes`]). Restoring it needs the
    /// modules it steps to be added too (their parameter ids are stored with them) and loaded with
    /// [`CheckpointReader::load_module_with_ids`]. A serialisation error is reported by
    /// [`save`](Self::save).
    pub fn add_optimizer(&mut self, name: &str, optimizer: &Adam) -> &mut Self {
        match optimizer.state_bytes() {
            Ok(bytes) => self.add_bytes(name, bytes),
            Err(message) => {
                self.optimizer_error
                    .get_or_insert((name.to_string(), message));
                self
            }
        }
    }

    /// Add every float parameter of `module` as `prefix.<field path>` (reads them back from the device
    /// now, so the module may change afterwards).
    pub fn add_module<M: Module>(&mut self, prefix: &str, module: &M) -> &mut Self {
        for (path, t) in module_tensors(module) {
            self.insert(join(prefix, &path), t);
        }
        for (path, id) in module_param_ids(module) {
            self.param_ids.insert(join(prefix, &path), id);
        }
        self
    }

    /// Add one tensor (e.g. a learned temperature `log_alpha`).
    ///
    /// # Shapes
    /// - `t`: any; stored with its shape
    pub fn add_tensor<const D: usize>(&mut self, name: &str, t: &Tensor<D>) -> &mut Self {
        self.insert(name.to_string(), HostTensor::from_tensor(t.clone()));
        self
    }

    /// The tensors collected so far.
    pub fn tensors(&self) -> &BTreeMap<String, HostTensor> {
        &self.tensors
    }

    /// The safetensors bytes of this checkpoint (what [`save`](Self::save) writes).
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let bytes: Vec<(&String, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, t)| (name, t.data.iter().flat_map(|x| x.to_le_bytes()).collect()))
            .collect();
        let mut views = bytes
            .iter()
            .zip(self.tensors.values())
            .map(|((name, b), t)| {
                TensorView::new(Dtype::F32, t.shape.clone(), b)
                    .map(|v| (name.as_str(), v))
                    .map_err(|e| format!("tensor `{name}`: {e}"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        for (name, b) in &self.blobs {
            views.push(
                TensorView::new(Dtype::U8, vec![b.len()], b)
                    .map(|v| (name.as_str(), v))
                    .map_err(|e| format!("blob `{name}`: {e}"))?,
            );
        }
        let mut meta = HashMap::new();
        meta.insert(
            "format_version".to_string(),
            self.meta.format_version.to_string(),
        );
        meta.insert("step".to_string(), self.meta.step.to_string());
        meta.insert("config".to_string(), self.meta.config.to_string());
        if !self.param_ids.is_empty() {
            let ids: BTreeMap<&String, String> = self
                .param_ids
                .iter()
                .map(|(k, v)| (k, v.to_string()))
                .collect();
            meta.insert(
                "param_ids".to_string(),
                serde_json::to_string(&ids).map_err(|e| e.to_string())?,
            );
        }
        safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
    }

    /// Write to `path` atomically (a reader sees the old file or the new one).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CheckpointError> {
        let path = path.as_ref();
        if let Some(name) = &self.duplicate {
            return Err(CheckpointError::Duplicate {
                path: path.to_path_buf(),
                name: name.clone(),
            });
        }
        if let Some((name, message)) = &self.optimizer_error {
            return Err(CheckpointError::Optimizer {
                path: path.to_path_buf(),
                name: name.clone(),
                message: message.clone(),
            });
        }
        let bytes = self
            .to_bytes()
            .map_err(|message| CheckpointError::Corrupt {
                path: path.to_path_buf(),
                message,
            })?;
        lodac_core::fs::atomic_write(path, bytes).map_err(|error| CheckpointError::Io {
            path: path.to_path_buf(),
            error,
        })
    }
}

/// A checkpoint read from disk and validated (header, offsets, dtypes, metadata).
#[derive(Clone, Debug)]
pub struct CheckpointReader {
    path: PathBuf,
    meta: CheckpointMeta,
    tensors: BTreeMap<String, HostTensor>,
    blobs: BTreeMap<String, Vec<u8>>,
    param_ids: BTreeMap<String, u64>,
}

impl CheckpointReader {
    /// Read and validate `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, CheckpointError> {
        let path = path.as_ref().to_path_buf();
        let bytes = std::fs::read(&path).map_err(|error| CheckpointError::Io {
            path: path.clone(),
            error,
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// Parse checkpoint bytes; `path` is only used in error messages. The parsing and validation
    /// are [`lodac_core::checkpoint::parse_checkpoint`]'s.
    pub fn from_bytes(path: PathBuf, bytes: &[u8]) -> Result<Self, CheckpointError> {
        let parsed = lodac_core::checkpoint::parse_checkpoint(&path, bytes)?;
        let tensors = parsed
            .tensors
            .into_iter()
            .map(|(name, (shape, data))| (name, HostTensor { shape, data }))
            .collect();
        Ok(Self {
            path,
            meta: parsed.meta,
            tensors,
            blobs: parsed.blobs,
            param_ids: parsed.param_ids,
        })
    }

    /// A byte blob written by [`CheckpointWriter::add_bytes`].
    pub fn bytes(&self, name: &str) -> Option<&[u8]> {
        self.blobs.get(name).map(Vec::as_slice)
    }

    /// The names of the byte blobs ([`bytes`](Self::bytes)), sorted.
    pub fn blob_names(&self) -> impl Iterator<Item = &str> {
        self.blobs.keys().map(String::as_str)
    }

    /// Restore `optimizer`'s moment state from blob `name` ([`CheckpointWriter::add_optimizer`]). The
    /// modules it steps must have been loaded with [`load_module_with_ids`](Self::load_module_with_ids).
    pub fn load_optimizer(&self, name: &str, mut optimizer: Adam) -> Result<Adam, CheckpointError> {
        let bytes = self.bytes(name).ok_or_else(|| CheckpointError::Missing {
            path: self.path.clone(),
            name: name.to_string(),
        })?;
        optimizer
            .load_state(bytes)
            .map_err(|message| CheckpointError::Optimizer {
                path: self.path.clone(),
                name: name.to_string(),
                message,
            })?;
        Ok(optimizer)
    }

    /// Like [`load_module`](Self::load_module), and the loaded parameters get back the ids they had when
    /// saved (from the `param_ids` metadata), so an optimizer state saved with them applies
    /// ([`load_optimizer`](Self::load_optimizer)). A parameter without a stored id keeps its own.
    pub fn load_module_with_ids<M: Module>(
        &self,
        prefix: &str,
        module: M,
    ) -> Result<M, CheckpointError> {
        load_module_impl(
            &self.path,
            &self.tensors,
            Some(&self.param_ids),
            prefix,
            module,
        )
    }

    /// The file this was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Step, config and format version.
    pub fn meta(&self) -> &CheckpointMeta {
        &self.meta
    }

    /// All tensors by name.
    pub fn tensors(&self) -> &BTreeMap<String, HostTensor> {
        &self.tensors
    }

    /// One tensor on `device`, rank and shape checked against `expected` (`None`: any shape of rank D).
    ///
    /// # Shapes
    /// - returns: `expected` (or the stored shape)
    pub fn tensor<const D: usize>(
        &self,
        name: &str,
        expected: Option<[usize; D]>,
        device: &Device,
    ) -> Result<Tensor<D>, CheckpointError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| CheckpointError::Missing {
                path: self.path.clone(),
                name: name.to_string(),
            })?;
        if let Some(e) = expected
            && e.as_slice() != t.shape.as_slice()
        {
            return Err(CheckpointError::ShapeMismatch {
                path: self.path.clone(),
                name: name.to_string(),
                expected: e.to_vec(),
                found: t.shape.clone(),
            });
        }
        t.to_tensor::<D>(device)
            .ok_or_else(|| CheckpointError::RankMismatch {
                path: self.path.clone(),
                name: name.to_string(),
                expected_rank: D,
                found: t.shape.clone(),
            })
    }

    /// Load `module`'s parameters from the tensors under `prefix` (as written by
    /// [`CheckpointWriter::add_module`]). Each parameter keeps its id, device and `require_grad`
    /// setting. Every tensor under the prefix must be used and every parameter found, with equal
    /// shapes.
    pub fn load_module<M: Module>(&self, prefix: &str, module: M) -> Result<M, CheckpointError> {
        load_module_from(&self.path, &self.tensors, prefix, module)
    }
}

/// Replaces a module's float parameters with named host tensors, recording the first error.
struct LoadMapper<'a> {
    file: &'a Path,
    tensors: &'a BTreeMap<String, HostTensor>,
    prefix: &'a str,
    path: Vec<String>,
    used: HashSet<String>,
    ids: Option<&'a BTreeMap<String, u64>>,
    error: Option<CheckpointError>,
}

impl ModuleMapper for LoadMapper<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if self.error.is_some() {
            return param;
        }
        let name = join(self.prefix, &self.path.join("."));
        let expected = param.lazy_shape().to_vec();
        let Some(host) = self.tensors.get(&name) else {
            self.error = Some(CheckpointError::Missing {
                path: self.file.to_path_buf(),
                name,
            });
            return param;
        };
        self.used.insert(name.clone());
        let mismatch = || CheckpointError::ShapeMismatch {
            path: self.file.to_path_buf(),
            name: name.clone(),
            expected: expected.clone(),
            found: host.shape.clone(),
        };
        let Some(t) = host.to_tensor::<D>(&param.lazy_device()) else {
            self.error = Some(mismatch());
            return param;
        };
        let id = self
            .ids
            .and_then(|ids| ids.get(&name))
            .map_or(param.id, |&id| burn::module::ParamId::from(id));
        // `transform_for_load` moves to the parameter's device, applies its load mapper (the
        // inverse of the save mapper) and restores its require_grad setting.
        let loaded = param.transform_for_load(t, id);
        if loaded.lazy_shape().to_vec() != expected {
            self.error = Some(mismatch());
        }
        loaded
    }
}

/// Load `module`'s float parameters from `tensors` (names `prefix.<field path>`); `file` names the
/// source in errors. See [`CheckpointReader::load_module`].
pub fn load_module_from<M: Module>(
    file: &Path,
    tensors: &BTreeMap<String, HostTensor>,
    prefix: &str,
    module: M,
) -> Result<M, CheckpointError> {
    load_module_impl(file, tensors, None, prefix, module)
}

fn load_module_impl<M: Module>(
    file: &Path,
    tensors: &BTreeMap<String, HostTensor>,
    ids: Option<&BTreeMap<String, u64>>,
    prefix: &str,
    module: M,
) -> Result<M, CheckpointError> {
    let mut mapper = LoadMapper {
        file,
        tensors,
        prefix,
        path: Vec::new(),
        used: HashSet::new(),
        ids,
        error: None,
    };
    let module = module.map(&mut mapper);
    if let Some(e) = mapper.error {
        return Err(e);
    }
    let under_prefix = |name: &str| {
        prefix.is_empty()
            || name
                .strip_prefix(prefix)
                .is_some_and(|rest| rest.is_empty() || rest.starts_with('.'))
    };
    if let Some(extra) = tensors
        .keys()
        .find(|n| under_prefix(n) && !mapper.used.contains(n.as_str()))
    {
        return Err(CheckpointError::Unexpected {
            path: file.to_path_buf(),
            name: extra.clone(),
        });
    }
    Ok(module)
}
