//! Learning curves of a run as one PNG: one panel per metric, x = env steps.
//!
//! A panel is a metric name (`charts/episodic_return`) or a group ending in `/`
//! (`losses/rainbow/`: every metric under it, one line each with a legend). Drawn with plotters
//! into an RGB buffer and encoded with the png crate, so no image-encoder feature is needed. Long
//! series are averaged down to at most [`MAX_POINTS_PER_LINE`] points; NaN and ±inf are skipped.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::error::{io_err, Result, RunDirError};
use super::metrics;
use super::metrics_csv::{read_metrics_csv, MetricPoint, MetricsTable};

/// Pixel size of one panel (width, height).
pub const PANEL_SIZE: (u32, u32) = (640, 360);
/// Panels per row of the figure.
pub const PANEL_COLUMNS: u32 = 2;
/// Points drawn per line at most (longer series are bucket-averaged).
pub const MAX_POINTS_PER_LINE: usize = 2_000;

/// The panels `plot_run` draws when the run has them, in order.
pub const DEFAULT_PANELS: &[&str] = &[
    metrics::EPISODIC_RETURN,
    metrics::TEST_SUCCESS,
    metrics::GRAPH_COVERAGE,
    metrics::TEST_REACHED_GRAPH,
    metrics::LOSS_DYNAMICS,
    metrics::LOSS_DIAYN,
    "losses/rainbow/",
    "losses/ppo_",
    metrics::SPS,
];

/// Plot the run's usual curves (those of [`DEFAULT_PANELS`] it has; every metric if none) from
/// `run_dir/metrics.csv` to `out_png`. Returns the panels drawn.
pub fn plot_run(run_dir: &Path, out_png: &Path) -> Result<Vec<String>> {
    let table = read_metrics_csv(&run_dir.join(super::directory::METRICS_FILE))?;
    let mut panels: Vec<String> = DEFAULT_PANELS
        .iter()
        .filter(|p| !lines_of(&table, p).is_empty())
        .map(|p| p.to_string())
        .collect();
    if panels.is_empty() {
        panels = table.names().map(str::to_string).collect();
    }
    let refs: Vec<&str> = panels.iter().map(String::as_str).collect();
    plot_metrics(&table, &refs, out_png)?;
    Ok(panels)
}

/// The figure size for `n` panels.
pub fn figure_size(n: usize) -> (u32, u32) {
    let n = n.max(1) as u32;
    let cols = n.min(PANEL_COLUMNS);
    (cols * PANEL_SIZE.0, n.div_ceil(cols) * PANEL_SIZE.1)
}

/// The (name, points) lines of a panel: the metric itself, or every metric with the panel's
/// prefix when it ends in `/` or `_`.
fn lines_of<'t>(table: &'t MetricsTable, panel: &str) -> Vec<(&'t str, &'t [MetricPoint])> {
    if panel.ends_with('/') || panel.ends_with('_') {
        table
            .series
            .iter()
            .filter(|(n, _)| n.starts_with(panel))
            .map(|(n, p)| (n.as_str(), p.as_slice()))
            .collect()
    } else {
        table
            .series
            .get_key_value(panel)
            .map(|(n, p)| (n.as_str(), p.as_slice()))
            .into_iter()
            .collect()
    }
}

/// Finite points, bucket-averaged down to `MAX_POINTS_PER_LINE`.
fn drawable(points: &[MetricPoint]) -> Vec<(f64, f64)> {
    let finite: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.value.is_finite())
        .map(|p| (p.step as f64, p.value))
        .collect();
    let bucket = finite.len().div_ceil(MAX_POINTS_PER_LINE).max(1);
    finite
        .chunks(bucket)
        .map(|c| {
            let n = c.len() as f64;
            (
                c.iter().map(|p| p.0).sum::<f64>() / n,
                c.iter().map(|p| p.1).sum::<f64>() / n,
            )
        })
        .collect()
}

/// A non-empty range around `lo..hi` with a little headroom.
fn padded(lo: f64, hi: f64) -> std::ops::Range<f64> {
    if !(lo.is_finite() && hi.is_finite()) {
        return 0.0..1.0;
    }
    let span = hi - lo;
    let pad = if span > 0.0 {
        0.05 * span
    } else {
        0.5 * lo.abs().max(1.0)
    };
    (lo - pad)..(hi + pad)
}

/// Draw `panels` of `table` into `out_png` ([`figure_size`] pixels).
pub fn plot_metrics(table: &MetricsTable, panels: &[&str], out_png: &Path) -> Result<()> {
    let (w, h) = figure_size(panels.len());
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    let plot_err = |e: String| RunDirError::Plot {
        path: out_png.to_path_buf(),
        msg: e,
    };
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(e.to_string()))?;
        let cols = panels.len().clamp(1, PANEL_COLUMNS as usize);
        let areas = root.split_evenly((panels.len().div_ceil(cols).max(1), cols));
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, table, panel).map_err(plot_err)?;
        }
        root.present().map_err(|e| plot_err(e.to_string()))?;
    }
    write_png(out_png, w, h, &rgb)
}

/// One panel: title, axes, one line per metric (legend if several).
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    table: &MetricsTable,
    panel: &str,
) -> std::result::Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let lines: Vec<(&str, Vec<(f64, f64)>)> = lines_of(table, panel)
        .into_iter()
        .map(|(n, p)| (n, drawable(p)))
        .collect();
    let all = lines.iter().flat_map(|(_, p)| p.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let title = panel.trim_end_matches(['/', '_']);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(padded(x0.min(0.0), x1), padded(y0, y1))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|x| short_number(*x))
        .y_label_formatter(&|y| value_label(*y))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    if lines.iter().all(|(_, p)| p.is_empty()) {
        let style = ("sans-serif", 18).into_font().color(&RED);
        area.draw_text("no finite values", &style, (20, 40))
            .map_err(err)?;
        return Ok(());
    }
    for (i, (name, points)) in lines.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let label = name
            .strip_prefix(panel)
            .filter(|s| !s.is_empty())
            .unwrap_or(name)
            .to_string();
        chart
            .draw_series(LineSeries::new(
                points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    if lines.len() > 1 {
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// 2_000_000 → "2M", 150_000 → "150k", 2_500 → "2.5k".
fn short_number(x: f64) -> String {
    let trim = |s: String| s.trim_end_matches('0').trim_end_matches('.').to_string();
    match x.abs() {
        a if a >= 1e6 => format!("{}M", trim(format!("{:.2}", x / 1e6))),
        a if a >= 1e3 => format!("{}k", trim(format!("{:.1}", x / 1e3))),
        _ => trim(format!("{x:.1}")),
    }
}

/// Y-axis labels: up to 3 decimals without trailing zeros; large values shortened.
fn value_label(y: f64) -> String {
    if y.abs() >= 1e5 {
        return short_number(y);
    }
    let text = format!("{y:.3}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".into()
    } else {
        text.to_string()
    }
}

/// Encode an RGB buffer as PNG.
pub(crate) fn write_png(path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<()> {
    let file = std::fs::File::create(path).map_err(io_err("create", path))?;
    let png_err = |e: png::EncodingError| RunDirError::Plot {
        path: PathBuf::from(path),
        msg: e.to_string(),
    };
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    // Plots are flat colours: the best deflate with per-row filters makes them a few dozen KB
    // (figures are committed with the results).
    encoder.set_compression(png::Compression::Best);
    encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = encoder.write_header().map_err(png_err)?;
    writer.write_image_data(rgb).map_err(png_err)?;
    writer.finish().map_err(png_err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run_dir::metrics::MetricsWriter;
    use crate::run_dir::test_dir::TestDir;

    #[test]
    fn plot_run_writes_a_png_of_the_expected_size_with_the_curves() {
        let dir = TestDir::new("plot_run");
        let mut w =
            MetricsWriter::open(&dir.path().join("metrics.csv"), &dir.path().join("tb")).unwrap();
        for i in 0..200u64 {
            let step = i * 1_000;
            let t = i as f64 / 200.0;
            w.scalar(metrics::EPISODIC_RETURN, step, t * t).unwrap();
            w.scalar(metrics::LOSS_DYNAMICS, step, (-3.0 * t).exp())
                .unwrap();
            w.scalar(&metrics::rainbow_loss("agent"), step, 1.0 - 0.5 * t)
                .unwrap();
            w.scalar(&metrics::rainbow_loss("printer"), step, 0.8 - 0.2 * t)
                .unwrap();
        }
        w.scalar(metrics::TEST_SUCCESS, 100_000, f64::NAN).unwrap();
        drop(w);

        let out = dir.path().join("curves.png");
        let panels = plot_run(dir.path(), &out).unwrap();
        assert_eq!(
            panels,
            [
                metrics::EPISODIC_RETURN,
                metrics::TEST_SUCCESS,
                metrics::LOSS_DYNAMICS,
                "losses/rainbow/"
            ]
        );
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let (w, h) = (reader.info().width, reader.info().height);
        assert_eq!((w, h), figure_size(4));
        assert_eq!((w, h), (2 * PANEL_SIZE.0, 2 * PANEL_SIZE.1));
        let mut rgb = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut rgb).unwrap();
        // The first series colour of Palette99 must be drawn in the top-left panel (the return curve).
        let [r, g, b, _] = {
            let c = Palette99::pick(0).to_rgba();
            [c.0, c.1, c.2, 0]
        };
        let hits = rgb
            .chunks_exact(3)
            .enumerate()
            .filter(|(i, px)| {
                let (x, y) = (*i as u32 % w, *i as u32 / w);
                x < PANEL_SIZE.0 && y < PANEL_SIZE.1 && px[0] == r && px[1] == g && px[2] == b
            })
            .count();
        assert!(hits > 300, "only {hits} curve pixels in the return panel");
    }

    #[test]
    fn a_missing_metrics_file_is_named() {
        let dir = TestDir::new("plot_missing");
        let err = plot_run(dir.path(), &dir.path().join("x.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("metrics.csv"), "{err}");
    }

    #[test]
    fn number_labels_are_short() {
        assert_eq!(short_number(2_000_000.0), "2M");
        assert_eq!(short_number(150_000.0), "150k");
        assert_eq!(short_number(2_500.0), "2.5k");
        assert_eq!(short_number(0.0), "0");
        assert_eq!(value_label(1002.0), "1002");
        assert_eq!(value_label(0.25), "0.25");
        assert_eq!(value_label(-0.0001), "0");
        assert_eq!(value_label(3.5e6), "3.5M");
    }
}
