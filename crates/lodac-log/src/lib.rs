//! Metrics and run bookkeeping for lodac.
//!
//! Training code logs through one [`Metrics`] handle per run folder, which writes a TensorBoard
//! event file ([`tensorboard`]), `metrics.csv` ([`csv_sink`]), `metrics.jsonl` ([`jsonl`]) and PNG
//! copies of images; long loops report through [`Progress`] ([`progress`]).

pub mod csv_sink;
pub mod error;
pub mod jsonl;
pub mod metrics;
pub mod progress;
pub mod run_dir;
pub mod tensorboard;

pub use csv_sink::{CsvSink, MetricsTable, read_metrics_csv};
pub use error::LogError;
pub use jsonl::JsonlSink;
pub use metrics::Metrics;
pub use progress::{Progress, ProgressMode};
pub use tensorboard::{EventWriter, Histogram};
