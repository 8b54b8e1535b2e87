//! PNG charts drawn with plotters into memory, then written atomically.
//!
//! Text needs a system font through fontconfig (plotters' `ttf` feature; DejaVu is on the project's
//! machines). Charts are rendered into an RGB buffer first so that a failure never leaves a partial PNG.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

/// Errors of drawing or writing a chart; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing to draw.
    #[error("{path}: {what}")]
    Empty {
        /// The chart file.
        path: PathBuf,
        /// What is missing.
        what: String,
    },
    /// plotters failed (e.g. no usable font).
    #[error("drawing {path}: {message}")]
    Draw {
        /// The chart file.
        path: PathBuf,
        /// The drawing backend's message.
        message: String,
    },
    /// Encoding or writing failed.
    #[error("writing {path}: {message}")]
    Write {
        /// The chart file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
}

/// Size of every chart, in pixels.
pub const CHART_SIZE: (u32, u32) = (720, 420);

/// A vertical marker line on a chart, e.g. the mean or the CVaR of the plotted values.
#[derive(Clone, Debug)]
pub struct Marker {
    /// Legend label.
    pub label: String,
    /// Position on the x axis.
    pub x: f64,
}

/// Draw a histogram given its `edges` (`counts.len() + 1` increasing values) and `counts`, with vertical
/// `markers`, and write it as a PNG at `path`.
pub fn histogram_png(
    path: &Path,
    title: &str,
    x_label: &str,
    edges: &[f64],
    counts: &[u64],
    markers: &[Marker],
) -> Result<(), PlotError> {
    if counts.is_empty() || edges.len() != counts.len() + 1 {
        return Err(PlotError::Empty {
            path: path.to_path_buf(),
            what: format!(
                "a histogram needs n counts and n + 1 edges, got {} and {}",
                counts.len(),
                edges.len()
            ),
        });
    }
    render_png(path, CHART_SIZE, |root| {
        let (mut lo, mut hi) = (edges[0], edges[edges.len() - 1]);
        for m in markers {
            lo = lo.min(m.x);
            hi = hi.max(m.x);
        }
        if hi <= lo {
            hi = lo + 1.0;
        }
        let pad = 0.02 * (hi - lo);
        let top = counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 1.1;
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d((lo - pad)..(hi + pad), 0.0..top)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("count")
            .disable_x_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                Rectangle::new(
                    [(edges[i], 0.0), (edges[i + 1], c as f64)],
                    BLUE.mix(0.55).filled(),
                )
            }))
            .map_err(|e| e.to_string())?;
        let palette = [RED, GREEN, MAGENTA, BLACK];
        for (i, m) in markers.iter().enumerate() {
            let color = palette[i % palette.len()];
            chart
                .draw_series(LineSeries::new(
                    [(m.x, 0.0), (m.x, top)],
                    color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?
                .label(format!("{} = {:.3}", m.label, m.x))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        if !markers.is_empty() {
            draw_legend(&mut chart, SeriesLabelPosition::MiddleRight)?;
        }
        Ok(())
    })
}

/// The legend of every labelled series of `chart`, boxed on a near-white background at `position`.
fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())
}

/// A filled disk drawn under the paths of [`paths_png`] (e.g. a task's risky region or goal).
#[derive(Clone, Debug)]
pub struct Disk {
    /// Legend label.
    pub label: String,
    /// Centre.
    pub center: (f64, f64),
    /// Radius, in plot units.
    pub radius: f64,
    /// Fill colour.
    pub rgb: [u8; 3],
}

/// Draw 2-D paths (e.g. the agent's positions in each evaluation episode) over `disks` in the square
/// `[lo, hi]^2`, and write it as a PNG at `path`. Each path is a polyline; its start is a dot.
pub fn paths_png(
    path: &Path,
    title: &str,
    paths: &[Vec<(f64, f64)>],
    disks: &[Disk],
    (lo, hi): (f64, f64),
) -> Result<(), PlotError> {
    if paths.iter().all(|p| p.is_empty()) || hi <= lo {
        return Err(PlotError::Empty {
            path: path.to_path_buf(),
            what: "no path points to draw (or an empty square)".into(),
        });
    }
    render_png(path, (560u32, 560u32), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(32)
            .y_label_area_size(40)
            .build_cartesian_2d(lo..hi, lo..hi)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_mesh()
            .draw()
            .map_err(|e| e.to_string())?;
        for d in disks {
            let color = RGBColor(d.rgb[0], d.rgb[1], d.rgb[2]);
            // A disk as a filled polygon, so that its radius is in plot units on both axes.
            let ring: Vec<(f64, f64)> = (0..64)
                .map(|k| {
                    let t = k as f64 / 64.0 * std::f64::consts::TAU;
                    (
                        d.center.0 + d.radius * t.cos(),
                        d.center.1 + d.radius * t.sin(),
                    )
                })
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(
                    ring,
                    color.mix(0.35).filled(),
                )))
                .map_err(|e| e.to_string())?
                .label(d.label.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled())
                });
        }
        for p in paths {
            chart
                .draw_series(LineSeries::new(
                    p.iter().copied(),
                    BLUE.mix(0.5).stroke_width(1),
                ))
                .map_err(|e| e.to_string())?;
            if let Some(&start) = p.first() {
                chart
                    .draw_series(std::iter::once(Circle::new(start, 3, BLACK.filled())))
                    .map_err(|e| e.to_string())?;
            }
        }
        if !disks.is_empty() {
            draw_legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
        }
        Ok(())
    })
}

/// One panel of a grid chart: a title and one row per series (e.g. per algorithm).
#[derive(Clone, Debug)]
pub struct Panel<T> {
    /// Panel title, e.g. `stochastic / medium`.
    pub title: String,
    /// `(label, value)` rows.
    pub rows: Vec<(String, T)>,
}

/// Colours of the series of a grid chart, by row index.
const SERIES: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Panels side by side, `columns` per row of panels, each `panel` pixels.
fn panel_areas<'b>(
    root: &DrawingArea<BitMapBackend<'b>, Shift>,
    count: usize,
    columns: usize,
) -> Vec<DrawingArea<BitMapBackend<'b>, Shift>> {
    let columns = columns.min(count).max(1);
    root.split_evenly((count.div_ceil(columns), columns))
}

/// `(min, max)` of `values` for a panel's axis: `(0, 1)` when there are none, one unit wide when they
/// are all equal.
fn value_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    match (lo.is_finite(), hi > lo) {
        (false, _) => (0.0, 1.0),
        (true, false) => (lo, lo + 1.0),
        (true, true) => (lo, hi),
    }
}

/// Tick labels with as many decimals as a span of `span` needs.
fn tick_label(x: f64, span: f64) -> String {
    match span {
        s if s >= 20.0 => format!("{x:.0}"),
        s if s >= 2.0 => format!("{x:.1}"),
        _ => format!("{x:.2}"),
    }
}

fn grid_size(count: usize, columns: usize, panel: (u32, u32)) -> (u32, u32) {
    let columns = columns.min(count).max(1);
    (
        panel.0 * columns as u32,
        panel.1 * count.div_ceil(columns) as u32,
    )
}

/// Draw point estimates with intervals, `(estimate, lower, upper)` per row, one panel per group (e.g.
/// the IQM over seeds with its 95% interval per algorithm, one panel per reward and dataset), and
/// write a PNG at `path`.
pub fn intervals_png(
    path: &Path,
    x_label: &str,
    panels: &[Panel<(f64, f64, f64)>],
) -> Result<(), PlotError> {
    if panels.is_empty() || panels.iter().all(|p| p.rows.is_empty()) {
        return Err(PlotError::Empty {
            path: path.to_path_buf(),
            what: "no intervals to draw".into(),
        });
    }
    let columns = 3;
    let size = grid_size(panels.len(), columns, (420, 300));
    render_png(path, size, |root| {
        for (area, panel) in panel_areas(root, panels.len(), columns).iter().zip(panels) {
            let (lo, hi) = value_range(panel.rows.iter().flat_map(|(_, (e, l, u))| [*e, *l, *u]));
            let pad = 0.08 * (hi - lo);
            let n = panel.rows.len().max(1);
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(34)
                .y_label_area_size(90)
                .build_cartesian_2d((lo - pad)..(hi + pad), -0.5..(n as f64 - 0.5))
                .map_err(|e| e.to_string())?;
            let labels: Vec<String> = panel.rows.iter().map(|(l, _)| l.clone()).collect();
            let span = hi - lo;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .x_labels(5)
                .x_label_formatter(&|x| tick_label(*x, span))
                .disable_mesh()
                .y_labels(n)
                .y_label_formatter(&|y| {
                    let i = y.round();
                    if (y - i).abs() < 1e-6 && i >= 0.0 {
                        labels.get(i as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .draw()
                .map_err(|e| e.to_string())?;
            for (i, (_, (e, l, u))) in panel.rows.iter().enumerate() {
                let color = SERIES[i % SERIES.len()];
                let y = i as f64;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        [(*l, y), (*u, y)],
                        color.stroke_width(3),
                    )))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(std::iter::once(Circle::new((*e, y), 5, color.filled())))
                    .map_err(|e| e.to_string())?;
            }
        }
        Ok(())
    })
}

/// Draw each row's values as a step histogram on shared bins (e.g. every algorithm's evaluation
/// returns, pooled over seeds), one panel per group, and write a PNG at `path`.
pub fn histograms_png(
    path: &Path,
    x_label: &str,
    panels: &[Panel<Vec<f64>>],
    bins: usize,
) -> Result<(), PlotError> {
    if panels.is_empty()
        || panels
            .iter()
            .all(|p| p.rows.iter().all(|(_, v)| v.is_empty()))
    {
        return Err(PlotError::Empty {
            path: path.to_path_buf(),
            what: "no values to draw".into(),
        });
    }
    let columns = 3;
    let size = grid_size(panels.len(), columns, (420, 300));
    let bins = bins.max(1);
    render_png(path, size, |root| {
        for (area, panel) in panel_areas(root, panels.len(), columns).iter().zip(panels) {
            let (lo, hi) = value_range(panel.rows.iter().flat_map(|(_, v)| v.iter().copied()));
            let width = (hi - lo) / bins as f64;
            // Fractions of each row's values per bin, so rows with different counts compare.
            let fractions: Vec<Vec<f64>> = panel
                .rows
                .iter()
                .map(|(_, v)| {
                    let mut counts = vec![0.0; bins];
                    for &x in v {
                        let b = (((x - lo) / width) as usize).min(bins - 1);
                        counts[b] += 1.0;
                    }
                    let total = v.len().max(1) as f64;
                    counts.iter().map(|c| c / total).collect()
                })
                .collect();
            let top = fractions
                .iter()
                .flatten()
                .copied()
                .fold(0.0f64, f64::max)
                .max(1e-9)
                * 1.15;
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 18))
                .margin(10)
                .x_label_area_size(34)
                .y_label_area_size(48)
                .build_cartesian_2d(lo..hi, 0.0..top)
                .map_err(|e| e.to_string())?;
            let span = hi - lo;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc("fraction")
                .x_labels(5)
                .x_label_formatter(&|x| tick_label(*x, span))
                .y_labels(5)
                .disable_mesh()
                .draw()
                .map_err(|e| e.to_string())?;
            for (i, ((label, _), f)) in panel.rows.iter().zip(&fractions).enumerate() {
                let color = SERIES[i % SERIES.len()];
                let mut steps = vec![(lo, 0.0)];
                for (b, &y) in f.iter().enumerate() {
                    let x0 = lo + b as f64 * width;
                    steps.push((x0, y));
                    steps.push((x0 + width, y));
                }
                steps.push((hi, 0.0));
                chart
                    .draw_series(LineSeries::new(steps, color.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(|e| e.to_string())?;
        }
        Ok(())
    })
}

/// Draw with `paint` into an in-memory white bitmap of `size`, then write it as a PNG at `path`, so a
/// failed drawing never leaves a partial file. `paint` reports plotters' errors as strings.
fn render_png(
    path: &Path,
    (w, h): (u32, u32),
    paint: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<(), PlotError> {
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| e.to_string())
            .and_then(|()| paint(&root))
            .and_then(|()| root.present().map_err(|e| e.to_string()))
            .map_err(|message| PlotError::Draw {
                path: path.to_path_buf(),
                message,
            })?;
    }
    write_png(path, w, h, &rgb)
}

/// Encode an RGB buffer as PNG and write it atomically.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), PlotError> {
    let write = |message: String| PlotError::Write {
        path: path.to_path_buf(),
        message,
    };
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new(&mut bytes)
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| write(e.to_string()))?;
    lodac_core::fs::atomic_write(path, bytes).map_err(|e| write(e.to_string()))
}

use image::ImageEncoder as _;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_histogram_png() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("h.png");
        let edges = [0.0, 1.0, 2.0, 3.0];
        let markers = [
            Marker {
                label: "mean".into(),
                x: 1.5,
            },
            Marker {
                label: "CVaR_0.7".into(),
                x: 0.8,
            },
        ];
        histogram_png(&path, "returns", "return", &edges, &[3, 5, 1], &markers).expect("draw");
        let img = image::open(&path).expect("a PNG").to_rgb8();
        assert_eq!(img.dimensions(), CHART_SIZE);
        // Bars are drawn: some pixels are the bar colour (blue mixed with white), not all white.
        assert!(
            img.pixels().any(|p| p.0[2] > 200 && p.0[0] < 180),
            "no bars drawn"
        );
    }

    #[test]
    fn draws_interval_and_histogram_grids() {
        let dir = tempfile::tempdir().expect("tempdir");
        let panel = |title: &str| Panel {
            title: title.into(),
            rows: vec![
                ("lodac".to_string(), (27.0, 20.0, 30.0)),
                ("lompo".to_string(), (19.0, 15.0, 22.0)),
            ],
        };
        let path = dir.path().join("iqm.png");
        intervals_png(&path, "normalized mean", &[panel("a"), panel("b")]).expect("draw");
        let img = image::open(&path).expect("a PNG").to_rgb8();
        assert_eq!(img.dimensions(), (840, 300), "two panels side by side");
        // The first series' colour is drawn.
        assert!(
            img.pixels().any(|p| p.0 == [31, 119, 180]),
            "no interval drawn"
        );
        let path = dir.path().join("hist.png");
        let hist = Panel {
            title: "medium".into(),
            rows: vec![("lodac".to_string(), vec![1.0, 2.0, 2.5, 9.0])],
        };
        histograms_png(&path, "return", &[hist], 10).expect("draw");
        let img = image::open(&path).expect("a PNG").to_rgb8();
        assert!(
            img.pixels().any(|p| p.0 == [31, 119, 180]),
            "no histogram drawn"
        );
        assert!(intervals_png(&path, "x", &[]).is_err());
    }

    #[test]
    fn draws_paths_over_disks() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("p.png");
        let disk = Disk {
            label: "risky".into(),
            center: (0.0, 0.0),
            radius: 0.35,
            rgb: [220, 40, 40],
        };
        let paths = vec![vec![(-0.7, 0.0), (0.0, 0.5), (0.7, 0.0)]];
        paths_png(&path, "paths", &paths, &[disk], (-1.0, 1.0)).expect("draw");
        let img = image::open(&path).expect("a PNG").to_rgb8();
        // The disk's centre pixel is tinted red, and some path pixels are blue.
        assert!(
            img.pixels()
                .any(|p| p.0[0] > 200 && p.0[1] < 200 && p.0[2] < 200)
        );
        assert!(img.pixels().any(|p| p.0[2] > 200 && p.0[0] < 180));
        let err = paths_png(&path, "t", &[vec![]], &[], (-1.0, 1.0)).expect_err("empty");
        assert!(err.to_string().contains("p.png"), "{err}");
    }

    #[test]
    fn bad_shapes_are_errors_naming_the_file() {
        let err = histogram_png(Path::new("x.png"), "t", "x", &[0.0, 1.0], &[1, 2], &[])
            .expect_err("shape");
        assert!(err.to_string().contains("x.png"), "{err}");
    }
}
