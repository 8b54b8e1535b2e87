//! The project's Python, for the tests that read lodac's files back with the reference readers (numpy,
//! TensorBoard, safetensors) and for the scripts that produced golden values.
//!
//! It is `$LODAC_PYTHON` if set, else `<workspace>/.venv/bin/python`, which `cargo xtask setup` creates with
//! the pinned packages of `python/requirements.txt`. A test that needs it fails (never skips) when it is
//! missing, with the message of [`project_python`]'s error.

use std::path::{Path, PathBuf};

/// The workspace root (two levels above this crate's manifest).
pub fn workspace_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest
        .ancestors()
        .nth(2)
        .map_or_else(|| manifest.to_path_buf(), Path::to_path_buf)
}

/// The interpreter to run reference readers with; `needs` names the packages the caller uses, for the
/// error message.
pub fn project_python(needs: &str) -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("LODAC_PYTHON") {
        let p = PathBuf::from(p);
        return if p.exists() {
            Ok(p)
        } else {
            Err(format!(
                "LODAC_PYTHON={} does not exist: unset it to use the project's .venv (`cargo xtask setup`), \
                 or point it at a Python with {needs}",
                p.display()
            ))
        };
    }
    let venv = workspace_root().join(".venv/bin/python");
    if venv.exists() {
        Ok(venv)
    } else {
        Err(format!(
            "no Python with {needs}: {} is missing and LODAC_PYTHON is not set; run `cargo xtask setup` \
             (it creates .venv with python/requirements.txt)",
            venv.display()
        ))
    }
}
