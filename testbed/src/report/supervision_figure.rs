//! The supervision figure of a run of the servo (`controller.strategy = "servo"`), in the
//! layout of the thesis's Figs. 7.12–7.15: (a) the measured output against the reference
//! model's output and the reference, (b) the servo's input, (c)–(e) the gains `K_P`, `K_I`,
//! `K_D`, (f) the supervisory mode (0 ALL-OFF, 1 MRFC, 2 MRAFC), each per channel against time,
//! from the controller trace. Written only when the trace has the reference model's column.

use super::plot::{Figure, Line, LineStyle, Panel};
use super::run_dir::RunData;
use controller_node::record::TickRow;

/// Picks a column group of a row.
type Column = fn(&TickRow) -> &Vec<Option<f64>>;

/// File stem of the supervision figure (`supervision-figure.png`, `.svg`).
pub const SUPERVISION_FIGURE: &str = "supervision-figure";

/// The figure, or `None` for a run without a supervised law.
pub(crate) fn supervision_figure(data: &RunData, title: &str) -> Option<Figure> {
    let trace = data.controller_trace.as_ref()?;
    let rows: Vec<&TickRow> = trace.iter().filter(|r| !r.ym.is_empty()).collect();
    let channels = rows
        .iter()
        .map(|r| r.ym.iter().filter(|v| v.is_some()).count())
        .max()
        .unwrap_or(0);
    if channels == 0 {
        return None;
    }
    let series = |i: usize, pick: Column| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|r| Some((data.tick_s(r.k), pick(r).get(i).copied().flatten()?)))
            .collect()
    };
    let name = |i: usize| {
        data.outputs
            .get(i)
            .map_or_else(|| format!("output {i}"), |s| s.name.clone())
    };
    let mut output = Vec::new();
    let mut input = Vec::new();
    let mut gains: [Vec<Line>; 3] = Default::default();
    let mut mode = Vec::new();
    for i in 0..channels {
        output.push(Line {
            label: format!("{} measured", name(i)),
            points: series(i, |r| &r.y),
            color: i,
            style: LineStyle::Solid,
        });
        output.push(Line {
            label: format!("{} reference model", name(i)),
            points: series(i, |r| &r.ym),
            color: i,
            style: LineStyle::Dashed,
        });
        input.push(Line {
            label: name(i),
            points: series(i, |r| &r.u),
            color: i,
            style: LineStyle::Solid,
        });
        let picks: [Column; 3] = [|r| &r.kp, |r| &r.ki, |r| &r.kd];
        for (g, pick) in picks.into_iter().enumerate() {
            gains[g].push(Line {
                label: name(i),
                points: series(i, pick),
                color: i,
                style: LineStyle::Solid,
            });
        }
        mode.push(Line {
            label: name(i),
            points: series(i, |r| &r.mode),
            color: i,
            style: LineStyle::Solid,
        });
    }
    let time = "time (s)".to_owned();
    let [kp, ki, kd] = gains;
    let panel = |title: &str, y_label: &str, lines: Vec<Line>| Panel {
        title: title.to_owned(),
        x_label: time.clone(),
        y_label: y_label.to_owned(),
        lines,
        ..Panel::default()
    };
    let panels = vec![
        panel(
            "(a) measured output against the reference model",
            "output",
            output,
        ),
        panel("(b) servo input", "input", input),
        panel("(c) K_P", "K_P", kp),
        panel("(d) K_I", "K_I", ki),
        panel("(e) K_D", "K_D", kd),
        panel("(f) mode: 0 ALL-OFF, 1 MRFC, 2 MRAFC", "mode", mode),
    ];
    Some(Figure {
        title: title.to_owned(),
        panels,
        rows: 3,
        columns: 2,
        size: (1600, 1500),
    })
}
