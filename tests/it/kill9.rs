//! kill -9 anywhere (issue #18): a `debug` pipeline with all five agents is SIGKILLed at random
//! moments and at moments it writes a file, rerun after each kill, and finally run to its end. Every
//! `metrics.csv` and `metrics.jsonl` (their wall-clock values aside), every `returns.csv`, every evaluation
//! report, every checkpoint and buffer file, the dataset and the printed results table must then
//! equal an uninterrupted run's, byte for byte, and no temporary file may be left behind.
//!
//! CI runs one trial of 3 kills. `scripts/kill9.sh` runs the campaign: `LODAC_KILL9_TRIALS` trials
//! (default 1) of `LODAC_KILL9_KILLS` kills each (default 3), with `LODAC_KILL9_SEED` choosing the
//! moments (default 0); every kill is printed (`--nocapture`).

use crate::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use lodac_core::SeedTree;
use rand::RngExt;
use rand::rngs::ChaCha8Rng;

const ALGOS: &str = "lodac,lodac-neutral,lompo,combo,lodac-o";

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}={v} is not a number"))
        })
        .unwrap_or(default)
}

/// What a campaign kills: a `debug` pipeline with all five agents, or an experiment runner over a
/// small grid (two seeds, two algorithms: cells that share stages, and the report).
#[derive(Clone, Copy, Debug)]
enum Target {
    Pipeline,
    Experiment,
}

impl Target {
    /// The command that runs (or resumes) the whole target with its stages under `runs_dir`.
    fn command(self, runs_dir: &Path) -> Command {
        match self {
            Target::Pipeline => pipeline(runs_dir),
            Target::Experiment => experiment(runs_dir, "run"),
        }
    }

    /// What the finished target prints as its results: the pipeline's table, or the experiment's
    /// report (made by `experiment report`; its files are compared too).
    fn results(self, runs_dir: &Path, out: &std::process::Output) -> String {
        match self {
            Target::Pipeline => results_table(out),
            Target::Experiment => {
                let report = experiment(runs_dir, "report")
                    .output()
                    .expect("run lodac experiment report");
                assert!(report.status.success(), "{}", common::stderr(&report));
                common::stdout(&report).replace(&runs_dir.display().to_string(), "RUNS")
            }
        }
    }

    /// `(metrics.csv, returns.csv)` files the uninterrupted run must have: every training stage logs,
    /// every agent is evaluated on both rewards.
    fn expected_files(self) -> (usize, usize) {
        match self {
            Target::Pipeline => (7, 10),
            Target::Experiment => (6, 8),
        }
    }
}

/// `lodac experiment SUBCOMMAND` on a grid of point_mass_risky's `mixed` data, stochastic reward,
/// LODAC and LOMPO, seeds 0 and 1 (4 cells; each seed's dataset and world model shared by its two
/// agents), `debug` preset, with its stages under `runs_dir` (the grid file is written beside it).
fn experiment(runs_dir: &Path, subcommand: &str) -> Command {
    let grid = runs_dir.with_extension("grid.toml");
    if !grid.is_file() {
        std::fs::write(
            &grid,
            format!(
                "[experiment]\nname = \"kill9\"\ntask = \"point_mass_risky\"\ndatasets = [\"mixed\"]\n\
                 rewards = [\"stochastic\"]\nalgos = [\"lodac\", \"lompo\"]\nseeds = [0, 1]\n\
                 preset = \"debug\"\neval_episodes = 3\nset = [\"run.runs_dir={}\"]\n",
                runs_dir.display()
            ),
        )
        .expect("write the grid file");
    }
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lodac"));
    cmd.args(["--quiet", "experiment", subcommand])
        .arg(&grid)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    cmd
}

fn pipeline(runs_dir: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lodac"));
    let runs = format!("run.runs_dir={}", runs_dir.display());
    cmd.args(common::args(
        "pipeline --task point_mass_risky --dataset medium --preset debug --quiet",
        &[("--algo", ALGOS), ("--set", &runs)],
    ))
    .current_dir(env!("CARGO_MANIFEST_DIR"))
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    cmd
}

/// The results table of a finished pipeline's standard output.
fn results_table(out: &std::process::Output) -> String {
    let text = common::stdout(out);
    match text.find("results") {
        Some(i) => text[i..].to_string(),
        None => panic!(
            "no results table:\n{text}\nstderr:\n{}",
            common::stderr(out)
        ),
    }
}

/// Every file under `root`, by path relative to it.
fn files(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            match entry.file_type() {
                Ok(t) if t.is_dir() => stack.push(path),
                Ok(_) => out.push(path.strip_prefix(root).expect("under root").to_path_buf()),
                Err(_) => {}
            }
        }
    }
    out.sort();
    out
}

/// An atomic write's temporary sibling (`lodac_core::fs::atomic_write`: `.{name}.{pid}.tmp`).
fn is_temporary(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(lodac_core::fs::is_temporary_name)
}

/// The temporaries under `root`: a writer killed before its rename left each one.
fn temporaries(root: &Path) -> Vec<PathBuf> {
    files(root)
        .into_iter()
        .filter(|p| is_temporary(p))
        .collect()
}

/// What a killed writer leaves under `root`: the temporaries, and the files in unfinished dataset
/// folders (`.partial-`). A finished run must have none.
fn unfinished(root: &Path) -> Vec<PathBuf> {
    files(root)
        .into_iter()
        .filter(|p| is_temporary(p) || in_partial_dataset(p))
        .collect()
}

/// Whether `path` lies in a dataset's unfinished `{dest}.partial-{pid}` folder (the loader's own
/// test of a folder, `lodac_data::is_partial`, on each folder above it).
fn in_partial_dataset(path: &Path) -> bool {
    path.ancestors().skip(1).any(lodac_data::is_partial)
}

/// The files the comparison reads, by relative path: what a later stage, a resume or a user reads.
/// Logs with only wall-clock content (`run.json`) or no text form (event files, images) are left out.
/// Each is put in a canonical form first ([`canonical`]).
fn compared(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    files(root)
        .into_iter()
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            !is_temporary(p)
                && (matches!(
                    name,
                    "metrics.csv"
                        | "metrics.jsonl"
                        | "returns.csv"
                        | "report.json"
                        | "manifest.json"
                        | "policies.json"
                        | "b_latent.json"
                        | "done.json"
                        | "tables.md"
                        | "tables.tex"
                        | "aggregates.csv"
                        | "cells.csv"
                ) || matches!(ext, "safetensors" | "f32" | "npz")
                    || p.components().any(|c| c.as_os_str() == "episodes"))
        })
        .map(|p| {
            let bytes = std::fs::read(root.join(&p)).expect("read a compared file");
            let bytes = canonical(&p, bytes, root);
            (p, bytes)
        })
        .collect()
}

/// What must be equal in a file, whatever the process and folder that wrote it:
/// - `metrics.csv`: without its throughput columns ([`without_wall_clock`]);
/// - `metrics.jsonl`: each line's step, tag and value, without the wall time and throughput tags
///   ([`jsonl_without_wall_clock`]);
/// - a checkpoint (`.safetensors`): every float tensor's name, dtype, shape and bytes, and the metadata
///   but for `param_ids`. burn numbers parameters per process, so the ids, and the Adam moment blobs
///   (`U8` tensors) keyed by them, differ between any two processes; the blobs' names are compared,
///   and their contents show in the metrics of the updates after each resume; the runs folder's path
///   in the stored configuration is replaced;
/// - JSON: with the runs folder's path replaced, and without `behaviour_checkpoint` (a SHA-256 of
///   the policy checkpoint's bytes, which hold those ids).
fn canonical(path: &Path, bytes: Vec<u8>, root: &Path) -> Vec<u8> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if name == "metrics.csv" {
        return without_wall_clock(&bytes);
    }
    if name == "metrics.jsonl" {
        return jsonl_without_wall_clock(&bytes, path);
    }
    if name.ends_with(".safetensors") {
        return safetensors_content(&bytes, path, root);
    }
    if name.ends_with(".json") {
        let text = String::from_utf8_lossy(&bytes).replace(&root.display().to_string(), "RUNS");
        let mut value: serde_json::Value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()));
        drop_key(&mut value, "behaviour_checkpoint");
        return value.to_string().into_bytes();
    }
    bytes
}

fn drop_key(value: &mut serde_json::Value, key: &str) {
    match value {
        serde_json::Value::Object(map) => {
            map.remove(key);
            map.values_mut().for_each(|v| drop_key(v, key));
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(|v| drop_key(v, key)),
        _ => {}
    }
}

fn not_safetensors<T>(path: &Path) -> T {
    panic!("{} is not a safetensors file", path.display())
}

/// A safetensors file as comparable bytes (see [`canonical`]): `u64` header length, JSON header,
/// data.
fn safetensors_content(bytes: &[u8], path: &Path, root: &Path) -> Vec<u8> {
    let len = u64::from_le_bytes(
        bytes
            .get(..8)
            .unwrap_or_else(|| not_safetensors(path))
            .try_into()
            .expect("8 bytes"),
    );
    let header_end = 8 + usize::try_from(len).expect("header length");
    let header: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(
        bytes
            .get(8..header_end)
            .unwrap_or_else(|| not_safetensors(path)),
    )
    .unwrap_or_else(|_| not_safetensors(path));
    let data = &bytes[header_end..];
    let mut out = Vec::new();
    for (name, entry) in &header {
        if name == "__metadata__" {
            let mut meta = entry.clone();
            if let Some(m) = meta.as_object_mut() {
                m.remove("param_ids");
            }
            let meta = meta
                .to_string()
                .replace(&root.display().to_string(), "RUNS");
            out.extend(meta.into_bytes());
            continue;
        }
        let dtype = &entry["dtype"];
        if dtype == "U8" {
            out.extend(format!("{name} {dtype}\n").into_bytes());
        } else {
            let shape = &entry["shape"];
            out.extend(format!("{name} {dtype} {shape}\n").into_bytes());
            let offsets = entry["data_offsets"]
                .as_array()
                .unwrap_or_else(|| not_safetensors(path));
            let at =
                |i: usize| offsets[i].as_u64().unwrap_or_else(|| not_safetensors(path)) as usize;
            out.extend_from_slice(
                data.get(at(0)..at(1))
                    .unwrap_or_else(|| not_safetensors(path)),
            );
        }
    }
    out
}

/// `metrics.csv` without its throughput columns (`speed/*_per_sec`, the only wall-clock values in
/// it).
fn without_wall_clock(csv: &[u8]) -> Vec<u8> {
    let text = String::from_utf8_lossy(csv);
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return Vec::new();
    };
    let keep: Vec<bool> = header
        .split(',')
        .map(|c| !c.ends_with("_per_sec"))
        .collect();
    let pick = |line: &str| -> String {
        line.split(',')
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(v, _)| v)
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut out = pick(header);
    for line in lines {
        out.push('\n');
        out.push_str(&pick(line));
    }
    out.into_bytes()
}

/// `metrics.jsonl` as `step tag value` lines, without the wall time and the throughput tags.
fn jsonl_without_wall_clock(jsonl: &[u8], path: &Path) -> Vec<u8> {
    let mut out = String::new();
    for line in String::from_utf8_lossy(jsonl).lines() {
        let v: serde_json::Value = serde_json::from_str(line)
            .unwrap_or_else(|e| panic!("{}: a line is not JSON ({e}): {line}", path.display()));
        let tag = v["tag"].as_str().unwrap_or("");
        if tag.ends_with("_per_sec") {
            continue;
        }
        out.push_str(&format!("{} {tag} {}\n", v["step"], v["value"]));
    }
    out.into_bytes()
}

/// The listing with sizes: did an attempt change anything on disk?
fn footprint(root: &Path) -> Vec<(PathBuf, u64)> {
    files(root)
        .into_iter()
        .map(|p| {
            let len = std::fs::metadata(root.join(&p)).map_or(0, |m| m.len());
            (p, len)
        })
        .collect()
}

/// How one attempt ended.
enum Ending {
    /// Killed after a random delay (seconds).
    AtRandom(f64),
    /// Killed when a temporary file was seen (its path).
    AtWrite(PathBuf),
    /// It finished by itself.
    Finished(std::process::Output),
}

fn kill(mut child: Child) {
    child.kill().expect("SIGKILL the pipeline");
    child.wait().expect("reap the pipeline");
}

/// The writes a write-kill waits for, one drawn per kill: a checkpoint, a latent or replay buffer, a
/// dataset episode, an evaluation's returns or report, or any file (after a random number of others).
/// If the attempt makes no such write (its stage is done), the random delay ends it.
const WRITE_TARGETS: [&str; 7] = [
    ".safetensors.",
    ".f32.",
    ".npz.",
    ".returns.csv.",
    ".report.json.",
    DATASET_TARGET,
    "",
];

/// The write target "while a dataset is generated": any file (an episode, or its temporary) in a
/// dataset's unfinished `{dest}.partial-{pid}` folder, which a killed generation leaves behind and
/// the next one must remove. An episode's own write lasts a few milliseconds, so `.npz.` alone
/// rarely lands (no campaign before session 23 landed one).
const DATASET_TARGET: &str = ".partial-";

/// Run one attempt; kill it after `delay` or, if `at_write` is set, when a new temporary file whose
/// name contains its pattern appears, after `skip` others (whichever comes first).
fn attempt(
    target: Target,
    runs: &Path,
    delay: Duration,
    at_write: Option<(&str, usize)>,
) -> Ending {
    let mut child = target.command(runs).spawn().expect("spawn lodac");
    let started = Instant::now();
    let mut seen = std::collections::HashSet::new();
    loop {
        if child.try_wait().expect("poll the pipeline").is_some() {
            return Ending::Finished(child.wait_with_output().expect("output"));
        }
        if let Some((pattern, skip)) = at_write {
            // The dataset target: any file in a `.partial-` folder; the others: a temporary
            // whose name holds the pattern.
            let candidates: Vec<PathBuf> = if pattern == DATASET_TARGET {
                files(runs)
                    .into_iter()
                    .filter(|p| in_partial_dataset(p))
                    .collect()
            } else {
                temporaries(runs)
                    .into_iter()
                    .filter(|p| {
                        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
                        name.contains(pattern)
                    })
                    .collect()
            };
            for p in candidates {
                if seen.insert(p.clone()) && seen.len() > skip {
                    kill(child);
                    return Ending::AtWrite(p);
                }
            }
        }
        if started.elapsed() >= delay {
            kill(child);
            return Ending::AtRandom(started.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// One trial: up to `kills` SIGKILLs, then a run to the end; returns the comparable files, the
/// table, how many kills landed and how many of them left a temporary file behind (killed mid-write).
fn interrupted_run(
    target: Target,
    runs: &Path,
    kills: u64,
    reference_secs: f64,
    aim_at_dataset: bool,
    rng: &mut ChaCha8Rng,
) -> (BTreeMap<PathBuf, Vec<u8>>, String, u64, u64) {
    let mut done = 0;
    let mut mid_write = 0;
    // The delays are drawn so that `kills` of them cover about the uninterrupted run; after an
    // attempt that changed nothing on disk (killed before its first checkpoint) the scale doubles,
    // so every trial ends.
    let mut scale = (1.5 * reference_secs / kills.max(1) as f64).max(0.5);
    let mut attempts = 0;
    while done < kills {
        attempts += 1;
        assert!(
            attempts <= 10 * kills + 10,
            "{attempts} attempts for {kills} kills"
        );
        let before = footprint(runs);
        let delay = Duration::from_secs_f64(scale * rng.random_range(0.1..1.0));
        // Every other trial (the first, so CI's one trial too) aims its first kill into the
        // dataset's generation (after 0-7 of its files), which a random delay rarely hits: it is a
        // short stage early in the run.
        let at_write = if done == 0 && aim_at_dataset {
            Some((DATASET_TARGET, rng.random_range(0..8usize)))
        } else {
            (done % 2 == 1).then(|| {
                let pattern = WRITE_TARGETS[rng.random_range(0..WRITE_TARGETS.len())];
                let skip = if pattern.is_empty() {
                    rng.random_range(0..12usize)
                } else {
                    0
                };
                (pattern, skip)
            })
        };
        let ending = attempt(target, runs, delay, at_write);
        let left = unfinished(runs).len();
        match ending {
            Ending::Finished(out) => {
                assert!(
                    out.status.success(),
                    "a rerun after {done} kills failed:\n{}",
                    common::stderr(&out)
                );
                eprintln!("kill9: the run finished before kill {}", done + 1);
                break;
            }
            Ending::AtRandom(secs) => {
                eprintln!(
                    "kill9: kill {} at {secs:.2} s{}",
                    done + 1,
                    if left > 0 { ", mid-write" } else { "" }
                )
            }
            Ending::AtWrite(path) => eprintln!(
                "kill9: kill {} while writing {}{}",
                done + 1,
                path.display(),
                if left > 0 {
                    " (its unfinished file stayed)"
                } else {
                    ""
                }
            ),
        }
        done += 1;
        mid_write += u64::from(left > 0);
        if footprint(runs) == before {
            scale *= 2.0;
        }
    }
    let out = target.command(runs).output().expect("run lodac");
    assert!(
        out.status.success(),
        "the final rerun after {done} kills failed:\n{}",
        common::stderr(&out)
    );
    let results = target.results(runs, &out);
    let leftovers = unfinished(runs);
    assert!(
        leftovers.is_empty(),
        "temporary files (or unfinished dataset folders) left after the runs finished: {leftovers:?}"
    );
    // A trial whose last delays outlast the remaining work lands fewer kills; it still compares.
    assert!(done >= 1, "no kill landed before the run finished");
    (compared(runs), results, done, mid_write)
}

#[test]
fn a_pipeline_killed_anywhere_and_rerun_equals_an_uninterrupted_one() {
    campaign(Target::Pipeline);
}

#[test]
fn an_experiment_runner_killed_anywhere_and_rerun_equals_an_uninterrupted_one() {
    campaign(Target::Experiment);
}

/// `LODAC_KILL9_TRIALS` trials of `LODAC_KILL9_KILLS` kills of `target`, each compared with an
/// uninterrupted run.
fn campaign(target: Target) {
    let trials = env_or("LODAC_KILL9_TRIALS", 1);
    let kills = env_or("LODAC_KILL9_KILLS", 3);
    let seed = env_or("LODAC_KILL9_SEED", 0);
    let tmp = tempfile::tempdir().expect("tempdir");
    let reference_dir = tmp.path().join("reference");
    let started = Instant::now();
    let out = target.command(&reference_dir).output().expect("run lodac");
    assert!(out.status.success(), "{}", common::stderr(&out));
    let reference_secs = started.elapsed().as_secs_f64();
    let reference_table = target.results(&reference_dir, &out);
    let reference = compared(&reference_dir);
    let (metrics, returns) = target.expected_files();
    assert!(
        reference
            .keys()
            .filter(|p| p.ends_with("metrics.csv"))
            .count()
            >= metrics
            && reference
                .keys()
                .filter(|p| p.ends_with("returns.csv"))
                .count()
                == returns,
        "the reference run lacks files: {:?}",
        reference.keys().collect::<Vec<_>>()
    );
    let mut rng = SeedTree::new(seed).child("kill9").rng();
    let (mut identical, mut killed, mut mid_write) = (0, 0, 0);
    for trial in 0..trials {
        let runs = tmp.path().join(format!("trial-{trial}"));
        let (got, table, landed, mid) = interrupted_run(
            target,
            &runs,
            kills,
            reference_secs,
            trial % 2 == 0,
            &mut rng,
        );
        (killed, mid_write) = (killed + landed, mid_write + mid);
        let differ: Vec<&PathBuf> = reference
            .keys()
            .chain(got.keys())
            .filter(|p| reference.get(*p) != got.get(*p))
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        let first_difference = |p: &PathBuf| -> String {
            let (a, b) = (reference.get(p), got.get(p));
            let (Some(a), Some(b)) = (a, b) else {
                return format!("{}: in one run only", p.display());
            };
            let (a, b) = (String::from_utf8_lossy(a), String::from_utf8_lossy(b));
            match a.lines().zip(b.lines()).find(|(x, y)| x != y) {
                Some((x, y)) => {
                    format!("{}:\n  uninterrupted {x}\n  interrupted   {y}", p.display())
                }
                None => format!("{}: binary, or one is a prefix of the other", p.display()),
            }
        };
        assert!(
            differ.is_empty(),
            "trial {trial}: files differ from the uninterrupted run's:\n{}",
            differ
                .iter()
                .map(|p| first_difference(p))
                .collect::<Vec<_>>()
                .join("\n")
        );
        assert_eq!(table, reference_table, "trial {trial}: the results table");
        identical += 1;
        std::fs::remove_dir_all(&runs).ok();
    }
    eprintln!(
        "kill9 {target:?}: {identical}/{trials} identical; {killed} kills ({mid_write} mid-write), {} files compared per run, reference {reference_secs:.1} s",
        reference.len()
    );
}
