//! A sweep's results: one CSV row per run, and a figure of one metric against one parameter,
//! one line per setting of the other grid keys (seeds averaged).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use toml::Value;

use super::execute::RunOutcome;
use super::plan::{PlotSpec, value_text};
use crate::report::plot::{Band, Figure, Line, LineStyle, Panel, Rule};
use crate::report::{Distribution, ReportError, Summary};

/// What a sweep keeps of one run for its CSV and figure: the run's place in the plan and its
/// metrics, or why it failed. A whole sweep makes these from its runs' summaries; `ncs sweep
/// --merge` reads them from the shards' partial results, so both write the same CSV.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRow {
    /// Directory name, e.g. `p003-s2`.
    pub name: String,
    /// Grid point index.
    pub point: usize,
    /// The seed.
    pub seed: u64,
    /// The grid values of the point, in grid order.
    pub params: Vec<(String, Value)>,
    /// Its figures, or why it failed.
    pub result: Result<RunFigures, String>,
}

/// The figures of a run that succeeded.
#[derive(Debug, Clone, PartialEq)]
pub struct RunFigures {
    /// [`metrics`] of its summary, in that order.
    pub metrics: Vec<(String, f64)>,
    /// Name and unit of each tracked output (for the figure's axis labels).
    pub outputs: Vec<(String, String)>,
}

impl RunFigures {
    /// The figures of `summary`.
    pub fn of(summary: &Summary) -> RunFigures {
        RunFigures {
            metrics: metrics(summary),
            outputs: summary
                .tracking
                .iter()
                .map(|t| (t.name.clone(), t.unit.clone()))
                .collect(),
        }
    }
}

impl RunRow {
    /// The row of a run [`super::execute`] made.
    pub fn of(outcome: &RunOutcome) -> RunRow {
        RunRow {
            name: outcome.spec.name.clone(),
            point: outcome.spec.point,
            seed: outcome.spec.seed,
            params: outcome.spec.params.clone(),
            result: outcome
                .result
                .as_ref()
                .map(RunFigures::of)
                .map_err(Clone::clone),
        }
    }
}

/// The rows of `outcomes`, in their order.
pub fn rows(outcomes: &[RunOutcome]) -> Vec<RunRow> {
    outcomes.iter().map(RunRow::of).collect()
}

/// The sweep figure's axes, `[sweep.plot]` with its defaults filled in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SweepFigure {
    /// X axis: a grid key or a metric (default: the first grid key, else the mean round trip).
    pub x: String,
    /// Y axis: a metric (default: `niae.0` with a baseline, else `iae.0`).
    pub metric: String,
    /// With `x` a metric, the grid key along each line (default: the first grid key).
    pub along: Option<String>,
}

impl SweepFigure {
    /// `plot` with defaults for a sweep with grid `keys`, and with a baseline or not.
    pub fn of(plot: &PlotSpec, keys: &[String], baseline: bool) -> SweepFigure {
        SweepFigure {
            x: plot
                .x
                .clone()
                .or_else(|| keys.first().cloned())
                .unwrap_or_else(|| "round-trip-ms.mean".to_owned()),
            metric: plot.metric.clone().unwrap_or_else(|| {
                if baseline {
                    "niae.0".to_owned()
                } else {
                    "iae.0".to_owned()
                }
            }),
            along: plot.along.clone(),
        }
    }
}

impl SweepFigure {
    /// Checks the axes before anything runs: `metric` must be a metric a run gives (see
    /// [`metric_names`], for a plant with `outputs` outputs, `niae.i` only with a baseline),
    /// `x` a grid key or such a metric, `along` a grid key.
    pub fn check(&self, keys: &[String], outputs: usize, baseline: bool) -> Result<(), String> {
        let names = metric_names(outputs, baseline);
        let listed = || {
            let mut all = keys.to_vec();
            all.extend(names.iter().cloned());
            all.join(", ")
        };
        if !names.contains(&self.metric) {
            let hint = if self.metric.starts_with("niae.") && !baseline {
                " (niae needs a baseline: --baseline or [sweep.baseline])"
            } else {
                ""
            };
            return Err(format!(
                "metric {:?}: expected one of {}{hint}",
                self.metric,
                names.join(", ")
            ));
        }
        if !keys.contains(&self.x) && !names.contains(&self.x) {
            return Err(format!(
                "x {:?}: expected a grid key or a metric, one of {}",
                self.x,
                listed()
            ));
        }
        if let Some(along) = &self.along
            && !keys.contains(along)
        {
            return Err(format!(
                "along {along:?}: expected a grid key, one of {}",
                if keys.is_empty() {
                    "(the sweep has no grid)".to_owned()
                } else {
                    keys.join(", ")
                }
            ));
        }
        Ok(())
    }
}

/// Every name [`metrics`] can give for a run of a plant with `outputs` outputs (`niae.i` only
/// `with_baseline`).
pub fn metric_names(outputs: usize, with_baseline: bool) -> Vec<String> {
    let mut names = Vec::new();
    for i in 0..outputs {
        for m in ["iae", "ise", "max-abs-error", "rms-error"] {
            names.push(format!("{m}.{i}"));
        }
        if with_baseline {
            names.push(format!("niae.{i}"));
        }
    }
    for delay in ["tau-sc-ms", "tau-ca-ms", "round-trip-ms"] {
        for stat in ["mean", "p50", "p99", "max"] {
            names.push(format!("{delay}.{stat}"));
        }
    }
    for n in [
        "loss-sc-percent",
        "loss-ca-percent",
        "stroke-limit-contacts",
        "actuator-underruns",
    ] {
        names.push(n.to_owned());
    }
    names
}

/// Name and unit of each output, from the first row that succeeded.
pub fn outputs(rows: &[RunRow]) -> Vec<(String, String)> {
    rows.iter()
        .find_map(|r| r.result.as_ref().ok())
        .map(|f| f.outputs.clone())
        .unwrap_or_default()
}

/// The summary's figures as flat `(name, value)` pairs: the CSV's metric columns and what
/// `--metric` and `--x` can name. Per output `i`: `iae.i`, `ise.i`, `max-abs-error.i`,
/// `rms-error.i`, `niae.i`; per delay (`tau-sc-ms`, `tau-ca-ms`, `round-trip-ms`): `.mean`,
/// `.p50`, `.p99`, `.max`; `loss-sc-percent`, `loss-ca-percent`, `stroke-limit-contacts`,
/// `actuator-underruns`.
pub fn metrics(s: &Summary) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for t in &s.tracking {
        let i = t.output;
        out.push((format!("iae.{i}"), t.error.iae));
        out.push((format!("ise.{i}"), t.error.ise));
        out.push((format!("max-abs-error.{i}"), t.error.max_abs_error));
        out.push((format!("rms-error.{i}"), t.error.rms_error));
        if let Some(n) = t.normalized_iae {
            out.push((format!("niae.{i}"), n));
        }
    }
    let mut delay = |name: &str, d: &Option<Distribution>| {
        if let Some(d) = d {
            for (stat, v) in [
                ("mean", d.mean),
                ("p50", d.p50),
                ("p99", d.p99),
                ("max", d.max),
            ] {
                out.push((format!("{name}.{stat}"), v));
            }
        }
    };
    delay("tau-sc-ms", &s.delays.tau_sc_ms);
    delay("tau-ca-ms", &s.delays.tau_ca_ms);
    delay("round-trip-ms", &s.delays.round_trip_ms);
    if let Some(d) = &s.packets.sensor_to_controller {
        out.push(("loss-sc-percent".into(), d.loss_percent));
    }
    if let Some(d) = &s.packets.controller_to_actuator {
        out.push(("loss-ca-percent".into(), d.loss_percent));
    }
    out.push((
        "stroke-limit-contacts".into(),
        s.faults.stroke_limit_contacts.iter().sum::<u64>() as f64,
    ));
    if let Some(u) = s.faults.actuator_underruns {
        out.push(("actuator-underruns".into(), u as f64));
    }
    out
}

fn cell(text: &str) -> String {
    // Error messages may hold commas and quotes: quote them the CSV way.
    if text.contains([',', '"', '\n']) {
        format!("\"{}\"", text.replace('"', "\"\"").replace('\n', " "))
    } else {
        text.to_owned()
    }
}

/// The CSV text: `run,point,seed,<grid keys>,status,<metrics>,error`.
pub fn csv(keys: &[String], outcomes: &[RunOutcome]) -> String {
    csv_of_rows(keys, &rows(outcomes))
}

/// [`csv`] of rows.
pub fn csv_of_rows(keys: &[String], runs: &[RunRow]) -> String {
    let mut names: Vec<String> = Vec::new();
    let rows: Vec<BTreeMap<String, f64>> = runs
        .iter()
        .map(|o| match &o.result {
            Ok(f) => {
                for (name, _) in &f.metrics {
                    if !names.contains(name) {
                        names.push(name.clone());
                    }
                }
                f.metrics.iter().cloned().collect()
            }
            Err(_) => BTreeMap::new(),
        })
        .collect();
    let mut out = String::from("run,point,seed");
    for k in keys {
        out.push(',');
        out.push_str(&cell(k));
    }
    out.push_str(",status");
    for n in &names {
        out.push(',');
        out.push_str(n);
    }
    out.push_str(",error\n");
    for (o, row) in runs.iter().zip(&rows) {
        // Writing to a String cannot fail.
        let _ = write!(out, "{},{},{}", o.name, o.point, o.seed);
        for (_, v) in &o.params {
            out.push(',');
            out.push_str(&cell(&value_text(v)));
        }
        out.push_str(if o.result.is_ok() { ",ok" } else { ",failed" });
        for n in &names {
            out.push(',');
            if let Some(v) = row.get(n) {
                let _ = write!(out, "{v}");
            }
        }
        out.push(',');
        if let Err(e) = &o.result {
            out.push_str(&cell(e));
        }
        out.push('\n');
    }
    out
}

/// Writes the CSV to `path`.
pub fn write_csv(path: &Path, keys: &[String], outcomes: &[RunOutcome]) -> Result<(), ReportError> {
    write_csv_of_rows(path, keys, &rows(outcomes))
}

/// Writes the CSV of rows to `path`.
pub fn write_csv_of_rows(path: &Path, keys: &[String], runs: &[RunRow]) -> Result<(), ReportError> {
    std::fs::write(path, csv_of_rows(keys, runs)).map_err(|e| ReportError::write(path, e))
}

/// A grid value as a number for an axis: TOML numbers as they are, strings by their leading
/// number (`"20ms"` is 20, `"7.5%"` is 7.5).
pub fn numeric(v: &Value) -> Option<f64> {
    match v {
        Value::Integer(i) => Some(*i as f64),
        Value::Float(f) => Some(*f),
        Value::String(s) => {
            let end = s
                .char_indices()
                .find(|(i, c)| {
                    !(c.is_ascii_digit() || *c == '.' || (*i == 0 && (*c == '-' || *c == '+')))
                })
                .map_or(s.len(), |(i, _)| i);
            s[..end].parse().ok()
        }
        _ => None,
    }
}

/// One line of the sweep figure: its label, `(x, median metric)` points sorted by x, and
/// the range of the metric over each point's seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepLine {
    /// The other grid keys' values ([`readable`]).
    pub label: String,
    /// `(x, y)`: the medians over the point's seeds.
    pub points: Vec<(f64, f64)>,
    /// `(x, lowest y, highest y)` over the point's seeds, in the order of `points`.
    pub ranges: Vec<(f64, f64, f64)>,
}

/// The median of `values` (the mean of the two middle ones for an even count); NaN for none.
fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// Grid values as a legend label: each key by the shortest tail of its dotted path that no
/// other key of `params` ends with (`network.downlink.juggle` is `juggle`, unless an uplink
/// juggle is in the grid too: `downlink.juggle`), then ` = ` and its value.
pub fn readable(params: &[(String, Value)]) -> String {
    let tail = |key: &str, segments: usize| -> String {
        let parts: Vec<&str> = key.split('.').collect();
        parts[parts.len().saturating_sub(segments)..].join(".")
    };
    params
        .iter()
        .map(|(key, value)| {
            let depth = key.split('.').count();
            let unique = (1..=depth)
                .map(|n| tail(key, n))
                .find(|short| {
                    params
                        .iter()
                        .filter(|(other, _)| other != key)
                        .all(|(other, _)| {
                            !(other == short || other.ends_with(&format!(".{short}")))
                        })
                })
                .unwrap_or_else(|| key.clone());
            format!("{unique} = {}", value_text(value))
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// Groups the successful runs into lines: `x` is a grid key or a metric, `metric` a metric,
/// `along` the grid key that varies along a line (the others make one line per setting). When
/// `x` is a grid key, `along` is `x`; when `x` is a metric (the measured round trip, say),
/// `along` is the key that drives it, by default the first grid key. Runs of one grid point
/// (its seeds) become one point: the mean of `metric`, and of `x` when `x` is a metric.
pub fn lines(
    outcomes: &[RunOutcome],
    x: &str,
    metric: &str,
    along: Option<&str>,
) -> Result<Vec<SweepLine>, String> {
    lines_of_rows(&rows(outcomes), x, metric, along)
}

/// [`lines`] of rows.
pub fn lines_of_rows(
    runs: &[RunRow],
    x: &str,
    metric: &str,
    along: Option<&str>,
) -> Result<Vec<SweepLine>, String> {
    // point index -> (label, xs, ys)
    let mut points: BTreeMap<usize, (String, Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for o in runs {
        let Ok(figures) = &o.result else { continue };
        let m: BTreeMap<String, f64> = figures.metrics.iter().cloned().collect();
        let y = *m.get(metric).ok_or_else(|| {
            format!(
                "run {} has no metric `{metric}` (it has: {})",
                o.name,
                m.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })?;
        let xv = match o.params.iter().find(|(k, _)| k == x) {
            Some((_, v)) => numeric(v).ok_or_else(|| {
                format!("the x parameter `{x}` has a value that is not a number: {v}")
            })?,
            None => *m
                .get(x)
                .ok_or_else(|| format!("`{x}` is neither a grid key nor a metric"))?,
        };
        let along = if o.params.iter().any(|(k, _)| k == x) {
            Some(x)
        } else {
            along.or_else(|| o.params.first().map(|(k, _)| k.as_str()))
        };
        let others: Vec<(String, Value)> = o
            .params
            .iter()
            .filter(|(k, _)| Some(k.as_str()) != along)
            .cloned()
            .collect();
        let label = if others.is_empty() {
            metric.to_owned()
        } else {
            readable(&others)
        };
        let entry = points
            .entry(o.point)
            .or_insert_with(|| (label, Vec::new(), Vec::new()));
        entry.1.push(xv);
        entry.2.push(y);
    }
    let mut by_label: Vec<SweepLine> = Vec::new();
    for (_, (label, xs, ys)) in points {
        let x = median(&xs);
        let p = (x, median(&ys));
        let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        match by_label.iter_mut().find(|l| l.label == label) {
            Some(line) => {
                line.points.push(p);
                line.ranges.push((x, lo, hi));
            }
            None => by_label.push(SweepLine {
                label,
                points: vec![p],
                ranges: vec![(x, lo, hi)],
            }),
        }
    }
    for line in &mut by_label {
        line.points.sort_by(|a, b| a.0.total_cmp(&b.0));
        line.ranges.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(by_label)
}

/// An axis label for a metric name (`niae.0` is "normalized IAE, x-position"); `outputs`
/// names and units the outputs (from any run's summary). Grid keys are returned as they are.
pub fn axis_label(name: &str, outputs: &[(String, String)]) -> String {
    let (base, index) = match name.rsplit_once('.') {
        Some((b, i)) => (b, i),
        None => (name, ""),
    };
    if let Ok(i) = index.parse::<usize>() {
        let (output, unit) = outputs
            .get(i)
            .cloned()
            .unwrap_or_else(|| (format!("output {i}"), String::new()));
        let with = |what: &str, u: String| {
            if u.is_empty() {
                format!("{what}, {output}")
            } else {
                format!("{what}, {output} ({u})")
            }
        };
        return match base {
            "iae" => with("IAE", format!("{unit}·s")),
            "ise" => with("ISE", format!("{unit}²·s")),
            "max-abs-error" => with("max |error|", unit),
            "rms-error" => with("RMS error", unit),
            "niae" => with("normalized IAE", String::new()),
            _ => name.to_owned(),
        };
    }
    let delay = |what: &str| -> String {
        let stat = match index {
            "mean" => "mean",
            "p50" => "median",
            "p99" => "99th percentile",
            "max" => "max",
            other => other,
        };
        format!("{stat} {what} (ms)")
    };
    match base {
        "tau-sc-ms" => delay("τ_sc"),
        "tau-ca-ms" => delay("τ_ca"),
        "round-trip-ms" => delay("round trip"),
        "loss-sc-percent" => "loss sensor → controller (%)".into(),
        "loss-ca-percent" => "loss controller → actuator (%)".into(),
        _ => name.to_owned(),
    }
}

/// The sweep figure (`{stem}.png`, `{stem}.svg` in `dir`); returns the file names. `x_label`
/// and `y_label` come from [`axis_label`]. Each line is the median over the seeds, with the
/// seeds' range as a band of its colour (only where a point has more than one seed); a
/// normalized-IAE metric (`metric` `niae.*`) gets the line nIAE = 1, the baseline's level.
pub fn plot(
    dir: &Path,
    stem: &str,
    title: &str,
    lines: &[SweepLine],
    metric: &str,
    (x_label, y_label): (&str, &str),
) -> Result<Vec<String>, ReportError> {
    let seeded = lines
        .iter()
        .any(|l| l.ranges.iter().any(|(_, lo, hi)| hi > lo));
    let bands = if seeded {
        lines
            .iter()
            .enumerate()
            .map(|(i, l)| Band {
                label: format!("{}: seed range", l.label),
                points: l.ranges.clone(),
                color: i,
            })
            .collect()
    } else {
        Vec::new()
    };
    let rules = if metric.starts_with("niae") {
        vec![Rule {
            label: "nIAE = 1 (the baseline's IAE)".to_owned(),
            y: 1.0,
        }]
    } else {
        Vec::new()
    };
    let figure = Figure {
        title: title.to_owned(),
        panels: vec![Panel {
            title: format!("{y_label} against {x_label}: median over seeds"),
            x_label: x_label.to_owned(),
            y_label: y_label.to_owned(),
            lines: lines
                .iter()
                .enumerate()
                .map(|(i, l)| Line {
                    label: l.label.clone(),
                    points: l.points.clone(),
                    color: i,
                    style: LineStyle::Markers,
                })
                .collect(),
            y_from_zero: true,
            bands,
            rules,
            ..Panel::default()
        }],
        rows: 1,
        columns: 1,
        size: (1200, 800),
    };
    figure.write(dir, stem)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_from_values() {
        assert_eq!(numeric(&Value::Integer(5)), Some(5.0));
        assert_eq!(numeric(&Value::String("20ms".into())), Some(20.0));
        assert_eq!(numeric(&Value::String("7.5%".into())), Some(7.5));
        assert_eq!(numeric(&Value::String("gpc-ncs".into())), None);
    }

    #[test]
    fn axis_labels_name_outputs_and_units() {
        let outputs = vec![("x-position".to_owned(), "mm".to_owned())];
        assert_eq!(axis_label("iae.0", &outputs), "IAE, x-position (mm·s)");
        assert_eq!(axis_label("niae.0", &outputs), "normalized IAE, x-position");
        assert_eq!(
            axis_label("round-trip-ms.mean", &outputs),
            "mean round trip (ms)"
        );
        assert_eq!(axis_label("rms-error.3", &outputs), "RMS error, output 3");
        assert_eq!(
            axis_label("network.downlink.juggle", &outputs),
            "network.downlink.juggle"
        );
    }

    #[test]
    fn legend_labels_use_the_shortest_unique_key() {
        let v = |s: &str| Value::String(s.into());
        assert_eq!(
            readable(&[("controller.strategy".into(), v("gpc-ncs"))]),
            "strategy = gpc-ncs"
        );
        assert_eq!(
            readable(&[
                ("network.uplink.juggle".into(), Value::Integer(5)),
                ("network.downlink.juggle".into(), Value::Integer(15)),
                ("run.seed".into(), Value::Integer(1)),
            ]),
            "uplink.juggle = 5, downlink.juggle = 15, seed = 1"
        );
    }

    #[test]
    fn medians() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn cells_with_commas_are_quoted() {
        assert_eq!(cell("a,b \"c\""), "\"a,b \"\"c\"\"\"");
        assert_eq!(cell("plain"), "plain");
    }
}
