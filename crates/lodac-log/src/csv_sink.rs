//! `metrics.csv`: one row per step, one column per tag, for spreadsheets, pandas and plotting scripts.
//!
//! Why a wide table (not long `step,tag,value`): it is what people open in a spreadsheet and what
//! `pandas.read_csv(...).plot(x="step")` wants. The cost is that the column set is not known up front:
//! a tag first logged late (e.g. `eval/return` after the first evaluation) needs a new column. Then the
//! whole file is rewritten **atomically** (temp file + rename, via [`lodac_core::fs::atomic_write_with`])
//! with the new header and empty cells in the earlier rows, so a reader never sees a half-written file.
//! Otherwise rows are appended.
//!
//! Format: header `step,<tag1>,<tag2>,...` (tags in order of first appearance), then one row per step;
//! a cell is empty when that tag was not logged at that step. Values are written with Rust's shortest
//! round-trip formatting (`{:?}`: `0.1`, `1e30`, `-3.0`), so they parse back to the same `f64`;
//! non-finite values are written as `NaN`, `inf`, `-inf` (which Rust, Python and pandas all parse).
//!
//! Rows: values logged with the same step are collected in a pending row, which is written when a value
//! for another step arrives, on [`CsvSink::flush`] or on drop. A value for a step whose row is already
//! in the file (out of order, or after a flush) is merged into that row by a rewrite; new steps that
//! are smaller than the last one are inserted in step order.

use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};

use crate::error::{LogError, Result};

/// File name of the CSV sink inside a run folder.
pub const CSV_FILE: &str = "metrics.csv";

/// The contents of a `metrics.csv`: tag names and rows of optional values.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsTable {
    /// Column names after `step`, in file order.
    pub tags: Vec<String>,
    /// Rows in file order.
    pub rows: Vec<MetricsRow>,
}

/// One row of a [`MetricsTable`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsRow {
    /// The step of the row.
    pub step: u64,
    /// One entry per tag of the table (`None`: empty cell).
    pub values: Vec<Option<f64>>,
}

impl MetricsTable {
    /// The `(step, value)` pairs of one tag, skipping rows where it is empty; `None` for an unknown tag.
    pub fn column(&self, tag: &str) -> Option<Vec<(u64, f64)>> {
        let i = self.tags.iter().position(|t| t == tag)?;
        Some(
            self.rows
                .iter()
                .filter_map(|r| r.values.get(i).copied().flatten().map(|v| (r.step, v)))
                .collect(),
        )
    }

    fn max_step(&self) -> Option<u64> {
        self.rows.iter().map(|r| r.step).max()
    }
}

/// Read a `metrics.csv` written by [`CsvSink`] (or any CSV whose first column is `step`).
///
/// Rows with fewer cells than the header (e.g. a torn last line) are padded with empty cells.
pub fn read_metrics_csv(path: impl AsRef<Path>) -> Result<MetricsTable> {
    let path = path.as_ref();
    let bytes = fs::read(path).map_err(|e| LogError::io(path, e))?;
    parse_csv(path, &bytes)
}

fn parse_csv(path: &Path, bytes: &[u8]) -> Result<MetricsTable> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(bytes);
    let header = reader
        .headers()
        .map_err(|e| LogError::malformed(path, e.to_string()))?
        .clone();
    if header.get(0) != Some("step") {
        return Err(LogError::malformed(path, "first column must be `step`"));
    }
    let tags: Vec<String> = header.iter().skip(1).map(str::to_owned).collect();
    let mut table = MetricsTable {
        tags,
        rows: Vec::new(),
    };
    for (i, record) in reader.records().enumerate() {
        let line = i + 2;
        let record = record.map_err(|e| LogError::malformed(path, format!("line {line}: {e}")))?;
        if record.len() == 1 && record.get(0) == Some("") {
            continue; // blank line
        }
        if record.len() > table.tags.len() + 1 {
            return Err(LogError::malformed(
                path,
                format!("line {line}: more cells than header"),
            ));
        }
        let step = record
            .get(0)
            .unwrap_or_default()
            .trim()
            .parse::<u64>()
            .map_err(|e| LogError::malformed(path, format!("line {line}: bad step: {e}")))?;
        let mut values = vec![None; table.tags.len()];
        for (j, cell) in record.iter().skip(1).enumerate() {
            let cell = cell.trim();
            if !cell.is_empty() {
                values[j] = Some(cell.parse::<f64>().map_err(|e| {
                    LogError::malformed(path, format!("line {line}: bad value {cell:?}: {e}"))
                })?);
            }
        }
        table.rows.push(MetricsRow { step, values });
    }
    Ok(table)
}

/// Format a value for a CSV cell: shortest round-trip decimal, `NaN`, `inf` or `-inf`.
pub(crate) fn format_value(v: f64) -> String {
    format!("{v:?}")
}

/// The `metrics.csv` sink (see the module docs for the format and rewrite rules).
pub struct CsvSink {
    path: PathBuf,
    tags: Vec<String>,
    index: HashMap<String, usize>,
    /// Number of tag columns in the header on disk (`None`: no header yet).
    disk_tags: Option<usize>,
    /// Largest step with a row on disk.
    last_disk_step: Option<u64>,
    /// The row being collected: step and one cell per known tag (may be shorter than `tags`).
    pending: Option<MetricsRow>,
    /// Append handle; dropped before every rewrite (a rename replaces the file it points to).
    out: Option<csv::Writer<File>>,
}

impl CsvSink {
    /// Open `path` for logging. An existing file is read back (its tags and rows are kept, new rows
    /// continue it); a missing or empty one is created at the first row.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let mut sink = CsvSink {
            path,
            tags: Vec::new(),
            index: HashMap::new(),
            disk_tags: None,
            last_disk_step: None,
            pending: None,
            out: None,
        };
        let bytes = match fs::read(&sink.path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(LogError::io(&sink.path, e)),
        };
        if !bytes.is_empty() {
            let table = parse_csv(&sink.path, &bytes)?;
            for tag in &table.tags {
                if sink.index.insert(tag.clone(), sink.tags.len()).is_some() {
                    return Err(LogError::malformed(
                        &sink.path,
                        format!("duplicate column {tag:?}"),
                    ));
                }
                sink.tags.push(tag.clone());
            }
            sink.disk_tags = Some(sink.tags.len());
            sink.last_disk_step = table.max_step();
            if bytes.last() != Some(&b'\n') {
                // A torn last line (crash mid-append): rewrite so that appends start on a new line.
                sink.rewrite(table, None)?;
            }
        }
        Ok(sink)
    }

    /// The path of the CSV file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Known tags, in column order.
    pub fn tags(&self) -> &[String] {
        &self.tags
    }

    /// Record `value` for `tag` at `step` (NaN and ±inf are kept). A second value for the same tag
    /// and step replaces the first.
    pub fn log(&mut self, step: u64, tag: &str, value: f64) -> Result<()> {
        if self.pending.as_ref().is_some_and(|row| row.step != step) {
            self.write_pending()?;
        }
        let i = match self.index.get(tag) {
            Some(&i) => i,
            None => {
                self.index.insert(tag.to_owned(), self.tags.len());
                self.tags.push(tag.to_owned());
                self.tags.len() - 1
            }
        };
        let row = self.pending.get_or_insert_with(|| MetricsRow {
            step,
            values: Vec::new(),
        });
        if row.values.len() <= i {
            row.values.resize(i + 1, None);
        }
        row.values[i] = Some(value);
        Ok(())
    }

    /// Write the pending row (closing it: later values for its step are merged by a rewrite) and
    /// flush the file.
    pub fn flush(&mut self) -> Result<()> {
        self.write_pending()?;
        if let Some(out) = &mut self.out {
            out.flush().map_err(|e| LogError::io(&self.path, e))?;
        }
        Ok(())
    }

    /// Drop every row with a step greater than `step` (for resuming from a checkpoint taken at
    /// `step`: metrics logged after it would otherwise be duplicated). Columns are kept.
    pub fn truncate_after(&mut self, step: u64) -> Result<()> {
        self.keep_until(Some(step))
    }

    /// Drop every row (a run starting over: interrupted before its first checkpoint). Columns are
    /// kept.
    pub fn clear(&mut self) -> Result<()> {
        self.keep_until(None)
    }

    /// Keep the rows with a step up to `last` (`None`: none).
    fn keep_until(&mut self, last: Option<u64>) -> Result<()> {
        let kept = |step: u64| last.is_some_and(|last| step <= last);
        if self.pending.as_ref().is_some_and(|row| !kept(row.step)) {
            self.pending = None;
        }
        self.write_pending()?;
        if self.disk_tags.is_none() {
            return Ok(());
        }
        self.out = None;
        let mut table = read_metrics_csv(&self.path)?;
        let before = table.rows.len();
        table.rows.retain(|r| kept(r.step));
        if table.rows.len() != before {
            self.rewrite(table, None)?;
        }
        Ok(())
    }

    fn write_pending(&mut self) -> Result<()> {
        let Some(mut row) = self.pending.take() else {
            return Ok(());
        };
        row.values.resize(self.tags.len(), None);
        let appendable = self.disk_tags == Some(self.tags.len())
            && self.last_disk_step.is_none_or(|last| row.step > last);
        if !appendable {
            let table = match self.disk_tags {
                Some(_) => {
                    self.out = None;
                    read_metrics_csv(&self.path)?
                }
                None => MetricsTable::default(),
            };
            return self.rewrite(table, Some(row));
        }
        if self.out.is_none() {
            let file = OpenOptions::new()
                .append(true)
                .open(&self.path)
                .map_err(|e| LogError::io(&self.path, e))?;
            self.out = Some(
                csv::WriterBuilder::new()
                    .has_headers(false)
                    .from_writer(file),
            );
        }
        let record = row_record(&row);
        if let Some(out) = &mut self.out {
            out.write_record(&record)
                .map_err(|e| LogError::io(&self.path, e.into()))?;
        }
        self.last_disk_step = Some(row.step);
        Ok(())
    }

    /// Rewrite the whole file atomically with the current tags: `table`'s rows (padded with empty
    /// cells), with `extra` merged into the row of its step or inserted in step order.
    fn rewrite(&mut self, mut table: MetricsTable, extra: Option<MetricsRow>) -> Result<()> {
        self.out = None;
        let n = self.tags.len();
        for row in &mut table.rows {
            row.values.resize(n, None);
        }
        if let Some(extra) = extra {
            if let Some(existing) = table.rows.iter_mut().rev().find(|r| r.step == extra.step) {
                for (cell, new) in existing.values.iter_mut().zip(extra.values) {
                    if new.is_some() {
                        *cell = new;
                    }
                }
            } else {
                let at = table.rows.partition_point(|r| r.step < extra.step);
                table.rows.insert(at, extra);
            }
        }
        let mut header = Vec::with_capacity(n + 1);
        header.push("step".to_owned());
        header.extend(self.tags.iter().cloned());
        lodac_core::fs::atomic_write_with(&self.path, |file| {
            let mut w = csv::WriterBuilder::new().from_writer(file);
            w.write_record(&header)?;
            for row in &table.rows {
                w.write_record(row_record(row))?;
            }
            w.flush()
        })
        .map_err(|e| LogError::io(&self.path, e))?;
        self.disk_tags = Some(n);
        self.last_disk_step = table.max_step();
        Ok(())
    }
}

fn row_record(row: &MetricsRow) -> Vec<String> {
    let mut record = Vec::with_capacity(row.values.len() + 1);
    record.push(row.step.to_string());
    record.extend(
        row.values
            .iter()
            .map(|v| v.map(format_value).unwrap_or_default()),
    );
    record
}

impl Drop for CsvSink {
    fn drop(&mut self) {
        if let Err(e) = self.flush() {
            tracing::warn!("could not write {}: {e}", self.path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(path: &Path) -> String {
        fs::read_to_string(path).expect("read csv")
    }

    #[test]
    fn rows_per_step_and_late_tags() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        let mut sink = CsvSink::open(&path).expect("open");
        sink.log(0, "loss", 1.0).expect("log");
        sink.log(0, "q", 2.5).expect("log");
        sink.log(1, "loss", 0.5).expect("log");
        sink.log(2, "loss", 0.25).expect("log");
        sink.flush().expect("flush");
        assert_eq!(read(&path), "step,loss,q\n0,1.0,2.5\n1,0.5,\n2,0.25,\n");

        // A tag that appears late: header rewritten, earlier rows get empty cells.
        sink.log(3, "eval/return", -7.0).expect("log");
        sink.log(3, "loss", 0.125).expect("log");
        sink.log(4, "loss", 0.0625).expect("log");
        sink.flush().expect("flush");
        assert_eq!(
            read(&path),
            "step,loss,q,eval/return\n0,1.0,2.5,\n1,0.5,,\n2,0.25,,\n3,0.125,,-7.0\n4,0.0625,,\n"
        );
        // The append handle was reopened on the new file after the rewrite.
        sink.log(5, "q", 1.0).expect("log");
        drop(sink);
        assert!(read(&path).ends_with("4,0.0625,,\n5,,1.0,\n"));
        let names: Vec<_> = fs::read_dir(dir.path())
            .expect("ls")
            .map(|e| e.expect("entry").file_name())
            .collect();
        assert_eq!(names.len(), 1, "no temp files left: {names:?}");
    }

    #[test]
    fn out_of_order_values_merge_into_their_row() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        let mut sink = CsvSink::open(&path).expect("open");
        sink.log(10, "a", 1.0).expect("log");
        sink.log(20, "a", 2.0).expect("log");
        sink.log(10, "b", 3.0).expect("log"); // row 10 already written
        sink.log(15, "a", 4.0).expect("log"); // new step smaller than the last
        sink.flush().expect("flush");
        assert_eq!(read(&path), "step,a,b\n10,1.0,3.0\n15,4.0,\n20,2.0,\n");
    }

    #[test]
    fn values_round_trip_including_non_finite() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        let values = [
            0.1,
            -3.0,
            1e30,
            1e-300,
            f64::MAX,
            f64::MIN_POSITIVE,
            123456.789,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        {
            let mut sink = CsvSink::open(&path).expect("open");
            for (step, v) in values.iter().enumerate() {
                sink.log(step as u64, "x", *v).expect("log");
            }
            sink.log(99, "x", f64::NAN).expect("log");
        }
        let table = read_metrics_csv(&path).expect("read");
        let col = table.column("x").expect("column");
        assert_eq!(col.len(), values.len() + 1);
        for ((step, got), want) in col.iter().zip(values) {
            assert_eq!(got.to_bits(), want.to_bits(), "step {step}");
        }
        assert_eq!(col[values.len()].0, 99);
        assert!(col[values.len()].1.is_nan());
    }

    #[test]
    fn reopen_continues_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        {
            let mut sink = CsvSink::open(&path).expect("open");
            sink.log(0, "loss", 1.0).expect("log");
            sink.log(1, "loss", 2.0).expect("log");
        }
        {
            let mut sink = CsvSink::open(&path).expect("reopen");
            assert_eq!(sink.tags(), ["loss"]);
            sink.log(2, "loss", 3.0).expect("log");
            sink.log(2, "new", 4.0).expect("log");
        }
        assert_eq!(read(&path), "step,loss,new\n0,1.0,\n1,2.0,\n2,3.0,4.0\n");

        // Resume from a checkpoint at step 1: later rows are dropped, columns kept.
        let mut sink = CsvSink::open(&path).expect("reopen");
        sink.truncate_after(1).expect("truncate");
        sink.log(2, "loss", 5.0).expect("log");
        drop(sink);
        assert_eq!(read(&path), "step,loss,new\n0,1.0,\n1,2.0,\n2,5.0,\n");

        // Start over (no checkpoint): every row is dropped, step 0 included; columns kept.
        let mut sink = CsvSink::open(&path).expect("reopen");
        sink.clear().expect("clear");
        sink.log(0, "loss", 7.0).expect("log");
        drop(sink);
        assert_eq!(read(&path), "step,loss,new\n0,7.0,\n");
    }

    #[test]
    fn torn_last_line_is_repaired_on_open() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        fs::write(&path, "step,a,b\n0,1.0,2.0\n1,3.0").expect("write");
        let mut sink = CsvSink::open(&path).expect("open");
        sink.log(2, "a", 4.0).expect("log");
        drop(sink);
        assert_eq!(read(&path), "step,a,b\n0,1.0,2.0\n1,3.0,\n2,4.0,\n");
    }

    #[test]
    fn malformed_file_error_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        fs::write(&path, "step,a\n0,zebra\n").expect("write");
        let err = CsvSink::open(&path).err().expect("must fail");
        let msg = err.to_string();
        assert!(
            msg.contains("metrics.csv") && msg.contains("line 2"),
            "{msg}"
        );
        fs::write(&path, "time,a\n").expect("write");
        assert!(CsvSink::open(&path).is_err());
    }

    #[test]
    fn tags_with_commas_are_quoted() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(CSV_FILE);
        {
            let mut sink = CsvSink::open(&path).expect("open");
            sink.log(0, "a,b", 1.0).expect("log");
        }
        let table = read_metrics_csv(&path).expect("read");
        assert_eq!(table.tags, ["a,b"]);
    }
}
