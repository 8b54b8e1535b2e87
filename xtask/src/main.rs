//! Project automation, run as `cargo xtask <task>`:
//! - `setup`: create `./.venv` with the Python packages the tests read files back with (python/requirements.txt),
//!   then run `setup-mujoco`, and `setup-slurm` where it can (as root with apt-get);
//! - `setup-mujoco`: put the pinned MuJoCo shared library (from the PyPI wheel `mujoco==3.17.0`) into
//!   `third_party/mujoco/lib`, where `.cargo/config.toml` points the `mujoco` feature's build at it;
//! - `parity`: create `.venv-parity` (dm_control, scripts/parity/requirements.txt), build `lodac` with
//!   `--features mujoco` and compare `walker_walk` with dm_control step by step (scripts/parity/walker_parity.py);
//! - `setup-slurm`: install Slurm and munge from Debian's packages (slurmctld, slurmd, slurm-client, munge;
//!   as root), for the test that runs `lodac experiment submit --slurm` on a one-node cluster (tests/it/slurm.rs);
//! - `bench`: every training step beside its PyTorch peer (`lodac bench`, `bench/peer/steps.py`), the
//!   table of torch ms / lodac ms (`cargo xtask bench --help`);
//! - `lint`: `cargo fmt --check`, `cargo clippy --workspace --all-targets --features mujoco -D warnings`
//!   and `cargo doc --no-deps --workspace` with rustdoc warnings as errors (run before pushing; CI checks
//!   formatting only, as clippy's separate build of every crate doubled CI's compile time);
//! - `ci`: run exactly what CI runs (`.ci/run`: setup, fmt check, the README's test command).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

mod bench;

fn main() -> anyhow::Result<()> {
    let task = std::env::args().nth(1).unwrap_or_default();
    let root = workspace_root();
    match task.as_str() {
        "setup" => {
            setup(&root)?;
            setup_mujoco(&root)?;
            setup_slurm_where_possible()
        }
        "setup-mujoco" => setup_mujoco(&root),
        "setup-slurm" => setup_slurm(),
        "parity" => parity(&root, std::env::args().skip(2).collect()),
        "bench" => bench::bench(&root, &std::env::args().skip(2).collect::<Vec<_>>()),
        "lint" => {
            run(Command::new("cargo")
                .args(["fmt", "--all", "--", "--check"])
                .current_dir(&root))?;
            run(Command::new("cargo")
                .args([
                    "clippy",
                    "--workspace",
                    "--all-targets",
                    "--features",
                    "mujoco",
                    "--",
                    "-D",
                    "warnings",
                ])
                .current_dir(&root))?;
            // Broken and private intra-doc links, which clippy does not see.
            run(Command::new("cargo")
                .args(["doc", "--no-deps", "--workspace", "--features", "mujoco"])
                .env("RUSTDOCFLAGS", "-D warnings")
                .current_dir(&root))
        }
        "ci" => run(Command::new("bash")
            .arg(root.join(".ci/run"))
            .current_dir(&root)),
        _ => {
            eprintln!(
                "usage: cargo xtask <task>\n\ntasks:\n  setup         create .venv with python/requirements.txt (needed by the tests), then setup-mujoco, and setup-slurm as root\n  setup-mujoco  put the pinned MuJoCo 3.17.0 library into third_party/mujoco/lib (for --features mujoco)\n  setup-slurm   install Slurm and munge from Debian's packages (root; for tests/it/slurm.rs)\n  parity        compare walker_walk with dm_control (creates .venv-parity; extra arguments go to the script)\n  bench         every training step beside its PyTorch peer, torch ms / lodac ms (--help for options)\n  lint          cargo fmt --check, cargo clippy -D warnings and cargo doc -D warnings (before pushing)\n  ci            run .ci/run: setup, cargo fmt --check, the test suite"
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
    let python = venv_with(root, ".venv", &root.join("python/requirements.txt"))?;
    run(Command::new(&python).args([
        "-c",
        "import numpy, scipy, tensorboard; from tensorboard.backend.event_processing import event_accumulator",
    ]))?;
    eprintln!("python environment ready: {}", python.display());
    Ok(())
}

/// Slurm's controller, node daemon and clients, and munge (its authentication), from Debian's
/// packages, unless they are installed already. The services are not started here: the test starts a
/// cluster of its own.
fn setup_slurm() -> anyhow::Result<()> {
    let have = |bin: &str| {
        ["/usr/sbin", "/usr/bin", "/sbin"]
            .iter()
            .any(|d| Path::new(d).join(bin).is_file())
    };
    if ["slurmctld", "slurmd", "sbatch", "munged"]
        .iter()
        .all(|b| have(b))
    {
        eprintln!("slurm and munge are installed");
        return Ok(());
    }
    let packages = ["slurmctld", "slurmd", "slurm-client", "munge"];
    let mut install = Command::new("apt-get");
    install
        .args(["install", "-y", "--no-install-recommends"])
        .args(packages)
        .env("DEBIAN_FRONTEND", "noninteractive");
    match install.status() {
        Ok(s) if s.success() => {}
        // A machine whose package lists are stale or empty: refresh them once.
        Ok(_) => {
            run(Command::new("apt-get").arg("update"))?;
            run(&mut install)?;
        }
        Err(e) => bail!(
            "setup-slurm needs Debian's apt-get (as root) to install {}: {e}",
            packages.join(", ")
        ),
    }
    eprintln!("slurm and munge installed");
    Ok(())
}

/// `setup-slurm` as root on a machine with apt-get; elsewhere a note on what the Slurm test needs.
fn setup_slurm_where_possible() -> anyhow::Result<()> {
    let root_user = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    let apt = Path::new("/usr/bin/apt-get").is_file();
    if root_user && apt {
        return setup_slurm();
    }
    eprintln!(
        "note: tests/it/slurm.rs needs Slurm and munge (`cargo xtask setup-slurm`, as root on Debian); without \
         them set LODAC_SKIP_SLURM_TEST=1 to skip that one test"
    );
    Ok(())
}

/// The MuJoCo release that `mujoco-rs` 7.x binds (its version is `7.x+mj-3.17.0`).
const MUJOCO_VERSION: &str = "3.17.0";
/// The wheel `pip download` is pinned to (any Python can fetch it: the tags are given explicitly), and its
/// sha256 as published on PyPI for `mujoco==3.17.0`.
const MUJOCO_WHEEL: &str =
    "mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl";
const MUJOCO_WHEEL_SHA256: &str =
    "d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874";
/// sha256 of `mujoco/libmujoco.so.3.17.0` inside that wheel.
const MUJOCO_SO_SHA256: &str = "23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad";

/// A Python interpreter that has pip: the project's `.venv` if it exists, else `$PYTHON` or `python3`.
fn python_with_pip(root: &Path) -> String {
    let venv = root.join(".venv/bin/python");
    if venv.exists() {
        return venv.display().to_string();
    }
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".into())
}

/// The sha256 of a file, computed with Python's hashlib (xtask has no hashing crate, and Python is needed
/// for pip anyway).
fn sha256(python: &str, path: &Path) -> anyhow::Result<String> {
    let out = Command::new(python)
        .args([
            "-c",
            "import hashlib, sys; print(hashlib.sha256(open(sys.argv[1], 'rb').read()).hexdigest())",
        ])
        .arg(path)
        .output()
        .with_context(|| format!("starting {python} to hash {}", path.display()))?;
    if !out.status.success() {
        bail!(
            "hashing {} failed: {}",
            path.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// `third_party/mujoco/lib/libmujoco.so.3.17.0` (+ the `libmujoco.so` link the linker looks for), taken from
/// the pinned PyPI wheel with pip and checked against pinned hashes. Idempotent: a verified library is kept.
///
/// `.cargo/config.toml` sets `MUJOCO_DYNAMIC_LINK_DIR` to that folder (mujoco-rs's build script links
/// `-lmujoco` from it) and `LD_LIBRARY_PATH` for what cargo runs (tests, benches, `cargo run`).
fn setup_mujoco(root: &Path) -> anyhow::Result<()> {
    if !(cfg!(target_os = "linux") && cfg!(target_arch = "x86_64")) {
        bail!(
            "setup-mujoco supports linux x86_64 only (the pinned wheel); elsewhere point \
             MUJOCO_DYNAMIC_LINK_DIR at a MuJoCo {MUJOCO_VERSION} lib/ folder yourself"
        );
    }
    let python = python_with_pip(root);
    let base = root.join("third_party/mujoco");
    let lib = base.join("lib");
    let so_name = format!("libmujoco.so.{MUJOCO_VERSION}");
    let so = lib.join(&so_name);
    let link = lib.join("libmujoco.so");
    if so.is_file() && sha256(&python, &so)? == MUJOCO_SO_SHA256 && link.exists() {
        eprintln!("MuJoCo {MUJOCO_VERSION} already set up: {}", so.display());
        return Ok(());
    }
    let download = base.join("download");
    std::fs::create_dir_all(&download)
        .with_context(|| format!("creating {}", download.display()))?;
    let wheel = download.join(MUJOCO_WHEEL);
    if !(wheel.is_file() && sha256(&python, &wheel)? == MUJOCO_WHEEL_SHA256) {
        eprintln!("downloading mujoco=={MUJOCO_VERSION} with {python} -m pip");
        run(Command::new(&python)
            .args([
                "-m",
                "pip",
                "download",
                "--quiet",
                "--disable-pip-version-check",
                "--no-deps",
                "--only-binary=:all:",
                "--python-version",
                "3.11",
                "--implementation",
                "cp",
                "--abi",
                "cp311",
                "--platform",
                "manylinux_2_28_x86_64",
                "--dest",
            ])
            .arg(&download)
            .arg(format!("mujoco=={MUJOCO_VERSION}")))?;
    }
    if !wheel.is_file() {
        bail!(
            "pip did not produce {} (is PyPI reachable?)",
            wheel.display()
        );
    }
    let got = sha256(&python, &wheel)?;
    if got != MUJOCO_WHEEL_SHA256 {
        bail!(
            "{} has sha256 {got}, expected {MUJOCO_WHEEL_SHA256}: refusing to use it",
            wheel.display()
        );
    }
    std::fs::create_dir_all(&lib).with_context(|| format!("creating {}", lib.display()))?;
    // Only the C library: mujoco-rs ships pre-generated bindings, so no headers are needed.
    run(Command::new(&python)
        .args([
            "-c",
            "import sys, zipfile\n\
             with zipfile.ZipFile(sys.argv[1]) as z, open(sys.argv[3], 'wb') as out:\n\
             \x20   out.write(z.read(sys.argv[2]))",
        ])
        .arg(&wheel)
        .arg(format!("mujoco/{so_name}"))
        .arg(&so))?;
    let got = sha256(&python, &so)?;
    if got != MUJOCO_SO_SHA256 {
        bail!(
            "{} has sha256 {got}, expected {MUJOCO_SO_SHA256}",
            so.display()
        );
    }
    if link.symlink_metadata().is_ok() {
        std::fs::remove_file(&link).with_context(|| format!("removing {}", link.display()))?;
    }
    std::os::unix::fs::symlink(&so_name, &link)
        .with_context(|| format!("linking {} -> {so_name}", link.display()))?;
    eprintln!(
        "MuJoCo {MUJOCO_VERSION} ready: {} (build with `--features mujoco`)",
        so.display()
    );
    Ok(())
}

/// `cargo xtask parity [ARGS]`: `.venv-parity` with scripts/parity/requirements.txt, a `--features mujoco`
/// build of `lodac`, then scripts/parity/walker_parity.py with ARGS.
fn parity(root: &Path, args: Vec<String>) -> anyhow::Result<()> {
    setup_mujoco(root)?;
    let python = venv_with(
        root,
        ".venv-parity",
        &root.join("scripts/parity/requirements.txt"),
    )?;
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    run(Command::new(cargo)
        .args(["build", "--features", "mujoco", "--bin", "lodac"])
        .current_dir(root))?;
    run(Command::new(&python)
        .arg(root.join("scripts/parity/walker_parity.py"))
        .arg("--lodac")
        .arg(root.join("target/debug/lodac"))
        .args(args)
        .current_dir(root))
}

/// Create `root/name` as a virtual environment if it is missing (with `$PYTHON` or `python3`), install the
/// pinned `requirements` into it, and return its interpreter.
fn venv_with(root: &Path, name: &str, requirements: &Path) -> anyhow::Result<PathBuf> {
    let venv = root.join(name);
    let python = venv.join("bin/python");
    if !python.exists() {
        let host = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
        eprintln!("creating {} with {host}", venv.display());
        run(Command::new(&host).args(["-m", "venv"]).arg(&venv))?;
    }
    run(Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(requirements))?;
    Ok(python)
}
