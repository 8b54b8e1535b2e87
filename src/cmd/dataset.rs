//! `lodac dataset inspect | validate`: look at an offline dataset and check it.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Subcommand;
use lodac_data::{Dataset, Inspection, inspect, validate};
use lodac_eval::plot::{Marker, histogram_png, write_png};

/// `lodac dataset ...`
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Summarise a dataset folder (ours or a V-D4RL 64 px folder): counts, return statistics (mean,
    /// CVaR_0.7, min, max), fraction of rewards above r_bar, and PNG histograms and a contact sheet.
    Inspect {
        /// The dataset folder (npz episodes, optionally manifest.json).
        dir: PathBuf,
        /// Where to write `reward_histogram.png`, `return_histogram.png` and `frames.png`
        /// (default: `<dir>-inspect` next to the dataset, so the dataset itself is never modified).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Histogram bins.
        #[arg(long, default_value_t = 40)]
        bins: usize,
        /// Threshold of the stochastic reward to report the fraction above (default: the manifest's).
        #[arg(long)]
        r_bar: Option<f32>,
    },
    /// Run every check on a dataset folder (keys, dtypes, shapes, lengths, flags, finite values, the
    /// manifest's counts and penalties); exits non-zero naming the first problem.
    Validate {
        /// The dataset folder.
        dir: PathBuf,
    },
}

/// Run a `dataset` subcommand.
pub fn run(command: DatasetCommand) -> anyhow::Result<()> {
    match command {
        DatasetCommand::Inspect {
            dir,
            out,
            bins,
            r_bar,
        } => {
            let dataset = Dataset::load(&dir)?;
            let summary = inspect(&dataset, bins, r_bar)?;
            print!("{}", describe(&dir, &summary));
            let out = out.unwrap_or_else(|| sibling(&dir, "inspect"));
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            draw(&dataset, &summary, &out)?;
            println!("plots: {}", out.display());
        }
        DatasetCommand::Validate { dir } => {
            let v = validate(&dir)?;
            println!(
                "{}: ok ({} episodes, {} transitions, manifest {}, {} other entries ignored)",
                dir.display(),
                v.episodes,
                v.transitions,
                if v.manifest { "checked" } else { "absent" },
                v.ignored
            );
        }
    }
    Ok(())
}

fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let name = dir
        .file_name()
        .map_or("dataset".into(), |n| n.to_string_lossy().into_owned());
    dir.with_file_name(format!("{name}-{suffix}"))
}

fn describe(dir: &Path, s: &Inspection) -> String {
    let mut out = format!(
        "{}\n  episodes {}  transitions {}  episode rows {}..{}\n  return  mean {:.3}  CVaR_0.7 {:.3}  min {:.3}  max {:.3}  std {:.3}\n",
        dir.display(),
        s.episodes,
        s.transitions,
        s.min_len,
        s.max_len,
        s.returns.mean,
        s.returns.cvar_0_7,
        s.returns.min,
        s.returns.max,
        s.returns.std
    );
    if let Some(c) = &s.returns_clean {
        out.push_str(&format!(
            "  clean return  mean {:.3}  CVaR_0.7 {:.3}\n",
            c.mean, c.cvar_0_7
        ));
    }
    if let (Some(r_bar), Some(f)) = (s.r_bar, s.fraction_above_r_bar) {
        out.push_str(&format!(
            "  r_bar {r_bar:.4}: {:.1}% of transitions above\n",
            100.0 * f
        ));
    }
    if let Some(p) = s.fraction_penalised {
        out.push_str(&format!("  penalised transitions {:.2}%\n", 100.0 * p));
    }
    out
}

fn draw(dataset: &Dataset, s: &Inspection, out: &Path) -> anyhow::Result<()> {
    let mut reward_markers = Vec::new();
    if let Some(r_bar) = s.r_bar {
        reward_markers.push(Marker {
            label: "r_bar".into(),
            x: f64::from(r_bar),
        });
    }
    let h = &s.reward_histogram;
    histogram_png(
        &out.join("reward_histogram.png"),
        "per-transition reward",
        "reward",
        &h.edges,
        &h.counts,
        &reward_markers,
    )?;
    let h = &s.return_histogram;
    let markers = [
        Marker {
            label: "mean".into(),
            x: s.returns.mean,
        },
        Marker {
            label: "CVaR_0.7".into(),
            x: s.returns.cvar_0_7,
        },
    ];
    histogram_png(
        &out.join("return_histogram.png"),
        "episode return",
        "return",
        &h.edges,
        &h.counts,
        &markers,
    )?;
    // A contact sheet: 10 frames evenly spaced over each of the first 4 episodes, one row per episode.
    let (height, width) = dataset.image_size();
    let rows: Vec<_> = dataset.episodes().iter().take(4).collect();
    let cols = 10;
    let (sheet_w, sheet_h) = (cols * width, rows.len() * height);
    let mut sheet = vec![255u8; sheet_w * sheet_h * 3];
    for (r, episode) in rows.iter().enumerate() {
        for c in 0..cols {
            let t = c * (episode.len() - 1) / (cols - 1).max(1);
            let frame = episode.frame(t);
            for y in 0..height {
                let src = &frame[y * width * 3..(y + 1) * width * 3];
                let dst = ((r * height + y) * sheet_w + c * width) * 3;
                sheet[dst..dst + width * 3].copy_from_slice(src);
            }
        }
    }
    write_png(
        &out.join("frames.png"),
        sheet_w as u32,
        sheet_h as u32,
        &sheet,
    )?;
    Ok(())
}
