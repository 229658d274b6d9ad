//! metrics.csv in long format: one `step,wall_time,name,value` row per scalar.
//!
//! A long table has one fixed header, so a metric first logged late in a run (a new factor's
//! Rainbow loss, the first test success) appends rows without rewriting the file. `step` is env
//! steps, `wall_time` seconds since the Unix epoch. Metric names never contain `,` or a line break
//! (checked by [`super::metrics::check_metric_name`]), so no quoting is needed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::error::{io_err, Result, RunDirError};

/// The header line of every metrics.csv.
pub const CSV_HEADER: &str = "step,wall_time,name,value";

/// One logged value of a metric.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricPoint {
    /// Env steps when it was logged.
    pub step: u64,
    /// Seconds since the Unix epoch.
    pub wall_time: f64,
    /// The value.
    pub value: f64,
}

/// metrics.csv loaded back: each metric's points in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MetricsTable {
    /// Metric name → its points.
    pub series: BTreeMap<String, Vec<MetricPoint>>,
}

impl MetricsTable {
    /// The points of one metric (empty if it was never logged).
    pub fn get(&self, name: &str) -> &[MetricPoint] {
        self.series.get(name).map(Vec::as_slice).unwrap_or(&[])
    }

    /// The last logged value of a metric.
    pub fn last(&self, name: &str) -> Option<MetricPoint> {
        self.get(name).last().copied()
    }

    /// Every metric name, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.series.keys().map(String::as_str)
    }
}

/// One CSV row for a scalar (with its line break).
pub fn format_row(step: u64, wall_time: f64, name: &str, value: f64) -> String {
    // `{:?}` of f64 prints the shortest text that parses back to the same bits (and NaN / inf).
    format!("{step},{wall_time:.3},{name},{value:?}\n")
}

/// Load metrics.csv; a malformed line gives an error with its line number and text.
pub fn read_metrics_csv(path: &Path) -> Result<MetricsTable> {
    let text = std::fs::read_to_string(path).map_err(io_err("read", path))?;
    parse_metrics_csv(&text, path)
}

/// Parse metrics.csv text; `path` only labels errors.
pub fn parse_metrics_csv(text: &str, path: &Path) -> Result<MetricsTable> {
    let bad = |line: usize, raw: &str, why: String| RunDirError::MetricsLine {
        path: PathBuf::from(path),
        line,
        text: raw.to_string(),
        why,
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim_end() == CSV_HEADER => {}
        Some((_, header)) => return Err(bad(1, header, format!("header must be `{CSV_HEADER}`"))),
        None => {
            return Err(bad(
                1,
                "",
                format!("empty file; header must be `{CSV_HEADER}`"),
            ))
        }
    }
    let mut table = MetricsTable::default();
    for (index, raw) in lines {
        let line = index + 1;
        let row = raw.trim_end_matches('\r');
        if row.is_empty() {
            continue;
        }
        let fields: Vec<&str> = row.split(',').collect();
        let [step, wall_time, name, value] = fields[..] else {
            return Err(bad(
                line,
                raw,
                format!("expected 4 fields, found {}", fields.len()),
            ));
        };
        let step = step
            .parse::<u64>()
            .map_err(|e| bad(line, raw, format!("step {step:?}: {e}")))?;
        let wall_time = wall_time
            .parse::<f64>()
            .map_err(|e| bad(line, raw, format!("wall_time {wall_time:?}: {e}")))?;
        if name.is_empty() {
            return Err(bad(line, raw, "empty metric name".into()));
        }
        let value = value
            .parse::<f64>()
            .map_err(|e| bad(line, raw, format!("value {value:?}: {e}")))?;
        table
            .series
            .entry(name.to_string())
            .or_default()
            .push(MetricPoint {
                step,
                wall_time,
                value,
            });
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_parse_back_bit_exact() {
        let mut text = format!("{CSV_HEADER}\n");
        text += &format_row(5, 1.25, "charts/SPS", 0.1 + 0.2);
        text += &format_row(7, 2.0, "losses/dynamics", f64::NAN);
        text += &format_row(9, 3.0, "charts/SPS", -1e-300);
        let table = parse_metrics_csv(&text, Path::new("m.csv")).unwrap();
        assert_eq!(table.get("charts/SPS").len(), 2);
        assert_eq!(table.get("charts/SPS")[0].value, 0.1 + 0.2);
        assert_eq!(table.last("charts/SPS").unwrap().value, -1e-300);
        assert!(table.get("losses/dynamics")[0].value.is_nan());
        assert_eq!(
            table.names().collect::<Vec<_>>(),
            ["charts/SPS", "losses/dynamics"]
        );
    }

    #[test]
    fn malformed_lines_are_named() {
        let cases = [
            ("step,value\n", ":1:", "header"),
            ("", ":1:", "empty file"),
            (
                "step,wall_time,name,value\n1,2.0,a,3\n2,2.0,a\n",
                ":3:",
                "expected 4 fields",
            ),
            (
                "step,wall_time,name,value\n-1,2.0,a,3\n",
                ":2:",
                "step \"-1\"",
            ),
            (
                "step,wall_time,name,value\n1,2.0,a,x\n",
                ":2:",
                "value \"x\"",
            ),
            (
                "step,wall_time,name,value\n1,2.0,,3\n",
                ":2:",
                "empty metric name",
            ),
        ];
        for (text, line, why) in cases {
            let err = parse_metrics_csv(text, Path::new("run/metrics.csv"))
                .unwrap_err()
                .to_string();
            assert!(err.contains(&format!("run/metrics.csv{line}")), "{err}");
            assert!(err.contains(why), "{err}");
        }
    }
}
