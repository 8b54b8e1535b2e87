//! Run directories: one folder per run holding everything needed to understand and redo it.
//!
//! Layout of `runs/<name>/`:
//! - `config.toml`: the fully resolved configuration (every key, not just the overrides);
//! - `command.txt`: the command line that started the run (one line per start; resumes append);
//! - `run.json`: lodac version, git commit and dirty flag of the binary's build, host, CPU model and
//!   its SIMD level ([`cpu_simd_level`]), start time;
//! - `seeds.json`: the master seed and every seed-tree stream the run used;
//! - `metrics.csv`, `metrics.jsonl`, `events.out.tfevents.*`: metrics (see [`crate::Metrics`]);
//! - `checkpoints/`: checkpoints written atomically by the stages.
//!
//! A non-empty run directory is never reused silently: [`Reuse::Resume`] continues it (its stored
//! `config.toml` must match the new one, except for the keys the stage names as extendable, such as
//! its number of updates, so that a finished run can be trained further), [`Reuse::Force`] wipes it (only if it is a lodac run directory),
//! otherwise opening it is an error. A lock file (`.lock`, an OS advisory lock held for the life of the
//! [`RunDir`]) stops two processes from writing one run.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use lodac_core::SeedTree;
use lodac_core::config::Renamed;
use lodac_core::fs::atomic_write;

/// What to do when the run directory already holds files.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reuse {
    /// Refuse (the default): the user must pick `--resume` or `--force`.
    Refuse,
    /// Continue the run in place.
    Resume,
    /// Delete the old run and start again.
    Force,
}

/// Facts about the binary recorded in `run.json`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BuildInfo {
    /// The lodac version.
    pub version: String,
    /// Git commit the binary was built from, if known.
    pub git_commit: Option<String>,
    /// Whether the working tree had uncommitted changes at build time, if known.
    pub git_dirty: Option<bool>,
}

/// Errors of run-directory handling; each names the folder.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    /// The folder holds files and neither resume nor force was asked for.
    #[error(
        "run directory {0} already holds a run: pass --resume to continue it or --force to replace it"
    )]
    NotEmpty(PathBuf),
    /// `--force` on a folder that is not a lodac run directory.
    #[error(
        "refusing to --force {0}: it is not empty and has no config.toml, so it is not a lodac run directory"
    )]
    NotARun(PathBuf),
    /// `--resume` of a folder with no run in it.
    #[error("cannot --resume {0}: it has no config.toml (start the run without --resume)")]
    NothingToResume(PathBuf),
    /// `--resume` with a configuration that differs from the stored one.
    #[error(
        "cannot --resume {path}: the configuration differs from its config.toml at {keys}; resume with the same configuration, or use --force to start over"
    )]
    ConfigChanged {
        /// The run directory.
        path: PathBuf,
        /// The differing keys.
        keys: String,
    },
    /// Another process holds the lock.
    #[error(
        "run directory {} is in use by another lodac process{} (lock file {}/.lock)",
        .0.display(),
        .1.map_or(String::new(), |pid| format!(", pid {pid}")),
        .0.display()
    )]
    Locked(PathBuf, Option<u32>),
    /// A file operation failed.
    #[error("run directory {path}: {error}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The error.
        error: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunDirError + '_ {
    move |error| RunDirError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// An open, locked run directory.
#[derive(Debug)]
pub struct RunDir {
    root: PathBuf,
    resumed: bool,
    /// The `extendable` keys this resume changed (sorted), empty for a new run.
    changed: Vec<String>,
    _lock: File,
}

impl RunDir {
    /// Open `root` for a run with the resolved configuration `config_toml`, creating it if needed.
    ///
    /// Writes `config.toml`, `run.json` and appends the command line to `command.txt`. It knows no
    /// renamed keys: a program whose configuration has renamed some opens with
    /// [`open_extendable`](Self::open_extendable), or its old runs no longer resume.
    pub fn open(
        root: &Path,
        reuse: Reuse,
        config_toml: &str,
        command: &str,
        build: &BuildInfo,
    ) -> Result<Self, RunDirError> {
        Self::open_extendable(root, reuse, config_toml, command, build, &[], &[])
    }

    /// [`open`](Self::open), where a resume may change the dotted keys in `extendable` (a stage's
    /// length, e.g. `world_model.steps`: the run continues from its checkpoint to the new length).
    /// An entry ending in `.` (e.g. `lompo.`) allows every key below it: a section the run does not
    /// read.
    /// The stored `config.toml` is then replaced by the new one, and `command.txt` records the
    /// command that extended it. A stored key with an old name in `renamed` is compared as its new
    /// name, so a run made before a key was renamed still resumes.
    pub fn open_extendable(
        root: &Path,
        reuse: Reuse,
        config_toml: &str,
        command: &str,
        build: &BuildInfo,
        extendable: &[&str],
        renamed: &[Renamed],
    ) -> Result<Self, RunDirError> {
        // The lock file and the temporary files of killed atomic writes are not a run: a process
        // killed while writing its first `config.toml` leaves only those, and its rerun starts afresh.
        let has_files = root.is_dir()
            && fs::read_dir(root)
                .map_err(io(root))?
                .any(|e| e.is_ok_and(|e| !is_bookkeeping(&e.file_name())));
        let is_run = root.join("config.toml").is_file();
        if has_files {
            // Another process holds it: say so (a caller may wait) rather than "not empty".
            if let Some(pid) = held_by(root) {
                return Err(RunDirError::Locked(root.to_path_buf(), Some(pid)));
            }
            match reuse {
                Reuse::Refuse => return Err(RunDirError::NotEmpty(root.to_path_buf())),
                Reuse::Force if !is_run => return Err(RunDirError::NotARun(root.to_path_buf())),
                _ => {}
            }
        } else if reuse == Reuse::Resume {
            return Err(RunDirError::NothingToResume(root.to_path_buf()));
        }
        fs::create_dir_all(root).map_err(io(root))?;
        let lock = lock(root)?;
        remove_stale_temporaries(root)?;
        let resumed = has_files && reuse == Reuse::Resume;
        if has_files && reuse == Reuse::Force {
            clear(root)?;
        }
        let mut changed = Vec::new();
        if resumed {
            let stored_path = root.join("config.toml");
            let stored = fs::read_to_string(&stored_path).map_err(io(&stored_path))?;
            let (allowed, keys): (Vec<String>, Vec<String>) =
                differing_keys(&stored, config_toml, renamed)
                    .into_iter()
                    .partition(|k| {
                        extendable
                            .iter()
                            .any(|e| k == e || (e.ends_with('.') && k.starts_with(e)))
                    });
            changed = allowed;
            changed.sort();
            if !keys.is_empty() {
                return Err(RunDirError::ConfigChanged {
                    path: root.to_path_buf(),
                    keys: keys.join(", "),
                });
            }
        }
        let dir = Self {
            root: root.to_path_buf(),
            resumed,
            changed,
            _lock: lock,
        };
        dir.write("config.toml", config_toml)?;
        let simd = cpu_simd_level();
        if resumed && let Some(warning) = cpu_type_change(root, simd) {
            tracing::warn!("{warning}");
        }
        let run = serde_json::json!({
            "version": build.version,
            "git_commit": build.git_commit,
            "git_dirty": build.git_dirty,
            "host": hostname(),
            "cpu": cpu_model(),
            "cpu_simd": simd,
            "started_at_unix": SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0),
            "resumed": resumed,
        });
        dir.write("run.json", format!("{run:#}\n"))?;
        let command_path = dir.root.join("command.txt");
        let mut commands = fs::read_to_string(&command_path).unwrap_or_default();
        commands.push_str(command);
        commands.push('\n');
        dir.write("command.txt", commands)?;
        fs::create_dir_all(dir.checkpoints()).map_err(io(root))?;
        Ok(dir)
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// Whether this open continues an earlier run.
    pub fn resumed(&self) -> bool {
        self.resumed
    }

    /// The keys this resume was allowed to change and did (a longer run, new learning rates), as
    /// dotted names; empty for a new run or an unchanged resume.
    pub fn changed_keys(&self) -> &[String] {
        &self.changed
    }

    /// The checkpoints folder.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// Write a file of the run atomically.
    pub fn write(&self, name: &str, bytes: impl AsRef<[u8]>) -> Result<(), RunDirError> {
        let path = self.root.join(name);
        atomic_write(&path, bytes).map_err(io(&path))
    }

    /// Write `seeds.json`: the master seed and every stream of the tree used so far.
    pub fn write_seeds(&self, seeds: &SeedTree) -> Result<(), RunDirError> {
        let json = serde_json::json!({
            "master": seeds.master(),
            "derivation": "key(child) = SHA-256(key(parent) || len(name) u64 LE || name); rng = ChaCha8Rng::from_seed(key)",
            "streams": seeds.used_streams(),
        });
        self.write("seeds.json", format!("{json:#}\n"))
    }
}

/// The process id written in `root/.lock` while another process holds that lock; `None` when the run
/// directory is free (or has no lock file). A status reader's probe: it takes and drops the lock.
pub fn held_by(root: &Path) -> Option<u32> {
    let path = root.join(".lock");
    let file = OpenOptions::new().read(true).open(&path).ok()?;
    match file.try_lock_shared() {
        Ok(()) => None,
        Err(_) => Some(lock_pid(&path).unwrap_or(0)),
    }
}

/// The process id a lock holder wrote into its lock file.
fn lock_pid(path: &Path) -> Option<u32> {
    fs::read_to_string(path)
        .ok()
        .and_then(|t| t.trim().parse().ok())
}

fn lock(root: &Path) -> Result<File, RunDirError> {
    let path = root.join(".lock");
    let mut file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(io(&path))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(fs::TryLockError::WouldBlock) => {
            return Err(RunDirError::Locked(root.to_path_buf(), lock_pid(&path)));
        }
        Err(fs::TryLockError::Error(error)) => return Err(RunDirError::Io { path, error }),
    }
    file.set_len(0).map_err(io(&path))?;
    writeln!(file, "{}", std::process::id()).map_err(io(&path))?;
    Ok(file)
}

/// `.lock`, or a temporary file of an atomic write (`.{name}.{pid}.tmp`, `lodac_core::fs`).
fn is_bookkeeping(name: &std::ffi::OsStr) -> bool {
    let name = name.to_string_lossy();
    name == ".lock" || lodac_core::fs::is_temporary_name(&name)
}

/// Remove the temporary files that killed writers left in `root` and its subfolders: only the lock
/// holder writes there, and we hold the lock. A subfolder with its own `.lock` (an agent's `eval/`,
/// [`lock_folder`]) belongs to that lock's holder and is left alone.
fn remove_stale_temporaries(root: &Path) -> Result<(), RunDirError> {
    for entry in fs::read_dir(root).map_err(io(root))? {
        let entry = entry.map_err(io(root))?;
        let (name, path) = (entry.file_name(), entry.path());
        if entry.file_type().map_err(io(&path))?.is_dir() {
            if !path.join(".lock").exists() {
                remove_stale_temporaries(&path)?;
            }
        } else if name != ".lock" && is_bookkeeping(&name) {
            fs::remove_file(&path).map_err(io(&path))?;
        }
    }
    Ok(())
}

/// An exclusive lock on a folder that is not a run directory of its own (an agent's `eval/`), held
/// until it is dropped. A second holder gets [`RunDirError::Locked`] with this one's pid.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
}

/// Create `root` if needed, lock it (`root/.lock`), and remove the temporary files that killed
/// writers left below it (a SIGKILL during an evaluation's GIF left `.best.gif.PID.tmp` for good
/// before this lock existed: found by `tests/it/kill9.rs`).
pub fn lock_folder(root: &Path) -> Result<FolderLock, RunDirError> {
    fs::create_dir_all(root).map_err(io(root))?;
    let file = lock(root)?;
    remove_stale_temporaries(root)?;
    Ok(FolderLock { _file: file })
}

/// Remove everything in `root` except the lock file we hold.
fn clear(root: &Path) -> Result<(), RunDirError> {
    for entry in fs::read_dir(root).map_err(io(root))? {
        let entry = entry.map_err(io(root))?;
        if entry.file_name() == ".lock" {
            continue;
        }
        let path = entry.path();
        let result = if entry.file_type().map_err(io(&path))?.is_dir() {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        };
        result.map_err(io(&path))?;
    }
    Ok(())
}

/// Dotted keys whose values differ between two TOML documents (a parse failure counts as "everything"),
/// each key of an old name in `renamed` compared as its new name.
fn differing_keys(a: &str, b: &str, renamed: &[Renamed]) -> Vec<String> {
    fn flatten(prefix: &str, table: &toml::Table, out: &mut Vec<(String, String)>) {
        for (k, v) in table {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => flatten(&key, t, out),
                other => out.push((key, other.to_string())),
            }
        }
    }
    let (Ok(a), Ok(b)) = (a.parse::<toml::Table>(), b.parse::<toml::Table>()) else {
        return vec!["(unreadable config.toml)".into()];
    };
    let (mut fa, mut fb) = (Vec::new(), Vec::new());
    flatten("", &a, &mut fa);
    flatten("", &b, &mut fb);
    let new_name = |(key, value): (String, String)| {
        let key = renamed
            .iter()
            .find(|r| r.old == key)
            .map_or(key, |r| r.new.to_string());
        (key, value)
    };
    let fa: std::collections::BTreeMap<_, _> = fa.into_iter().map(new_name).collect();
    let fb: std::collections::BTreeMap<_, _> = fb.into_iter().map(new_name).collect();
    let mut keys: Vec<String> = fa
        .keys()
        .chain(fb.keys())
        .filter(|k| fa.get(*k) != fb.get(*k))
        .cloned()
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

/// The x86-64 micro-architecture level of this CPU (`x86-64-v4`: AVX-512 F, BW, CD, DQ and VL;
/// `x86-64-v3`: AVX2, FMA, BMI1/2, F16C, LZCNT), or the architecture's name elsewhere. gemm and
/// burn-flex's element-wise kernels pick their code by these levels at run time, and the levels give
/// other last bits, so a run's numbers reproduce only on CPUs of its level
/// (docs/reproducibility.md); `run.json` records it as `cpu_simd`.
pub fn cpu_simd_level() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f")
            && has!("avx512bw")
            && has!("avx512cd")
            && has!("avx512dq")
            && has!("avx512vl")
        {
            return "x86-64-v4";
        }
        if has!("avx2")
            && has!("fma")
            && has!("bmi1")
            && has!("bmi2")
            && has!("f16c")
            && has!("lzcnt")
        {
            return "x86-64-v3";
        }
    }
    std::env::consts::ARCH
}

/// The CPU's model name from `/proc/cpuinfo`, or "unknown".
fn cpu_model() -> String {
    cpuinfo_field("model name").unwrap_or_else(|| "unknown".into())
}

/// The value of the first `name : value` line of `/proc/cpuinfo` (the first CPU's), trimmed.
fn cpuinfo_field(name: &str) -> Option<String> {
    let info = fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines().find_map(|l| {
        let (key, value) = l.split_once(':')?;
        (key.trim() == name).then(|| value.trim().to_string())
    })
}

/// The warning for a resumed run last opened on a CPU of another [`cpu_simd_level`] than `simd`
/// (none for the same level, or a run that did not record one): it goes on, but its numbers will
/// not equal an uninterrupted run's.
fn cpu_type_change(root: &Path, simd: &str) -> Option<String> {
    let before = recorded_cpu_simd(root).filter(|b| b != simd)?;
    Some(format!(
        "{}: last run on a {before} CPU, resumed on a {simd} one: from here its numbers differ in \
         their last bits from a run that stays on one CPU type (docs/reproducibility.md)",
        root.display()
    ))
}

/// The `cpu_simd` of the run's `run.json`, if it has one (runs written before it was recorded do not).
fn recorded_cpu_simd(root: &Path) -> Option<String> {
    let text = fs::read_to_string(root.join("run.json")).ok()?;
    let run: serde_json::Value = serde_json::from_str(&text).ok()?;
    run.get("cpu_simd")?.as_str().map(str::to_string)
}

fn hostname() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .or_else(|_| std::env::var("HOSTNAME"))
        .unwrap_or_else(|_| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build() -> BuildInfo {
        BuildInfo {
            version: "0.0.0".into(),
            git_commit: Some("abc".into()),
            git_dirty: Some(false),
        }
    }

    const CONFIG: &str = "[run]\nseed = 1\n";

    #[test]
    fn creates_layout_and_refuses_reuse() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        let dir = RunDir::open(&root, Reuse::Refuse, CONFIG, "lodac x", &build()).expect("open");
        dir.write_seeds(&SeedTree::new(5)).expect("seeds");
        for name in [
            "config.toml",
            "command.txt",
            "run.json",
            "seeds.json",
            "checkpoints",
        ] {
            assert!(root.join(name).exists(), "{name} missing");
        }
        let run: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(root.join("run.json")).expect("read"))
                .expect("json");
        assert_eq!(run["git_commit"], "abc");
        assert_eq!(run["cpu_simd"], cpu_simd_level());
        assert_eq!(recorded_cpu_simd(&root).as_deref(), Some(cpu_simd_level()));
        assert!(run["cpu"].as_str().is_some_and(|m| !m.is_empty()));
        drop(dir);
        let err = RunDir::open(&root, Reuse::Refuse, CONFIG, "lodac x", &build()).expect_err("no");
        assert!(matches!(err, RunDirError::NotEmpty(_)), "{err}");
        assert!(err.to_string().contains("--resume") && err.to_string().contains("--force"));
    }

    #[test]
    fn a_resume_on_another_cpu_type_is_warned_about_and_one_on_the_same_type_is_not() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path();
        // No run.json yet, or one written before `cpu_simd` was recorded: nothing to compare.
        assert_eq!(cpu_type_change(root, "x86-64-v4"), None);
        fs::write(root.join("run.json"), r#"{"version": "0.1.0"}"#).expect("write");
        assert_eq!(cpu_type_change(root, "x86-64-v4"), None);
        fs::write(root.join("run.json"), r#"{"cpu_simd": "x86-64-v3"}"#).expect("write");
        assert_eq!(cpu_type_change(root, "x86-64-v3"), None);
        let warning = cpu_type_change(root, "x86-64-v4").expect("another level");
        assert!(
            warning.contains("x86-64-v3 CPU, resumed on a x86-64-v4 one"),
            "{warning}"
        );
    }

    #[test]
    fn the_simd_level_agrees_with_the_cpu_flags_the_kernel_reports() {
        // An independent reading of the same facts: Linux's flag list for the first CPU.
        let Some(flags) = cpuinfo_field("flags") else {
            assert_eq!(
                cpu_simd_level(),
                std::env::consts::ARCH,
                "no /proc/cpuinfo flags"
            );
            return;
        };
        let has = |f: &str| flags.split_whitespace().any(|x| x == f);
        let v4 = ["avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"];
        let v3 = ["avx2", "fma", "bmi1", "bmi2", "f16c", "abm"];
        let expected = if v4.iter().all(|f| has(f)) && v3.iter().all(|f| has(f)) {
            "x86-64-v4"
        } else if v3.iter().all(|f| has(f)) {
            "x86-64-v3"
        } else {
            std::env::consts::ARCH
        };
        assert_eq!(cpu_simd_level(), expected, "flags: {flags}");
    }

    #[test]
    fn resume_keeps_files_and_checks_config() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        let dir = RunDir::open(&root, Reuse::Refuse, CONFIG, "first", &build()).expect("open");
        dir.write("checkpoints/step-1", "ckpt").expect("write");
        drop(dir);
        let dir = RunDir::open(&root, Reuse::Resume, CONFIG, "second", &build()).expect("resume");
        assert!(dir.resumed());
        assert!(root.join("checkpoints/step-1").exists());
        let commands = fs::read_to_string(root.join("command.txt")).expect("read");
        assert_eq!(commands, "first\nsecond\n");
        drop(dir);
        let err = RunDir::open(&root, Reuse::Resume, "[run]\nseed = 2\n", "third", &build())
            .expect_err("changed");
        assert!(err.to_string().contains("run.seed"), "{err}");
        let empty = tmp.path().join("empty");
        let err = RunDir::open(&empty, Reuse::Resume, CONFIG, "x", &build()).expect_err("empty");
        assert!(matches!(err, RunDirError::NothingToResume(_)), "{err}");
    }

    #[test]
    fn resume_may_change_only_the_extendable_keys() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        let first = "[run]\nseed = 1\n\n[world_model]\nsteps = 10\nlr = 0.1\n";
        drop(RunDir::open(&root, Reuse::Refuse, first, "first", &build()).expect("open"));
        let longer = first.replace("steps = 10", "steps = 30");
        let extendable = ["world_model.steps"];
        let dir = RunDir::open_extendable(
            &root,
            Reuse::Resume,
            &longer,
            "more",
            &build(),
            &extendable,
            &[],
        )
        .expect("a longer run resumes");
        assert!(dir.resumed());
        // The stored configuration is the new one; the command log keeps both.
        assert_eq!(
            fs::read_to_string(root.join("config.toml")).expect("read"),
            longer
        );
        assert_eq!(
            fs::read_to_string(root.join("command.txt")).expect("read"),
            "first\nmore\n"
        );
        drop(dir);
        // Any other change is still refused, and names only that key.
        let other = longer
            .replace("lr = 0.1", "lr = 0.2")
            .replace("steps = 30", "steps = 40");
        let err = RunDir::open_extendable(
            &root,
            Reuse::Resume,
            &other,
            "x",
            &build(),
            &extendable,
            &[],
        )
        .expect_err("lr changed");
        let msg = err.to_string();
        assert!(
            msg.contains("world_model.lr") && !msg.contains("world_model.steps"),
            "{msg}"
        );
        // A section prefix allows every key below it, and only below it.
        let section = longer.replace(
            "[run]\nseed = 1\n",
            "[run]\nseed = 1\n\n[lompo]\ngamma = 0.9\n",
        );
        let dir = RunDir::open_extendable(
            &root,
            Reuse::Resume,
            &section,
            "section",
            &build(),
            &["lompo.", "world_model.ste"],
            &[],
        )
        .expect("a new key in an allowed section resumes");
        drop(dir);
        let err = RunDir::open_extendable(
            &root,
            Reuse::Resume,
            &longer.replace("steps = 30", "steps = 31"),
            "z",
            &build(),
            &["lompo.", "world_model.ste"],
            &[],
        )
        .expect_err("a prefix without the dot is not a section");
        assert!(err.to_string().contains("world_model.steps"), "{err}");
        // Without the stage's permission, the length is a change like any other.
        let err = RunDir::open(&root, Reuse::Resume, first, "y", &build()).expect_err("plain open");
        assert!(err.to_string().contains("world_model.steps"), "{err}");
    }

    #[test]
    fn a_run_stored_with_an_old_key_name_resumes_under_the_new_name() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        let old = "[lompo]\nreal_batch_size = 32\ngamma = 0.9\n";
        drop(RunDir::open(&root, Reuse::Refuse, old, "first", &build()).expect("open"));
        let new = "[lompo]\nbatch_real = 32\ngamma = 0.9\n";
        let renamed = [Renamed {
            old: "lompo.real_batch_size",
            new: "lompo.batch_real",
        }];
        let dir =
            RunDir::open_extendable(&root, Reuse::Resume, new, "again", &build(), &[], &renamed)
                .expect("the same configuration under the new name resumes");
        assert!(dir.resumed());
        drop(dir);
        // The stored file is now the new one; a changed value is still refused, under its new name.
        let changed = new.replace("32", "64");
        let err =
            RunDir::open_extendable(&root, Reuse::Resume, &changed, "x", &build(), &[], &renamed)
                .expect_err("value changed");
        assert!(err.to_string().contains("lompo.batch_real"), "{err}");
        // Without the rename the two names differ.
        drop(RunDir::open(&root, Reuse::Force, old, "old", &build()).expect("force"));
        let err = RunDir::open(&root, Reuse::Resume, new, "y", &build()).expect_err("no rename");
        assert!(err.to_string().contains("lompo.real_batch_size"), "{err}");
    }

    #[test]
    fn force_replaces_only_run_directories() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        let dir = RunDir::open(&root, Reuse::Refuse, CONFIG, "first", &build()).expect("open");
        dir.write("checkpoints/step-1", "ckpt").expect("write");
        drop(dir);
        let dir = RunDir::open(&root, Reuse::Force, "[run]\nseed = 9\n", "again", &build())
            .expect("force");
        assert!(!dir.resumed());
        assert!(
            !root.join("checkpoints/step-1").exists(),
            "old checkpoint removed"
        );
        assert_eq!(
            fs::read_to_string(root.join("command.txt")).expect("read"),
            "again\n"
        );
        let other = tmp.path().join("not-a-run");
        fs::create_dir_all(&other).expect("mkdir");
        fs::write(other.join("precious.txt"), "keep").expect("write");
        let err = RunDir::open(&other, Reuse::Force, CONFIG, "x", &build()).expect_err("refuse");
        assert!(matches!(err, RunDirError::NotARun(_)), "{err}");
        assert!(other.join("precious.txt").exists());
    }

    #[test]
    fn stale_temporaries_go_from_every_subfolder_but_one_with_its_own_lock() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        drop(RunDir::open(&root, Reuse::Refuse, CONFIG, "x", &build()).expect("open"));
        let (ckpt, eval) = (root.join("checkpoints"), root.join("eval"));
        for dir in [&ckpt, &eval.join("deterministic")] {
            fs::create_dir_all(dir).expect("mkdir");
        }
        fs::write(ckpt.join(".agent.safetensors.4242.tmp"), "half").expect("write");
        let live = eval.join("deterministic/.best.gif.4243.tmp");
        fs::write(&live, "being written").expect("write");
        let eval_lock = lock_folder(&eval).expect("lock eval");
        assert!(
            !live.exists(),
            "lock_folder removes its own stale temporaries"
        );
        fs::write(&live, "being written").expect("write");
        let _dir = RunDir::open(&root, Reuse::Resume, CONFIG, "x", &build()).expect("resume");
        assert!(
            !ckpt.join(".agent.safetensors.4242.tmp").exists(),
            "stale checkpoint temporary"
        );
        assert!(live.exists(), "a folder under its own lock is not touched");
        let err = lock_folder(&eval).expect_err("held");
        assert!(
            matches!(err, RunDirError::Locked(_, Some(pid)) if pid == std::process::id()),
            "{err}"
        );
        drop(eval_lock);
        lock_folder(&eval).expect("free again");
    }

    #[test]
    fn a_writer_killed_before_its_first_config_leaves_a_folder_that_opens_afresh() {
        // Found by `lodac experiment` on Slurm: a task requeued while writing `config.toml` left only
        // `.lock` and the temporary file, and its rerun was refused ("already holds a run").
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        fs::create_dir_all(&root).expect("mkdir");
        fs::write(root.join(".lock"), "1\n").expect("write");
        fs::write(root.join(".config.toml.4242.tmp"), "[run]\nseed =").expect("write");
        let dir = RunDir::open(&root, Reuse::Refuse, CONFIG, "again", &build()).expect("open");
        assert!(!dir.resumed());
        assert!(
            !root.join(".config.toml.4242.tmp").exists(),
            "stale temporary removed"
        );
        assert_eq!(
            fs::read_to_string(root.join("config.toml")).expect("config"),
            CONFIG
        );
    }

    #[test]
    fn held_by_names_the_holder_and_frees_after_drop() {
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path().join("run");
        assert_eq!(held_by(&root), None, "no run directory");
        let run = RunDir::open(&root, Reuse::Refuse, CONFIG, "a", &build()).expect("open");
        assert_eq!(held_by(&root), Some(std::process::id()));
        drop(run);
        assert_eq!(held_by(&root), None);
    }

    #[test]
    fn lock_stops_a_second_writer() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let root = tmp.path().join("r");
        let _held = RunDir::open(&root, Reuse::Refuse, CONFIG, "a", &build()).expect("open");
        let err = RunDir::open(&root, Reuse::Resume, CONFIG, "b", &build()).expect_err("locked");
        assert!(
            matches!(err, RunDirError::Locked(_, Some(pid)) if pid == std::process::id()),
            "{err}"
        );
        assert!(
            err.to_string()
                .contains(&format!("pid {}", std::process::id())),
            "{err}"
        );
    }
}
