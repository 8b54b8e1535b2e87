//! Project automation, run as `cargo xtask <task>`:
//! - `setup`: create `./.venv` with the Python packages the tests read files back with (python/requirements.txt);
//! - `ci`: run exactly what CI runs (`.ci/run`: setup, fmt check, clippy, the README's test command).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

fn main() -> anyhow::Result<()> {
    let task = std::env::args().nth(1).unwrap_or_default();
    let root = workspace_root();
    match task.as_str() {
        "setup" => setup(&root),
        "ci" => run(Command::new("bash")
            .arg(root.join(".ci/run"))
            .current_dir(&root)),
        _ => {
            eprintln!(
                "usage: cargo xtask <task>\n\ntasks:\n  setup   create .venv with python/requirements.txt (needed by the tests)\n  ci      run .ci/run: setup, cargo fmt --check, clippy -D warnings, the test suite"
            );
            if task.is_empty() || task == "help" || task == "--help" {
                Ok(())
            } else {
                bail!("unknown task `{task}`")
            }
        }
    }
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn run(command: &mut Command) -> anyhow::Result<()> {
    let status = command
        .status()
        .with_context(|| format!("starting {command:?}"))?;
    if !status.success() {
        bail!("{command:?} failed with {status}");
    }
    Ok(())
}

/// Create or update `.venv` so that it holds exactly the pinned packages, then check they import.
fn setup(root: &Path) -> anyhow::Result<()> {
    let venv = root.join(".venv");
    let python = venv.join("bin/python");
    if !python.exists() {
        let host = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
        eprintln!("creating {} with {host}", venv.display());
        run(Command::new(&host).args(["-m", "venv"]).arg(&venv))?;
    }
    let requirements = root.join("python/requirements.txt");
    run(Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(&requirements))?;
    run(Command::new(&python).args([
        "-c",
        "import numpy, scipy, tensorboard; from tensorboard.backend.event_processing import event_accumulator",
    ]))?;
    eprintln!("python environment ready: {}", python.display());
    Ok(())
}
