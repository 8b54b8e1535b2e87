//! Helpers shared by the end-to-end tests: run the real `lodac` binary and read its output.

#![allow(dead_code)] // each test file uses a subset

use std::process::{Command, Output};

/// Run `lodac` with `args` from the repository root.
pub fn lodac(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lodac"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run lodac")
}

/// Standard output as text.
pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Assert the command succeeded (showing its stderr otherwise) and return its output.
pub fn ok(out: Output) -> Output {
    assert!(out.status.success(), "{}", stderr(&out));
    out
}
