//! The run figure, in the layout of the thesis's Fig. 3.3 (thesis §3.3.1): (a) true
//! output against the reference, (b) tracking error, (c) applied input, (d) `τ_sc`,
//! (e) `τ_ca`, (f) round trip, each against time in seconds.
//!
//! The references are dashed in a darker shade of their output's colour (and dashed in the
//! legend too); the baseline run, when there is one, is drawn under the outputs and errors
//! in thin, faded lines of the output's colour. Below the error and the input, ticks on the time axis mark the packets the
//! network lost (testbed runs: `network-trace.csv`), the actuator's underruns (a running tick
//! whose slot was empty: held or fallback input) and its operator holds and safe states (the
//! actuator's trace).

use super::plot::{Figure, Line, LineStyle, Marks, Panel};
use super::run_dir::{RunData, Series, Signal};

/// File stem of the run figure (`run-figure.png`, `run-figure.svg`).
pub const RUN_FIGURE: &str = "run-figure";

fn points(series: &Series) -> Vec<(f64, f64)> {
    series
        .t_s
        .iter()
        .copied()
        .zip(series.v.iter().copied())
        .collect()
}

fn unit_label(what: &str, signals: &[Signal]) -> String {
    let first = signals.first().map(|s| s.unit.as_str()).unwrap_or("");
    if !first.is_empty() && signals.iter().all(|s| s.unit == first) {
        format!("{what} ({first})")
    } else {
        what.to_owned()
    }
}

fn name(s: &Signal) -> &str {
    &s.name
}

/// The instants to mark on the time axis: packets lost, actuator underruns, holds and safe
/// states, each kind that occurred with its count.
fn marks(data: &RunData) -> Vec<Marks> {
    let mut lost = Vec::new();
    if let Some(network) = &data.network_trace {
        for row in network.iter().filter(|row| row.delivered_ns.is_none()) {
            lost.push((row.sent_ns - data.epoch_ns) as f64 * 1e-9);
        }
    }
    let (mut underruns, mut holds, mut safe) = (Vec::new(), Vec::new(), Vec::new());
    if let Some(actuator) = &data.actuator_trace {
        for row in actuator.iter() {
            let t = data.tick_s(row.k);
            match (&*row.state, &*row.source) {
                ("running", "hold" | "fallback") => underruns.push(t),
                ("holding", _) => holds.push(t),
                (state, _) if state.starts_with("safe") => safe.push(t),
                _ => {}
            }
        }
    }
    [
        ("packet lost in the network", lost, 0),
        ("underrun (slot empty)", underruns, 1),
        ("operator hold", holds, 2),
        ("safe state", safe, 3),
    ]
    .into_iter()
    .filter(|(_, at, _)| !at.is_empty())
    .map(|(what, at, color)| Marks {
        label: format!("{what} ({})", at.len()),
        at,
        color,
    })
    .collect()
}

/// The tracking error of output `i` of `data` at its evaluated ticks.
fn error_points(data: &RunData, i: usize) -> Vec<(f64, f64)> {
    data.eval_k
        .iter()
        .zip(data.y_at_ticks[i].iter().zip(&data.reference[i]))
        .map(|(&k, (y, r))| (data.tick_s(k), y - r))
        .collect()
}

/// The figure of `data`, titled `title`; `baseline`, the baseline run, is overlaid.
pub(crate) fn run_figure(data: &RunData, baseline: Option<&RunData>, title: &str) -> Figure {
    let time = "time (s)".to_owned();
    let ticks_s: Vec<f64> = data.eval_k.iter().map(|&k| data.tick_s(k)).collect();

    let mut position = Vec::new();
    // Drawn after every true output, so that they stay visible where tracking is good.
    let mut references = Vec::new();
    let mut error = Vec::new();
    // The baseline first: under everything else.
    if let Some(base) = baseline {
        for (i, signal) in base.outputs.iter().enumerate().take(data.p()) {
            position.push(Line {
                label: format!("{} (baseline run)", name(signal)),
                points: points(&base.y_true[i]),
                color: i,
                style: LineStyle::Overlay,
            });
            error.push(Line {
                label: format!("{} (baseline run)", name(signal)),
                points: error_points(base, i),
                color: i,
                style: LineStyle::Overlay,
            });
        }
    }
    for (i, signal) in data.outputs.iter().enumerate() {
        position.push(Line {
            label: format!("{} (true)", name(signal)),
            points: points(&data.y_true[i]),
            color: i,
            style: LineStyle::Solid,
        });
        references.push(Line {
            label: format!("{} reference", name(signal)),
            points: ticks_s
                .iter()
                .copied()
                .zip(data.reference[i].iter().copied())
                .collect(),
            color: i,
            style: LineStyle::Dashed,
        });
        error.push(Line {
            label: name(signal).to_owned(),
            points: error_points(data, i),
            color: i,
            style: LineStyle::Solid,
        });
    }
    position.extend(references);
    let inputs = data
        .inputs
        .iter()
        .enumerate()
        .map(|(j, signal)| Line {
            label: name(signal).to_owned(),
            points: points(&data.u_applied[j]),
            color: j,
            style: LineStyle::Solid,
        })
        .collect();
    let delay = |series: &Series, label: &str, color: usize| -> Vec<Line> {
        if series.v.is_empty() {
            return Vec::new();
        }
        vec![Line {
            label: label.to_owned(),
            points: points(series),
            color,
            style: LineStyle::Solid,
        }]
    };
    let missing = |series: &Series| {
        if series.v.is_empty() {
            " (not recorded)"
        } else {
            ""
        }
    };
    let tau_ca_where = match data.tau_ca_source {
        Some("actuator-trace") => "measured at the actuator",
        _ => "reported to the controller",
    };
    let marks = marks(data);
    let panels = vec![
        Panel {
            title: "(a) output: true against reference".into(),
            x_label: time.clone(),
            y_label: unit_label("output", &data.outputs),
            lines: position,
            ..Panel::default()
        },
        Panel {
            title: "(b) tracking error: true output − reference".into(),
            x_label: time.clone(),
            y_label: unit_label("error", &data.outputs),
            lines: error,
            marks: marks.clone(),
            ..Panel::default()
        },
        Panel {
            title: "(c) applied input".into(),
            x_label: time.clone(),
            y_label: unit_label("input", &data.inputs),
            lines: inputs,
            marks,
            ..Panel::default()
        },
        Panel {
            title: format!("(d) τ_sc: sensor → controller{}", missing(&data.tau_sc_ms)),
            x_label: time.clone(),
            y_label: "delay (ms)".into(),
            lines: delay(&data.tau_sc_ms, "τ_sc, age of the newest sample", 2),
            y_from_zero: true,
            ..Panel::default()
        },
        Panel {
            title: format!(
                "(e) τ_ca: controller → actuator{}",
                missing(&data.tau_ca_ms)
            ),
            x_label: time.clone(),
            y_label: "delay (ms)".into(),
            lines: delay(&data.tau_ca_ms, &format!("τ_ca, {tau_ca_where}"), 3),
            y_from_zero: true,
            ..Panel::default()
        },
        Panel {
            title: format!("(f) round trip τ_sc + τ_ca{}", missing(&data.round_trip_ms)),
            x_label: time,
            y_label: "delay (ms)".into(),
            lines: delay(&data.round_trip_ms, "round trip at the controller", 4),
            y_from_zero: true,
            ..Panel::default()
        },
    ];
    Figure {
        title: title.to_owned(),
        panels,
        rows: 3,
        columns: 2,
        size: (1600, 1500),
    }
}
