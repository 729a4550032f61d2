//! Figures, each written as PNG and SVG. PNG text uses the Ubuntu Light font embedded from
//! the `epaint_default_fonts` crate, so a fresh machine needs no system fonts.

use std::path::Path;

use crate::policy::Method;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::{Error, Result};

/// A method's colour, the same in every figure.
pub fn method_color(method: Method) -> RGBColor {
    match method {
        Method::Smbs => RGBColor(31, 119, 180),
        Method::DelayedQ => RGBColor(255, 127, 14),
        Method::Amdp => RGBColor(44, 160, 44),
        Method::ExactBelief => RGBColor(148, 103, 189),
        Method::Oblivious => RGBColor(140, 86, 75),
        Method::OptimalAmdp => RGBColor(60, 60, 60),
        Method::Random => RGBColor(180, 180, 180),
    }
}

/// A palette for series that are not methods (e.g. α values).
pub fn series_color(k: usize) -> RGBColor {
    const P: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
    ];
    P[k % P.len()]
}

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is a fixed, valid TTF shipped by the crate.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT);
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, epaint_default_fonts::UBUNTU_LIGHT);
    });
}

type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// Something that draws itself on any plotters backend.
pub trait Figure {
    /// Pixel size.
    fn size(&self) -> (u32, u32);
    /// Draws on `root`.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static;
}

/// Writes `fig` to `stem.png` and `stem.svg`.
pub fn save<F: Figure>(fig: &F, stem: &Path) -> Result<()> {
    register_font();
    let err = |e: Box<dyn std::error::Error>| Error::Plot { path: stem.display().to_string(), why: e.to_string() };
    // Each file is drawn into a temporary one and renamed into place, as every result is.
    crate::io::write_via_temp(&stem.with_extension("png"), |png| {
        let root = BitMapBackend::new(png, fig.size()).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(Box::new(e)))?;
        fig.draw(&root).map_err(err)?;
        root.present().map_err(|e| err(Box::new(e)))
    })?;
    crate::io::write_via_temp(&stem.with_extension("svg"), |svg| {
        let root = SVGBackend::new(svg, fig.size()).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(Box::new(e)))?;
        fig.draw(&root).map_err(err)?;
        root.present().map_err(|e| err(Box::new(e)))
    })
}

/// One series of a bar panel: a label, a colour, and `(value, error)` per group.
#[derive(Clone, Debug)]
pub struct BarSeries {
    /// Legend label.
    pub label: String,
    /// Fill colour.
    pub color: RGBColor,
    /// `(height, error bar half-width)` per group; NaN heights are skipped.
    pub values: Vec<(f64, f64)>,
}

/// One panel of grouped bars.
#[derive(Clone, Debug)]
pub struct BarPanel {
    /// Panel title.
    pub title: String,
    /// Group labels along x.
    pub groups: Vec<String>,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Bars, one per series within each group.
    pub series: Vec<BarSeries>,
}

/// Panels of grouped bars with error bars, stacked vertically.
pub struct Bars {
    /// Figure title.
    pub title: String,
    /// The panels.
    pub panels: Vec<BarPanel>,
}

/// Extra room right of the last group, in group widths, so the legend covers no bar.
const LEGEND_ROOM: f64 = 1.3;

fn range_of(values: impl Iterator<Item = (f64, f64)>) -> (f64, f64) {
    let (mut lo, mut hi) = (0.0f64, 0.0f64);
    for (v, e) in values.filter(|(v, _)| v.is_finite()) {
        let e = if e.is_finite() { e } else { 0.0 };
        lo = lo.min(v - e);
        hi = hi.max(v + e);
    }
    if hi - lo < 1e-9 {
        hi = lo + 1.0;
    }
    let pad = 0.08 * (hi - lo);
    (lo - if lo < 0.0 { pad } else { 0.0 }, hi + pad)
}

impl Figure for Bars {
    fn size(&self) -> (u32, u32) {
        (1100, 60 + 330 * self.panels.len() as u32)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(&self.title, ("sans-serif", 26))?;
        for (panel, area) in self.panels.iter().zip(root.split_evenly((self.panels.len(), 1))) {
            let (lo, hi) = range_of(panel.series.iter().flat_map(|s| s.values.iter().copied()));
            let n = panel.groups.len();
            let groups = panel.groups.clone();
            let mut chart = ChartBuilder::on(&area)
                .caption(&panel.title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(-0.5f64..(n as f64 - 0.5 + LEGEND_ROOM), lo..hi)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(((n as f64 + LEGEND_ROOM) * 2.0) as usize + 1)
                .x_label_formatter(&|x| {
                    let g = x.round();
                    if (x - g).abs() < 1e-6 && g >= 0.0 {
                        groups.get(g as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .x_desc(&panel.x_label)
                .y_desc(&panel.y_label)
                .label_style(("sans-serif", 15))
                .axis_desc_style(("sans-serif", 16))
                .draw()?;
            let k = panel.series.len().max(1) as f64;
            let width = 0.8 / k;
            let base = if lo > 0.0 {
                lo
            } else if hi < 0.0 {
                hi
            } else {
                0.0
            };
            for (j, s) in panel.series.iter().enumerate() {
                let color = s.color;
                let x_of = |g: usize| g as f64 - 0.4 + width * (j as f64 + 0.5);
                chart
                    .draw_series(s.values.iter().enumerate().filter(|(_, (v, _))| v.is_finite()).map(
                        |(g, &(v, _))| {
                            Rectangle::new(
                                [(x_of(g) - width * 0.45, base), (x_of(g) + width * 0.45, v)],
                                color.filled(),
                            )
                        },
                    ))?
                    .label(&s.label)
                    .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], color.filled()));
                chart.draw_series(
                    s.values
                        .iter()
                        .enumerate()
                        .filter(|(_, (v, e))| v.is_finite() && e.is_finite() && *e > 0.0)
                        .map(|(g, &(v, e))| ErrorBar::new_vertical(x_of(g), v - e, v, v + e, BLACK.stroke_width(1), 6)),
                )?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 15))
                .draw()?;
        }
        Ok(())
    }
}

/// One heat map: `rows × cols` values, row-major, drawn top row first.
#[derive(Clone, Debug)]
pub struct Heat {
    /// Panel title.
    pub title: String,
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Values in `[0, 1]` (clamped).
    pub values: Vec<f64>,
    /// Cells drawn hatched (e.g. the cliff), by index.
    pub marked: Vec<usize>,
}

/// A grid of heat maps.
pub struct Heats {
    /// Figure title.
    pub title: String,
    /// Maps per row of the figure.
    pub per_row: usize,
    /// The maps.
    pub maps: Vec<Heat>,
}

fn heat_color(v: f64) -> RGBColor {
    let v = v.clamp(0.0, 1.0).sqrt();
    let lerp = |a: f64, b: f64| (a + (b - a) * v) as u8;
    RGBColor(lerp(255.0, 8.0), lerp(255.0, 48.0), lerp(255.0, 107.0))
}

impl Figure for Heats {
    fn size(&self) -> (u32, u32) {
        let rows = self.maps.len().div_ceil(self.per_row) as u32;
        (330 * self.per_row as u32, 60 + 190 * rows)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(&self.title, ("sans-serif", 24))?;
        let rows = self.maps.len().div_ceil(self.per_row);
        for (map, area) in self.maps.iter().zip(root.split_evenly((rows, self.per_row))) {
            let mut chart = ChartBuilder::on(&area)
                .caption(&map.title, ("sans-serif", 17))
                .margin(8)
                .build_cartesian_2d(0..map.cols as i32, map.rows as i32..0)?;
            chart.draw_series((0..map.rows * map.cols).map(|i| {
                let (r, c) = ((i / map.cols) as i32, (i % map.cols) as i32);
                let color = if map.marked.contains(&i) { RGBColor(120, 60, 40) } else { heat_color(map.values[i]) };
                Rectangle::new([(c, r), (c + 1, r + 1)], color.filled())
            }))?;
            chart.draw_series((0..map.rows * map.cols).map(|i| {
                let (r, c) = ((i / map.cols) as i32, (i % map.cols) as i32);
                Rectangle::new([(c, r), (c + 1, r + 1)], BLACK.mix(0.15).stroke_width(1))
            }))?;
        }
        Ok(())
    }
}

/// A line series.
#[derive(Clone, Debug)]
pub struct Line {
    /// Legend label.
    pub label: String,
    /// Colour.
    pub color: RGBColor,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Dashed (drawn as points joined thinly).
    pub dashed: bool,
}

/// One panel of lines.
#[derive(Clone, Debug)]
pub struct LinePanel {
    /// Panel title.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// The lines.
    pub lines: Vec<Line>,
}

/// Line panels in a grid.
pub struct Lines {
    /// Figure title.
    pub title: String,
    /// Panels per row.
    pub per_row: usize,
    /// The panels.
    pub panels: Vec<LinePanel>,
}

impl Figure for Lines {
    fn size(&self) -> (u32, u32) {
        let rows = self.panels.len().div_ceil(self.per_row) as u32;
        (560 * self.per_row as u32, 60 + 360 * rows)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(&self.title, ("sans-serif", 24))?;
        let rows = self.panels.len().div_ceil(self.per_row);
        for (panel, area) in self.panels.iter().zip(root.split_evenly((rows, self.per_row))) {
            let pts = || {
                panel
                    .lines
                    .iter()
                    .flat_map(|l| l.points.iter().copied())
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
            };
            let (x0, x1) = pts().fold((f64::MAX, f64::MIN), |(a, b), (x, _)| (a.min(x), b.max(x)));
            let (y0, y1) = range_of(pts().map(|(_, y)| (y, 0.0)));
            let (y0, y1) = if pts().all(|(_, y)| y >= 0.0) {
                (y0, y1)
            } else {
                (y0.min(pts().map(|p| p.1).fold(f64::MAX, f64::min)), y1)
            };
            let (x0, x1) = if x0 < x1 { (x0, x1) } else { (0.0, 1.0) };
            let mut chart = ChartBuilder::on(&area)
                .caption(&panel.title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(65)
                .build_cartesian_2d(x0..x1, y0..y1)?;
            chart
                .configure_mesh()
                .x_desc(&panel.x_label)
                .y_desc(&panel.y_label)
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 15))
                .draw()?;
            for l in &panel.lines {
                let color = l.color;
                let style = if l.dashed { color.stroke_width(1) } else { color.stroke_width(2) };
                chart
                    .draw_series(LineSeries::new(l.points.clone(), style))?
                    .label(&l.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
                if l.dashed {
                    chart.draw_series(l.points.iter().map(|&p| Circle::new(p, 2, color.filled())))?;
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 13))
                .draw()?;
        }
        Ok(())
    }
}

/// One box of a box plot.
#[derive(Clone, Debug)]
pub struct BoxStat {
    /// X label.
    pub label: String,
    /// The sample.
    pub values: Vec<f64>,
}

/// Box plots (quartiles, median, whiskers at 1.5 IQR, mean as a dot), one panel each.
pub struct Boxes {
    /// Figure title.
    pub title: String,
    /// `(panel title, y label, boxes)`.
    pub panels: Vec<(String, String, Vec<BoxStat>)>,
    /// X axis label.
    pub x_label: String,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos.fract());
    if i + 1 < sorted.len() { sorted[i] * (1.0 - f) + sorted[i + 1] * f } else { sorted[i] }
}

impl Figure for Boxes {
    fn size(&self) -> (u32, u32) {
        (560 * self.panels.len() as u32, 460)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let root = root.titled(&self.title, ("sans-serif", 24))?;
        for ((title, y_label, boxes), area) in self.panels.iter().zip(root.split_evenly((1, self.panels.len()))) {
            let all: Vec<f64> = boxes.iter().flat_map(|b| b.values.iter().copied()).filter(|v| v.is_finite()).collect();
            let (lo, hi) = range_of(all.iter().map(|&v| (v, 0.0)));
            let lo = lo.min(all.iter().copied().fold(f64::MAX, f64::min));
            let labels: Vec<String> = boxes.iter().map(|b| b.label.clone()).collect();
            let n = boxes.len();
            let mut chart = ChartBuilder::on(&area)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(65)
                .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), lo..hi)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(2 * n + 1)
                .x_label_formatter(&|x| {
                    let g = x.round();
                    if (x - g).abs() < 1e-6 && g >= 0.0 {
                        labels.get(g as usize).cloned().unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .x_desc(&self.x_label)
                .y_desc(y_label)
                .label_style(("sans-serif", 14))
                .axis_desc_style(("sans-serif", 15))
                .draw()?;
            for (g, b) in boxes.iter().enumerate() {
                let mut v: Vec<f64> = b.values.iter().copied().filter(|x| x.is_finite()).collect();
                if v.is_empty() {
                    continue;
                }
                v.sort_by(f64::total_cmp);
                let (q1, med, q3) = (quantile(&v, 0.25), quantile(&v, 0.5), quantile(&v, 0.75));
                let iqr = q3 - q1;
                let w_lo = v.iter().copied().find(|&x| x >= q1 - 1.5 * iqr).unwrap_or(v[0]);
                let w_hi = v.iter().rev().copied().find(|&x| x <= q3 + 1.5 * iqr).unwrap_or(v[v.len() - 1]);
                let x = g as f64;
                let color = series_color(g);
                chart.draw_series([Rectangle::new([(x - 0.3, q1), (x + 0.3, q3)], color.mix(0.35).filled())])?;
                chart.draw_series([Rectangle::new([(x - 0.3, q1), (x + 0.3, q3)], color.stroke_width(2))])?;
                chart.draw_series([PathElement::new(vec![(x - 0.3, med), (x + 0.3, med)], BLACK.stroke_width(2))])?;
                chart.draw_series([
                    PathElement::new(vec![(x, q3), (x, w_hi)], BLACK.stroke_width(1)),
                    PathElement::new(vec![(x, q1), (x, w_lo)], BLACK.stroke_width(1)),
                    PathElement::new(vec![(x - 0.12, w_hi), (x + 0.12, w_hi)], BLACK.stroke_width(1)),
                    PathElement::new(vec![(x - 0.12, w_lo), (x + 0.12, w_lo)], BLACK.stroke_width(1)),
                ])?;
                let outliers: Vec<f64> = v.iter().copied().filter(|&y| y < w_lo || y > w_hi).collect();
                chart.draw_series(outliers.iter().map(|&y| Circle::new((x, y), 2, BLACK.mix(0.4).filled())))?;
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                chart.draw_series([Circle::new((x, mean), 4, RED.filled())])?;
            }
        }
        Ok(())
    }
}
