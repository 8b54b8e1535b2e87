//! `metrics.jsonl`: one JSON object per scalar, for tools that want a long (tidy) table.
//!
//! Why alongside the CSV: it is append-only (never rewritten when a tag appears), keeps the wall time
//! of every value, and `pandas.read_json(path, lines=True)` or `jq` read it directly. Each line is
//!
//! ```json
//! {"step":100,"tag":"loss/critic","value":0.25,"wall_time":1765627200.125}
//! ```
//!
//! `wall_time` is seconds since the Unix epoch. JSON has no NaN or infinity, so non-finite values are
//! written as the strings `"NaN"`, `"Infinity"` and `"-Infinity"` (the spellings Python's `float()`
//! and JavaScript's `Number()` accept), keeping them distinguishable instead of collapsing to `null`.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::error::{LogError, Result};

/// File name of the JSONL sink inside a run folder.
pub const JSONL_FILE: &str = "metrics.jsonl";

/// JSON for a metric value: a number, or `"NaN"` / `"Infinity"` / `"-Infinity"`.
pub fn value_to_json(v: f64) -> Value {
    if v.is_nan() {
        json!("NaN")
    } else if v == f64::INFINITY {
        json!("Infinity")
    } else if v == f64::NEG_INFINITY {
        json!("-Infinity")
    } else {
        json!(v)
    }
}

/// Inverse of [`value_to_json`]; `None` for anything else.
pub fn value_from_json(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => match s.as_str() {
            "NaN" => Some(f64::NAN),
            "Infinity" => Some(f64::INFINITY),
            "-Infinity" => Some(f64::NEG_INFINITY),
            _ => None,
        },
        _ => None,
    }
}

/// The step and value of the last line of the `metrics.jsonl` at `path` whose tag is one of `tags`
/// (`None` when the file is missing or has none). Passing a quantity's old tag beside its current
/// one reads run directories written before a rename as well as those after, and a resumed old run,
/// whose lines before the resume point carry the old tag, as either. Lines that do not parse (a torn
/// last line) are skipped, as [`JsonlSink::truncate_after`] drops them.
pub fn last_value(path: impl AsRef<Path>, tags: &[&str]) -> Result<Option<(u64, f64)>> {
    let path = path.as_ref();
    let text = match fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(LogError::io(path, e)),
    };
    Ok(text.lines().rev().find_map(|line| {
        let v: Value = serde_json::from_str(line).ok()?;
        if !tags.contains(&v["tag"].as_str()?) {
            return None;
        }
        Some((v["step"].as_u64()?, value_from_json(&v["value"])?))
    }))
}

/// The `metrics.jsonl` sink: appends one line per scalar (buffered; see [`JsonlSink::flush`]).
pub struct JsonlSink {
    path: PathBuf,
    out: BufWriter<File>,
}

impl JsonlSink {
    /// Open `path` for appending (created if missing). If an existing file does not end with a newline
    /// (a torn last line), a newline is added first so that new lines stay parseable.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let ends_torn = match fs::read(&path) {
            Ok(bytes) => bytes.last().is_some_and(|&b| b != b'\n'),
            Err(e) if e.kind() == io::ErrorKind::NotFound => false,
            Err(e) => return Err(LogError::io(&path, e)),
        };
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| LogError::io(&path, e))?;
        let mut sink = JsonlSink {
            path,
            out: BufWriter::new(file),
        };
        if ends_torn {
            sink.out
                .write_all(b"\n")
                .map_err(|e| LogError::io(&sink.path, e))?;
        }
        Ok(sink)
    }

    /// The path of the JSONL file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Append `{"step", "tag", "value", "wall_time"}` as one line.
    pub fn log(&mut self, step: u64, tag: &str, value: f64, wall_time: f64) -> Result<()> {
        let line = json!({
            "step": step,
            "tag": tag,
            "value": value_to_json(value),
            "wall_time": wall_time,
        });
        serde_json::to_writer(&mut self.out, &line)
            .map_err(|e| LogError::io(&self.path, e.into()))?;
        self.out
            .write_all(b"\n")
            .map_err(|e| LogError::io(&self.path, e))
    }

    /// Flush buffered lines to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| LogError::io(&self.path, e))
    }

    /// Drop every line with a step greater than `step` (for resuming from a checkpoint at `step`),
    /// rewriting the file atomically. Lines that do not parse are dropped too, with a warning.
    pub fn truncate_after(&mut self, step: u64) -> Result<()> {
        self.keep_until(Some(step))
    }

    /// Drop every line (a run starting over: interrupted before its first checkpoint).
    pub fn clear(&mut self) -> Result<()> {
        self.keep_until(None)
    }

    /// Keep the lines with a step up to `last` (`None`: none), rewriting the file atomically if any
    /// is dropped.
    fn keep_until(&mut self, last: Option<u64>) -> Result<()> {
        self.flush()?;
        let text = fs::read_to_string(&self.path).map_err(|e| LogError::io(&self.path, e))?;
        let mut kept = String::with_capacity(text.len());
        let mut changed = false;
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                changed = true;
                continue;
            }
            match serde_json::from_str::<Value>(line)
                .ok()
                .and_then(|v| v["step"].as_u64())
            {
                Some(s) if last.is_some_and(|last| s <= last) => {
                    kept.push_str(line);
                    kept.push('\n');
                }
                Some(_) => changed = true,
                None => {
                    tracing::warn!(
                        "{}: dropping unparseable line {}",
                        self.path.display(),
                        i + 1
                    );
                    changed = true;
                }
            }
        }
        if changed {
            lodac_core::fs::atomic_write(&self.path, kept)
                .map_err(|e| LogError::io(&self.path, e))?;
            let file = OpenOptions::new()
                .append(true)
                .open(&self.path)
                .map_err(|e| LogError::io(&self.path, e))?;
            self.out = BufWriter::new(file);
        }
        Ok(())
    }
}

impl Drop for JsonlSink {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(path: &Path) -> Vec<Value> {
        fs::read_to_string(path)
            .expect("read")
            .lines()
            .map(|l| serde_json::from_str(l).expect("every line parses as JSON"))
            .collect()
    }

    #[test]
    fn lines_parse_with_serde_json() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(JSONL_FILE);
        {
            let mut sink = JsonlSink::open(&path).expect("open");
            sink.log(1, "loss", 0.5, 1000.25).expect("log");
            sink.log(2, "q \"quoted\"", f64::NAN, 1001.0).expect("log");
            sink.log(3, "r", f64::NEG_INFINITY, 1002.0).expect("log");
            sink.log(4, "r", -1e300, 1003.0).expect("log");
        }
        let got = lines(&path);
        assert_eq!(got.len(), 4);
        assert_eq!(
            got[0],
            json!({"step": 1, "tag": "loss", "value": 0.5, "wall_time": 1000.25})
        );
        assert_eq!(got[1]["tag"], "q \"quoted\"");
        assert!(value_from_json(&got[1]["value"]).expect("nan").is_nan());
        assert_eq!(value_from_json(&got[2]["value"]), Some(f64::NEG_INFINITY));
        assert_eq!(value_from_json(&got[3]["value"]), Some(-1e300));
        for l in &got {
            assert!(l["step"].is_u64() && l["wall_time"].is_f64());
        }
    }

    #[test]
    fn last_value_takes_the_last_line_of_any_of_the_tags() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(JSONL_FILE);
        assert_eq!(last_value(&path, &["a"]).expect("missing file"), None);
        {
            let mut sink = JsonlSink::open(&path).expect("open");
            sink.log(1, "old", 1.0, 0.0).expect("log");
            sink.log(2, "other", 9.0, 0.0).expect("log");
            sink.log(3, "new", f64::NAN, 0.0).expect("log");
            sink.log(4, "new", 4.0, 0.0).expect("log");
            sink.log(5, "other", 8.0, 0.0).expect("log");
        }
        let mut text = fs::read_to_string(&path).expect("read");
        text.push_str("{\"step\":6,\"tag\":\"new\",\"va");
        fs::write(&path, text).expect("write");
        assert_eq!(
            last_value(&path, &["new", "old"]).expect("read"),
            Some((4, 4.0))
        );
        assert_eq!(last_value(&path, &["old"]).expect("read"), Some((1, 1.0)));
        assert_eq!(last_value(&path, &["none"]).expect("read"), None);
    }

    #[test]
    fn reopen_appends_and_truncate_drops_later_steps() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(JSONL_FILE);
        {
            let mut sink = JsonlSink::open(&path).expect("open");
            sink.log(1, "a", 1.0, 0.0).expect("log");
            sink.log(2, "a", 2.0, 0.0).expect("log");
        }
        // Simulate a torn last line from a crash.
        let mut text = fs::read_to_string(&path).expect("read");
        text.push_str("{\"step\":3,\"ta");
        fs::write(&path, text).expect("write");
        {
            let mut sink = JsonlSink::open(&path).expect("reopen");
            sink.truncate_after(1).expect("truncate");
            sink.log(2, "a", 5.0, 0.0).expect("log");
        }
        let got = lines(&path);
        assert_eq!(got.len(), 2);
        assert_eq!(
            (got[0]["step"].as_u64(), got[1]["value"].as_f64()),
            (Some(1), Some(5.0))
        );
        // Start over (no checkpoint): every line is dropped.
        {
            let mut sink = JsonlSink::open(&path).expect("reopen");
            sink.clear().expect("clear");
            sink.log(0, "a", 7.0, 0.0).expect("log");
        }
        let got = lines(&path);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0]["value"].as_f64(), Some(7.0));
    }
}
