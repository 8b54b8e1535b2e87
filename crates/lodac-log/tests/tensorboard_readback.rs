//! Reads lodac's event files back with TensorBoard's own Python reader (`EventAccumulator`).
//!
//! The hand-written protobuf encoding in `src/tensorboard.rs` is only trustworthy if the real reader
//! accepts it, so this test needs the project's Python venv (`cargo xtask setup`) and fails, rather than
//! skipping, when it is missing.

use std::path::PathBuf;
use std::process::Command;

use lodac_log::Metrics;
use serde_json::Value;

/// Run `read_events.py` on `path` (an event file or a folder of them) and parse its JSON.
fn read_events(path: &std::path::Path) -> Value {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("read_events.py");
    let out = Command::new(
        lodac_core::python::project_python("the `tensorboard` package")
            .unwrap_or_else(|e| panic!("{e}")),
    )
    .arg(&script)
    .arg(path)
    .output()
    .expect("run python");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "read_events.py failed:\n{stderr}");
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "bad JSON from read_events.py ({e}):\n{}\n{stderr}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

fn f(v: &Value) -> f64 {
    match v {
        Value::String(s) => s.parse().expect("NaN/Infinity spelling"),
        v => v.as_f64().expect("number"),
    }
}

#[test]
fn tensorboard_reads_what_we_write() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scalars: Vec<(&str, u64, f64)> = vec![
        ("loss/critic", 0, 1.25),
        ("loss/critic", 10, 0.5),
        ("loss/critic", 20, -3.75),
        ("loss/actor", 0, 1e30),
        ("loss/actor", 10, -123456.5),
        ("eval/return", 1_000_000, 42.0),
        ("eval/return", 2_000_000, f64::NAN),
        ("eval/return", 3_000_000, f64::NEG_INFINITY),
    ];
    let pixels: Vec<u8> = (0..(5 * 3 * 3)).map(|i| (i * 5) as u8).collect();
    let hist_values: Vec<f64> = (0..1000).map(|i| (i as f64 - 500.0) / 100.0).collect();
    let text = "# config\nlr = `3e-4`, ünïcode ✓";
    let event_file = {
        let mut m = Metrics::create(dir.path()).expect("metrics");
        for &(tag, step, v) in &scalars {
            m.scalar(tag, step, v).expect("scalar");
        }
        m.image("eval/frame", 7, 5, 3, &pixels).expect("image");
        m.histogram("weights/q", 9, &hist_values)
            .expect("histogram");
        m.text("config", 0, text).expect("text");
        m.text("config", 5, "second").expect("text");
        m.flush().expect("flush");
        m.event_file().to_path_buf()
    };

    let got = read_events(&event_file);

    assert_eq!(got["file_version"].as_f64(), Some(2.0), "brain.Event:2");

    // Scalars: every tag, step and value (as f32, TensorBoard's simple_value).
    let mut tags: Vec<&str> = scalars.iter().map(|s| s.0).collect();
    tags.dedup();
    let got_scalars = got["scalars"].as_object().expect("scalars");
    assert_eq!(got_scalars.len(), 3, "{got_scalars:?}");
    for tag in tags {
        let want: Vec<_> = scalars.iter().filter(|s| s.0 == tag).collect();
        let rows = got_scalars[tag].as_array().expect("rows");
        assert_eq!(rows.len(), want.len(), "tag {tag}");
        for (row, &&(_, step, v)) in rows.iter().zip(&want) {
            assert_eq!(row[0].as_u64(), Some(step), "tag {tag}");
            let value = f(&row[1]);
            let v32 = v as f32 as f64;
            assert!(
                value == v32 || (value.is_nan() && v.is_nan()),
                "tag {tag} step {step}: {value} != {v}"
            );
        }
    }

    // Image.
    let img = &got["images"]["eval/frame"];
    assert_eq!(img.as_array().expect("images").len(), 1);
    assert_eq!(img[0]["step"], 7);
    assert_eq!(
        (img[0]["width"].as_u64(), img[0]["height"].as_u64()),
        (Some(5), Some(3))
    );
    assert_eq!(
        (img[0]["png_width"].as_u64(), img[0]["png_height"].as_u64()),
        (Some(5), Some(3))
    );

    // Histogram.
    let h = &got["histograms"]["weights/q"][0];
    assert_eq!(h["step"], 9);
    assert_eq!(f(&h["num"]), 1000.0);
    assert_eq!(f(&h["min"]), -5.0);
    assert_eq!(f(&h["max"]), 4.99);
    let sum: f64 = hist_values.iter().sum();
    assert!(
        (f(&h["sum"]) - sum).abs() < 1e-9,
        "sum {} vs {sum}",
        h["sum"]
    );
    let sum_sq: f64 = hist_values.iter().map(|v| v * v).sum();
    assert!((f(&h["sum_squares"]) - sum_sq).abs() < 1e-6);
    let buckets: Vec<f64> = h["bucket"]
        .as_array()
        .expect("buckets")
        .iter()
        .map(f)
        .collect();
    assert_eq!(buckets.len(), 30);
    assert_eq!(buckets.iter().sum::<f64>(), 1000.0);
    assert_eq!(h["bucket_limit"].as_array().expect("limits").len(), 30);

    // Text.
    let texts = got["texts"]["config"].as_array().expect("texts");
    assert_eq!(texts.len(), 2);
    assert_eq!(
        (texts[0]["step"].as_u64(), texts[0]["text"].as_str()),
        (Some(0), Some(text))
    );
    assert_eq!(
        (texts[1]["step"].as_u64(), texts[1]["text"].as_str()),
        (Some(5), Some("second"))
    );
    assert_eq!(texts[0]["plugin"], "text");

    // Nothing unexpected.
    assert_eq!(
        got["tags"]["tensors"]
            .as_array()
            .expect("tensor tags")
            .len(),
        1
    );
    assert_eq!(
        got["tags"]["images"].as_array().expect("image tags").len(),
        1
    );
    assert_eq!(
        got["tags"]["histograms"]
            .as_array()
            .expect("histogram tags")
            .len(),
        1
    );
}

#[test]
fn tensorboard_drops_steps_relogged_after_a_resume() {
    let dir = tempfile::tempdir().expect("tempdir");
    {
        let mut m = Metrics::create(dir.path()).expect("metrics");
        for step in 0..10 {
            m.scalar("loss", step, step as f64).expect("scalar");
        }
    }
    {
        let mut m = Metrics::resume(dir.path(), 4).expect("resume");
        for step in 5..8 {
            m.scalar("loss", step, 100.0 + step as f64).expect("scalar");
        }
    }
    let got = read_events(dir.path());
    let rows: Vec<(u64, f64)> = got["scalars"]["loss"]
        .as_array()
        .expect("rows")
        .iter()
        .map(|r| (r[0].as_u64().expect("step"), f(&r[1])))
        .collect();
    let want: Vec<(u64, f64)> = (0..5)
        .map(|s| (s, s as f64))
        .chain((5..8).map(|s| (s, 100.0 + s as f64)))
        .collect();
    assert_eq!(rows, want);
}
