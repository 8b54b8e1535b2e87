//! [`Metrics`]: the one handle training code logs through, fanning out to every sink of a run folder.
//!
//! Why one handle: call sites should say *what* to log (`metrics.scalar("loss/critic", step, l)`),
//! not where; each sink has its own audience (TensorBoard for live curves, `metrics.csv` for
//! spreadsheets and plots, `metrics.jsonl` for tidy analysis, `images/` for quick looks). A failure
//! in one sink does not keep the value from the others: every sink is tried and the first error is
//! returned.
//!
//! Layout inside the run folder:
//!
//! ```text
//! events.out.tfevents.{unix_secs}.{hostname}.{pid}.lodac   scalars, images, histograms, text
//! metrics.csv                                              scalars, one row per step
//! metrics.jsonl                                            scalars, one line per value
//! images/{tag}_{step:09}.png                               images (tag with `/` etc. as `_`)
//! ```

use std::fs;
use std::path::{Path, PathBuf};

use crate::csv_sink::{CSV_FILE, CsvSink};
use crate::error::{LogError, Result};
use crate::jsonl::{JSONL_FILE, JsonlSink};
use crate::tensorboard::{EventWriter, Histogram, encode_png_rgb, wall_time};

/// Folder for PNG copies of logged images, inside the run folder.
pub const IMAGES_DIR: &str = "images";

/// Logs metrics of one run to TensorBoard, `metrics.csv`, `metrics.jsonl` and `images/`.
///
/// Steps are `u64`; TensorBoard stores them as `int64` (steps above `i64::MAX` are clamped).
/// Scalars are `f64` in the CSV and JSONL files and `f32` in TensorBoard (its `simple_value`).
/// Everything is buffered: call [`Metrics::flush`] at natural boundaries (after an evaluation, at a
/// checkpoint); dropping the handle flushes too.
pub struct Metrics {
    dir: PathBuf,
    events: EventWriter,
    csv: CsvSink,
    jsonl: JsonlSink,
}

/// Keep the first error of several sink writes.
fn first_err(results: impl IntoIterator<Item = Result<()>>) -> Result<()> {
    results.into_iter().find(Result::is_err).unwrap_or(Ok(()))
}

fn tb_step(step: u64) -> i64 {
    i64::try_from(step).unwrap_or(i64::MAX)
}

/// A tag as a file-name fragment: characters other than `[A-Za-z0-9._-]` become `_`.
fn file_stem(tag: &str) -> String {
    tag.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl Metrics {
    /// Start logging into `dir` (created if missing): a new TensorBoard event file, and
    /// `metrics.csv` / `metrics.jsonl` created or, if they exist (a resumed run), continued.
    pub fn create(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        fs::create_dir_all(&dir).map_err(|e| LogError::io(&dir, e))?;
        Ok(Metrics {
            events: EventWriter::create(&dir)?,
            csv: CsvSink::open(dir.join(CSV_FILE))?,
            jsonl: JsonlSink::open(dir.join(JSONL_FILE))?,
            dir,
        })
    }

    /// Like [`Metrics::create`], for resuming from a checkpoint taken at `step`: rows of
    /// `metrics.csv` and lines of `metrics.jsonl` with a later step (logged after the checkpoint by
    /// the interrupted run) are dropped so that they are not duplicated. Old TensorBoard event
    /// files are left as they are; the new one starts with a restart marker at `step + 1`, which
    /// makes TensorBoard discard their events after `step`.
    pub fn resume(dir: impl AsRef<Path>, step: u64) -> Result<Self> {
        let mut metrics = Self::create(dir)?;
        metrics
            .events
            .add_session_start(tb_step(step.saturating_add(1)))?;
        metrics.csv.truncate_after(step)?;
        metrics.jsonl.truncate_after(step)?;
        Ok(metrics)
    }

    /// The metrics of a training run as it starts: continued after `checkpoint_step`
    /// ([`Metrics::resume`]) when the run was resumed from a checkpoint taken there, started over
    /// ([`Metrics::start_over`]) when it was resumed before its first checkpoint, created
    /// ([`Metrics::create`]) for a new run.
    pub fn for_run(
        dir: impl AsRef<Path>,
        resumed: bool,
        checkpoint_step: Option<u64>,
    ) -> Result<Self> {
        match (resumed, checkpoint_step) {
            (true, Some(step)) => Self::resume(dir, step),
            (true, None) => Self::start_over(dir),
            (false, _) => Self::create(dir),
        }
    }

    /// Like [`Metrics::resume`], for a resumed run that starts over because it was interrupted
    /// before its first checkpoint: every row of `metrics.csv` and line of `metrics.jsonl` is
    /// dropped (the run logs them again), and the new event file's restart marker at step 0 makes
    /// TensorBoard discard the old files' events.
    pub fn start_over(dir: impl AsRef<Path>) -> Result<Self> {
        let mut metrics = Self::create(dir)?;
        metrics.events.add_session_start(0)?;
        metrics.csv.clear()?;
        metrics.jsonl.clear()?;
        Ok(metrics)
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The TensorBoard event file being written.
    pub fn event_file(&self) -> &Path {
        self.events.path()
    }

    /// Log one scalar. NaN and ±inf are logged as is (see the CSV and JSONL module docs for how
    /// they are spelled).
    pub fn scalar(&mut self, tag: &str, step: u64, value: f64) -> Result<()> {
        let wall = wall_time();
        first_err([
            self.events.add_scalar(tag, tb_step(step), value as f32),
            self.csv.log(step, tag, value),
            self.jsonl.log(step, tag, value, wall),
        ])
    }

    /// Log several scalars at one step (one CSV row).
    pub fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> Result<()> {
        first_err(
            values
                .iter()
                .map(|&(tag, v)| self.scalar(tag, step, v))
                .collect::<Vec<_>>(),
        )
    }

    /// Log an RGB image, a row-major `height x width x 3` byte buffer: to TensorBoard and as
    /// `images/{tag}_{step:09}.png`.
    pub fn image(
        &mut self,
        tag: &str,
        step: u64,
        width: u32,
        height: u32,
        rgb: &[u8],
    ) -> Result<()> {
        let file = self
            .dir
            .join(IMAGES_DIR)
            .join(format!("{}_{step:09}.png", file_stem(tag)));
        let png = encode_png_rgb(width, height, rgb).map_err(|message| LogError::Image {
            path: file.clone(),
            tag: tag.to_owned(),
            message,
        })?;
        let saved = (|| {
            let images = self.dir.join(IMAGES_DIR);
            fs::create_dir_all(&images).map_err(|e| LogError::io(&images, e))?;
            lodac_core::fs::atomic_write(&file, &png).map_err(|e| LogError::io(&file, e))
        })();
        first_err([
            self.events
                .add_image_png(tag, tb_step(step), width, height, &png),
            saved,
        ])
    }

    /// Log a histogram of `values` to TensorBoard (30 equal-width buckets; non-finite values are
    /// left out, see [`Histogram::from_values`]).
    pub fn histogram<T: Copy + Into<f64>>(
        &mut self,
        tag: &str,
        step: u64,
        values: &[T],
    ) -> Result<()> {
        let h = Histogram::from_values(values.iter().map(|&v| v.into()));
        self.events.add_histogram(tag, tb_step(step), &h)
    }

    /// Log a text (Markdown) to TensorBoard's Text tab.
    pub fn text(&mut self, tag: &str, step: u64, text: &str) -> Result<()> {
        self.events.add_text(tag, tb_step(step), text)
    }

    /// Flush every sink (this also closes the current CSV row; see [`CsvSink::flush`]).
    pub fn flush(&mut self) -> Result<()> {
        first_err([self.events.flush(), self.csv.flush(), self.jsonl.flush()])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csv_sink::read_metrics_csv;
    use crate::tensorboard::parse_records;

    #[test]
    fn fans_out_to_every_sink() {
        let dir = tempfile::tempdir().expect("tempdir");
        let run = dir.path().join("run");
        let event_file = {
            let mut m = Metrics::create(&run).expect("create");
            m.scalars(0, &[("loss", 1.0), ("q", f64::NAN)])
                .expect("scalars");
            m.scalar("loss", 1, f64::INFINITY).expect("scalar");
            m.image("eval/frame", 1, 2, 1, &[1, 2, 3, 4, 5, 6])
                .expect("image");
            m.histogram("w", 1, &[1.0f32, 2.0, 3.0]).expect("histogram");
            m.text("config", 0, "lr = 3e-4").expect("text");
            assert!(m.image("bad", 1, 2, 2, &[0; 3]).is_err());
            m.flush().expect("flush");
            m.event_file().to_path_buf()
        };
        let table = read_metrics_csv(run.join(CSV_FILE)).expect("csv");
        assert_eq!(table.tags, ["loss", "q"]);
        assert_eq!(table.rows.len(), 2);
        assert!(table.rows[0].values[1].expect("q").is_nan());
        assert_eq!(table.rows[1].values, [Some(f64::INFINITY), None]);
        let jsonl = fs::read_to_string(run.join(JSONL_FILE)).expect("jsonl");
        assert_eq!(jsonl.lines().count(), 3);
        assert!(
            run.join(IMAGES_DIR)
                .join("eval_frame_000000001.png")
                .is_file()
        );
        let bytes = fs::read(event_file).expect("events");
        assert_eq!(
            parse_records(&bytes).expect("records").len(),
            1 + 3 + 1 + 1 + 1
        );
    }

    #[test]
    fn resume_drops_metrics_after_the_checkpoint() {
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let mut m = Metrics::create(dir.path()).expect("create");
            for step in 0..10 {
                m.scalar("loss", step, step as f64).expect("scalar");
            }
        }
        {
            let mut m = Metrics::resume(dir.path(), 4).expect("resume");
            m.scalar("loss", 5, 50.0).expect("scalar");
        }
        let col = read_metrics_csv(dir.path().join(CSV_FILE))
            .expect("csv")
            .column("loss")
            .expect("loss");
        assert_eq!(
            col,
            [(0, 0.0), (1, 1.0), (2, 2.0), (3, 3.0), (4, 4.0), (5, 50.0)]
        );
        let jsonl = fs::read_to_string(dir.path().join(JSONL_FILE)).expect("jsonl");
        assert_eq!(jsonl.lines().count(), 6);
    }
}
