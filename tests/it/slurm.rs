//! `lodac experiment submit --slurm` on a real Slurm cluster: a one-node cluster on localhost (munge,
//! slurmctld, slurmd from Debian's packages, `cargo xtask setup-slurm`) runs `experiments/smoke.toml`
//! as job arrays; one agent task is requeued while it runs; the report must be bit-identical to
//! `lodac experiment run` on the same file.
//!
//! Needs root (the cluster's daemons run as root) and the packages; without them the test fails and
//! says how to install them, unless `LODAC_SKIP_SLURM_TEST=1` asks to skip it.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{lodac, ok, stderr};

/// `name` on PATH or in the sbin folders.
fn find(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/sbin", "/usr/bin"].map(PathBuf::from))
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

fn tool(name: &str) -> PathBuf {
    find(name).unwrap_or_else(|| panic!("{name} not found"))
}

/// A free TCP port on localhost (a race with other programs is possible but harmless here).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Run a Slurm client command with this cluster's configuration; its stdout.
fn client(conf: &Path, name: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(tool(name))
        .args(args)
        .env("SLURM_CONF", conf)
        .output()
        .unwrap_or_else(|e| panic!("running {name}: {e}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

/// A one-node cluster whose daemons are this test's children; stopped (jobs cancelled) on drop.
struct Cluster {
    conf: PathBuf,
    daemons: Vec<Child>,
}

impl Cluster {
    fn start(dir: &Path) -> Self {
        // munge: the daemon of the Debian package, started once per machine.
        let munge_ok = || {
            Command::new(tool("munge"))
                .arg("-n")
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        if !munge_ok() {
            std::fs::create_dir_all("/run/munge").expect("mkdir /run/munge");
            let status = Command::new(tool("munged"))
                .arg("--force")
                .status()
                .expect("start munged");
            assert!(status.success(), "munged failed to start");
            let started = Instant::now();
            while !munge_ok() {
                assert!(
                    started.elapsed() < Duration::from_secs(10),
                    "munge does not answer"
                );
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        let host = String::from_utf8(
            Command::new("hostname")
                .arg("-s")
                .output()
                .expect("hostname")
                .stdout,
        )
        .expect("utf-8")
        .trim()
        .to_string();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        for sub in ["state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(sub)).expect("mkdir");
        }
        let d = dir.display();
        let conf = dir.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=lodactest\nSlurmctldHost={host}(127.0.0.1)\nSlurmctldPort={}\nSlurmdPort={}\n\
                 AuthType=auth/munge\nSlurmUser=root\nSlurmdUser=root\nStateSaveLocation={d}/state\n\
                 SlurmdSpoolDir={d}/spool\nSlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
                 SlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSelectType=select/cons_tres\n\
                 SelectTypeParameters=CR_CPU\nSchedulerType=sched/backfill\nReturnToService=2\nMpiDefault=none\n\
                 JobCompType=jobcomp/none\nAccountingStorageType=accounting_storage/none\n\
                 JobAcctGatherType=jobacct_gather/none\nSwitchType=switch/none\n\
                 NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=1000 State=UNKNOWN\n\
                 PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
                free_port(),
                free_port()
            ),
        )
        .expect("write slurm.conf");
        let spawn = |name: &str, args: &[&str]| {
            Command::new(tool(name))
                .args(args)
                .arg("-f")
                .arg(&conf)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap_or_else(|e| panic!("starting {name}: {e}"))
        };
        let daemons = vec![
            spawn("slurmctld", &["-D", "-c"]),
            spawn("slurmd", &["-D", "-N", &host]),
        ];
        let cluster = Self { conf, daemons };
        let started = Instant::now();
        loop {
            let (_, out) = client(&cluster.conf, "sinfo", &["-h", "-o", "%t"]);
            if out.trim() == "idle" {
                break;
            }
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "the cluster did not come up (sinfo: {out}); logs in {d}/log"
            );
            std::thread::sleep(Duration::from_millis(300));
        }
        cluster
    }

    fn jobs(&self) -> Vec<(String, String, String)> {
        let (_, out) = client(&self.conf, "squeue", &["-h", "-o", "%i %T %j"]);
        out.lines()
            .filter_map(|l| {
                let mut w = l.split_whitespace();
                Some((w.next()?.into(), w.next()?.into(), w.next()?.into()))
            })
            .collect()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = client(&self.conf, "scancel", &["--user=root"]);
        std::thread::sleep(Duration::from_millis(500));
        for d in &mut self.daemons {
            let _ = d.kill();
            let _ = d.wait();
        }
    }
}

/// A copy of `experiments/smoke.toml` in `dir` whose runs go to `dir/runs`, on its `mixed` dataset
/// alone: 4 cells (2 seeds x 2 algorithms) with shared dataset and world-model stages are as much of a
/// test of the scheduler as the file's 8, at half the time (the grid runs twice: locally and on Slurm).
fn smoke_copy(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/experiments/smoke.toml"
    ))
    .expect("experiments/smoke.toml");
    let runs = format!("set = [\"run.runs_dir={}\"]\n", dir.join("runs").display());
    let datasets = "datasets = [\"mixed\", \"random\"]\n";
    assert!(
        text.contains(datasets),
        "experiments/smoke.toml changed its datasets line"
    );
    let file = dir.join("smoke.toml");
    std::fs::write(
        &file,
        text.replacen("[experiment]\n", &format!("[experiment]\n{runs}"), 1)
            .replacen(datasets, "datasets = [\"mixed\"]\n", 1),
    )
    .expect("write");
    file
}

const REPORT_FILES: [&str; 7] = [
    "tables.md",
    "tables.tex",
    "cells.csv",
    "aggregates.csv",
    "report.json",
    "iqm.png",
    "returns.png",
];

#[test]
fn smoke_grid_on_slurm_with_a_requeued_task_reports_as_the_local_run() {
    if std::env::var_os("LODAC_SKIP_SLURM_TEST").is_some() {
        eprintln!("slurm test skipped: LODAC_SKIP_SLURM_TEST is set");
        return;
    }
    let missing: Vec<&str> = [
        "munge",
        "munged",
        "slurmctld",
        "slurmd",
        "sbatch",
        "squeue",
        "scontrol",
    ]
    .into_iter()
    .filter(|t| find(t).is_none())
    .collect();
    assert!(
        missing.is_empty(),
        "this test needs Slurm and munge ({} missing): `cargo xtask setup-slurm` installs them \
         (Debian, as root); set LODAC_SKIP_SLURM_TEST=1 to skip it",
        missing.join(", ")
    );
    let tmp = tempfile::tempdir().expect("tempdir");

    // The local run.
    let local = tmp.path().join("local");
    std::fs::create_dir_all(&local).expect("mkdir");
    let local_file = smoke_copy(&local);
    let local_arg = local_file.to_str().expect("utf-8");
    ok(lodac(&["-q", "experiment", "run", local_arg]));
    ok(lodac(&["-q", "experiment", "report", local_arg]));

    // The same file on Slurm.
    let cluster = Cluster::start(&tmp.path().join("cluster"));
    let remote = tmp.path().join("slurm");
    std::fs::create_dir_all(&remote).expect("mkdir");
    let remote_file = smoke_copy(&remote);
    let remote_arg = remote_file.to_str().expect("utf-8");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lodac"))
        .args(["experiment", "submit", remote_arg, "--slurm"])
        .env("SLURM_CONF", &cluster.conf)
        .output()
        .expect("run lodac");
    assert!(out.status.success(), "{}", stderr(&out));

    // Requeue one agent task while it runs (Slurm kills it and queues it again), and start it again
    // at once instead of after Slurm's requeue delay.
    let started = Instant::now();
    let requeued = loop {
        assert!(
            started.elapsed() < Duration::from_secs(180),
            "no agent task was seen running: {:?}",
            cluster.jobs()
        );
        let running = cluster.jobs().into_iter().find(|(id, state, name)| {
            state == "RUNNING" && name.ends_with("-agent") && id.contains('_')
        });
        if let Some((id, _, _)) = running
            && client(&cluster.conf, "scontrol", &["requeue", &id]).0
        {
            break id;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let started = Instant::now();
    loop {
        let jobs = cluster.jobs();
        if jobs.is_empty() {
            break;
        }
        if jobs
            .iter()
            .any(|(id, state, _)| id == &requeued && state == "PENDING")
        {
            let _ = client(
                &cluster.conf,
                "scontrol",
                &["update", &format!("JobId={requeued}"), "StartTime=now"],
            );
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "the jobs did not finish: {jobs:?}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let status = common::stdout(&ok(lodac(&["experiment", "status", remote_arg])));
    assert!(status.contains("4 done"), "{status}");
    // The requeued task's log (appended over its attempts) ends with its stage finished.
    let index = requeued.split('_').nth(1).expect("an array index");
    let log = std::fs::read_to_string(remote.join(format!(
        "runs/experiments/smoke/slurm/logs/lodac-smoke-agent-{index}.out"
    )))
    .expect("the requeued task's log");
    assert!(log.contains("[pipeline] agent"), "{log}");
    eprintln!(
        "requeued {requeued}; its agent stage started {} time(s)",
        log.matches("[pipeline] agent").count()
    );

    ok(lodac(&["-q", "experiment", "report", remote_arg]));
    for f in REPORT_FILES {
        let a = std::fs::read(local.join("runs/experiments/smoke/report").join(f))
            .expect("local report");
        let b = std::fs::read(remote.join("runs/experiments/smoke/report").join(f))
            .expect("slurm report");
        assert!(a == b, "{f} differs between the local run and Slurm");
    }
}
