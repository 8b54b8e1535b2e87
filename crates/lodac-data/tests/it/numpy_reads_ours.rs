//! Rust writes a dataset; numpy (`tests/fixtures/check_ours.py`) reads it and checks keys, dtypes,
//! shapes and values. The interpreter is `$LODAC_PYTHON` or `<workspace>/.venv/bin/python`; if neither
//! exists the test fails (never skips) and says to run `cargo xtask setup`.

use crate::common;

use std::path::PathBuf;
use std::process::Command;

use lodac_data::{Compression, DatasetKind, DatasetWriter, Manifest, Seeds};

fn write_and_check(compression: Compression) {
    let (n, len, h, a, s) = (3, 9, 16, 2, 4);
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("ds");
    let mut writer = DatasetWriter::create(&dest)
        .expect("create")
        .with_compression(compression);
    let episodes: Vec<_> = (0..n)
        .map(|e| common::episode(e, len, h, a, s, true, e % 2 == 1))
        .collect();
    for ep in &episodes {
        writer.push(ep).expect("push");
    }
    let manifest = Manifest::describe("synthetic", DatasetKind::Other, Seeds::default(), &episodes)
        .expect("manifest");
    writer.finish(&manifest).expect("finish");

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/check_ours.py");
    let out =
        Command::new(lodac_core::python::project_python("numpy").unwrap_or_else(|e| panic!("{e}")))
            .arg(&script)
            .arg(&dest)
            .args([n, len, h, a, s].map(|v| v.to_string()))
            .output()
            .expect("run python (set LODAC_PYTHON or run `cargo xtask setup`)");
    assert!(
        out.status.success(),
        "numpy check failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // And Rust reads back exactly what it wrote.
    let ds = lodac_data::Dataset::load(&dest).expect("load");
    assert_eq!(ds.episodes(), &episodes[..]);
    assert_eq!(ds.manifest(), Some(&manifest));
}

#[test]
fn numpy_reads_deflated_episodes() {
    write_and_check(Compression::Deflate(6));
}

#[test]
fn numpy_reads_stored_episodes() {
    write_and_check(Compression::Stored);
}
