//! `cargo xtask bench`: every training step side by side with its PyTorch peer, in one run.
//!
//! For each shape (preset) and step, `lodac bench --spec` writes the step's shapes, then each round
//! times `lodac bench` and `bench/peer/steps.py` on the same SPEC, one after the other, so both
//! sides see the same machine load. The ratio is torch ms / lodac ms: above 1, lodac is faster.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

/// What `cargo xtask bench` was asked for.
struct Options {
    rounds: usize,
    reps: usize,
    shapes: Vec<String>,
    /// Empty: every step `lodac bench --list-steps` prints, in its order.
    steps: Vec<String>,
    eval_run: Option<PathBuf>,
    out: PathBuf,
}

const USAGE: &str = "usage: cargo xtask bench [--rounds N] [--reps N] [--shapes cpu,paper] [--steps world-model,lodac,...] [--eval-run AGENT_RUN] [--out FILE]

Times every training step at each shape with lodac (`lodac bench`) and with its PyTorch peer
(bench/peer/steps.py in .venv-torch, see bench/peer/README.md), alternating the two in each round,
on 2 threads, and prints the table (torch ms / lodac ms: above 1, lodac is faster). With --eval-run,
also times `lodac eval` of that agent run (100 episodes from pixels; one pass gives both rewards). The table is
written to --out (default target/bench/steps.md).";

fn parse(args: &[String]) -> anyhow::Result<Options> {
    let mut o = Options {
        rounds: 2,
        reps: 10,
        shapes: vec!["cpu".into(), "paper".into()],
        steps: Vec::new(),
        eval_run: None,
        out: PathBuf::from("target/bench/steps.md"),
    };
    let mut it = args.iter();
    while let Some(flag) = it.next() {
        let mut value = || {
            it.next()
                .with_context(|| format!("{flag} needs a value\n\n{USAGE}"))
        };
        match flag.as_str() {
            "--rounds" => o.rounds = value()?.parse().context("--rounds")?,
            "--reps" => o.reps = value()?.parse().context("--reps")?,
            "--shapes" => o.shapes = value()?.split(',').map(String::from).collect(),
            "--steps" => o.steps = value()?.split(',').map(String::from).collect(),
            "--eval-run" => o.eval_run = Some(PathBuf::from(value()?)),
            "--out" => o.out = PathBuf::from(value()?),
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => bail!("unknown argument `{other}`\n\n{USAGE}"),
        }
    }
    if o.rounds == 0 || o.reps == 0 {
        bail!("--rounds and --reps must be at least 1");
    }
    Ok(o)
}

/// The median of the last JSON line a timing command printed.
fn median_ms(command: &mut Command) -> anyhow::Result<f64> {
    let out = command
        .output()
        .with_context(|| format!("starting {command:?}"))?;
    if !out.status.success() {
        bail!(
            "{command:?} failed with {}:\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("{command:?} printed no JSON line:\n{stdout}"))?;
    let v: serde_json::Value =
        serde_json::from_str(last).with_context(|| format!("parsing `{last}`"))?;
    v["median_ms"]
        .as_f64()
        .with_context(|| format!("no median_ms in `{last}`"))
}

/// The CPU's model name (`/proc/cpuinfo`), and the logical cores.
fn cpu_name() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    format!("{model}, {cores} logical cores")
}

/// Repetitions of a step at a shape: the paper-shape world model takes tens of seconds a step.
fn reps_for(step: &str, shape: &str, reps: usize) -> (usize, usize) {
    if step == "world-model" && shape == "paper" {
        (reps.min(3), 1)
    } else {
        (reps, 2)
    }
}

/// `cargo xtask bench ARGS`.
pub fn bench(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let o = parse(args)?;
    crate::run(
        Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
            .args([
                "build",
                "--release",
                "--features",
                "mujoco",
                "--bin",
                "lodac",
            ])
            .current_dir(root),
    )?;
    let lodac = root.join("target/release/lodac");
    let known = String::from_utf8(
        Command::new(&lodac)
            .args(["bench", "--list-steps"])
            .output()
            .context("running lodac bench --list-steps")?
            .stdout,
    )?;
    let known: Vec<String> = known.lines().map(String::from).collect();
    let steps = if o.steps.is_empty() {
        known.clone()
    } else {
        o.steps.clone()
    };
    for s in &steps {
        if !known.contains(s) {
            bail!("unknown step `{s}`; the steps are: {}", known.join(", "));
        }
    }
    let python = root.join(".venv-torch/bin/python");
    let peer = root.join("bench/peer/steps.py");
    let have_peer = python.is_file() && peer.is_file();
    if !have_peer {
        eprintln!(
            "no PyTorch peer: {} or {} is missing (bench/peer/README.md installs it); timing lodac alone",
            python.display(),
            peer.display()
        );
    }
    let spec_dir = root.join("target/bench");
    std::fs::create_dir_all(&spec_dir)
        .with_context(|| format!("creating {}", spec_dir.display()))?;

    // (shape, step) -> per-round (torch, lodac) milliseconds.
    let cells: Vec<(String, String)> = o
        .shapes
        .iter()
        .flat_map(|sh| steps.iter().map(move |st| (sh.clone(), st.clone())))
        .collect();
    for (shape, step) in &cells {
        let spec = spec_dir.join(format!("{step}-{shape}.json"));
        crate::run(
            Command::new(&lodac)
                .args(["bench", "--step", step, "--preset", shape, "--spec"])
                .arg(&spec)
                .current_dir(root),
        )?;
    }
    let mut times: Vec<Vec<(Option<f64>, f64)>> = vec![Vec::new(); cells.len()];
    for round in 1..=o.rounds {
        for (i, (shape, step)) in cells.iter().enumerate() {
            let (reps, warmup) = reps_for(step, shape, o.reps);
            let (reps, warmup) = (reps.to_string(), warmup.to_string());
            let spec = spec_dir.join(format!("{step}-{shape}.json"));
            let torch = if have_peer {
                Some(median_ms(
                    Command::new(&python)
                        .arg(&peer)
                        .arg(&spec)
                        .args(["--reps", &reps, "--warmup", &warmup])
                        .current_dir(root),
                )?)
            } else {
                None
            };
            let ours = median_ms(
                Command::new(&lodac)
                    .args(["bench", "--step", step, "--preset", shape, "-q"])
                    .args(["--reps", &reps, "--warmup", &warmup])
                    .env("RAYON_NUM_THREADS", "2")
                    .current_dir(root),
            )?;
            eprintln!(
                "round {round}: {step} at {shape}: lodac {ours:.1} ms{}",
                torch.map_or(String::new(), |t| format!(
                    ", torch {t:.1} ms, ratio {:.2}",
                    t / ours
                ))
            );
            times[i].push((torch, ours));
        }
    }

    let mut table = String::new();
    writeln!(
        table,
        "`cargo xtask bench` on {} ({} rounds, median of {} steps each, {} for the paper-shape \
         world model; PyTorch {}, 2 threads). Ratio = torch ms / lodac ms, above 1 means lodac is \
         faster.\n",
        cpu_name(),
        o.rounds,
        o.reps,
        reps_for("world-model", "paper", o.reps).0,
        if have_peer { "peer" } else { "not installed" },
    )?;
    writeln!(table, "| step | shape | PyTorch ms | lodac ms | ratio |")?;
    writeln!(table, "|---|---|---|---|---|")?;
    let join = |v: Vec<String>| v.join(" / ");
    for ((shape, step), t) in cells.iter().zip(&times) {
        let torch = join(
            t.iter()
                .map(|(a, _)| a.map_or("-".into(), |x| format!("{x:.1}")))
                .collect(),
        );
        let ours = join(t.iter().map(|(_, b)| format!("{b:.1}")).collect());
        let ratio = join(
            t.iter()
                .map(|(a, b)| a.map_or("-".into(), |x| format!("{:.2}", x / b)))
                .collect(),
        );
        writeln!(table, "| {step} | {shape} | {torch} | {ours} | {ratio} |")?;
    }
    if let Some(run) = &o.eval_run {
        let t0 = std::time::Instant::now();
        crate::run(
            Command::new(&lodac)
                .args(["eval", "--no-gif", "-q", "--episodes", "100", "--run"])
                .arg(run)
                .current_dir(root),
        )?;
        writeln!(
            table,
            "\n`lodac eval --run {}` (100 episodes from pixels, one pass for the deterministic and the stochastic reward): {:.1} s",
            run.display(),
            t0.elapsed().as_secs_f64()
        )?;
    }
    print!("{table}");
    let out = root.join(&o.out);
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&out, &table).with_context(|| format!("writing {}", out.display()))?;
    eprintln!("table written to {}", out.display());
    Ok(())
}
