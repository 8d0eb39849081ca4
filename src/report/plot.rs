//! Drawing the report's figures with plotters, on any backend (PNG file, SVG file or an
//! in-memory RGB buffer for tests).
//!
//! Every time series goes through [`decimate_min_max`] at the pixel width of its panel
//! before it is drawn, so the cost does not grow with the trace length and a chattering
//! command keeps its envelope. Nothing here reads files or decides what to plot from the
//! data's meaning; that is in `run.rs`.

use std::path::Path;

use plotters::chart::SeriesLabelStyle;
use plotters::coord::ranged3d::Cartesian3d;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::{CoordTranslate, Shift};
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use self::snapshots::{shape_snapshots, Snapshot};
use super::decimate::decimate_min_max;
use super::run::Run;
use super::trace::{euler123_rad, unwrap_rad};
use super::{ImageFormat, ReportError};

mod snapshots;

/// Multi-panel figures: big enough for 3×3 panels with readable labels.
pub(crate) const FIGURE_SIZE: (u32, u32) = (1600, 1000);
/// Single-panel figures.
pub(crate) const SINGLE_SIZE: (u32, u32) = (1200, 800);
/// Values below this are drawn at this level on log axes (a zero error would be −∞).
pub(crate) const LOG_FLOOR: f64 = 1e-7;
/// Points of the 3-D paths: they are smooth (position does not chatter visibly), so a
/// stride is enough there; envelope decimation is for the time plots.
const MAX_PATH_POINTS: usize = 2000;
/// Segments of a vehicle-size circle.
const CIRCLE_SEGMENTS: usize = 48;

const FONT_FAMILY: &str = "sans-serif";
const TITLE_PX: u32 = 28;
const CAPTION_PX: u32 = 21;
const DESC_PX: u32 = 18;
const LABEL_PX: u32 = 15;

/// Tableau 10: distinguishable colours, also for colour-blind readers.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
const REFERENCE_COLOR: RGBColor = RGBColor(0, 0, 0);
const LIMIT_COLOR: RGBColor = RGBColor(200, 0, 0);
const MARKER_COLOR: RGBColor = RGBColor(110, 110, 110);
/// The band along a panel's top that its marker texts take, px.
const MARKER_TEXT_ROW_PX: i32 = LABEL_PX as i32 + 4;
/// Leg starts: darker than the t2 markers, so the two kinds of line read apart.
const LEG_COLOR: RGBColor = RGBColor(60, 60, 60);
/// The band over a paused interval, at [`PAUSED_OPACITY`]: light grey on white (226), darker
/// than the grid's light lines (235) so it reads as a band, light enough that every line
/// drawn over it keeps its colour.
const PAUSED_COLOR: RGBColor = RGBColor(160, 160, 160);
const PAUSED_OPACITY: f64 = 0.3;
/// Legend entry of the paused bands, once per panel.
pub(crate) const PAUSED_LEGEND: &str = "paused (clock rate < 1)";

/// Colour of the `index`-th vehicle, run or pair.
pub(crate) fn color(index: usize) -> RGBColor {
    PALETTE[index % PALETTE.len()]
}

/// Every figure's legend: its labels in a light, bordered box at `position`.
fn draw_legend<'a, 'b, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    mut labels: SeriesLabelStyle<'a, 'b, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    labels
        .position(position)
        .margin(6)
        .legend_area_size(30)
        .label_font(font(LABEL_PX))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .draw()
}

fn font(px: u32) -> TextStyle<'static> {
    TextStyle::from((FONT_FAMILY, px).into_font())
}

/// A drawing error, as text (plotters' error type depends on the backend).
#[derive(Debug)]
pub(crate) struct PlotError(pub String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for PlotError {
    fn from(error: DrawingAreaErrorKind<E>) -> Self {
        Self(error.to_string())
    }
}

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stroke {
    /// Measured or commanded signal.
    Solid,
    /// Reference or desired value.
    Dashed,
    /// Context (e.g. every pair behind the minimum).
    Thin,
}

/// One time series of a panel.
pub(crate) struct Line<'a> {
    pub label: String,
    pub t_s: &'a [f64],
    pub y: &'a [f64],
    pub color: RGBColor,
    pub stroke: Stroke,
}

/// What a vertical line of a time panel marks, which sets its stroke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum MarkerKind {
    /// A leg's shape time (its start plus its t2): dashed, as the paper's t2.
    ShapeFrom,
    /// The start of a leg after the first: solid.
    LegStart,
}

/// A vertical line across a time panel.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Marker {
    /// Mission time, s.
    pub t_s: f64,
    /// Legend entry (one per distinct text: markers that share it share the entry); empty
    /// for none.
    pub legend: String,
    /// Written at the top of the plot beside the line (a leg start's to its right, a shape
    /// time's to its left, so a hold's two lines keep their words apart); empty for none.
    pub text: String,
    pub kind: MarkerKind,
}

/// A time plot: lines, optional horizontal limits, vertical time markers and paused bands.
pub(crate) struct Panel<'a> {
    pub title: String,
    pub y_label: String,
    pub lines: Vec<Line<'a>>,
    pub log_y: bool,
    /// Horizontal lines: (value, legend label, colour).
    pub limits: Vec<(f64, String, RGBColor)>,
    /// Vertical lines: leg starts and shape times.
    pub markers: Vec<Marker>,
    /// Flight-time intervals `[from, to]`, s, shaded behind the lines: where the operator's
    /// pause held the mission clock below rate 1.
    pub paused_s: Vec<[f64; 2]>,
    /// Shown in the middle when no line has a finite sample (e.g. "force not recorded").
    pub empty_note: String,
}

impl<'a> Panel<'a> {
    pub(crate) fn new(title: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            y_label: y_label.into(),
            lines: Vec::new(),
            log_y: false,
            limits: Vec::new(),
            markers: Vec::new(),
            paused_s: Vec::new(),
            empty_note: "no data".to_string(),
        }
    }

    pub(crate) fn line(
        mut self,
        label: impl Into<String>,
        t_s: &'a [f64],
        y: &'a [f64],
        color: RGBColor,
        stroke: Stroke,
    ) -> Self {
        self.lines.push(Line { label: label.into(), t_s, y, color, stroke });
        self
    }

    pub(crate) fn with_markers(mut self, markers: Vec<Marker>) -> Self {
        self.markers = markers;
        self
    }

    pub(crate) fn with_paused(mut self, paused_s: &[[f64; 2]]) -> Self {
        self.paused_s = paused_s.to_vec();
        self
    }

    /// The paused intervals that fall on the time axis `(t0, t1)`, cut to it.
    fn paused_on(&self, (t0, t1): (f64, f64)) -> Vec<(f64, f64)> {
        self.paused_s.iter().map(|&[a, b]| (a.max(t0), b.min(t1))).filter(|(a, b)| a < b).collect()
    }

    /// The legend entry of the paused bands, when one falls on the time axis `t` and the
    /// panel has a legend of its own to add it to (a panel of one unnamed line, a command, gets
    /// no legend for the band alone: the figure's other panels name it).
    fn paused_legend(&self, t: (f64, f64)) -> Option<&'static str> {
        let (t0, t1) = t;
        let own = self.lines.iter().any(|l| !l.label.is_empty())
            || self.limits.iter().any(|l| !l.1.is_empty())
            || self.markers.iter().any(|m| !m.legend.is_empty() && m.t_s >= t0 && m.t_s <= t1);
        (own && !self.paused_on(t).is_empty()).then_some(PAUSED_LEGEND)
    }
}

fn finite_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.filter(|v| v.is_finite()).fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// A polyline as separate two-point paths: no joins, so no miter spikes (see `draw_panel`).
fn segments<C: Copy>(points: &[C], style: ShapeStyle) -> Vec<PathElement<C>> {
    points.windows(2).map(|pair| PathElement::new(vec![pair[0], pair[1]], style)).collect()
}

/// Tick labels with the decimals the axis span needs, trailing zeros dropped, no "-0".
fn tick_formatter(span: f64) -> impl Fn(&f64) -> String {
    // plotters puts at most about 20 ticks on an axis; one more decimal than their step.
    let decimals =
        if span > 0.0 && span.is_finite() { (-(span / 20.0).log10()).ceil().clamp(0.0, 8.0) as usize + 1 } else { 3 };
    move |v: &f64| {
        let text = format!("{v:.decimals$}");
        let text = if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.') } else { &text };
        if text == "-0" {
            "0".to_string()
        } else {
            text.to_string()
        }
    }
}

/// The chart of a time panel: time on x (s), the plotted value on y.
type TimeChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A panel's line values as plotted. On log panels the data is drawn as log10 on a linear
/// axis labelled in decades: one code path for both kinds, and [`LOG_FLOOR`] keeps zeros on
/// the plot.
struct PlottedValues<'p> {
    panel: &'p Panel<'p>,
    /// log10 of each line's values on a log panel (NaN kept); empty on a linear one.
    log: Vec<Vec<f64>>,
}

impl<'p> PlottedValues<'p> {
    fn new(panel: &'p Panel<'p>) -> Self {
        let log = panel
            .lines
            .iter()
            .map(|line| {
                if panel.log_y {
                    line.y.iter().map(|&v| if v.is_nan() { v } else { floored_log10(v) }).collect()
                } else {
                    Vec::new()
                }
            })
            .collect();
        Self { panel, log }
    }

    /// Line `k`'s values as plotted.
    fn line(&self, k: usize) -> &[f64] {
        if self.panel.log_y {
            &self.log[k]
        } else {
            self.panel.lines[k].y
        }
    }

    /// A level (a limit line's value) as plotted.
    fn level(&self, value: f64) -> f64 {
        if self.panel.log_y {
            floored_log10(value)
        } else {
            value
        }
    }
}

fn floored_log10(v: f64) -> f64 {
    v.max(LOG_FLOOR).log10()
}

/// The spans of a time panel's axes.
struct PanelAxes {
    /// Time, s.
    t: (f64, f64),
    /// Plotted value: whole decades on a log panel, the data and limits padded on a linear one.
    y: (f64, f64),
    /// Whether some line has a finite value at a finite time.
    has_data: bool,
}

/// The axes that hold every line and limit of the panel.
fn panel_axes(values: &PlottedValues<'_>) -> PanelAxes {
    let panel = values.panel;
    let t_range = finite_range(panel.lines.iter().flat_map(|line| {
        let first = line.t_s.iter().copied().find(|t| t.is_finite());
        let last = line.t_s.iter().rev().copied().find(|t| t.is_finite());
        first.into_iter().chain(last)
    }));
    let t = match t_range {
        Some((lo, hi)) if hi > lo => (lo, hi),
        Some((lo, _)) => (lo - 0.5, lo + 0.5),
        None => (0.0, 1.0),
    };
    let data_range = finite_range((0..panel.lines.len()).flat_map(|k| {
        let line = &panel.lines[k];
        values.line(k).iter().zip(line.t_s).filter(|(_, t)| t.is_finite()).map(|(v, _)| *v)
    }));
    let has_data = data_range.is_some();
    let limit_values = panel.limits.iter().map(|(v, _, _)| values.level(*v));
    let y_range = finite_range(data_range.into_iter().flat_map(|(lo, hi)| [lo, hi]).chain(limit_values));
    let y = match y_range {
        None => (0.0, 1.0),
        Some((lo, hi)) if panel.log_y => {
            let (lo, hi) = (lo.floor(), hi.ceil());
            if hi > lo {
                (lo, hi)
            } else {
                (lo - 1.0, lo + 1.0)
            }
        }
        Some((lo, hi)) => {
            let span = hi - lo;
            // A constant signal still gets a readable axis around its value.
            let pad =
                if span > 1e-9 * (1.0 + hi.abs().max(lo.abs())) { 0.06 * span } else { (0.05 * hi.abs()).max(1e-3) };
            (lo - pad, hi + pad)
        }
    };
    PanelAxes { t, y, has_data }
}

/// Draws one time panel into `area`.
pub(crate) fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel<'_>,
) -> Result<(), PlotError> {
    let values = PlottedValues::new(panel);
    let axes = panel_axes(&values);
    let ((t0, t1), (y0, y1)) = (axes.t, axes.y);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, font(CAPTION_PX))
        .margin(8)
        .margin_right(18)
        .x_label_area_size(44)
        .y_label_area_size(if panel.log_y { 70 } else { 84 })
        .build_cartesian_2d(t0..t1, y0..y1)?;
    draw_panel_mesh(&mut chart, panel, &axes)?;
    let mut labelled = draw_paused_bands(&mut chart, panel, &axes)?;
    // Every drawn vertex, to put the legend in the emptiest corner.
    let mut drawn: Vec<(f64, f64)> = Vec::new();
    labelled |= draw_panel_lines(&mut chart, &values, &mut drawn)?;
    labelled |= draw_panel_guides(&mut chart, &values, &axes, &mut drawn)?;
    if !axes.has_data {
        chart.plotting_area().draw(&Text::new(
            panel.empty_note.clone(),
            ((t0 + t1) / 2.0, (y0 + y1) / 2.0),
            font(DESC_PX + 4).color(&MARKER_COLOR).pos(Pos::new(HPos::Center, VPos::Center)),
        ))?;
    }
    if labelled && axes.has_data {
        draw_panel_legend(&mut chart, panel, &axes, &drawn)?;
    }
    Ok(())
}

/// The panel's grid, tick labels (decades on a log panel) and axis names.
fn draw_panel_mesh<'a, DB: DrawingBackend + 'a>(
    chart: &mut TimeChart<'a, DB>,
    panel: &Panel<'_>,
    axes: &PanelAxes,
) -> Result<(), PlotError> {
    let ((t0, t1), (y0, y1)) = (axes.t, axes.y);
    let decade_label = |v: &f64| {
        let rounded = v.round();
        if (v - rounded).abs() < 1e-6 {
            format!("1e{}", rounded as i64)
        } else {
            String::new()
        }
    };
    let decades = (y1 - y0).round().max(1.0) as usize;
    let x_ticks = tick_formatter(t1 - t0);
    let y_ticks = tick_formatter(y1 - y0);
    let mut mesh = chart.configure_mesh();
    mesh.x_label_formatter(&x_ticks)
        .x_desc("time (s)")
        .y_desc(panel.y_label.as_str())
        .axis_desc_style(font(DESC_PX))
        .label_style(font(LABEL_PX))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205));
    if panel.log_y {
        // One label per decade (at most 12), no light lines at fractional decades.
        mesh.y_labels(decades.min(12) + 1).y_max_light_lines(0).y_label_formatter(&decade_label);
    } else {
        mesh.y_label_formatter(&y_ticks);
    }
    if !axes.has_data {
        // An axis from 0 to 1 would suggest a value; the note says there is none.
        mesh.y_labels(0);
    }
    mesh.draw()?;
    Ok(())
}

/// Shades the panel's paused intervals over the whole height of the plot, behind what is
/// drawn next; true when they have a legend entry (once, [`Panel::paused_legend`]).
fn draw_paused_bands<'a, DB: DrawingBackend + 'a>(
    chart: &mut TimeChart<'a, DB>,
    panel: &Panel<'_>,
    axes: &PanelAxes,
) -> Result<bool, PlotError> {
    let bands = panel.paused_on(axes.t);
    if bands.is_empty() {
        return Ok(false);
    }
    let (y0, y1) = axes.y;
    let style = PAUSED_COLOR.mix(PAUSED_OPACITY).filled();
    let series = chart.draw_series(bands.into_iter().map(|(a, b)| Rectangle::new([(a, y0), (b, y1)], style)))?;
    let Some(legend) = panel.paused_legend(axes.t) else {
        return Ok(false);
    };
    series.label(legend).legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 24, y + 6)], style));
    Ok(true)
}

/// Draws the panel's lines, each decimated to the plot's pixel width, and adds their vertices
/// to `drawn`; true when one of them has a legend entry.
fn draw_panel_lines<'a, DB: DrawingBackend + 'a>(
    chart: &mut TimeChart<'a, DB>,
    values: &PlottedValues<'_>,
    drawn: &mut Vec<(f64, f64)>,
) -> Result<bool, PlotError> {
    let columns = chart.plotting_area().dim_in_pixel().0.max(1) as usize;
    let mut labelled = false;
    for (k, line) in values.panel.lines.iter().enumerate() {
        let points = decimate_min_max(line.t_s, values.line(k), columns);
        if points.is_empty() {
            continue;
        }
        drawn.extend_from_slice(&points);
        let color = line.color;
        // plotters turns a path wider than 1 px into one polygon whose joins spike at sharp
        // reversals (a chattering band is nothing but reversals), so wide lines are drawn
        // segment by segment; the segments of a band fill it.
        let dense = points.len() > columns;
        match line.stroke {
            Stroke::Solid | Stroke::Thin => {
                let (width, style) = if line.stroke == Stroke::Thin {
                    (1, color.mix(0.55).stroke_width(1))
                } else {
                    (2, color.stroke_width(2))
                };
                let series = if width == 1 {
                    chart.draw_series(LineSeries::new(points, style))?
                } else {
                    chart.draw_series(segments(&points, style))?
                };
                if !line.label.is_empty() {
                    labelled = true;
                    series
                        .label(line.label.as_str())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(width)));
                }
            }
            Stroke::Dashed => {
                let style = color.stroke_width(if dense { 1 } else { 2 });
                let series = chart.draw_series(DashedLineSeries::new(points, 9u32, 6u32, style))?;
                if !line.label.is_empty() {
                    labelled = true;
                    let legend_style = color.stroke_width(2);
                    series.label(line.label.as_str()).legend(move |(x, y)| {
                        DashedPathElement::new(vec![(x, y), (x + 24, y)], 7u32, 4u32, legend_style)
                    });
                }
            }
        }
    }
    Ok(labelled)
}

/// Draws the panel's limit lines (their vertices added to `drawn`) and its time marker; true
/// when one of them has a legend entry.
fn draw_panel_guides<'a, DB: DrawingBackend + 'a>(
    chart: &mut TimeChart<'a, DB>,
    values: &PlottedValues<'_>,
    axes: &PanelAxes,
    drawn: &mut Vec<(f64, f64)>,
) -> Result<bool, PlotError> {
    let (t0, t1) = axes.t;
    let panel = values.panel;
    let mut labelled = false;
    for (value, label, color) in &panel.limits {
        let value = values.level(*value);
        drawn.extend((0..=64).map(|i| (t0 + (t1 - t0) * f64::from(i) / 64.0, value)));
        let style = color.stroke_width(2);
        let series = chart.draw_series(DashedLineSeries::new([(t0, value), (t1, value)], 12u32, 6u32, style))?;
        if !label.is_empty() {
            labelled = true;
            series
                .label(label.as_str())
                .legend(move |(x, y)| DashedPathElement::new(vec![(x, y), (x + 24, y)], 7u32, 4u32, style));
        }
    }
    labelled |= draw_panel_markers(chart, panel, axes)?;
    Ok(labelled)
}

/// Draws the panel's vertical markers that fall on its time axis; true when one of them has a
/// legend entry.
fn draw_panel_markers<'a, DB: DrawingBackend + 'a>(
    chart: &mut TimeChart<'a, DB>,
    panel: &Panel<'_>,
    axes: &PanelAxes,
) -> Result<bool, PlotError> {
    let ((t0, t1), (y0, y1)) = (axes.t, axes.y);
    let mut legends: Vec<&str> = Vec::new();
    // A few pixels between a line and its text, in seconds.
    let width_px = f64::from(chart.plotting_area().dim_in_pixel().0.max(1));
    let gap_s = 4.0 * (t1 - t0) / width_px;
    for marker in panel.markers.iter().filter(|m| m.t_s >= t0 && m.t_s <= t1) {
        let t = marker.t_s;
        let series = match marker.kind {
            MarkerKind::ShapeFrom => {
                let style = MARKER_COLOR.stroke_width(1);
                chart.draw_series(DashedLineSeries::new([(t, y0), (t, y1)], 5u32, 5u32, style))?
            }
            MarkerKind::LegStart => {
                chart.draw_series(LineSeries::new([(t, y0), (t, y1)], LEG_COLOR.stroke_width(1)))?
            }
        };
        if !marker.legend.is_empty() && !legends.contains(&marker.legend.as_str()) {
            legends.push(&marker.legend);
            let series = series.label(marker.legend.as_str());
            match marker.kind {
                MarkerKind::ShapeFrom => series.legend(|(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 4u32, 4u32, MARKER_COLOR.stroke_width(1))
                }),
                MarkerKind::LegStart => {
                    series.legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], LEG_COLOR.stroke_width(1)))
                }
            };
        }
        if !marker.text.is_empty() {
            let (t_text, h_pos) = match marker.kind {
                MarkerKind::LegStart => (t + gap_s, HPos::Left),
                MarkerKind::ShapeFrom => (t - gap_s, HPos::Right),
            };
            let color = if marker.kind == MarkerKind::LegStart { LEG_COLOR } else { MARKER_COLOR };
            chart.plotting_area().draw(&Text::new(
                marker.text.clone(),
                (t_text, y1),
                font(LABEL_PX).color(&color).pos(Pos::new(h_pos, VPos::Top)),
            ))?;
        }
    }
    Ok(!legends.is_empty())
}

/// The legend, sized for its entries, in the corner that hides the fewest `drawn` vertices.
fn draw_panel_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut TimeChart<'a, DB>,
    panel: &Panel<'_>,
    axes: &PanelAxes,
    drawn: &[(f64, f64)],
) -> Result<(), PlotError> {
    let ((t0, t1), (y0, y1)) = (axes.t, axes.y);
    let paused = panel.paused_legend(axes.t);
    let entries = panel.lines.iter().filter(|l| !l.label.is_empty()).count()
        + panel.limits.iter().filter(|l| !l.1.is_empty()).count()
        + distinct_marker_legends(panel).len()
        + usize::from(paused.is_some());
    let longest = panel
        .lines
        .iter()
        .map(|l| l.label.chars().count())
        .chain(panel.limits.iter().map(|l| l.1.chars().count()))
        .chain(distinct_marker_legends(panel).iter().map(|m| m.chars().count()))
        .chain(paused.map(|p| p.chars().count()))
        .max()
        .unwrap_or(0);
    let (width_px, height_px) = chart.plotting_area().dim_in_pixel();
    let legend_px = (f64::from(longest as u32 * 8 + 56), f64::from(entries as u32 * 21 + 14));
    let position = emptiest_corner(drawn, (t0, t1, y0, y1), (f64::from(width_px), f64::from(height_px)), legend_px);
    let position = below_marker_texts(panel, axes, position, width_px);
    draw_legend(chart.configure_series_labels(), position)?;
    Ok(())
}

/// An upper legend moved down by a line when the panel writes marker texts along its top
/// ("leg 1", "t2"), which it would hide; its width as plotters lays it out (the widest label,
/// the 30 px sample and the 6 px margins of [`draw_legend`]).
fn below_marker_texts(
    panel: &Panel<'_>,
    axes: &PanelAxes,
    position: SeriesLabelPosition,
    width_px: u32,
) -> SeriesLabelPosition {
    let (t0, t1) = axes.t;
    let texts = panel.markers.iter().any(|m| !m.text.is_empty() && m.t_s >= t0 && m.t_s <= t1);
    let right = match position {
        SeriesLabelPosition::UpperLeft => false,
        SeriesLabelPosition::UpperRight => true,
        _ => return position,
    };
    if !texts {
        return position;
    }
    let label_font = font(LABEL_PX);
    let widest_px = panel
        .lines
        .iter()
        .map(|l| l.label.as_str())
        .chain(panel.limits.iter().map(|l| l.1.as_str()))
        .chain(distinct_marker_legends(panel))
        .chain(panel.paused_legend(axes.t))
        .map(|label| label_font.font.box_size(label).map_or(8 * label.chars().count() as u32, |(w, _)| w))
        .max()
        .unwrap_or(0);
    let legend_w_px = widest_px as i32 + 30 + 2 * 6;
    let x = if right { width_px as i32 - legend_w_px - 5 } else { 5 };
    SeriesLabelPosition::Coordinate(x, MARKER_TEXT_ROW_PX + 5)
}

/// The markers' legend entries, each text once.
fn distinct_marker_legends<'p>(panel: &'p Panel<'_>) -> Vec<&'p str> {
    let mut legends: Vec<&str> = Vec::new();
    for marker in &panel.markers {
        if !marker.legend.is_empty() && !legends.contains(&marker.legend.as_str()) {
            legends.push(&marker.legend);
        }
    }
    legends
}

/// The corner of the plot where a legend box of `legend_px` covers the fewest drawn
/// vertices; upper right first on ties (where readers look for it).
fn emptiest_corner(
    points: &[(f64, f64)],
    (t0, t1, y0, y1): (f64, f64, f64, f64),
    (width_px, height_px): (f64, f64),
    (legend_w_px, legend_h_px): (f64, f64),
) -> SeriesLabelPosition {
    let margin_px = 8.0;
    let (w, h) = (legend_w_px + margin_px, legend_h_px + margin_px);
    let to_px = |(t, y): (f64, f64)| ((t - t0) / (t1 - t0) * width_px, (y1 - y) / (y1 - y0) * height_px);
    let corners = [
        (SeriesLabelPosition::UpperRight, width_px - w, 0.0),
        (SeriesLabelPosition::LowerRight, width_px - w, height_px - h),
        (SeriesLabelPosition::UpperLeft, 0.0, 0.0),
        (SeriesLabelPosition::LowerLeft, 0.0, height_px - h),
    ];
    let mut best = (usize::MAX, SeriesLabelPosition::UpperRight);
    for (position, x_px, y_px) in corners {
        let covered = points
            .iter()
            .map(|&p| to_px(p))
            .filter(|&(px, py)| px >= x_px && px <= x_px + w && py >= y_px && py <= y_px + h)
            .count();
        if covered < best.0 {
            best = (covered, position);
        }
    }
    best.1
}

/// What to draw.
pub(crate) enum Figure<'a> {
    /// Paper Fig. 4: 3-D paths with the shape, and pair distances.
    Formation(&'a Run),
    /// Paper Fig. 5 for the vehicle at this index of the trace.
    Position(&'a Run, usize),
    /// Paper Fig. 6 for the vehicle at this index of the trace.
    Attitude(&'a Run, usize),
    /// Minimum pairwise distance against the limit.
    Separation(&'a Run),
    /// Shape, position and attitude errors, log scale.
    Errors(&'a Run),
    /// The error plots of several runs overlaid.
    Compare(&'a [Run]),
}

impl Figure<'_> {
    /// File name without extension.
    pub(crate) fn stem(&self) -> &'static str {
        match self {
            Figure::Formation(_) => "formation",
            Figure::Position(..) => "position",
            Figure::Attitude(..) => "attitude",
            Figure::Separation(_) => "separation",
            Figure::Errors(_) => "errors",
            Figure::Compare(_) => "compare",
        }
    }

    /// Image size in pixels.
    pub(crate) fn size(&self) -> (u32, u32) {
        match self {
            Figure::Separation(_) => SINGLE_SIZE,
            _ => FIGURE_SIZE,
        }
    }
}

/// Draws `figure` on any backend.
pub(crate) fn draw_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    figure: &Figure<'_>,
) -> Result<(), PlotError> {
    root.fill(&WHITE)?;
    match figure {
        Figure::Formation(run) => draw_formation(root, run),
        Figure::Position(run, index) => draw_position(root, run, *index),
        Figure::Attitude(run, index) => draw_attitude(root, run, *index),
        Figure::Separation(run) => draw_separation(root, run),
        Figure::Errors(run) => draw_errors(root, run),
        Figure::Compare(runs) => draw_compare(root, runs),
    }
}

/// Writes `figure` to `path` as PNG or SVG.
pub(crate) fn render_file(path: &Path, format: ImageFormat, figure: &Figure<'_>) -> Result<(), ReportError> {
    let plot_error = |error: PlotError| ReportError::Plot { path: path.to_path_buf(), message: error.0 };
    let size = figure.size();
    match format {
        ImageFormat::Png => {
            let root = BitMapBackend::new(path, size).into_drawing_area();
            draw_figure(&root, figure).map_err(plot_error)?;
            root.present().map_err(|e| plot_error(e.into()))?;
        }
        ImageFormat::Svg => {
            let root = SVGBackend::new(path, size).into_drawing_area();
            draw_figure(&root, figure).map_err(plot_error)?;
            root.present().map_err(|e| plot_error(e.into()))?;
        }
    }
    Ok(())
}

/// Draws `figure` into an RGB buffer (3 bytes per pixel, rows top to bottom).
#[cfg(test)]
pub(crate) fn render_rgb(figure: &Figure<'_>) -> Result<(Vec<u8>, (u32, u32)), PlotError> {
    let (width, height) = figure.size();
    let mut buffer = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (width, height)).into_drawing_area();
        draw_figure(&root, figure)?;
        root.present()?;
    }
    Ok((buffer, (width, height)))
}

fn figure_title(run: &Run, what: &str) -> String {
    let mut title = what.to_string();
    if !run.summary.mission.is_empty() {
        title.push_str(&format!(" — mission {}", run.summary.mission));
    }
    if !run.label.is_empty() {
        title.push_str(&format!(" — {}", run.label));
    }
    title
}

/// The vertical lines of a run's time panels. A run of several legs: each leg's start after
/// the first ("leg 1", "leg 2"... over the line, from 0 as `legs[k]`) and each leg's shape time ("t2"), on every
/// time panel. A run of one leg has no leg start, and its t2 is drawn only `with_t2` (the
/// pair distances and the shape error) with its time in the legend, as before legs. The
/// summary's times are mission time; each line is drawn at the flight time the mission clock
/// reached it ([`super::run::clock::MissionClock::flight_time_s`]), the same unless paused.
fn leg_markers(run: &Run, with_t2: bool) -> Vec<Marker> {
    let at = |tau_s: f64| run.clock.flight_time_s(tau_s);
    let shape_time = |tau_s: f64, legend: String, text: &str| Marker {
        t_s: at(tau_s),
        legend,
        text: text.to_string(),
        kind: MarkerKind::ShapeFrom,
    };
    if run.legs.len() <= 1 {
        let t2_s = run.summary.t2_s;
        return if with_t2 && t2_s.is_finite() && t2_s > 0.0 {
            vec![shape_time(t2_s, format!("t2 = {} s", trim_number(t2_s)), "")]
        } else {
            Vec::new()
        };
    }
    let mut markers = Vec::new();
    for (k, leg) in run.legs.iter().enumerate() {
        if k > 0 {
            markers.push(Marker {
                t_s: at(leg.t_start_s),
                legend: String::new(),
                text: format!("leg {}", leg.index),
                kind: MarkerKind::LegStart,
            });
        }
        if leg.shape_from_s.is_finite() && leg.shape_from_s > leg.t_start_s {
            markers.push(shape_time(leg.shape_from_s, String::new(), "t2"));
        }
    }
    markers
}

/// The markers of the runs of a comparison: the legs of the first, when every run has the
/// same leg times in flight time (the same mission, paused alike); none otherwise, or for
/// runs of one leg.
fn compare_markers(runs: &[Run]) -> Vec<Marker> {
    let times = |run: &Run| {
        let at = |tau_s: f64| run.clock.flight_time_s(tau_s);
        run.legs.iter().map(|leg| (at(leg.t_start_s), at(leg.shape_from_s))).collect::<Vec<_>>()
    };
    match runs.split_first() {
        Some((first, rest)) if rest.iter().all(|run| times(run) == times(first)) => leg_markers(first, false),
        _ => Vec::new(),
    }
}

/// The paused intervals of the runs of a comparison: the first's, when every run was paused
/// over the same flight times; none otherwise (a band would belong to one run of the lines).
fn compare_paused_s(runs: &[Run]) -> Vec<[f64; 2]> {
    match runs.split_first() {
        Some((first, rest)) if rest.iter().all(|run| run.clock.paused_s() == first.clock.paused_s()) => {
            first.clock.paused_s().to_vec()
        }
        _ => Vec::new(),
    }
}

/// `3.0` → `3`, `0.25` → `0.25`: times in titles and legends.
pub(crate) fn trim_number(value: f64) -> String {
    let text = format!("{value:.3}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    text.to_string()
}

fn draw_formation<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, run: &Run) -> Result<(), PlotError> {
    let title = figure_title(run, "Formation");
    let area = root.titled(&title, font(TITLE_PX))?;
    let (left, right) = area.split_horizontally(860);
    draw_formation_3d(&left, run)?;

    let mut panel = Panel::new("(b) distance of each pair", "distance (m)");
    for (k, pair) in run.pairs.iter().enumerate() {
        let [a, b] = pair;
        panel = panel.line(format!("‖r{a} − r{b}‖"), &run.t_s, &run.pair_distances_m[k], color(k), Stroke::Solid);
        panel = panel.line(
            desired_label(run, pair),
            &run.pair_desired_m[k].0,
            &run.pair_desired_m[k].1,
            color(k),
            Stroke::Dashed,
        );
    }
    panel.markers = leg_markers(run, true);
    panel.paused_s = run.clock.paused_s().to_vec();
    panel.empty_note = "no pairs in summary.json".to_string();
    draw_panel(&right, &panel)
}

/// `desired 2 m`; over legs that change it, each leg's in turn, a value repeated by the next
/// leg once: `desired 6 → 2.5 m`.
fn desired_label(run: &Run, pair: &[crate::mission::VehicleName; 2]) -> String {
    let mut values: Vec<String> = Vec::new();
    for leg in &run.legs {
        if let Some(spec) = leg.pairs.iter().find(|p| p.pair == *pair) {
            let value = trim_number(spec.desired_distance_m);
            if values.last() != Some(&value) {
                values.push(value);
            }
        }
    }
    format!("desired {} m", values.join(" → "))
}

/// The chart of the 3-D paths: (east, up, north), m, since plotters' 3-D y axis is the
/// vertical one.
type PathChart<'a, DB> = ChartContext<'a, DB, Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>>;

/// The box the 3-D paths are drawn in, m: equal horizontal scales, so the vehicle circles stay
/// round in the top view.
struct PathBox {
    x: (f64, f64),
    y: (f64, f64),
    z: (f64, f64),
    /// Half the horizontal side.
    half_m: f64,
}

/// The box holding every path and reference of `run`, with `pad_m` (a vehicle's radius) to
/// spare.
fn path_box(run: &Run, pad_m: f64) -> PathBox {
    let bounds: Vec<(f64, f64)> = (0..3)
        .map(|axis| {
            let values = run
                .trace
                .vehicles
                .iter()
                .flat_map(|v| v.position_m(axis).iter().chain(v.ref_position_m(axis)).copied());
            finite_range(values).unwrap_or((0.0, 1.0))
        })
        .collect();
    let half_m = bounds[..2].iter().map(|(lo, hi)| (hi - lo) / 2.0).fold(0.5, f64::max) + pad_m + 0.3;
    let centre = |axis: usize| (bounds[axis].0 + bounds[axis].1) / 2.0;
    let z_pad = 0.08 * (bounds[2].1 - bounds[2].0).max(1.0) + pad_m;
    PathBox {
        x: (centre(0) - half_m, centre(0) + half_m),
        y: (centre(1) - half_m, centre(1) + half_m),
        z: (bounds[2].0 - z_pad, bounds[2].1 + z_pad),
        half_m,
    }
}

fn draw_formation_3d<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, run: &Run) -> Result<(), PlotError> {
    let radius_m = run.summary.vehicle_radius_m.filter(|r| r.is_finite() && *r > 0.0);
    let bounds = path_box(run, radius_m.unwrap_or(0.0));
    let snapshots = shape_snapshots(run, radius_m);
    let times_text = snapshots.iter().map(|s| trim_number(s.t_s)).collect::<Vec<_>>().join(", ");
    let caption = format!("(a) paths (solid), references (dashed), shape at t = {times_text} s");
    let area = area.titled(&caption, font(CAPTION_PX))?;
    let ((x0, x1), (y0, y1), (z0, z1)) = (bounds.x, bounds.y, bounds.z);
    let mut chart = ChartBuilder::on(&area).margin(20).build_cartesian_3d(x0..x1, z0..z1, y0..y1)?;
    chart.with_projection(|mut p| {
        p.yaw = 0.65;
        p.pitch = 0.35;
        p.scale = 0.82;
        p.into_matrix()
    });
    draw_path_axes(&mut chart, &bounds)?;
    draw_paths(&mut chart, run)?;
    draw_shapes(&mut chart, run, &snapshots, radius_m, bounds.z)?;
    draw_legend(chart.configure_series_labels(), SeriesLabelPosition::UpperLeft)?;
    Ok(())
}

/// The 3-D axes, their grid and tick labels, and their names just outside the tick labels
/// (plotters' 3-D axes have no descriptions).
fn draw_path_axes<'a, DB: DrawingBackend + 'a>(
    chart: &mut PathChart<'a, DB>,
    bounds: &PathBox,
) -> Result<(), PlotError> {
    let ((x0, x1), (y0, y1), (z0, z1)) = (bounds.x, bounds.y, bounds.z);
    let tick = |v: &f64| trim_number(*v);
    chart
        .configure_axes()
        .label_style(font(LABEL_PX))
        .light_grid_style(RGBColor(238, 238, 238))
        .bold_grid_style(RGBColor(200, 200, 200))
        .max_light_lines(2)
        .x_formatter(&tick)
        .y_formatter(&tick)
        .z_formatter(&tick)
        .draw()?;
    let axis_font = font(DESC_PX).color(&RGBColor(60, 60, 60));
    let out_m = 0.3 * bounds.half_m;
    chart.draw_series([
        Text::new("x east (m)", ((x0 + x1) / 2.0, z0, y1 + out_m), axis_font.clone()),
        Text::new("y north (m)", (x1 + out_m, z0, (y0 + y1) / 2.0), axis_font.clone()),
        Text::new("z up (m)", (x0, z1 + 0.05 * (z1 - z0), y1), axis_font),
    ])?;
    Ok(())
}

/// Each vehicle's path (solid, in the legend) and reference (dashed), at most
/// [`MAX_PATH_POINTS`] points each.
fn draw_paths<'a, DB: DrawingBackend + 'a>(chart: &mut PathChart<'a, DB>, run: &Run) -> Result<(), PlotError> {
    for (k, vehicle) in run.trace.vehicles.iter().enumerate() {
        let c = color(k);
        let n = vehicle.len();
        let stride = n.div_ceil(MAX_PATH_POINTS).max(1);
        let indices = (0..n).step_by(stride).chain((n > 0).then(|| n - 1));
        let point = |i: usize, reference: bool| {
            let p = |axis: usize| {
                if reference {
                    vehicle.ref_position_m(axis)[i]
                } else {
                    vehicle.position_m(axis)[i]
                }
            };
            (p(0), p(2), p(1))
        };
        let finite = |p: &(f64, f64, f64)| p.0.is_finite() && p.1.is_finite() && p.2.is_finite();
        let path: Vec<_> = indices.clone().map(|i| point(i, false)).filter(finite).collect();
        let reference: Vec<_> = indices.map(|i| point(i, true)).filter(finite).collect();
        chart.draw_series(DashedLineSeries::new(reference, 8u32, 6u32, c.mix(0.8).stroke_width(1)))?;
        chart
            .draw_series(segments(&path, c.stroke_width(2)))?
            .label(format!("vehicle {}", vehicle.id))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(2)));
    }
    Ok(())
}

/// The shape at each snapshot: pair lines, one circle of `radius_m` per vehicle, and the time
/// above the first vehicle (`(z0, z1)`: the vertical span, which places the time).
fn draw_shapes<'a, DB: DrawingBackend + 'a>(
    chart: &mut PathChart<'a, DB>,
    run: &Run,
    snapshots: &[Snapshot],
    radius_m: Option<f64>,
    (z0, z1): (f64, f64),
) -> Result<(), PlotError> {
    for snapshot in snapshots {
        let i = snapshot.sample;
        let at = |k: usize| {
            let p = &run.positions_m[k];
            (p[0][i], p[2][i], p[1][i])
        };
        for pair in &run.legs[snapshot.leg].pairs {
            let (Some(a), Some(b)) = (run.index(&pair.pair[0]), run.index(&pair.pair[1])) else {
                continue;
            };
            chart.draw_series(std::iter::once(PathElement::new(vec![at(a), at(b)], BLACK.stroke_width(2))))?;
        }
        for k in 0..run.positions_m.len() {
            let (x, z, y) = at(k);
            if let Some(radius_m) = radius_m {
                let circle: Vec<_> = (0..=CIRCLE_SEGMENTS)
                    .map(|s| {
                        let angle = s as f64 / CIRCLE_SEGMENTS as f64 * std::f64::consts::TAU;
                        (x + radius_m * angle.cos(), z, y + radius_m * angle.sin())
                    })
                    .collect();
                chart.draw_series(std::iter::once(PathElement::new(circle, color(k).stroke_width(2))))?;
            }
        }
        if !run.positions_m.is_empty() {
            let (x, z, y) = at(0);
            chart.draw_series(std::iter::once(Text::new(
                format!("{} s", trim_number(snapshot.t_s)),
                (x, z + 0.06 * (z1 - z0), y),
                font(LABEL_PX + 1),
            )))?;
        }
    }
    Ok(())
}

const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

fn draw_position<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, run: &Run, index: usize) -> Result<(), PlotError> {
    let vehicle = &run.trace.vehicles[index];
    let title = figure_title(run, &format!("Position of vehicle {}", vehicle.id));
    let area = root.titled(&title, font(TITLE_PX))?;
    let cells = area.split_evenly((3, 3));
    let t = vehicle.t_s();
    let (markers, paused) = (leg_markers(run, false), run.clock.paused_s());
    for axis in 0..3 {
        let name = AXIS_NAMES[axis];
        let tracking = Panel::new(format!("(a) position {name}"), format!("{name} (m)"))
            .line(name, t, vehicle.position_m(axis), color(0), Stroke::Solid)
            .line("reference", t, vehicle.ref_position_m(axis), REFERENCE_COLOR, Stroke::Dashed)
            .with_markers(markers.clone())
            .with_paused(paused);
        draw_panel(&cells[axis], &tracking)?;
        let command = Panel::new(format!("(b) position command, {name}"), format!("{name} command (m)"))
            .line("", t, vehicle.cmd_position_m(axis), color(3), Stroke::Solid)
            .with_markers(markers.clone())
            .with_paused(paused);
        draw_panel(&cells[3 + axis], &command)?;
        let mut force = Panel::new(format!("(c) control force f{name}"), format!("f{name} (N)"))
            .line("", t, vehicle.force_n(axis), color(2), Stroke::Solid)
            .with_markers(markers.clone())
            .with_paused(paused);
        force.empty_note = "force not recorded".to_string();
        draw_panel(&cells[6 + axis], &force)?;
    }
    Ok(())
}

fn draw_attitude<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, run: &Run, index: usize) -> Result<(), PlotError> {
    let vehicle = &run.trace.vehicles[index];
    let title = figure_title(run, &format!("Attitude of vehicle {}", vehicle.id));
    let area = root.titled(&title, font(TITLE_PX))?;
    let cells = area.split_evenly((3, 3));
    let t = vehicle.t_s();
    let euler_deg = |reference: bool| -> [Vec<f64>; 3] {
        let mut angles: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(t.len()));
        for i in 0..t.len() {
            let q = if reference { vehicle.ref_quaternion(i) } else { vehicle.quaternion(i) };
            for (axis, angle) in euler123_rad(q).into_iter().enumerate() {
                angles[axis].push(angle);
            }
        }
        for series in &mut angles {
            unwrap_rad(series);
            series.iter_mut().for_each(|a| *a = a.to_degrees());
        }
        angles
    };
    let actual_deg = euler_deg(false);
    let reference_deg = euler_deg(true);
    let (markers, paused) = (leg_markers(run, false), run.clock.paused_s());
    const ANGLE_NAMES: [&str; 3] = ["φ", "θ", "ψ"];
    for axis in 0..3 {
        let name = ANGLE_NAMES[axis];
        let tracking = Panel::new(format!("(a) Euler 1-2-3 angle {name}"), format!("{name} (deg)"))
            .line(name, t, &actual_deg[axis], color(0), Stroke::Solid)
            .line("reference", t, &reference_deg[axis], REFERENCE_COLOR, Stroke::Dashed)
            .with_markers(markers.clone())
            .with_paused(paused);
        draw_panel(&cells[axis], &tracking)?;
        let command =
            Panel::new(format!("(b) attitude command, MRP p{}", axis + 1), format!("p{} command (-)", axis + 1))
                .line("", t, vehicle.cmd_mrp(axis), color(3), Stroke::Solid)
                .with_markers(markers.clone())
                .with_paused(paused);
        draw_panel(&cells[3 + axis], &command)?;
        let mut torque =
            Panel::new(format!("(c) control torque τ{}", AXIS_NAMES[axis]), format!("τ{} (N·m)", AXIS_NAMES[axis]))
                .line("", t, vehicle.torque_nm(axis), color(2), Stroke::Solid)
                .with_markers(markers.clone())
                .with_paused(paused);
        torque.empty_note = "torque not recorded".to_string();
        draw_panel(&cells[6 + axis], &torque)?;
    }
    Ok(())
}

fn draw_separation<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, run: &Run) -> Result<(), PlotError> {
    let title = figure_title(run, "Separation");
    let area = root.titled(&title, font(TITLE_PX))?;
    let mut panel = Panel::new("minimum distance between any two vehicles", "distance (m)")
        .with_markers(leg_markers(run, false))
        .with_paused(run.clock.paused_s());
    for (k, (pair, distance_m)) in run.all_pair_distances_m.iter().enumerate() {
        panel = panel.line(format!("‖r{} − r{}‖", pair[0], pair[1]), &run.t_s, distance_m, color(k), Stroke::Thin);
    }
    let minimum =
        run.min_separation_m.iter().enumerate().filter(|(_, d)| d.is_finite()).min_by(|a, b| a.1.total_cmp(b.1));
    let label = match minimum {
        Some((i, d)) => {
            let closest = run
                .all_pair_distances_m
                .iter()
                .min_by(|a, b| a.1[i].total_cmp(&b.1[i]))
                .map(|(pair, _)| format!(", vehicles {}–{}", pair[0], pair[1]))
                .unwrap_or_default();
            format!("minimum: {} m at t = {} s{closest}", trim_number(*d), trim_number(run.t_s[i]))
        }
        None => "minimum".to_string(),
    };
    panel = panel.line(label, &run.t_s, &run.min_separation_m, BLACK, Stroke::Solid);
    if let Some(limit_m) = run.summary.min_separation_limit_m {
        panel.limits.push((limit_m, format!("limit {} m", trim_number(limit_m)), LIMIT_COLOR));
    }
    panel.empty_note = "one vehicle: no separation".to_string();
    draw_panel(&area, &panel)
}

fn draw_errors<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, run: &Run) -> Result<(), PlotError> {
    let title = figure_title(run, "Tracking errors (log scale)");
    let area = root.titled(&title, font(TITLE_PX))?;
    let rows = area.split_evenly((3, 1));
    let shape = Panel::new("(a) shape error: max over pairs of |‖ri − rj‖ − desired|", "shape error (m)");
    let mut shape = match &run.true_shape_error_m {
        // A simulated world: what the companion saw, and over it where the vehicles were.
        Some(true_shape_error_m) => shape
            .line("seen (the companion's estimates)", &run.t_s, &run.shape_error_m, color(0), Stroke::Solid)
            .line("true (the world's positions)", &run.t_s, true_shape_error_m, BLACK, Stroke::Solid),
        None => shape.line("shape error", &run.t_s, &run.shape_error_m, BLACK, Stroke::Solid),
    };
    shape.log_y = true;
    shape.markers = leg_markers(run, true);
    shape.paused_s = run.clock.paused_s().to_vec();
    shape.empty_note = "no pairs in summary.json".to_string();
    draw_panel(&rows[0], &shape)?;

    let mut position = Panel::new("(b) position error ‖ref − r‖", "position error (m)");
    let mut attitude = Panel::new("(c) attitude error angle of q_ref⁻¹ ⊗ q", "attitude error (deg)");
    for (k, vehicle) in run.trace.vehicles.iter().enumerate() {
        let label = format!("vehicle {}", vehicle.id);
        position = position.line(label.clone(), vehicle.t_s(), &run.position_error_m[k], color(k), Stroke::Solid);
        attitude = attitude.line(label, vehicle.t_s(), &run.attitude_error_deg[k], color(k), Stroke::Solid);
    }
    for panel in [&mut position, &mut attitude] {
        panel.log_y = true;
        panel.markers = leg_markers(run, false);
        panel.paused_s = run.clock.paused_s().to_vec();
    }
    draw_panel(&rows[1], &position)?;
    draw_panel(&rows[2], &attitude)
}

fn draw_compare<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, runs: &[Run]) -> Result<(), PlotError> {
    let area = root.titled(&format!("Comparison of {} runs (log scale)", runs.len()), font(TITLE_PX))?;
    let rows = area.split_evenly((3, 1));
    let mut shape = Panel::new("(a) shape error: max over pairs of |‖ri − rj‖ − desired|", "shape error (m)");
    let mut position = Panel::new("(b) position error ‖ref − r‖, worst vehicle", "position error (m)");
    let mut attitude = Panel::new("(c) attitude error angle, worst vehicle", "attitude error (deg)");
    for (k, run) in runs.iter().enumerate() {
        let c = color(k);
        shape = shape.line(run.label.clone(), &run.t_s, &run.shape_error_m, c, Stroke::Solid);
        if let Some(true_shape_error_m) = &run.true_shape_error_m {
            shape = shape.line(format!("{}, true", run.label), &run.t_s, true_shape_error_m, c, Stroke::Dashed);
        }
        position = position.line(run.label.clone(), &run.t_s, &run.worst_position_error_m, c, Stroke::Solid);
        attitude = attitude.line(run.label.clone(), &run.t_s, &run.worst_attitude_error_deg, c, Stroke::Solid);
    }
    for panel in [&mut shape, &mut position, &mut attitude] {
        panel.log_y = true;
        panel.markers = compare_markers(runs);
        panel.paused_s = compare_paused_s(runs);
    }
    draw_panel(&rows[0], &shape)?;
    draw_panel(&rows[1], &position)?;
    draw_panel(&rows[2], &attitude)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::run::tests::two_leg_run;

    #[test]
    fn a_run_of_legs_marks_each_leg_start_and_t2_on_every_time_panel() {
        let run = two_leg_run();
        let markers: Vec<(f64, &str, MarkerKind)> =
            leg_markers(&run, false).iter().map(|m| (m.t_s, "", m.kind)).collect::<Vec<_>>();
        let expected =
            vec![(3.0, "", MarkerKind::ShapeFrom), (4.5, "", MarkerKind::LegStart), (5.0, "", MarkerKind::ShapeFrom)];
        assert_eq!(markers, expected);
        let texts: Vec<String> = leg_markers(&run, true).into_iter().map(|m| m.text).collect();
        assert_eq!(texts, ["t2", "leg 1", "t2"]);
        assert_eq!(desired_label(&run, &[1.into(), 2.into()]), "desired 2 → 2.5 m");
    }

    #[test]
    fn a_run_of_one_leg_draws_its_t2_only_where_it_did() {
        let synthetic = crate::report::synthetic::SyntheticRun { duration_s: 1.0, ..Default::default() };
        let trace = crate::report::trace::Trace::parse(Path::new("trace.csv"), &synthetic.trace_csv()).expect("trace");
        let summary = serde_json::from_str(&synthetic.summary_json()).expect("summary parses");
        let run = Run::new(Path::new("one-leg"), summary, trace).expect("run derives");
        let t2 = Marker { t_s: 3.0, legend: "t2 = 3 s".to_string(), text: String::new(), kind: MarkerKind::ShapeFrom };
        assert_eq!(leg_markers(&run, true), vec![t2]);
        assert!(leg_markers(&run, false).is_empty());
        assert!(compare_markers(&[run]).is_empty());
    }

    #[test]
    fn a_run_of_legs_renders_every_figure() {
        super::super::register_font().expect("font registers");
        let run = two_leg_run();
        let runs = [two_leg_run(), two_leg_run()];
        assert_eq!(compare_markers(&runs), leg_markers(&run, false));
        for figure in [
            Figure::Formation(&run),
            Figure::Position(&run, 0),
            Figure::Attitude(&run, 0),
            Figure::Separation(&run),
            Figure::Errors(&run),
            Figure::Compare(&runs),
        ] {
            let (rgb, _) = render_rgb(&figure).unwrap_or_else(|e| panic!("{}: {}", figure.stem(), e.0));
            let inked = rgb.chunks_exact(3).filter(|p| p != &[255, 255, 255]).count() as f64 / (rgb.len() / 3) as f64;
            assert!(inked > 0.05, "{} is nearly blank: {inked}", figure.stem());
        }
    }
}
