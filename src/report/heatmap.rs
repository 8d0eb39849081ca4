//! A heat map of one figure over a grid (rows × columns), each cell coloured on a log scale
//! and labelled with its value: `formation study`'s maps of the shape error over guidance
//! rate × link latency, and of the ratio of two laws. Cells can be framed in red and marked
//! †, each with its meaning in a legend under the grid.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::plot::PlotError;

/// What to draw.
#[derive(Debug, Clone)]
pub(crate) struct HeatMap {
    /// Figure title.
    pub(crate) title: String,
    /// What the rows are, e.g. "guidance rate (Hz)".
    pub(crate) row_axis: String,
    /// What the columns are, e.g. "one-way latency (ms)".
    pub(crate) column_axis: String,
    /// Row labels, top to bottom.
    pub(crate) rows: Vec<String>,
    /// Column labels, left to right.
    pub(crate) columns: Vec<String>,
    /// `values[row][column]`; a non-finite value is drawn grey and labelled by `missing`.
    pub(crate) values: Vec<Vec<f64>>,
    /// The values' unit in the colour legend, e.g. "mm".
    pub(crate) unit: String,
    /// The range the colour scale spans (log), low to high; values beyond it take its ends.
    pub(crate) scale: (f64, f64),
    /// `framed[row][column]`: the cell is drawn with a red frame (empty: none is).
    pub(crate) framed: Vec<Vec<bool>>,
    /// What a red frame means, for the legend.
    pub(crate) framed_means: String,
    /// `daggered[row][column]`: the cell's label is followed by † (empty: none is).
    pub(crate) daggered: Vec<Vec<bool>>,
    /// What † means, for the legend.
    pub(crate) dagger_means: String,
    /// Label of a cell without a value (e.g. "diverged").
    pub(crate) missing: String,
}

/// The frame of a marked cell.
const FRAME: RGBColor = RGBColor(220, 0, 0);

/// Perceptually ordered colours from low (dark blue) to high (yellow), a coarse viridis.
const RAMP: [(u8, u8, u8); 6] =
    [(68, 1, 84), (65, 68, 135), (42, 120, 142), (34, 168, 132), (122, 209, 81), (253, 231, 37)];

/// The ramp's colour at `x` in [0, 1].
fn ramp(x: f64) -> RGBColor {
    let x = x.clamp(0.0, 1.0) * (RAMP.len() - 1) as f64;
    let i = (x.floor() as usize).min(RAMP.len() - 2);
    let f = x - i as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + f * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (RAMP[i], RAMP[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

impl HeatMap {
    /// Where `value` falls on the log colour scale, 0 to 1.
    fn position(&self, value: f64) -> f64 {
        let (low, high) = (self.scale.0.max(f64::MIN_POSITIVE).log10(), self.scale.1.log10());
        if high <= low {
            return 0.5;
        }
        (value.max(f64::MIN_POSITIVE).log10() - low) / (high - low)
    }

    fn label(&self, value: f64) -> String {
        if !value.is_finite() {
            return self.missing.clone();
        }
        match value.abs() {
            v if v >= 100.0 => format!("{value:.0}"),
            v if v >= 10.0 => format!("{value:.1}"),
            _ => format!("{value:.2}"),
        }
    }

    /// Whether `marks` (`framed` or `daggered`) marks cell (`r`, `c`).
    fn marked(marks: &[Vec<bool>], r: usize, c: usize) -> bool {
        marks.get(r).and_then(|row| row.get(c)).copied().unwrap_or(false)
    }

    /// The legend lines of the marks that some cell carries: whether the line is the red
    /// frame's (else †'s), and its meaning; each is drawn after a sample of its mark.
    fn mark_legend(&self) -> Vec<(bool, String)> {
        let any = |marks: &[Vec<bool>]| marks.iter().flatten().any(|&m| m);
        let mut lines = Vec::new();
        if any(&self.framed) {
            lines.push((true, self.framed_means.clone()));
        }
        if any(&self.daggered) {
            lines.push((false, self.dagger_means.clone()));
        }
        lines
    }

    /// Draws the map onto `root`.
    pub(crate) fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), PlotError> {
        root.fill(&WHITE)?;
        let (width, height) = root.dim_in_pixel();
        let title = TextStyle::from(("sans-serif", 26).into_font());
        root.draw(&Text::new(self.title.clone(), (30, 18), title))?;
        let (left, top, legend_width) = (150i32, 80i32, 140i32);
        let grid_w = (width as i32 - left - legend_width - 40).max(100);
        // Below the grid: the column labels, the axis title, then a line per mark legend.
        let grid_h = (height as i32 - top - 90 - 24 * self.mark_legend().len() as i32).max(100);
        let (n_rows, n_cols) = (self.rows.len().max(1) as i32, self.columns.len().max(1) as i32);
        let (cell_w, cell_h) = (grid_w / n_cols, grid_h / n_rows);
        let label = TextStyle::from(("sans-serif", 18).into_font());
        let centred = |style: &TextStyle<'static>| style.pos(Pos::new(HPos::Center, VPos::Center));
        for (r, row) in self.values.iter().enumerate() {
            for (c, &value) in row.iter().enumerate() {
                let (x0, y0) = (left + c as i32 * cell_w, top + r as i32 * cell_h);
                let fill = if value.is_finite() { ramp(self.position(value)) } else { RGBColor(190, 190, 190) };
                root.draw(&Rectangle::new([(x0, y0), (x0 + cell_w, y0 + cell_h)], fill.filled()))?;
                if Self::marked(&self.framed, r, c) {
                    let frame = ShapeStyle::from(FRAME).stroke_width(4);
                    root.draw(&Rectangle::new([(x0 + 2, y0 + 2), (x0 + cell_w - 2, y0 + cell_h - 2)], frame))?;
                }
                let ink = if value.is_finite() && self.position(value) > 0.6 { BLACK } else { WHITE };
                let text = centred(&label).color(&ink);
                let dagger = if Self::marked(&self.daggered, r, c) { " †" } else { "" };
                let at = (x0 + cell_w / 2, y0 + cell_h / 2);
                root.draw(&Text::new(format!("{}{dagger}", self.label(value)), at, text))?;
            }
        }
        for (r, name) in self.rows.iter().enumerate() {
            let at = (left - 12, top + r as i32 * cell_h + cell_h / 2);
            root.draw(&Text::new(name.clone(), at, label.pos(Pos::new(HPos::Right, VPos::Center))))?;
        }
        for (c, name) in self.columns.iter().enumerate() {
            let at = (left + c as i32 * cell_w + cell_w / 2, top + n_rows * cell_h + 14);
            root.draw(&Text::new(name.clone(), at, label.pos(Pos::new(HPos::Center, VPos::Top))))?;
        }
        let axis = TextStyle::from(("sans-serif", 20).into_font());
        let bottom = (left + n_cols * cell_w / 2, top + n_rows * cell_h + 50);
        root.draw(&Text::new(self.column_axis.clone(), bottom, axis.pos(Pos::new(HPos::Center, VPos::Top))))?;
        root.draw(&Text::new(self.row_axis.clone(), (20, top - 30), axis.clone()))?;
        self.draw_mark_legend(root, 30, top + n_rows * cell_h + 92)?;
        self.draw_legend(root, left + n_cols * cell_w + 30, top, n_rows * cell_h)
    }

    /// The marks' meanings, one line each from (`x`, `y`) down, a red frame's with a sample.
    fn draw_mark_legend<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
        x: i32,
        y: i32,
    ) -> Result<(), PlotError> {
        let style = TextStyle::from(("sans-serif", 16).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
        for (k, (framed, line)) in self.mark_legend().into_iter().enumerate() {
            let y = y + k as i32 * 22;
            if framed {
                let sample = ShapeStyle::from(FRAME).stroke_width(3);
                root.draw(&Rectangle::new([(x, y - 8), (x + 22, y + 8)], sample))?;
            } else {
                root.draw(&Text::new("†", (x + 7, y), style.clone()))?;
            }
            root.draw(&Text::new(line, (x + 32, y), style.clone()))?;
        }
        Ok(())
    }

    /// The colour scale beside the grid, with its ends and decades labelled.
    fn draw_legend<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
        x: i32,
        top: i32,
        height: i32,
    ) -> Result<(), PlotError> {
        let steps = 60;
        for k in 0..steps {
            let y0 = top + height - (k + 1) * height / steps;
            let y1 = top + height - k * height / steps;
            let colour = ramp(k as f64 / (steps - 1) as f64);
            root.draw(&Rectangle::new([(x, y0), (x + 24, y1)], colour.filled()))?;
        }
        let label = TextStyle::from(("sans-serif", 16).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
        let (low, high) = (self.scale.0.log10().floor() as i32, self.scale.1.log10().ceil() as i32);
        for decade in low..=high {
            let value = 10f64.powi(decade);
            let p = self.position(value);
            if (0.0..=1.0).contains(&p) {
                let y = top + height - (p * height as f64).round() as i32;
                root.draw(&Text::new(format!("{value} {}", self.unit), (x + 30, y), label.clone()))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_is_logarithmic_and_clamped() {
        let map = HeatMap {
            title: String::new(),
            row_axis: String::new(),
            column_axis: String::new(),
            rows: vec![],
            columns: vec![],
            values: vec![],
            unit: "mm".into(),
            scale: (0.1, 1000.0),
            framed: vec![vec![false, true]],
            framed_means: "misses the targets".into(),
            daggered: vec![],
            dagger_means: "stopped".into(),
            missing: "diverged".into(),
        };
        assert!(HeatMap::marked(&map.framed, 0, 1) && !HeatMap::marked(&map.framed, 0, 0));
        assert!(!HeatMap::marked(&map.framed, 3, 3) && !HeatMap::marked(&map.daggered, 0, 1));
        assert_eq!(map.mark_legend(), vec![(true, "misses the targets".to_owned())]);
        assert!((map.position(1.0) - 0.25).abs() < 1e-12);
        assert!((map.position(1000.0) - 1.0).abs() < 1e-12);
        assert_eq!(ramp(-3.0), RGBColor(68, 1, 84));
        assert_eq!(ramp(7.0), RGBColor(253, 231, 37));
        assert_eq!(map.label(f64::NAN), "diverged");
        assert_eq!(map.label(2.5), "2.50");
        assert_eq!(map.label(489.6), "490");
    }
}
