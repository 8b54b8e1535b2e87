//! Every malformed input is an error that names the file and the key; nothing is silently dropped.
//! The broken files are made here: valid episodes with one thing changed.

use crate::common;

use std::fs;
use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};

use lodac_data::{
    Compression, DataError, Dataset, DatasetKind, DatasetWriter, Manifest, Seeds, validate,
    write_episode, write_episode_to,
};
use npyz::WriterBuilder;
use npyz::npz::NpzWriter;
use npyz::zip::write::FileOptions;

/// One array to write: key, numpy type string, shape, raw bytes.
struct Array {
    key: &'static str,
    dtype: &'static str,
    shape: Vec<u64>,
    bytes: Vec<u8>,
}

fn array(key: &'static str, dtype: &'static str, shape: Vec<u64>, bytes: Vec<u8>) -> Array {
    Array {
        key,
        dtype,
        shape,
        bytes,
    }
}

fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bools(v: &[bool]) -> Vec<u8> {
    v.iter().map(|&b| u8::from(b)).collect()
}

/// The arrays of a valid 6-row, 8x8 episode with 2-dim actions (V-D4RL keys only).
fn valid_arrays() -> Vec<Array> {
    let ep = common::episode(0, 6, 8, 2, 0, false, false);
    let t = ep.len() as u64;
    vec![
        array("image", "|u1", vec![t, 8, 8, 3], ep.image.clone()),
        array("action", "<f4", vec![t, 2], f32s(&ep.action)),
        array("reward", "<f4", vec![t], f32s(&ep.reward)),
        array("discount", "<f4", vec![t], f32s(&ep.discount)),
        array("is_first", "|b1", vec![t], bools(&ep.is_first)),
        array("is_last", "|b1", vec![t], bools(&ep.is_last)),
        array("is_terminal", "|b1", vec![t], bools(&ep.is_terminal)),
    ]
}

fn write_npz(path: &Path, arrays: &[Array]) {
    let mut npz = NpzWriter::create(path).expect("create npz");
    for a in arrays {
        let dtype = npyz::DType::Plain(a.dtype.parse().expect("type string"));
        let w = npz
            .array::<u8>(a.key, FileOptions::default())
            .expect("entry")
            .dtype(dtype)
            .shape(&a.shape)
            .write_header_only()
            .expect("header");
        w.write_all(&a.bytes).expect("data");
    }
    npz.zip_writer().finish().expect("finish zip");
}

/// A folder with one valid episode and one episode made of `arrays`; returns the broken file's path.
fn folder_with(dir: &Path, arrays: &[Array]) -> PathBuf {
    write_npz(&dir.join("000000-6.npz"), &valid_arrays());
    let bad = dir.join("000001-6.npz");
    write_npz(&bad, arrays);
    bad
}

fn with(mut arrays: Vec<Array>, key: &str, change: impl FnOnce(&mut Array)) -> Vec<Array> {
    let a = arrays
        .iter_mut()
        .find(|a| a.key == key)
        .expect("key exists");
    change(a);
    arrays
}

/// Load the folder, expect an error whose message names the file and `key`.
fn expect_error(dir: &Path, file: &Path, key: &str) -> DataError {
    let err = Dataset::load(dir).expect_err("malformed input must be an error");
    let msg = err.to_string();
    let name = file
        .file_name()
        .expect("name")
        .to_string_lossy()
        .into_owned();
    assert!(
        msg.contains(&name),
        "error does not name the file {name}: {msg}"
    );
    assert!(
        msg.contains(&format!("`{key}`")),
        "error does not name the key {key}: {msg}"
    );
    // validate reports the same first problem.
    assert_eq!(validate(dir).expect_err("validate").to_string(), msg);
    err
}

#[test]
fn valid_arrays_load() {
    let dir = tempfile::tempdir().expect("tempdir");
    folder_with(dir.path(), &valid_arrays());
    let ds = Dataset::load(dir.path()).expect("valid");
    assert_eq!(ds.num_episodes(), 2);
}

#[test]
fn missing_key() {
    for key in ["image", "action", "reward", "is_first", "is_last"] {
        let dir = tempfile::tempdir().expect("tempdir");
        let arrays: Vec<Array> = valid_arrays()
            .into_iter()
            .filter(|a| a.key != key)
            .collect();
        let bad = folder_with(dir.path(), &arrays);
        let err = expect_error(dir.path(), &bad, key);
        assert!(
            matches!(err, DataError::MissingKey { .. }),
            "{key}: {err:?}"
        );
    }
    // Without both `discount` and `is_terminal` nothing says where the episode terminated.
    let dir = tempfile::tempdir().expect("tempdir");
    let arrays: Vec<Array> = valid_arrays()
        .into_iter()
        .filter(|a| a.key != "discount" && a.key != "is_terminal")
        .collect();
    let bad = folder_with(dir.path(), &arrays);
    expect_error(dir.path(), &bad, "discount");
}

#[test]
fn missing_discount_is_derived_from_is_terminal() {
    let dir = tempfile::tempdir().expect("tempdir");
    let arrays: Vec<Array> = valid_arrays()
        .into_iter()
        .filter(|a| a.key != "discount")
        .collect();
    folder_with(dir.path(), &arrays);
    let ds = Dataset::load(dir.path()).expect("derived discount");
    assert_eq!(ds.episodes()[1].discount, vec![1.0; 6]);
}

#[test]
fn wrong_dtype() {
    let cases: [(&str, &'static str, u64); 4] = [
        ("image", "<f4", 4),
        ("reward", "<i8", 8),
        ("action", "<i4", 4),
        ("is_first", "|u1", 1),
    ];
    for (key, dtype, size) in cases {
        let dir = tempfile::tempdir().expect("tempdir");
        let arrays = with(valid_arrays(), key, |a| {
            let n: u64 = a.shape.iter().product();
            a.dtype = dtype;
            a.bytes = vec![0; (n * size) as usize];
        });
        let bad = folder_with(dir.path(), &arrays);
        let err = expect_error(dir.path(), &bad, key);
        assert!(matches!(err, DataError::Dtype { .. }), "{key}: {err:?}");
    }
}

#[test]
fn wrong_shape_or_rank() {
    let cases: [(&str, Vec<u64>); 4] = [
        ("image", vec![6, 8, 24]),
        ("image", vec![6, 8, 6, 4]),
        ("action", vec![12]),
        ("reward", vec![6, 1]),
    ];
    for (key, shape) in cases {
        let dir = tempfile::tempdir().expect("tempdir");
        let arrays = with(valid_arrays(), key, |a| a.shape = shape.clone());
        let bad = folder_with(dir.path(), &arrays);
        let err = expect_error(dir.path(), &bad, key);
        assert!(
            matches!(err, DataError::Shape { .. }),
            "{key} {shape:?}: {err:?}"
        );
    }
}

#[test]
fn length_mismatch_between_keys() {
    for key in ["action", "reward", "discount", "is_last", "is_terminal"] {
        let dir = tempfile::tempdir().expect("tempdir");
        let arrays = with(valid_arrays(), key, |a| {
            let per_row = a.bytes.len() / 6;
            a.shape[0] = 5;
            a.bytes.truncate(5 * per_row);
        });
        let bad = folder_with(dir.path(), &arrays);
        let err = expect_error(dir.path(), &bad, key);
        assert!(
            matches!(
                err,
                DataError::Length {
                    found: 5,
                    expected: 6,
                    ..
                }
            ),
            "{key}: {err:?}"
        );
    }
}

#[test]
fn nan_or_inf_reward_and_action() {
    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = with(valid_arrays(), "reward", |a| {
        a.bytes[12..16].copy_from_slice(&f32::NAN.to_le_bytes())
    });
    let bad = folder_with(dir.path(), &arrays);
    let err = expect_error(dir.path(), &bad, "reward");
    assert!(
        matches!(err, DataError::NonFinite { index: 3, .. }),
        "{err:?}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = with(valid_arrays(), "action", |a| {
        a.bytes[8..12].copy_from_slice(&f32::INFINITY.to_le_bytes())
    });
    let bad = folder_with(dir.path(), &arrays);
    let err = expect_error(dir.path(), &bad, "action");
    assert!(
        matches!(err, DataError::NonFinite { index: 2, .. }),
        "{err:?}"
    );
}

#[test]
fn broken_flags() {
    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = with(valid_arrays(), "is_first", |a| a.bytes[0] = 0);
    let bad = folder_with(dir.path(), &arrays);
    let err = expect_error(dir.path(), &bad, "is_first");
    assert!(err.to_string().contains("is_first[0] is false"), "{err}");

    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = with(valid_arrays(), "is_last", |a| a.bytes[5] = 0);
    let bad = folder_with(dir.path(), &arrays);
    expect_error(dir.path(), &bad, "is_last");

    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = with(valid_arrays(), "is_terminal", |a| a.bytes[2] = 1);
    let bad = folder_with(dir.path(), &arrays);
    expect_error(dir.path(), &bad, "is_terminal");

    // A bool byte other than 0 or 1 is corruption, not "true".
    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = with(valid_arrays(), "is_last", |a| a.bytes[1] = 7);
    let bad = folder_with(dir.path(), &arrays);
    let err = expect_error(dir.path(), &bad, "is_last");
    assert!(matches!(err, DataError::Corrupt { .. }), "{err:?}");
}

fn write_valid_episode(path: &Path, compression: Compression) -> Vec<u8> {
    let ep = common::episode(1, 6, 8, 2, 0, false, false);
    let bytes = write_episode_to(Cursor::new(Vec::new()), &ep, compression)
        .expect("write")
        .into_inner();
    fs::write(path, &bytes).expect("write file");
    bytes
}

#[test]
fn truncated_file() {
    for cut in [0.5, 0.95, 0.0] {
        let dir = tempfile::tempdir().expect("tempdir");
        write_npz(&dir.path().join("000000-6.npz"), &valid_arrays());
        let bad = dir.path().join("000001-6.npz");
        let bytes = write_valid_episode(&bad, Compression::default());
        fs::write(&bad, &bytes[..(bytes.len() as f64 * cut) as usize]).expect("truncate");
        let err = Dataset::load(dir.path()).expect_err("truncated");
        assert!(matches!(err, DataError::Archive { .. }), "{err:?}");
        assert!(err.to_string().contains("000001-6.npz"), "{err}");
    }
}

#[test]
fn flipped_bytes_in_array_data() {
    // Stored: the image bytes lie in the file as is; a flipped byte is caught by the zip CRC.
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("000000-6.npz");
    let mut bytes = write_valid_episode(&bad, Compression::Stored);
    bytes[600] ^= 0x5a;
    fs::write(&bad, &bytes).expect("write");
    let err = expect_error(dir.path(), &bad, "image");
    assert!(matches!(err, DataError::Corrupt { .. }), "{err:?}");

    // Deflated: corrupt compressed data fails to inflate or fails the CRC, in whichever key it hits.
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("000000-6.npz");
    let mut bytes = write_valid_episode(&bad, Compression::Deflate(6));
    for b in &mut bytes[100..140] {
        *b ^= 0xff;
    }
    fs::write(&bad, &bytes).expect("write");
    let err = Dataset::load(dir.path()).expect_err("corrupt deflate");
    assert!(err.to_string().contains("000000-6.npz"), "{err}");
    assert!(
        matches!(err, DataError::Corrupt { .. } | DataError::Archive { .. }),
        "{err:?}"
    );
}

/// A zip archive at `file` holding one entry `name` with these bytes (no npy writer: the bytes are
/// the test's).
fn write_one_entry_zip(file: &Path, name: &str, bytes: &[u8]) {
    let mut zip = npyz::zip::ZipWriter::new(fs::File::create(file).expect("create"));
    zip.start_file(name, FileOptions::default()).expect("entry");
    zip.write_all(bytes).expect("write");
    zip.finish().expect("finish");
}

/// The `npz_episode` fuzz target's first find: a `.npy` preamble that claims a header of nearly
/// 4 GiB in a file of a few hundred bytes made the reader allocate that much before reading it. It is
/// now an error that names the claim, and nothing of that size is allocated.
#[test]
fn a_npy_header_length_longer_than_its_entry_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("000000-1.npz");
    let mut npy = b"\x93NUMPY\x02\x00".to_vec();
    npy.extend_from_slice(&0xFFFF_FF00u32.to_le_bytes());
    npy.extend_from_slice(b"{'descr': '|u1', 'fortran_order': False, 'shape': (1,), }\n\x07");
    write_one_entry_zip(&file, "image.npy", &npy);
    let err = lodac_data::read_episode(&file).expect_err("a header longer than its entry");
    let msg = err.to_string();
    assert!(
        msg.contains("claims 4294967040 bytes") && msg.contains("000000-1.npz"),
        "{msg}"
    );
}

/// The `npz_episode` fuzz target's second find: a header of nested tuples (`(3, (3, (3, ...`) made
/// npyz's header parser backtrack for about 20 s on a 1165-byte file. Nesting deeper than 8 is refused
/// before the parser sees it.
#[test]
fn a_npy_header_nested_too_deep_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("000000-1.npz");
    let mut header = format!(
        "{{'descr': '|u1', 'fortran_order': False, 'shape': {}3,), }}",
        "(3, ".repeat(40)
    );
    while (header.len() + 11) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut npy = b"\x93NUMPY\x01\x00".to_vec();
    npy.extend_from_slice(&(header.len() as u16).to_le_bytes());
    npy.extend_from_slice(header.as_bytes());
    npy.extend_from_slice(&[0u8; 3]);
    write_one_entry_zip(&file, "image.npy", &npy);
    let err = lodac_data::read_episode(&file).expect_err("a header nested 41 deep");
    let msg = err.to_string();
    assert!(msg.contains("nests brackets 41 deep"), "{msg}");
}

#[test]
fn not_a_zip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("000000-6.npz");
    fs::write(&bad, b"this is not a zip archive at all").expect("write");
    let err = Dataset::load(dir.path()).expect_err("not a zip");
    assert!(matches!(err, DataError::Archive { .. }), "{err:?}");
}

#[test]
fn empty_folder_and_folder_without_npz() {
    let dir = tempfile::tempdir().expect("tempdir");
    let err = Dataset::load(dir.path()).expect_err("empty");
    assert!(matches!(err, DataError::EmptyFolder { .. }), "{err:?}");
    fs::write(dir.path().join("notes.txt"), "hello").expect("write");
    let err = Dataset::load(dir.path()).expect_err("no npz");
    assert!(
        matches!(err, DataError::NoEpisodes { found: 1, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("notes.txt"), "{err}");
    let err = Dataset::load(dir.path().join("missing")).expect_err("missing folder");
    assert!(matches!(err, DataError::Io { .. }), "{err:?}");
}

#[test]
fn other_entries_are_listed_not_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    folder_with(dir.path(), &valid_arrays());
    fs::write(dir.path().join("README.txt"), "x").expect("write");
    let ds = Dataset::load(dir.path()).expect("load");
    assert_eq!(ds.num_episodes(), 2);
    assert_eq!(ds.ignored().len(), 1);
}

#[test]
fn episodes_must_agree() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_episode(dir.path(), 0, &common::episode(0, 6, 8, 2, 0, false, false)).expect("write");
    let bad = write_episode(
        dir.path(),
        1,
        &common::episode(1, 6, 16, 2, 0, false, false),
    )
    .expect("write");
    let err = Dataset::load(dir.path()).expect_err("image sizes differ");
    assert!(matches!(err, DataError::Inconsistent { .. }), "{err:?}");
    assert!(
        err.to_string()
            .contains(&*bad.file_name().expect("name").to_string_lossy()),
        "{err}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    write_episode(dir.path(), 0, &common::episode(0, 6, 8, 2, 3, false, false)).expect("write");
    write_episode(dir.path(), 1, &common::episode(1, 6, 8, 2, 0, false, false)).expect("write");
    let err = Dataset::load(dir.path()).expect_err("state present in one only");
    assert!(err.to_string().contains("`state`"), "{err}");
}

#[test]
fn manifest_must_match_the_episodes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("ds");
    let episodes: Vec<_> = (0..2)
        .map(|e| common::episode(e, 6, 8, 2, 0, false, false))
        .collect();
    let mut writer = DatasetWriter::create(&dest).expect("create");
    for ep in &episodes {
        writer.push(ep).expect("push");
    }
    let manifest = Manifest::describe("t", DatasetKind::Expert, Seeds::default(), &episodes)
        .expect("manifest");
    writer.finish(&manifest).expect("finish");
    validate(&dest).expect("consistent");

    // Edit the manifest's return mean: validate names the manifest.
    let path = dest.join("manifest.json");
    let mut edited = manifest.clone();
    edited.returns.mean += 1.0;
    fs::write(&path, edited.to_json().expect("json")).expect("write");
    let err = validate(&dest).expect_err("stale statistics");
    assert!(matches!(err, DataError::Manifest { .. }), "{err:?}");

    // A deleted episode: the counts disagree.
    fs::write(&path, manifest.to_json().expect("json")).expect("write");
    fs::remove_file(dest.join("000001-6.npz")).expect("rm");
    let err = validate(&dest).expect_err("missing episode");
    assert!(err.to_string().contains("2 episodes"), "{err}");

    // Garbage JSON.
    fs::write(&path, "{not json").expect("write");
    let err = Dataset::load(&dest).expect_err("bad json");
    assert!(matches!(err, DataError::Manifest { .. }), "{err:?}");
}

#[test]
fn validate_checks_the_penalties() {
    use lodac_data::{PenaltySeed, StochasticReward, calibrate_r_bar, clean_rewards, relabel};
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("ds");
    let mut episodes: Vec<_> = (0..4)
        .map(|e| common::episode(e, 30, 8, 2, 0, false, false))
        .collect();
    let cal = calibrate_r_bar(&clean_rewards(&episodes)).expect("calibrate");
    let params = StochasticReward {
        p0: 0.5,
        ..StochasticReward::paper(cal.r_bar)
    };
    let seed = PenaltySeed {
        master: 3,
        path: "dataset/penalty".into(),
    };
    let stats = relabel(&mut episodes, &params, &mut seed.tree().rng()).expect("relabel");
    assert!(stats.penalised > 0);
    let mut manifest = Manifest::describe("t", DatasetKind::Expert, Seeds::default(), &episodes)
        .expect("manifest");
    manifest.stochastic_reward.enabled = true;
    manifest.stochastic_reward.r_bar = Some(cal.r_bar);
    manifest.stochastic_reward.p0 = params.p0;
    manifest.stochastic_reward.penalty_seed = Some(seed);
    manifest.stochastic_reward.fraction_above = Some(stats.fraction_above);
    manifest.stochastic_reward.penalised = Some(stats.penalised);
    let mut writer = DatasetWriter::create(&dest).expect("create");
    for ep in &episodes {
        writer.push(ep).expect("push");
    }
    writer.finish(&manifest).expect("finish");
    validate(&dest).expect("consistent penalties");

    // Penalise a transition below r_bar behind the manifest's back.
    let mut ep = episodes[0].clone();
    let clean = ep.reward_clean.clone().expect("clean");
    let t = (1..ep.len())
        .find(|&t| clean[t] <= cal.r_bar)
        .expect("a low reward");
    ep.reward[t] = clean[t] - 8.0;
    let file = dest.join("000000-30.npz");
    lodac_data::write_episode_file(&file, &ep, Compression::default()).expect("rewrite");
    // Keep the manifest's return statistics in step, so the penalty check is what fails.
    episodes[0] = ep;
    let returns: Vec<f64> = episodes.iter().map(|e| e.episode_return()).collect();
    manifest.returns = lodac_data::ReturnStats::of(&returns).expect("stats");
    fs::write(
        dest.join("manifest.json"),
        manifest.to_json().expect("json"),
    )
    .expect("write");
    let err = validate(&dest).expect_err("penalty below r_bar");
    assert!(
        err.to_string().contains("000000-30.npz") && err.to_string().contains("r_bar"),
        "{err}"
    );
}

/// A saved replay or latent buffer (`ReplayBuffer::save`), truncated at every length or with any one
/// value overwritten by NaN or infinity, or read with a corrupt transition count: always an error that
/// names the file, never a panic or a buffer with a non-finite value in it.
#[test]
fn every_truncated_or_corrupted_buffer_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("b_latent.f32");
    let (obs, act, n) = (3, 2, 4);
    let mut b = lodac_data::ReplayBuffer::new(obs, act, n);
    for i in 0..n {
        let x = i as f32;
        b.push(
            &[x, -x, 0.5],
            &[0.1, -0.2],
            x,
            &[x + 1.0, 0.0, 1.0],
            i == n - 1,
        );
    }
    b.save(&path).expect("save");
    let bytes = fs::read(&path).expect("read");
    let load = |len: usize| {
        std::panic::catch_unwind(|| lodac_data::ReplayBuffer::load(&path, obs, act, n, len, 0))
            .expect("the reader panicked")
    };
    assert_eq!(load(n).expect("intact"), b);
    let names_it = |e: std::io::Error| {
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData, "{e}");
        assert!(e.to_string().contains("b_latent.f32"), "{e}");
    };
    for cut in 0..bytes.len() {
        fs::write(&path, &bytes[..cut]).expect("write");
        names_it(load(n).expect_err("truncated"));
    }
    for word in 0..bytes.len() / 4 {
        for bad in [f32::NAN, f32::INFINITY] {
            let mut corrupt = bytes.clone();
            corrupt[4 * word..4 * word + 4].copy_from_slice(&bad.to_le_bytes());
            fs::write(&path, &corrupt).expect("write");
            names_it(load(n).expect_err("non-finite value"));
        }
    }
    fs::write(&path, &bytes).expect("write");
    for len in [usize::MAX / 3, usize::MAX] {
        let e = std::panic::catch_unwind(|| {
            lodac_data::ReplayBuffer::load(&path, obs, act, usize::MAX, len, 0)
        })
        .expect("the reader panicked on a huge transition count")
        .expect_err("huge count");
        names_it(e);
    }
}

/// A 2-transition buffer of 3 features and 2 actions, saved to `dir/name`.
fn saved_buffer(dir: &Path, name: &str) -> (PathBuf, lodac_data::ReplayBuffer) {
    let path = dir.join(name);
    let mut b = lodac_data::ReplayBuffer::new(3, 2, 2);
    b.push(&[1.0, 2.0, 3.0], &[0.5, -0.5], 1.0, &[2.0, 3.0, 4.0], false);
    b.push(&[2.0, 3.0, 4.0], &[0.25, 0.0], -1.0, &[0.0, 0.0, 0.0], true);
    b.save(&path).expect("save");
    (path, b)
}

/// An action size near `usize::MAX` whose row size `2 * obs + action + 2` wraps to the file's own
/// row size made the size check pass and the reader then ask for `len * action` floats (a panic in
/// a debug build, an allocation of the wrapped size in a release one). Found by review while the
/// `latent_buffer` fuzz target was written; the size is now computed with checked arithmetic.
#[test]
fn a_buffer_action_size_that_wraps_the_row_size_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (path, _) = saved_buffer(dir.path(), "synthetic-000002.f32");
    // 2 transitions of 2 * 3 + 2 + 2 = 10 floats: 80 bytes. With an action size of 2^64 - 2,
    // `action + 2` wrapped to 0, so 2 transitions of obs 5 gave the same 80 bytes; with 2^64 - 1 it
    // wrapped to 1, and 4 transitions of obs 2 did.
    for (obs, act, n) in [(5, usize::MAX - 1, 2), (2, usize::MAX, 4)] {
        let e =
            std::panic::catch_unwind(|| lodac_data::ReplayBuffer::load(&path, obs, act, n, n, 0))
                .expect("the reader panicked on an action size that wraps the row size")
                .expect_err("wrapping action size");
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData, "{e}");
        assert!(
            e.to_string().contains("synthetic-000002.f32") && e.to_string().contains("2^64"),
            "{e}"
        );
    }
}

/// A position other than the count in a buffer that is not full is a corrupt state (until the ring
/// is full, `push` keeps the next slot at the count); a full one may be at any slot. A missing file
/// is an error naming it.
#[test]
fn a_buffer_position_that_does_not_fit_its_count_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (path, b) = saved_buffer(dir.path(), "synthetic-000003.f32");
    for pos in [0, 1] {
        let full = lodac_data::ReplayBuffer::load(&path, 3, 2, 2, 2, pos).expect("a full ring");
        assert_eq!((full.rows(), full.position()), (b.rows(), pos));
    }
    assert!(lodac_data::ReplayBuffer::load(&path, 3, 2, 3, 2, 2).is_ok());
    for pos in [0, 1] {
        let e = lodac_data::ReplayBuffer::load(&path, 3, 2, 3, 2, pos).expect_err("position");
        assert!(
            e.to_string().contains("synthetic-000003.f32")
                && e.to_string().contains(&format!("position {pos}")),
            "{e}"
        );
    }
    let missing = dir.path().join("synthetic-000009.f32");
    let e = lodac_data::ReplayBuffer::load(&missing, 3, 2, 3, 2, 2).expect_err("missing");
    assert!(e.to_string().contains("synthetic-000009.f32"), "{e}");
}

/// `latent/b_latent.json` and `latent/b_latent.f32` as a resumed agent run reads them
/// (`ReplayBuffer::load_with_geometry`): the round trip, and a geometry that is not JSON, lacks a
/// field, has other sizes than the model's, or claims more transitions than the file holds (up to
/// `usize::MAX`, nothing allocated for them): each an error naming the file at fault.
#[test]
fn a_bad_latent_geometry_is_an_error_naming_its_file() {
    use lodac_data::{LatentGeometry, ReplayBuffer};
    let dir = tempfile::tempdir().expect("tempdir");
    let (file, b) = saved_buffer(dir.path(), "b_latent.f32");
    let meta = dir.path().join("b_latent.json");
    let geometry = LatentGeometry {
        transitions: 2,
        feat_dim: 3,
        action_dim: 2,
    };
    geometry.write(&meta).expect("write");
    // The format of the file lodac-algos wrote before the type moved here.
    assert_eq!(
        fs::read_to_string(&meta).expect("read"),
        "{\n  \"transitions\": 2,\n  \"feat_dim\": 3,\n  \"action_dim\": 2\n}"
    );
    assert_eq!(LatentGeometry::read(&meta).expect("read"), geometry);
    let loaded = ReplayBuffer::load_with_geometry(&meta, &file, 3, 2).expect("load");
    assert_eq!((loaded.rows(), loaded.position()), (b.rows(), 0));

    let fails = |json: &str, feat: usize, act: usize, names: &str| {
        fs::write(&meta, json).expect("write");
        let e =
            std::panic::catch_unwind(|| ReplayBuffer::load_with_geometry(&meta, &file, feat, act))
                .expect("the reader panicked")
                .expect_err(json);
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData, "{e}");
        assert!(e.to_string().contains(names), "{json}: {e}");
    };
    fails("", 3, 2, "b_latent.json");
    fails("[2, 3]", 3, 2, "b_latent.json");
    fails(
        r#"{"transitions": "2", "feat_dim": 3, "action_dim": 2}"#,
        3,
        2,
        "b_latent.json",
    );
    fails(
        r#"{"transitions": 2, "feat_dim": 3}"#,
        3,
        2,
        "b_latent.json",
    );
    fails(
        r#"{"transitions": -1, "feat_dim": 3, "action_dim": 2}"#,
        3,
        2,
        "b_latent.json",
    );
    let json = |n: &str, f: &str, a: &str| {
        format!(r#"{{"transitions": {n}, "feat_dim": {f}, "action_dim": {a}}}"#)
    };
    fails(&json("2", "3", "2"), 4, 2, "do not match the world model");
    fails(&json("2", "3", "2"), 3, 1, "b_latent.json");
    fails(&json("3", "3", "2"), 3, 2, "b_latent.f32");
    fails(&json("1", "3", "2"), 3, 2, "b_latent.f32");
    let max = usize::MAX.to_string();
    fails(&json(&max, "3", "2"), 3, 2, "b_latent.f32");
    fails(
        &json(&max, &max, &max),
        usize::MAX,
        usize::MAX,
        "b_latent.f32",
    );
    let missing = dir.path().join("nothing.json");
    let e = ReplayBuffer::load_with_geometry(&missing, &file, 3, 2).expect_err("missing");
    assert!(e.to_string().contains("nothing.json"), "{e}");
}
