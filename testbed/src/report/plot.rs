//! Figures as data ([`Figure`], [`Panel`], [`Line`]) and their rendering to PNG and SVG with
//! plotters.
//!
//! Why a small figure model in front of plotters: the run figure (the thesis's Fig. 3.3, six
//! panels) and the sweep figure (a metric against a parameter) share one renderer, one style
//! and one set of readability rules (axis labels with units, a legend whenever a panel has
//! more than one line, lines thinned to what a page can show), and both backends draw exactly
//! the same thing.
//!
//! Text is drawn with DejaVu Sans, shipped in `fonts/` (Bitstream Vera license, see
//! `fonts/LICENSE`) and registered with plotters' `ab_glyph` backend: no system fonts, no
//! fontconfig, nothing to install for PNGs to have text.

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::error::ReportError;

static FONT: &[u8] = include_bytes!("fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();
const FAMILY: &str = "sans-serif";

fn register_font() {
    REGISTER.call_once(|| {
        // The font is compiled in and known good; should it ever fail to parse, drawing text
        // fails and that error is reported with the file being drawn.
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// Most points drawn per line; longer series are thinned to a min/max envelope per bucket,
/// which keeps every peak (a stroke-limit hit, a delay spike) visible.
pub const MAX_POINTS_PER_LINE: usize = 4000;

/// Lines with more points than this are drawn one pixel wide.
const DENSE_LINE_POINTS: usize = 300;

fn has_legend(panel: &Panel) -> bool {
    legend_rows(panel) > 1 || panel.lines.iter().any(|l| !l.label.is_empty())
}

/// Entries the legend of `panel` has.
fn legend_rows(panel: &Panel) -> usize {
    panel.lines.len() + panel.bands.len() + panel.rules.len() + panel.marks.len()
}

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineStyle {
    /// Continuous.
    Solid,
    /// Dashed, in a darker shade of the colour (references).
    Dashed,
    /// Markers joined by a line (sweep points).
    Markers,
    /// Thin, in a faded shade of the colour, under the others (a comparison run: the
    /// baseline).
    Overlay,
}

/// One line of a panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend text.
    pub label: String,
    /// Points `(x, y)`; non-finite points break nothing, they are skipped.
    pub points: Vec<(f64, f64)>,
    /// Index into the palette.
    pub color: usize,
    /// How it is drawn.
    pub style: LineStyle,
}

/// A shaded band between two curves (a sweep's range over seeds), drawn under the lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// Legend text.
    pub label: String,
    /// `(x, low, high)`, in x order.
    pub points: Vec<(f64, f64, f64)>,
    /// Index into the palette (the band is a light shade of it).
    pub color: usize,
}

/// A horizontal line across the panel at `y` (a reference level such as nIAE = 1).
#[derive(Debug, Clone, PartialEq)]
pub struct Rule {
    /// Legend text.
    pub label: String,
    /// Where.
    pub y: f64,
}

/// Instants marked on the time axis: short ticks standing on the bottom of the plot area,
/// one row of them per kind (losses, holds, underruns), each in its own colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Marks {
    /// Legend text (with the count, e.g. `plan lost (12)`).
    pub label: String,
    /// The instants (x values).
    pub at: Vec<f64>,
    /// Index into [`MARK_COLORS`].
    pub color: usize,
}

/// Colours of [`Marks`] rows: distinct from the palette of the lines.
pub const MARK_COLORS: [RGBColor; 4] = [
    RGBColor(200, 0, 0),
    RGBColor(230, 150, 0),
    RGBColor(120, 60, 160),
    RGBColor(90, 90, 90),
];

/// One panel: axes, labels, lines.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    /// Caption above the panel, e.g. `(a) position`.
    pub title: String,
    /// X axis label with unit.
    pub x_label: String,
    /// Y axis label with unit.
    pub y_label: String,
    /// Lines.
    pub lines: Vec<Line>,
    /// Start the y axis at zero (delays).
    pub y_from_zero: bool,
    /// Bands under the lines.
    pub bands: Vec<Band>,
    /// Horizontal reference lines.
    pub rules: Vec<Rule>,
    /// Instants marked on the x axis.
    pub marks: Vec<Marks>,
}

/// A figure: a title and panels on a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Title across the top.
    pub title: String,
    /// Panels, row by row.
    pub panels: Vec<Panel>,
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub columns: usize,
    /// Size in pixels (PNG) or SVG user units.
    pub size: (u32, u32),
}

/// The palette: readable on white, distinguishable in grey.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// Darker companions of [`PALETTE`], for dashed lines (references) drawn over the solid ones.
const DARK: [RGBColor; 6] = [
    RGBColor(0, 0, 0),
    RGBColor(110, 0, 0),
    RGBColor(0, 80, 0),
    RGBColor(70, 30, 110),
    RGBColor(140, 60, 0),
    RGBColor(0, 90, 100),
];

fn color(i: usize, style: LineStyle) -> RGBColor {
    match style {
        LineStyle::Dashed => DARK[i % DARK.len()],
        LineStyle::Overlay => {
            // The line's colour, faded halfway to white: paired with its output, under it.
            let RGBColor(r, g, b) = PALETTE[i % PALETTE.len()];
            let fade = |c: u8| c + (255 - c) / 2;
            RGBColor(fade(r), fade(g), fade(b))
        }
        _ => PALETTE[i % PALETTE.len()],
    }
}

/// Dash and gap of dashed lines, px; the legend draws the same pattern.
const DASH: (u32, u32) = (10, 6);

impl Figure {
    /// Writes `{stem}.png` and `{stem}.svg` into `dir`; returns the file names.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<Vec<String>, ReportError> {
        register_font();
        let png = dir.join(format!("{stem}.png"));
        {
            let root = BitMapBackend::new(&png, self.size).into_drawing_area();
            self.draw(&root).map_err(|e| ReportError::write(&png, e))?;
            root.present().map_err(|e| ReportError::write(&png, e))?;
        }
        let svg = dir.join(format!("{stem}.svg"));
        {
            let root = SVGBackend::new(&svg, self.size).into_drawing_area();
            self.draw(&root).map_err(|e| ReportError::write(&svg, e))?;
            root.present().map_err(|e| ReportError::write(&svg, e))?;
        }
        Ok(vec![format!("{stem}.png"), format!("{stem}.svg")])
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let body = root
            .titled(&self.title, (FAMILY, 30).into_font().color(&BLACK))
            .map_err(|e| e.to_string())?;
        let areas = body.split_evenly((self.rows.max(1), self.columns.max(1)));
        let panel_height =
            f64::from(self.size.1) / self.rows.max(1) as f64 - 40.0 / self.rows.max(1) as f64;
        for (panel, area) in self.panels.iter().zip(areas.iter()) {
            draw_panel(panel, area, panel_height)
                .map_err(|e| format!("panel {:?}: {e}", panel.title))?;
        }
        Ok(())
    }
}

/// Bounds of the finite points of `lines`, padded by 5 % (and widened when degenerate), with
/// headroom at the top for the legend (`legend_fraction` of the plot's height) so that it
/// does not hide the data.
fn bounds(panel: &Panel, legend_fraction: f64) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    let band_points = panel
        .bands
        .iter()
        .flat_map(|b| b.points.iter())
        .flat_map(|(x, lo, hi)| [(*x, *lo), (*x, *hi)]);
    let points = panel
        .lines
        .iter()
        .flat_map(|l| l.points.iter().copied())
        .chain(band_points);
    for (px, py) in points {
        if px.is_finite() && py.is_finite() {
            x = (x.0.min(px), x.1.max(px));
            y = (y.0.min(py), y.1.max(py));
        }
    }
    for rule in &panel.rules {
        if rule.y.is_finite() {
            y = (y.0.min(rule.y), y.1.max(rule.y));
        }
    }
    let widen = |(lo, hi): (f64, f64), pad: f64| {
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        if hi - lo <= f64::EPSILON * lo.abs().max(1.0) {
            let d = lo.abs().max(1.0) * 0.5;
            return (lo - d, hi + d);
        }
        let p = (hi - lo) * pad;
        (lo - p, hi + p)
    };
    let x = widen(x, 0.0);
    let mut y = widen(y, 0.05);
    if legend_fraction > 0.0 {
        let f = legend_fraction.min(0.6);
        y.1 += (y.1 - y.0) * f / (1.0 - f);
    }
    // Delays are never negative: anchor the axis at zero so levels compare at a glance.
    if panel.y_from_zero && (y.0 >= 0.0 || y.1 > 0.0) {
        y.0 = 0.0;
    }
    (x, y)
}

/// Decimals for tick labels over a range of `span` (about 7 ticks): enough to tell adjacent
/// ticks apart, no more.
fn decimals(span: f64) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 1;
    }
    let step = span / 7.0;
    (-step.log10().floor()).clamp(0.0, 9.0) as usize
}

/// A tick label with `decimals` digits; never `-0.0`.
fn tick_label(v: f64, decimals: usize) -> String {
    let text = format!("{v:.decimals$}");
    if text
        .trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        text.trim_start_matches('-').to_owned()
    } else {
        text
    }
}

/// At most `max` points: min and max of each bucket, in x order.
pub(crate) fn thin(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let finite: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if finite.len() <= max || max < 4 {
        return finite;
    }
    let buckets = max / 2;
    let per = finite.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(max);
    for chunk in finite.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

/// Legend rows and plot-area chrome (caption, axis labels, margins) in pixels.
const LEGEND_ROW_PX: f64 = 22.0;
/// Height of one row of [`Marks`], px.
const MARK_ROW_PX: f64 = 12.0;

/// A legend entry of a dashed line at `($x, $y)`: three dashes over 24 px, as the line is
/// drawn.
macro_rules! dashed_legend {
    ($x:expr, $y:expr, $style:expr) => {
        EmptyElement::at(($x, $y))
            + PathElement::new(vec![(0, 0), (7, 0)], $style)
            + PathElement::new(vec![(10, 0), (17, 0)], $style)
            + PathElement::new(vec![(20, 0), (24, 0)], $style)
    };
}
const PANEL_CHROME_PX: f64 = 110.0;

fn draw_panel<DB: DrawingBackend>(
    panel: &Panel,
    area: &DrawingArea<DB, Shift>,
    panel_height: f64,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let legend = has_legend(panel);
    let plot_px = (panel_height - PANEL_CHROME_PX).max(1.0);
    let legend_fraction = if legend {
        (legend_rows(panel) as f64 * LEGEND_ROW_PX + 16.0) / plot_px
    } else {
        0.0
    };
    // Room at the bottom for the rows of marks, below the data.
    let marks_fraction = (panel.marks.len() as f64 * MARK_ROW_PX + 4.0) / plot_px;
    let ((x0, x1), (mut y0, y1)) = bounds(panel, legend_fraction);
    if !panel.marks.is_empty() {
        let f = marks_fraction.min(0.3);
        y0 -= (y1 - y0) * f / (1.0 - f);
    }
    let (x_decimals, y_decimals) = (decimals(x1 - x0), decimals(y1 - y0));
    let x_format = move |v: &f64| tick_label(*v, x_decimals);
    let y_format = move |v: &f64| tick_label(*v, y_decimals);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FAMILY, 22))
        .margin(12)
        .margin_right(24)
        .x_label_area_size(52)
        .y_label_area_size(78)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style((FAMILY, 16))
        .axis_desc_style((FAMILY, 18))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .x_labels(8)
        .y_labels(7)
        .x_label_formatter(&x_format)
        .y_label_formatter(&y_format)
        .draw()
        .map_err(|e| e.to_string())?;
    for band in &panel.bands {
        let c = PALETTE[band.color % PALETTE.len()];
        let finite: Vec<(f64, f64, f64)> = band
            .points
            .iter()
            .copied()
            .filter(|(x, lo, hi)| x.is_finite() && lo.is_finite() && hi.is_finite())
            .collect();
        let outline: Vec<(f64, f64)> = finite
            .iter()
            .map(|(x, _, hi)| (*x, *hi))
            .chain(finite.iter().rev().map(|(x, lo, _)| (*x, *lo)))
            .collect();
        let fill = c.mix(0.2);
        chart
            .draw_series(std::iter::once(Polygon::new(outline, fill.filled())))
            .map_err(|e| e.to_string())?
            .label(&band.label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], fill.filled()));
    }
    for rule in &panel.rules {
        let c = RGBColor(60, 60, 60);
        let style = c.stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, rule.y), (x1, rule.y)],
                4,
                4,
                style,
            ))
            .map_err(|e| e.to_string())?
            .label(&rule.label)
            .legend(move |(x, y)| dashed_legend!(x, y, style));
    }
    // Marks: one row of ticks per kind, at the bottom, in data coordinates.
    let span = y1 - y0;
    for (row, marks) in panel.marks.iter().enumerate() {
        let c = MARK_COLORS[marks.color % MARK_COLORS.len()];
        let per_px = span / plot_px;
        let bottom = y0 + per_px * (2.0 + row as f64 * MARK_ROW_PX);
        let top = bottom + per_px * (MARK_ROW_PX - 3.0);
        let style = c.stroke_width(1);
        chart
            .draw_series(
                marks
                    .at
                    .iter()
                    .filter(|t| t.is_finite())
                    .map(move |&t| PathElement::new(vec![(t, bottom), (t, top)], style)),
            )
            .map_err(|e| e.to_string())?
            .label(&marks.label)
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(6, -7), (6, 7)], c.stroke_width(2))
                    + PathElement::new(vec![(12, -7), (12, 7)], c.stroke_width(2))
                    + PathElement::new(vec![(18, -7), (18, 7)], c.stroke_width(2))
            });
    }
    for line in &panel.lines {
        let c = color(line.color, line.style);
        let points = thin(&line.points, MAX_POINTS_PER_LINE);
        // Thick polylines get miter spikes at the sharp reversals of noisy data in the
        // bitmap backend: dense lines are drawn one pixel wide.
        let width = if points.len() > DENSE_LINE_POINTS || line.style == LineStyle::Overlay {
            1
        } else {
            2
        };
        let legend_style = c.stroke_width(3);
        // A dashed line is drawn two pixels wide even when dense, so that its dashes stay
        // visible over the solid outputs; its legend entry is dashed as well.
        let dashed_style = c.stroke_width(2);
        let drawn = match line.style {
            LineStyle::Solid | LineStyle::Overlay => chart
                .draw_series(LineSeries::new(points, c.stroke_width(width)))
                .map_err(|e| e.to_string())?,
            LineStyle::Dashed => {
                chart
                    .draw_series(DashedLineSeries::new(points, DASH.0, DASH.1, dashed_style))
                    .map_err(|e| e.to_string())?
                    .label(&line.label)
                    .legend(move |(x, y)| dashed_legend!(x, y, dashed_style));
                continue;
            }
            LineStyle::Markers => {
                chart
                    .draw_series(LineSeries::new(points.clone(), c.stroke_width(2)))
                    .map_err(|e| e.to_string())?;
                chart
                    .draw_series(
                        points
                            .into_iter()
                            .map(move |p| Circle::new(p, 5, c.filled())),
                    )
                    .map_err(|e| e.to_string())?
            }
        };
        drawn.label(&line.label).legend(move |(x, y)| {
            EmptyElement::at((x, y)) + PathElement::new(vec![(0, 0), (24, 0)], legend_style)
        });
    }
    if legend {
        chart
            .configure_series_labels()
            .label_font((FAMILY, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(150, 150, 150))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels() {
        assert_eq!(tick_label(-0.0001, 1), "0.0");
        assert_eq!(tick_label(-0.25, 2), "-0.25");
        assert_eq!(decimals(20.0), 0);
        assert_eq!(decimals(1.4), 1);
        assert_eq!(decimals(0.05), 3);
    }

    #[test]
    fn thinning_keeps_extremes_and_order() {
        let mut points: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64, 0.0)).collect();
        points[5_000].1 = 7.0;
        points[7_000].1 = -3.0;
        let thin = thin(&points, 100);
        assert!(thin.len() <= 100);
        assert!(thin.iter().any(|p| p.1 == 7.0) && thin.iter().any(|p| p.1 == -3.0));
        assert!(thin.windows(2).all(|w| w[0].0 <= w[1].0));
        assert_eq!(super::thin(&points[..10], 100).len(), 10);
    }
}
