//! Reading and writing one episode as a numpy `.npz` archive (a zip of `.npy` files, one per key).
//!
//! npyz parses and writes the `.npy` headers; the data bytes are moved in bulk rather than through
//! npyz's element-by-element readers, because an image array is millions of bytes and is read straight
//! into the episode's contiguous buffer (no intermediate copy, so RSS stays at the raw size).

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Seek, Write};
use std::path::Path;

use npyz::npz::{NpzArchive, NpzWriter};
use npyz::zip::result::ZipError;
use npyz::zip::write::FileOptions;
use npyz::zip::{CompressionMethod, DateTime};
use npyz::{DType, Endianness, NpyFile, Order, TypeChar, WriterBuilder};

use crate::episode::{CHANNELS, Episode};
use crate::error::DataError;

/// How the arrays of an episode file are compressed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    /// No compression (`np.savez`): fastest to write and read, largest files.
    Stored,
    /// Deflate at a level 0-9 (`np.savez_compressed` uses 6). Rendered frames compress well even at 1.
    Deflate(u8),
}

impl Default for Compression {
    fn default() -> Self {
        // Level 1 writes several times faster than 6 for a few percent more disk.
        Self::Deflate(1)
    }
}

/// An array read from an archive: its shape and its raw little- or big-endian bytes.
struct RawArray {
    shape: Vec<u64>,
    type_char: TypeChar,
    size: u64,
    big_endian: bool,
    type_str: String,
    bytes: Vec<u8>,
}

/// The longest `.npy` header accepted, in bytes (numpy's own `max_header_size` is 10000).
const MAX_NPY_HEADER: u64 = 65_536;

/// The deepest nesting of `(`, `[` and `{` accepted in a `.npy` header. A plain array's header is a
/// dict holding a shape tuple (depth 2); a structured dtype adds a list of tuples (depth 4).
const MAX_NPY_HEADER_NESTING: usize = 8;

/// `entry` with its `.npy` preamble and header checked before npyz parses them. Found by the
/// `npz_episode` fuzz target:
/// - npyz allocates the header length the preamble claims before it reads the header, so a claim of
///   up to 4 GiB in a file of a few bytes was an allocation of that size. A length longer than
///   [`MAX_NPY_HEADER`] or than the entry is an error.
/// - npyz's header parser backtracks exponentially on nested brackets: a 118-byte header of nested
///   tuples took 20 s to refuse. Nesting deeper than [`MAX_NPY_HEADER_NESTING`] is an error.
///
/// Anything else, a bad magic string included, is left to npyz. The bytes read here are put back in
/// front of the rest.
fn checked_preamble(mut entry: impl Read, entry_size: u64) -> Result<impl Read, String> {
    // Magic `\x93NUMPY`, major and minor version, then the header length: u16 (version 1) or u32
    // (versions 2 and 3), little-endian, then the header itself. `take` bounds every read.
    let mut pre = Vec::new();
    let mut read_up_to = |pre: &mut Vec<u8>, n: u64| {
        (&mut entry)
            .take(n)
            .read_to_end(pre)
            .map_err(|e| e.to_string())
    };
    read_up_to(&mut pre, 8)?;
    if pre.len() == 8 && &pre[..6] == b"\x93NUMPY" {
        let width = if pre[6] == 1 { 2 } else { 4 };
        if read_up_to(&mut pre, width as u64)? == width {
            // Little-endian: a u16 padded with two zero bytes reads as the same u32.
            let mut len = [0u8; 4];
            len[..width].copy_from_slice(&pre[8..]);
            let claimed = u64::from(u32::from_le_bytes(len));
            if claimed > MAX_NPY_HEADER.min(entry_size) {
                return Err(format!(
                    "the .npy header claims {claimed} bytes, more than {} (the entry holds {entry_size})",
                    MAX_NPY_HEADER
                ));
            }
            read_up_to(&mut pre, claimed)?;
            let depth = nesting_depth(&pre[8 + width..]);
            if depth > MAX_NPY_HEADER_NESTING {
                return Err(format!(
                    "the .npy header nests brackets {depth} deep (at most {MAX_NPY_HEADER_NESTING})"
                ));
            }
        }
    }
    Ok(std::io::Cursor::new(pre).chain(entry))
}

/// The deepest nesting of `(`, `[`, `{` in `text`, outside quoted strings.
fn nesting_depth(text: &[u8]) -> usize {
    let (mut depth, mut deepest, mut quote) = (0usize, 0usize, None);
    for &c in text {
        match (quote, c) {
            (Some(q), _) if c == q => quote = None,
            (Some(_), _) => {}
            (None, b'\'' | b'"') => quote = Some(c),
            (None, b'(' | b'[' | b'{') => {
                depth += 1;
                deepest = deepest.max(depth);
            }
            (None, b')' | b']' | b'}') => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    deepest
}

/// Read the raw bytes of `key`, or `None` if the archive has no such key.
fn read_raw(
    archive: &mut NpzArchive<BufReader<File>>,
    path: &Path,
    key: &str,
) -> Result<Option<RawArray>, DataError> {
    let corrupt = |message: String| DataError::Corrupt {
        path: path.to_path_buf(),
        key: key.to_string(),
        message,
    };
    let entry = match archive.zip_archive().by_name(&format!("{key}.npy")) {
        Ok(entry) => entry,
        Err(ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(corrupt(e.to_string())),
    };
    let entry_size = entry.size();
    let entry = checked_preamble(entry, entry_size).map_err(corrupt)?;
    let npy = NpyFile::new(entry).map_err(|e| corrupt(format!("bad .npy header: {e}")))?;
    let header = npy.header().clone();
    let DType::Plain(type_str) = header.dtype() else {
        return Err(DataError::Dtype {
            path: path.to_path_buf(),
            key: key.into(),
            expected: "a plain numeric dtype".into(),
            found: header.dtype().descr(),
        });
    };
    let shape = header.shape().to_vec();
    if shape.len() > 1 && header.order() == Order::Fortran {
        return Err(corrupt(
            "Fortran-ordered arrays are not supported; save with np.ascontiguousarray".into(),
        ));
    }
    let item = type_str.num_bytes().unwrap_or(0) as u64;
    let n_bytes = shape
        .iter()
        .try_fold(item, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| corrupt(format!("shape {shape:?} overflows")))?;
    // A corrupt header could claim a huge shape; never allocate more than the entry holds.
    if n_bytes > entry_size {
        return Err(corrupt(format!(
            "header says {n_bytes} data bytes (shape {shape:?}, dtype {type_str}) but the entry holds {entry_size}"
        )));
    }
    let mut reader = npy.into_inner();
    let mut bytes = vec![0u8; n_bytes as usize];
    reader
        .read_exact(&mut bytes)
        .map_err(|e| corrupt(format!("reading {n_bytes} data bytes: {e}")))?;
    // Reading to the end makes the zip reader verify the CRC (it only checks at EOF), and catches
    // trailing bytes that the header does not account for.
    let mut extra = [0u8; 1];
    match reader.read(&mut extra) {
        Ok(0) => {}
        Ok(_) => return Err(corrupt("trailing bytes after the array data".into())),
        Err(e) => return Err(corrupt(e.to_string())),
    }
    Ok(Some(RawArray {
        shape,
        type_char: type_str.type_char(),
        size: type_str.size_field(),
        big_endian: type_str.endianness() == Endianness::Big,
        type_str: type_str.to_string(),
        bytes,
    }))
}

fn require(raw: Option<RawArray>, path: &Path, key: &str) -> Result<RawArray, DataError> {
    raw.ok_or_else(|| DataError::MissingKey {
        path: path.to_path_buf(),
        key: key.into(),
    })
}

fn dtype_error(path: &Path, key: &str, expected: &str, raw: &RawArray) -> DataError {
    DataError::Dtype {
        path: path.to_path_buf(),
        key: key.into(),
        expected: expected.into(),
        found: raw.type_str.clone(),
    }
}

fn shape_error(path: &Path, key: &str, expected: &str, raw: &RawArray) -> DataError {
    DataError::Shape {
        path: path.to_path_buf(),
        key: key.into(),
        expected: expected.into(),
        found: raw.shape.clone(),
    }
}

/// Float arrays: float32 as is; float64 narrowed (some converters store rewards as float64).
fn to_f32(raw: &RawArray, path: &Path, key: &str) -> Result<Vec<f32>, DataError> {
    let expected = "float32 (<f4) or float64 (<f8)";
    match (raw.type_char, raw.size) {
        (TypeChar::Float, 4) => Ok(raw
            .bytes
            .chunks_exact(4)
            .map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if raw.big_endian {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                }
            })
            .collect()),
        (TypeChar::Float, 8) => Ok(to_f64(raw, path, key)?
            .into_iter()
            .map(|x| x as f32)
            .collect()),
        _ => Err(dtype_error(path, key, expected, raw)),
    }
}

fn to_f64(raw: &RawArray, path: &Path, key: &str) -> Result<Vec<f64>, DataError> {
    match (raw.type_char, raw.size) {
        (TypeChar::Float, 8) => Ok(raw
            .bytes
            .chunks_exact(8)
            .map(|b| {
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                if raw.big_endian {
                    f64::from_be_bytes(a)
                } else {
                    f64::from_le_bytes(a)
                }
            })
            .collect()),
        (TypeChar::Float, 4) => Ok(to_f32(raw, path, key)?.into_iter().map(f64::from).collect()),
        _ => Err(dtype_error(
            path,
            key,
            "float64 (<f8) or float32 (<f4)",
            raw,
        )),
    }
}

fn to_bool(raw: &RawArray, path: &Path, key: &str) -> Result<Vec<bool>, DataError> {
    if raw.type_char != TypeChar::Bool || raw.size != 1 {
        return Err(dtype_error(path, key, "bool (|b1)", raw));
    }
    raw.bytes
        .iter()
        .enumerate()
        .map(|(i, &b)| match b {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(DataError::Corrupt {
                path: path.to_path_buf(),
                key: key.into(),
                message: format!("bool entry {i} has byte value {other}"),
            }),
        })
        .collect()
}

/// `T` of a per-step array of rank `rank` (1 for `(T,)`, 2 for `(T, D)`), checking the rank.
fn steps(raw: &RawArray, path: &Path, key: &str, rank: usize) -> Result<usize, DataError> {
    if raw.shape.len() != rank {
        let expected = if rank == 1 { "(T,)" } else { "(T, D)" };
        return Err(shape_error(path, key, expected, raw));
    }
    Ok(raw.shape[0] as usize)
}

fn check_len(found: usize, t: usize, path: &Path, key: &str) -> Result<(), DataError> {
    if found == t {
        Ok(())
    } else {
        Err(DataError::Length {
            path: path.to_path_buf(),
            key: key.into(),
            reference: "image".into(),
            expected: t,
            found,
        })
    }
}

/// Read one episode file, ours or V-D4RL's, and [`Episode::check`] it.
///
/// Required keys: `image` u8 `(T, H, W, 3)`, `action` float `(T, A)`, `reward` float `(T,)`, `is_first`
/// and `is_last` bool `(T,)`, and `discount` float `(T,)` or `is_terminal` bool `(T,)` (each is derived
/// from the other when missing, as V-D4RL's conversion and LOMPO's loader do: `discount = 1 - is_terminal`,
/// `is_terminal = discount == 0`). Optional: `state` float `(T, S)`, `reward_clean` float `(T,)`,
/// `physics` float `(T, P)`. Other keys are ignored.
pub fn read_episode(path: &Path) -> Result<Episode, DataError> {
    let file = File::open(path).map_err(|e| DataError::io(path, e))?;
    let mut archive = NpzArchive::new(BufReader::with_capacity(1 << 16, file)).map_err(|e| {
        DataError::Archive {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
    })?;

    let image = require(read_raw(&mut archive, path, "image")?, path, "image")?;
    if image.type_char != TypeChar::Uint || image.size != 1 {
        return Err(dtype_error(path, "image", "uint8 (|u1)", &image));
    }
    if image.shape.len() != 4 || image.shape[3] != CHANNELS as u64 {
        return Err(shape_error(path, "image", "(T, H, W, 3)", &image));
    }
    let t = image.shape[0] as usize;
    let (height, width) = (image.shape[1] as usize, image.shape[2] as usize);

    let action_raw = require(read_raw(&mut archive, path, "action")?, path, "action")?;
    let action = to_f32(&action_raw, path, "action")?;
    check_len(steps(&action_raw, path, "action", 2)?, t, path, "action")?;
    let action_dim = action_raw.shape[1] as usize;

    let mut vector = |key: &str| -> Result<Option<Vec<f32>>, DataError> {
        match read_raw(&mut archive, path, key)? {
            None => Ok(None),
            Some(raw) => {
                let values = to_f32(&raw, path, key)?;
                check_len(steps(&raw, path, key, 1)?, t, path, key)?;
                Ok(Some(values))
            }
        }
    };
    let reward = vector("reward")?.ok_or_else(|| DataError::MissingKey {
        path: path.to_path_buf(),
        key: "reward".into(),
    })?;
    let discount = vector("discount")?;
    let reward_clean = vector("reward_clean")?;

    let mut flags = |key: &str| -> Result<Option<Vec<bool>>, DataError> {
        match read_raw(&mut archive, path, key)? {
            None => Ok(None),
            Some(raw) => {
                let values = to_bool(&raw, path, key)?;
                check_len(steps(&raw, path, key, 1)?, t, path, key)?;
                Ok(Some(values))
            }
        }
    };
    let missing = |key: &str| DataError::MissingKey {
        path: path.to_path_buf(),
        key: key.into(),
    };
    let is_first = flags("is_first")?.ok_or_else(|| missing("is_first"))?;
    let is_last = flags("is_last")?.ok_or_else(|| missing("is_last"))?;
    let is_terminal = flags("is_terminal")?;
    let (discount, is_terminal) = match (discount, is_terminal) {
        (Some(d), Some(term)) => (d, term),
        (Some(d), None) => {
            let term = d.iter().map(|&x| x == 0.0).collect();
            (d, term)
        }
        (None, Some(term)) => (
            term.iter().map(|&x| if x { 0.0 } else { 1.0 }).collect(),
            term,
        ),
        (None, None) => return Err(missing("discount")),
    };

    let mut matrix = |key: &str| -> Result<Option<(RawArray, usize)>, DataError> {
        match read_raw(&mut archive, path, key)? {
            None => Ok(None),
            Some(raw) => {
                check_len(steps(&raw, path, key, 2)?, t, path, key)?;
                let d = raw.shape[1] as usize;
                Ok(Some((raw, d)))
            }
        }
    };
    let (state, state_dim) = match matrix("state")? {
        Some((raw, d)) => (Some(to_f32(&raw, path, "state")?), d),
        None => (None, 0),
    };
    let (physics, physics_dim) = match matrix("physics")? {
        Some((raw, d)) => (Some(to_f64(&raw, path, "physics")?), d),
        None => (None, 0),
    };

    let episode = Episode {
        height,
        width,
        image: image.bytes,
        action_dim,
        action,
        reward,
        discount,
        is_first,
        is_last,
        is_terminal,
        state,
        state_dim,
        reward_clean,
        physics,
        physics_dim,
    };
    episode.check(path)?;
    Ok(episode)
}

fn le_bytes<T: Copy, const N: usize>(values: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * N);
    for &v in values {
        out.extend_from_slice(&f(v));
    }
    out
}

fn put<W: Write + Seek>(
    npz: &mut NpzWriter<W>,
    options: FileOptions,
    key: &str,
    type_str: &str,
    shape: &[u64],
    bytes: &[u8],
) -> io::Result<()> {
    let dtype = DType::Plain(
        type_str
            .parse()
            .map_err(|e| io::Error::other(format!("type string {type_str}: {e}")))?,
    );
    // Entries of 4 GiB or more need zip64 records (a very long high-resolution episode).
    let options = options.large_file(bytes.len() as u64 + 4096 >= u64::from(u32::MAX));
    let writer = npz
        .array::<u8>(key, options)?
        .dtype(dtype)
        .shape(shape)
        .write_header_only()?;
    writer.write_all(bytes)
}

/// Write `episode` as an `.npz` archive that `np.load` reads: entries `{key}.npy` in C order with
/// little-endian dtypes `|u1` (image), `<f4` (action, reward, discount, state, reward_clean), `|b1`
/// (flags), `<f8` (physics). Entry timestamps are fixed (1980-01-01, like numpy's), so the same episode
/// always gives the same bytes.
pub fn write_episode_to<W: Write + Seek>(
    writer: W,
    episode: &Episode,
    compression: Compression,
) -> io::Result<W> {
    let options = match compression {
        Compression::Stored => FileOptions::default().compression_method(CompressionMethod::Stored),
        Compression::Deflate(level) => FileOptions::default()
            .compression_method(CompressionMethod::Deflated)
            .compression_level(Some(i32::from(level.min(9)))),
    }
    .last_modified_time(DateTime::default());
    let t = episode.len() as u64;
    let (h, w) = (episode.height as u64, episode.width as u64);
    let mut npz = NpzWriter::new(writer);
    let f32s = |v: &[f32]| le_bytes(v, f32::to_le_bytes);
    let bools = |v: &[bool]| v.iter().map(|&b| u8::from(b)).collect::<Vec<u8>>();
    put(
        &mut npz,
        options,
        "image",
        "|u1",
        &[t, h, w, CHANNELS as u64],
        &episode.image,
    )?;
    put(
        &mut npz,
        options,
        "action",
        "<f4",
        &[t, episode.action_dim as u64],
        &f32s(&episode.action),
    )?;
    put(
        &mut npz,
        options,
        "reward",
        "<f4",
        &[t],
        &f32s(&episode.reward),
    )?;
    put(
        &mut npz,
        options,
        "discount",
        "<f4",
        &[t],
        &f32s(&episode.discount),
    )?;
    put(
        &mut npz,
        options,
        "is_first",
        "|b1",
        &[t],
        &bools(&episode.is_first),
    )?;
    put(
        &mut npz,
        options,
        "is_last",
        "|b1",
        &[t],
        &bools(&episode.is_last),
    )?;
    put(
        &mut npz,
        options,
        "is_terminal",
        "|b1",
        &[t],
        &bools(&episode.is_terminal),
    )?;
    if let Some(state) = &episode.state {
        put(
            &mut npz,
            options,
            "state",
            "<f4",
            &[t, episode.state_dim as u64],
            &f32s(state),
        )?;
    }
    if let Some(clean) = &episode.reward_clean {
        put(&mut npz, options, "reward_clean", "<f4", &[t], &f32s(clean))?;
    }
    if let Some(physics) = &episode.physics {
        put(
            &mut npz,
            options,
            "physics",
            "<f8",
            &[t, episode.physics_dim as u64],
            &le_bytes(physics, f64::to_le_bytes),
        )?;
    }
    npz.zip_writer().finish().map_err(io::Error::other)
}

/// Write `episode` to the file `path` (replaced atomically, see [`lodac_core::fs::atomic_write_with`]).
pub fn write_episode_file(
    path: &Path,
    episode: &Episode,
    compression: Compression,
) -> Result<(), DataError> {
    episode.check(path)?;
    lodac_core::fs::atomic_write_with(path, |file| {
        let buffered = BufWriter::with_capacity(1 << 20, file);
        let buffered = write_episode_to(buffered, episode, compression)?;
        buffered.into_inner().map_err(|e| e.into_error())?;
        Ok(())
    })
    .map_err(|e| DataError::io(path, e))
}
