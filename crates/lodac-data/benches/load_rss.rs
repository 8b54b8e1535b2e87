//! Load time and memory of a synthetic dataset at paper scale: writes `LODAC_BENCH_TRANSITIONS`
//! (default 100,000) transitions of 64x64x3 frames in 501-row episodes (V-D4RL's length) to a temporary
//! folder, loads it, and prints one JSON line with write and load seconds, raw bytes, and the process's
//! RSS after loading and its peak (VmHWM). The target is RSS under 1.5 GiB for the 1.23 GB of frames.
//!
//! `cargo bench -p lodac-data --bench load_rss` (a plain binary, not a timed test).

use std::time::Instant;

use lodac_data::{Dataset, DatasetKind, DatasetWriter, Episode, Manifest, Seeds};

fn status_kib(field: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(field))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

fn main() {
    // `cargo bench` passes `--bench`; nothing to parse.
    let transitions: usize = std::env::var("LODAC_BENCH_TRANSITIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let (h, a, s, len) = (64usize, 6usize, 24usize, 501usize);
    let n_episodes = transitions.div_ceil(len - 1);
    let tmp = tempfile::tempdir().expect("tempdir");
    let dest = tmp.path().join("bench_ds");

    let started = Instant::now();
    let mut writer = DatasetWriter::create(&dest).expect("create");
    let mut returns_src = Vec::new();
    for e in 0..n_episodes {
        // A moving gradient plus a little per-pixel structure: compresses like rendered frames.
        let frame = |t: usize| -> Vec<u8> {
            (0..h * h * 3)
                .map(|i| {
                    ((i / 3 % h + t + e) as u8)
                        ^ (((i.wrapping_mul(2654435761usize)) >> 13) as u8 & 7)
                })
                .collect()
        };
        let state = vec![0.25f32; s];
        let mut ep = Episode::start(h, h, a, &frame(0), Some(&state), None);
        for t in 1..len {
            ep.push(
                &[0.1; 6],
                (t % 3) as f32,
                &frame(t),
                Some(&state),
                None,
                false,
                t == len - 1,
            );
        }
        writer.push(&ep).expect("write episode");
        // Keep only a 2-row copy for the manifest's statistics (memory stays one episode).
        let mut small = Episode::start(h, h, a, &frame(0), Some(&state), None);
        small.push(
            &[0.1; 6],
            ep.episode_return() as f32,
            &frame(1),
            Some(&state),
            None,
            false,
            true,
        );
        returns_src.push(small);
    }
    let mut manifest =
        Manifest::describe("bench", DatasetKind::Other, Seeds::default(), &returns_src)
            .expect("manifest");
    manifest.transitions = writer.transitions();
    writer.finish(&manifest).expect("finish");
    let write_s = started.elapsed().as_secs_f64();
    let disk: u64 = std::fs::read_dir(&dest)
        .expect("ls")
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();

    let rss_before = status_kib("VmRSS:");
    let started = Instant::now();
    let ds = Dataset::load(&dest).expect("load");
    let load_s = started.elapsed().as_secs_f64();
    let rss_after = status_kib("VmRSS:");
    let hwm = status_kib("VmHWM:");
    let raw = ds.memory_bytes();
    println!(
        "{{\"transitions\": {}, \"episodes\": {}, \"raw_bytes\": {raw}, \"disk_bytes\": {disk}, \"write_s\": {write_s:.2}, \"load_s\": {load_s:.2}, \"rss_before_kib\": {rss_before}, \"rss_after_kib\": {rss_after}, \"peak_rss_kib\": {hwm}, \"rss_over_raw\": {:.3}}}",
        ds.num_transitions(),
        ds.num_episodes(),
        (rss_after as f64 * 1024.0) / raw as f64,
    );
    let limit = 1.5 * 1024.0 * 1024.0 * 1024.0;
    if transitions >= 100_000 && hwm as f64 * 1024.0 > limit {
        eprintln!("peak RSS {hwm} KiB is over the 1.5 GiB target");
        std::process::exit(1);
    }
}
