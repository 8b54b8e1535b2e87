//! A minimal TensorBoard event-file writer, hand-encoding the few protobuf messages we need.
//!
//! Why not a protobuf crate or `tensorboard-rs`: we write five message shapes (scalar, image,
//! histogram, text, file header), which is ~150 lines of varint/length-delimited encoding, versus a
//! build-time `protoc`/codegen dependency and a large generated API. The format is stable (TensorFlow's
//! `event.proto`/`summary.proto` field numbers have not changed since 2016), and the readback test
//! (`tests/tensorboard_readback.rs`) checks the output with TensorBoard's own `EventAccumulator`.
//!
//! File layout (TFRecord framing), one record per `Event` message:
//!
//! ```text
//! u64 LE  payload length
//! u32 LE  masked CRC32C of the 8 length bytes
//! [u8]    payload (a serialized Event)
//! u32 LE  masked CRC32C of the payload
//! ```
//!
//! The first record is `Event{wall_time, file_version: "brain.Event:2"}`; every later one is
//! `Event{wall_time, step, summary: Summary{value: [Value{..}]}}`.
//!
//! Field numbers used (from TensorFlow's protos):
//! - `Event`: wall_time=1 (double), step=2 (int64), file_version=3 (string), summary=5,
//!   session_log=7 (`SessionLog`: status=1, START = 1; written on resume).
//! - `Summary`: value=1 (repeated). `Summary.Value`: tag=1, simple_value=2 (float), image=4,
//!   histo=5, tensor=8, metadata=9.
//! - `Summary.Image`: height=1, width=2, colorspace=3, encoded_image_string=4.
//! - `HistogramProto`: min=1, max=2, num=3, sum=4, sum_squares=5, bucket_limit=6, bucket=7 (packed).
//! - `SummaryMetadata`: plugin_data=1 → `PluginData`: plugin_name=1.
//! - `TensorProto`: dtype=1, tensor_shape=2 → `TensorShapeProto`: dim=2 → `Dim`: size=1;
//!   string_val=8.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::{LogError, Result};

/// Number of equal-width buckets in a [`Histogram`] built by [`Histogram::from_values`].
pub const HISTOGRAM_BUCKETS: usize = 30;

/// `DataType::DT_STRING` in TensorFlow's `types.proto`.
const DT_STRING: u64 = 7;

/// `SessionLog.SessionStatus.START`.
const SESSION_LOG_START: u64 = 1;

/// `colorspace` value for RGB in `Summary.Image`.
const COLORSPACE_RGB: u64 = 3;

// ---------------------------------------------------------------------------------------------
// Protobuf encoding
// ---------------------------------------------------------------------------------------------

/// Protobuf wire types.
const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

/// A protobuf message being serialized, field by field (fields are written in call order).
#[derive(Default)]
struct Proto(Vec<u8>);

impl Proto {
    fn raw_varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }

    fn key(&mut self, field: u32, wire: u8) {
        self.raw_varint((u64::from(field) << 3) | u64::from(wire));
    }

    /// `uint64`/`int32`/`enum` field (non-negative values).
    fn varint(&mut self, field: u32, v: u64) -> &mut Self {
        self.key(field, WIRE_VARINT);
        self.raw_varint(v);
        self
    }

    /// `int64` field: negative values are sign-extended to 10 bytes, as protobuf specifies.
    fn int64(&mut self, field: u32, v: i64) -> &mut Self {
        self.varint(field, v as u64)
    }

    fn double(&mut self, field: u32, v: f64) -> &mut Self {
        self.key(field, WIRE_FIXED64);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }

    fn float(&mut self, field: u32, v: f32) -> &mut Self {
        self.key(field, WIRE_FIXED32);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }

    fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.key(field, WIRE_LEN);
        self.raw_varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }

    fn message(&mut self, field: u32, m: &Proto) -> &mut Self {
        self.bytes(field, &m.0)
    }

    fn packed_doubles(&mut self, field: u32, vs: &[f64]) -> &mut Self {
        self.key(field, WIRE_LEN);
        self.raw_varint((vs.len() * 8) as u64);
        for v in vs {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        self
    }
}

// ---------------------------------------------------------------------------------------------
// TFRecord framing
// ---------------------------------------------------------------------------------------------

/// TFRecord's masked CRC32C: `((c >> 15) | (c << 17)) + 0xa282ead8` (wrapping), where `c` is the
/// CRC32C (Castagnoli) of `data`.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    // `rotate_right(15)` is `(c >> 15) | (c << 17)` for a u32.
    crc32c::crc32c(data)
        .rotate_right(15)
        .wrapping_add(0xa282_ead8)
}

/// Frame `payload` as one TFRecord: `len: u64 LE, masked_crc(len bytes): u32 LE, payload,
/// masked_crc(payload): u32 LE` (so `payload.len() + 16` bytes).
pub fn frame_record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc32c(payload).to_le_bytes());
    out
}

/// Split the bytes of a TFRecord file into its record payloads, checking both CRCs of every record.
///
/// Returns a description of the first problem (truncated record, CRC mismatch) with its byte offset.
pub fn parse_records(mut bytes: &[u8]) -> std::result::Result<Vec<&[u8]>, String> {
    let mut records = Vec::new();
    let mut offset = 0usize;
    while !bytes.is_empty() {
        let header = bytes
            .get(..12)
            .ok_or_else(|| format!("truncated record header at byte {offset}"))?;
        let (len_bytes, len_crc) = header.split_at(8);
        let len_crc = u32::from_le_bytes(len_crc.try_into().map_err(|_| "header split")?);
        if masked_crc32c(len_bytes) != len_crc {
            return Err(format!("length CRC mismatch at byte {offset}"));
        }
        let len = u64::from_le_bytes(len_bytes.try_into().map_err(|_| "header split")?);
        let len = usize::try_from(len).map_err(|_| format!("record too long at byte {offset}"))?;
        let end = len
            .checked_add(16)
            .filter(|&end| end <= bytes.len())
            .ok_or_else(|| format!("truncated record of {len} bytes at byte {offset}"))?;
        let payload = &bytes[12..12 + len];
        let crc_bytes: [u8; 4] = bytes[12 + len..end].try_into().map_err(|_| "crc split")?;
        if masked_crc32c(payload) != u32::from_le_bytes(crc_bytes) {
            return Err(format!("payload CRC mismatch in record at byte {offset}"));
        }
        records.push(payload);
        bytes = &bytes[end..];
        offset += end;
    }
    Ok(records)
}

// ---------------------------------------------------------------------------------------------
// Histograms and images
// ---------------------------------------------------------------------------------------------

/// A TensorBoard `HistogramProto`: summary statistics and bucket counts of a set of values.
///
/// Bucket `i` counts the values in `[bucket_limit[i-1], bucket_limit[i])` (the first bucket starts
/// at `min`; the last one also includes `max`), which is how TensorBoard reads `HistogramProto`.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    /// Smallest finite value (0 if there are none).
    pub min: f64,
    /// Largest finite value (0 if there are none).
    pub max: f64,
    /// Number of finite values.
    pub num: f64,
    /// Sum of the finite values.
    pub sum: f64,
    /// Sum of squares of the finite values.
    pub sum_squares: f64,
    /// Right edge of each bucket, increasing.
    pub bucket_limit: Vec<f64>,
    /// Count of values in each bucket (same length as `bucket_limit`).
    pub bucket: Vec<f64>,
}

impl Histogram {
    /// Build a histogram of [`HISTOGRAM_BUCKETS`] equal-width buckets spanning `[min, max]` of the
    /// finite values; NaN and ±inf are left out of every statistic (TensorBoard cannot draw them).
    /// All-equal values give a single bucket; no finite values give an empty histogram (`num = 0`).
    ///
    /// Equal-width rather than TensorFlow's fixed exponential edges (±1e-12·1.1^k): our values
    /// (weights, Q-values, returns) are plotted on a linear axis, and 30 buckets keep the file small.
    pub fn from_values(values: impl IntoIterator<Item = f64>) -> Self {
        let finite: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        let mut h = Histogram {
            min: 0.0,
            max: 0.0,
            num: finite.len() as f64,
            sum: finite.iter().sum(),
            sum_squares: finite.iter().map(|v| v * v).sum(),
            bucket_limit: Vec::new(),
            bucket: Vec::new(),
        };
        if finite.is_empty() {
            return h;
        }
        h.min = finite.iter().copied().fold(f64::INFINITY, f64::min);
        h.max = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let width = (h.max - h.min) / HISTOGRAM_BUCKETS as f64;
        if !(width > 0.0 && width.is_finite()) {
            // All values equal (or a span too wide for f64): one bucket holding everything.
            h.bucket_limit = vec![h.max];
            h.bucket = vec![h.num];
            return h;
        }
        h.bucket_limit = (1..=HISTOGRAM_BUCKETS)
            .map(|i| h.min + width * i as f64)
            .collect();
        h.bucket_limit[HISTOGRAM_BUCKETS - 1] = h.max;
        h.bucket = vec![0.0; HISTOGRAM_BUCKETS];
        for v in finite {
            let i = (((v - h.min) / width) as usize).min(HISTOGRAM_BUCKETS - 1);
            h.bucket[i] += 1.0;
        }
        h
    }

    fn encode(&self) -> Proto {
        let mut p = Proto::default();
        p.double(1, self.min)
            .double(2, self.max)
            .double(3, self.num)
            .double(4, self.sum)
            .double(5, self.sum_squares)
            .packed_doubles(6, &self.bucket_limit)
            .packed_doubles(7, &self.bucket);
        p
    }
}

/// Encode a row-major RGB buffer (`height x width x 3` bytes) as PNG.
pub fn encode_png_rgb(width: u32, height: u32, rgb: &[u8]) -> std::result::Result<Vec<u8>, String> {
    use image::ImageEncoder;
    let expected = (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(|| format!("{width}x{height} image is too large"))?;
    if rgb.len() != expected {
        return Err(format!(
            "RGB buffer has {} bytes, expected {height} x {width} x 3 = {expected}",
            rgb.len()
        ));
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| format!("PNG encoding failed: {e}"))?;
    Ok(png)
}

// ---------------------------------------------------------------------------------------------
// The writer
// ---------------------------------------------------------------------------------------------

/// Seconds since the Unix epoch, as TensorBoard's `wall_time`.
pub(crate) fn wall_time() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// This machine's host name, for the event-file name: `/proc/sys/kernel/hostname`, else `$HOSTNAME`,
/// else `localhost`; characters other than `[A-Za-z0-9._-]` become `_`.
fn hostname() -> String {
    let raw = fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok().filter(|s| !s.is_empty()))
        .unwrap_or_else(|| "localhost".to_owned());
    raw.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Writes one TensorBoard event file (`events.out.tfevents.{unix_secs}.{hostname}.{pid}.lodac`).
///
/// Records are buffered; call [`EventWriter::flush`] to make them visible to a running TensorBoard.
/// The buffer is also flushed on drop (errors there are ignored).
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Create a new event file in `dir` (created if missing) and write the file-version header.
    ///
    /// If a file of that name already exists (two writers in the same second), a suffix `-2`, `-3`, …
    /// is added so that no earlier file is overwritten.
    pub fn create(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        fs::create_dir_all(dir).map_err(|e| LogError::io(dir, e))?;
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let base = format!(
            "events.out.tfevents.{secs}.{}.{}.lodac",
            hostname(),
            std::process::id()
        );
        let mut n = 1u32;
        let (path, file) = loop {
            let name = if n == 1 {
                base.clone()
            } else {
                format!("{base}-{n}")
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (path, file),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 1000 => n += 1,
                Err(e) => return Err(LogError::io(&path, e)),
            }
        };
        let mut writer = EventWriter {
            path,
            out: BufWriter::new(file),
        };
        let mut event = Proto::default();
        event.double(1, wall_time()).bytes(3, b"brain.Event:2");
        writer.write_record(&event)?;
        writer.flush()?;
        Ok(writer)
    }

    /// The path of the event file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_record(&mut self, event: &Proto) -> Result<()> {
        self.out
            .write_all(&frame_record(&event.0))
            .map_err(|e| LogError::io(&self.path, e))
    }

    /// Write `Event{wall_time, step, summary: Summary{value: [value]}}`.
    fn write_value(&mut self, step: i64, value: &Proto) -> Result<()> {
        let mut summary = Proto::default();
        summary.message(1, value);
        let mut event = Proto::default();
        event
            .double(1, wall_time())
            .int64(2, step)
            .message(5, &summary);
        self.write_record(&event)
    }

    /// Log a scalar (`simple_value`, a 32-bit float; NaN and ±inf are written as is).
    pub fn add_scalar(&mut self, tag: &str, step: i64, value: f32) -> Result<()> {
        let mut v = Proto::default();
        v.bytes(1, tag.as_bytes()).float(2, value);
        self.write_value(step, &v)
    }

    /// Log an already PNG-encoded image of `width x height` pixels (RGB).
    pub fn add_image_png(
        &mut self,
        tag: &str,
        step: i64,
        width: u32,
        height: u32,
        png: &[u8],
    ) -> Result<()> {
        let mut img = Proto::default();
        img.varint(1, u64::from(height))
            .varint(2, u64::from(width))
            .varint(3, COLORSPACE_RGB)
            .bytes(4, png);
        let mut v = Proto::default();
        v.bytes(1, tag.as_bytes()).message(4, &img);
        self.write_value(step, &v)
    }

    /// Log an RGB image given as a row-major `height x width x 3` byte buffer (encoded as PNG).
    pub fn add_image_rgb(
        &mut self,
        tag: &str,
        step: i64,
        width: u32,
        height: u32,
        rgb: &[u8],
    ) -> Result<()> {
        let png = encode_png_rgb(width, height, rgb).map_err(|message| LogError::Image {
            path: self.path.clone(),
            tag: tag.to_owned(),
            message,
        })?;
        self.add_image_png(tag, step, width, height, &png)
    }

    /// Log a histogram (see [`Histogram::from_values`]).
    pub fn add_histogram(&mut self, tag: &str, step: i64, histogram: &Histogram) -> Result<()> {
        let mut v = Proto::default();
        v.bytes(1, tag.as_bytes()).message(5, &histogram.encode());
        self.write_value(step, &v)
    }

    /// Log a text summary (shown in TensorBoard's Text tab, rendered as Markdown): a scalar
    /// `DT_STRING` tensor with plugin metadata `"text"`.
    pub fn add_text(&mut self, tag: &str, step: i64, text: &str) -> Result<()> {
        let mut plugin = Proto::default();
        plugin.bytes(1, b"text");
        let mut metadata = Proto::default();
        metadata.message(1, &plugin);
        let mut dim = Proto::default();
        dim.int64(1, 1);
        let mut shape = Proto::default();
        shape.message(2, &dim);
        let mut tensor = Proto::default();
        tensor
            .varint(1, DT_STRING)
            .message(2, &shape)
            .bytes(8, text.as_bytes());
        let mut v = Proto::default();
        v.bytes(1, tag.as_bytes())
            .message(9, &metadata)
            .message(8, &tensor);
        self.write_value(step, &v)
    }

    /// Write `Event{wall_time, step, session_log: SessionLog{status: START}}`: a restart marker.
    /// TensorBoard then discards events of earlier files with a step `>= step` (what a resumed run
    /// re-logs), as it does for TensorFlow restarts.
    pub fn add_session_start(&mut self, step: i64) -> Result<()> {
        let mut session_log = Proto::default();
        session_log.varint(1, SESSION_LOG_START);
        let mut event = Proto::default();
        event
            .double(1, wall_time())
            .int64(2, step)
            .message(7, &session_log);
        self.write_record(&event)
    }

    /// Flush buffered records to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| LogError::io(&self.path, e))
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Read one varint from `b` at `*i`.
    fn read_varint(b: &[u8], i: &mut usize) -> u64 {
        let mut v = 0u64;
        let mut shift = 0;
        loop {
            let byte = b[*i];
            *i += 1;
            v |= u64::from(byte & 0x7f) << shift;
            if byte < 0x80 {
                return v;
            }
            shift += 7;
        }
    }

    /// Decode the top-level fields of a message: (field number, wire type, raw value bytes or varint).
    fn fields(b: &[u8]) -> Vec<(u32, u8, Vec<u8>, u64)> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < b.len() {
            let key = read_varint(b, &mut i);
            let (field, wire) = ((key >> 3) as u32, (key & 7) as u8);
            match wire {
                WIRE_VARINT => {
                    let v = read_varint(b, &mut i);
                    out.push((field, wire, Vec::new(), v));
                }
                WIRE_FIXED64 => {
                    out.push((field, wire, b[i..i + 8].to_vec(), 0));
                    i += 8;
                }
                WIRE_FIXED32 => {
                    out.push((field, wire, b[i..i + 4].to_vec(), 0));
                    i += 4;
                }
                WIRE_LEN => {
                    let len = read_varint(b, &mut i) as usize;
                    out.push((field, wire, b[i..i + len].to_vec(), 0));
                    i += len;
                }
                w => panic!("unexpected wire type {w}"),
            }
        }
        out
    }

    #[test]
    fn varints_match_protobuf_examples() {
        let mut p = Proto::default();
        p.raw_varint(1);
        p.raw_varint(150);
        p.raw_varint(300);
        assert_eq!(p.0, [0x01, 0x96, 0x01, 0xac, 0x02]);
        let mut p = Proto::default();
        p.int64(2, -1);
        assert_eq!(p.0.len(), 11, "negative int64 is a 10-byte varint plus key");
        let mut i = 1;
        assert_eq!(read_varint(&p.0, &mut i) as i64, -1);
    }

    #[test]
    fn masked_crc_of_known_value() {
        // CRC32C("123456789") = 0xe3069283 (the standard check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        // ((c >> 15) | (c << 17)) + 0xa282ead8 for that c, computed independently (in Python).
        assert_eq!(masked_crc32c(b"123456789"), 0xc78a_b0e5);
    }

    #[test]
    fn written_file_round_trips_frames_crcs_and_lengths() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = {
            let mut w = EventWriter::create(dir.path()).expect("create");
            w.add_scalar("loss", 0, 1.5).expect("scalar");
            w.add_scalar("loss", -3, f32::NAN).expect("scalar");
            w.add_histogram("h", 7, &Histogram::from_values([1.0, 2.0, 3.0]))
                .expect("histo");
            w.add_image_rgb("img", 8, 2, 1, &[255, 0, 0, 0, 255, 0])
                .expect("image");
            w.add_text("note", 9, "hello *world*").expect("text");
            w.path().to_path_buf()
            // dropped here: flush on drop
        };
        let name = path
            .file_name()
            .expect("name")
            .to_string_lossy()
            .into_owned();
        assert!(
            name.starts_with("events.out.tfevents.") && name.ends_with(".lodac"),
            "{name}"
        );

        let bytes = fs::read(&path).expect("read");
        // Walk the framing by hand too, checking each length against the bytes that follow.
        let mut i = 0;
        let mut lengths = Vec::new();
        while i < bytes.len() {
            let len = u64::from_le_bytes(bytes[i..i + 8].try_into().expect("8")) as usize;
            let len_crc = u32::from_le_bytes(bytes[i + 8..i + 12].try_into().expect("4"));
            assert_eq!(len_crc, masked_crc32c(&bytes[i..i + 8]));
            let payload = &bytes[i + 12..i + 12 + len];
            let crc = u32::from_le_bytes(bytes[i + 12 + len..i + 16 + len].try_into().expect("4"));
            assert_eq!(crc, masked_crc32c(payload));
            lengths.push(len);
            i += len + 16;
        }
        assert_eq!(i, bytes.len(), "no trailing bytes");

        let records = parse_records(&bytes).expect("parse");
        assert_eq!(records.len(), 6);
        assert_eq!(records.iter().map(|r| r.len()).collect::<Vec<_>>(), lengths);

        // Header: wall_time (double) then file_version.
        let header = fields(records[0]);
        assert_eq!((header[0].0, header[0].1), (1, WIRE_FIXED64));
        assert_eq!(
            (header[1].0, header[1].2.as_slice()),
            (3, &b"brain.Event:2"[..])
        );

        // Second record: step 0, scalar 1.5 under tag "loss".
        let ev = fields(records[1]);
        assert_eq!((ev[1].0, ev[1].3), (2, 0));
        let summary = fields(&ev[2].2);
        let value = fields(&summary[0].2);
        assert_eq!(value[0].2, b"loss");
        assert_eq!(
            f32::from_le_bytes(value[1].2.clone().try_into().expect("4")),
            1.5
        );

        // Third: negative step survives, NaN value survives.
        let ev = fields(records[2]);
        assert_eq!(ev[1].3 as i64, -3);
        let value = fields(&fields(&ev[2].2)[0].2);
        assert!(f32::from_le_bytes(value[1].2.clone().try_into().expect("4")).is_nan());

        // Corruption is detected.
        let mut bad = bytes.clone();
        let last = bad.len() - 5;
        bad[last] ^= 1;
        assert!(parse_records(&bad).expect_err("corrupt").contains("CRC"));
        assert!(
            parse_records(&bytes[..bytes.len() - 1]).is_err(),
            "truncation detected"
        );
    }

    #[test]
    fn two_writers_in_one_second_get_distinct_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let a = EventWriter::create(dir.path()).expect("a");
        let b = EventWriter::create(dir.path()).expect("b");
        assert_ne!(a.path(), b.path());
    }

    #[test]
    fn histogram_buckets() {
        let h = Histogram::from_values((0..100).map(f64::from).chain([f64::NAN, f64::INFINITY]));
        assert_eq!((h.min, h.max, h.num), (0.0, 99.0, 100.0));
        assert_eq!(h.sum, 4950.0);
        assert_eq!(h.bucket.len(), HISTOGRAM_BUCKETS);
        assert_eq!(h.bucket.iter().sum::<f64>(), 100.0);
        assert_eq!(*h.bucket_limit.last().expect("last"), 99.0);
        assert!(h.bucket_limit.windows(2).all(|w| w[0] < w[1]));

        let same = Histogram::from_values([2.0; 5]);
        assert_eq!(
            (same.bucket_limit.clone(), same.bucket.clone()),
            (vec![2.0], vec![5.0])
        );
        let empty = Histogram::from_values(std::iter::empty());
        assert_eq!(empty.num, 0.0);
        assert!(empty.bucket.is_empty());
    }

    #[test]
    fn image_size_is_checked() {
        let err = encode_png_rgb(2, 2, &[0; 11]).expect_err("size");
        assert!(err.contains("expected 2 x 2 x 3 = 12"), "{err}");
        let png = encode_png_rgb(2, 2, &[0; 12]).expect("png");
        assert_eq!(&png[1..4], b"PNG");
    }
}
