//! The report's chart kinds, drawn with plotters into PNG and SVG (the DejaVu fonts
//! embedded, as in [`crate::figure`]): lines on linear or logarithmic axes with ticks
//! of our choosing (the percentile axis of a latency spectrum), grouped bars, and a
//! timeline of spans per process.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;

use crate::figure::{FigureError, PALETTE, register_fonts};

/// The colour of series `k`.
pub fn color(k: usize) -> RGBColor {
    PALETTE[k % PALETTE.len()]
}

/// An axis: its label (with unit), logarithmic or not, and ticks `(value, label)` in
/// data units (empty: chosen from the data).
#[derive(Debug, Clone, Default)]
pub struct Axis {
    /// Label, with the unit.
    pub label: String,
    /// Base-10 logarithmic.
    pub log: bool,
    /// Fixed ticks (empty: automatic).
    pub ticks: Vec<(f64, String)>,
    /// Fixed range in data units (None: from the data).
    pub range: Option<(f64, f64)>,
}

impl Axis {
    /// A linear axis with automatic ticks.
    pub fn linear(label: &str) -> Self {
        Self {
            label: label.into(),
            ..Self::default()
        }
    }

    /// A logarithmic axis with automatic ticks.
    pub fn log(label: &str) -> Self {
        Self {
            label: label.into(),
            log: true,
            ..Self::default()
        }
    }
}

/// One line of a chart.
#[derive(Debug, Clone, Default)]
pub struct Line {
    /// Legend label.
    pub name: String,
    /// Points in data units.
    pub points: Vec<(f64, f64)>,
    /// Dashed (a fit, a reference).
    pub dashed: bool,
    /// Points drawn as markers.
    pub markers: bool,
    /// Colour index (None: the line's position).
    pub color: Option<usize>,
}

/// One chart: lines over two axes.
#[derive(Debug, Clone, Default)]
pub struct Chart {
    /// Caption.
    pub title: String,
    /// The x axis.
    pub x: Axis,
    /// The y axis.
    pub y: Axis,
    /// The lines.
    pub lines: Vec<Line>,
}

/// A linear axis from `lo` to `hi` whose ticks are exactly `ticks` (plotters' own f64
/// axis chooses its ticks itself).
struct Ticked {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
}

fn ticked(lo: f64, hi: f64, ticks: Vec<f64>) -> Ticked {
    Ticked { lo, hi, ticks }
}

impl Ranged for Ticked {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        if self.hi == self.lo {
            return (limit.0 + limit.1) / 2;
        }
        let r = (v - self.lo) / (self.hi - self.lo);
        limit.0 + ((limit.1 - limit.0) as f64 * r).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

fn tr(log: bool, v: f64) -> f64 {
    if log { v.log10() } else { v }
}

/// A short label of a value: three significant digits, no trailing zeros.
pub fn short(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    let s = if a >= 1e6 {
        // 1e6, 2.5e7: a mantissa of at most three digits.
        let e = a.log10().floor() as i32;
        let m = v / 10f64.powi(e);
        let m = format!("{m:.2}");
        let m = m.trim_end_matches('0').trim_end_matches('.');
        return format!("{m}e{e}");
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else {
        let d = (2 - a.log10().floor() as i32).clamp(2, 9) as usize;
        format!("{v:.d$}")
    };
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Ticks for `lo..hi` (axis units: log10 of the value on a log axis).
fn auto_ticks(log: bool, lo: f64, hi: f64) -> Vec<(f64, String)> {
    if log {
        let mut out = Vec::new();
        for mult in [&[1.0][..], &[1.0, 3.0], &[1.0, 2.0, 5.0]] {
            out.clear();
            for e in (lo.floor() as i32 - 1)..=(hi.ceil() as i32 + 1) {
                for m in mult {
                    let v = m * 10f64.powi(e);
                    let x = v.log10();
                    if x >= lo && x <= hi {
                        out.push((x, short(v)));
                    }
                }
            }
            if out.len() >= 4 {
                break;
            }
        }
        if out.len() < 2 {
            out = vec![(lo, short(10f64.powf(lo))), (hi, short(10f64.powf(hi)))];
        }
        return out;
    }
    let span = (hi - lo).max(1e-12);
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= 7.0)
        .unwrap_or(10.0 * mag);
    let mut out = Vec::new();
    let mut v = (lo / step).ceil() * step;
    while v <= hi + step * 1e-9 {
        out.push((v, short(if v.abs() < step * 1e-9 { 0.0 } else { v })));
        v += step;
    }
    out
}

/// The range of an axis over `values` (axis units), padded.
fn range(axis: &Axis, values: impl Iterator<Item = f64>) -> (f64, f64) {
    if let Some((a, b)) = axis.range {
        return (tr(axis.log, a), tr(axis.log, b));
    }
    let (lo, hi) = values
        .map(|v| tr(axis.log, v))
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(if axis.log { 0.05 } else { 1e-9 });
    let lo = if !axis.log && lo >= 0.0 && lo - pad < 0.0 {
        0.0
    } else {
        lo - pad
    };
    (lo, hi + pad)
}

fn draw_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    c: &Chart,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (x0, x1) = range(&c.x, c.lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)));
    let (y0, y1) = range(&c.y, c.lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)));
    let ticks = |a: &Axis, lo: f64, hi: f64| -> Vec<(f64, String)> {
        if a.ticks.is_empty() {
            auto_ticks(a.log, lo, hi)
        } else {
            a.ticks
                .iter()
                .map(|(v, s)| (tr(a.log, *v), s.clone()))
                .filter(|(v, _)| *v >= lo - 1e-9 && *v <= hi + 1e-9)
                .collect()
        }
    };
    let xt = ticks(&c.x, x0, x1);
    let yt = ticks(&c.y, y0, y1);
    let mut chart = ChartBuilder::on(area)
        .caption(&c.title, ("sans-serif", 17))
        .margin(14)
        .x_label_area_size(46)
        .y_label_area_size(72)
        .build_cartesian_2d(
            ticked(x0, x1, xt.iter().map(|t| t.0).collect()),
            ticked(y0, y1, yt.iter().map(|t| t.0).collect()),
        )?;
    let label = |ts: &[(f64, String)], v: f64| {
        ts.iter()
            .find(|t| (t.0 - v).abs() < 1e-9 * (1.0 + v.abs()))
            .map(|t| t.1.clone())
            .unwrap_or_default()
    };
    let xf = |v: &f64| label(&xt, *v);
    let yf = |v: &f64| label(&yt, *v);
    chart
        .configure_mesh()
        .x_desc(c.x.label.as_str())
        .y_desc(c.y.label.as_str())
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    for (k, l) in c.lines.iter().enumerate() {
        let col = color(l.color.unwrap_or(k));
        let pts: Vec<(f64, f64)> = l
            .points
            .iter()
            .map(|p| (tr(c.x.log, p.0), tr(c.y.log, p.1)))
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        let style = col.stroke_width(2);
        let drawn = if l.dashed {
            chart.draw_series(DashedLineSeries::new(pts.clone(), 7, 5, style))?
        } else {
            chart.draw_series(LineSeries::new(pts.clone(), style))?
        };
        if !l.name.is_empty() {
            // A dashed line's legend swatch is dashed too.
            let gap = if l.dashed { 6 } else { 0 };
            drawn.label(l.name.as_str()).legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (8, 0)], col.stroke_width(2))
                    + PathElement::new(vec![(8 + gap, 0), (22, 0)], col.stroke_width(2))
            });
        }
        if l.markers {
            chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))?;
        }
    }
    if c.lines.iter().any(|l| !l.name.is_empty()) {
        // The legend goes into the emptier of the upper-left and lower-right quarters.
        let (xm, ym) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let count = |upper_left: bool| {
            c.lines
                .iter()
                .flat_map(|l| l.points.iter())
                .map(|p| (tr(c.x.log, p.0), tr(c.y.log, p.1)))
                .filter(|&(x, y)| if upper_left { x < xm && y > ym } else { x > xm && y < ym })
                .count()
        };
        let position = if count(true) <= count(false) {
            SeriesLabelPosition::UpperLeft
        } else {
            SeriesLabelPosition::LowerRight
        };
        chart
            .configure_series_labels()
            .position(position)
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
    }
    Ok(())
}

fn check(name: &str, charts: &[Chart]) -> Result<(), FigureError> {
    if charts.iter().all(|c| c.lines.iter().all(|l| l.points.is_empty())) {
        return Err(FigureError::Empty(name.into()));
    }
    for c in charts {
        for l in &c.lines {
            for &(x, y) in &l.points {
                let bad = !x.is_finite() || !y.is_finite() || (c.x.log && x <= 0.0) || (c.y.log && y <= 0.0);
                if bad {
                    return Err(FigureError::Value {
                        figure: name.into(),
                        panel: c.title.clone(),
                        what: format!("series {:?} has the point ({x}, {y})", l.name),
                    });
                }
            }
        }
    }
    Ok(())
}

/// Draw into `stem.png` and `stem.svg` at `size`, with `paint` filling the drawing area.
#[allow(clippy::type_complexity)] // one painter per backend, higher-ranked over its lifetime
fn both(
    stem: &Path,
    size: (u32, u32),
    paint: &dyn Fn(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
    paint_svg: &dyn Fn(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), String>,
) -> Result<(PathBuf, PathBuf), FigureError> {
    register_fonts();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let fail = |path: &Path, message: String| FigureError::Draw {
        path: path.to_path_buf(),
        message,
    };
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        paint(&root).map_err(|e| fail(&png, e))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        paint_svg(&root).map_err(|e| fail(&svg, e))?;
    }
    Ok((png, svg))
}

/// Charts side by side under `title`, each `panel` pixels, into `stem.png` and `stem.svg`.
pub fn draw_charts(
    stem: &Path,
    title: &str,
    charts: &[Chart],
    panel: (u32, u32),
) -> Result<(PathBuf, PathBuf), FigureError> {
    check(&stem.display().to_string(), charts)?;
    let size = (panel.0 * charts.len() as u32, panel.1 + 40);
    fn paint<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, title: &str, charts: &[Chart]) -> Result<(), String> {
        let go = || -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
            root.fill(&WHITE)?;
            let root = root.titled(title, ("sans-serif", 21).into_font().style(FontStyle::Bold))?;
            for (area, c) in root.split_evenly((1, charts.len())).iter().zip(charts) {
                draw_chart(area, c)?;
            }
            root.present()
        };
        go().map_err(|e| e.to_string())
    }
    both(stem, size, &|r| paint(r, title, charts), &|r| paint(r, title, charts))
}

/// Grouped bars: for each category, one bar per group (value, with its label above).
#[derive(Debug, Clone, Default)]
pub struct Bars {
    /// Caption.
    pub title: String,
    /// Y-axis label, with the unit.
    pub y_label: String,
    /// X-axis label.
    pub x_label: String,
    /// The categories along x.
    pub categories: Vec<String>,
    /// (group name, one value per category).
    pub groups: Vec<(String, Vec<f64>)>,
}

fn draw_bars_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    b: &Bars,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 21).into_font().style(FontStyle::Bold))?;
    let n = b.categories.len() as f64;
    let top = b
        .groups
        .iter()
        .flat_map(|g| g.1.iter().copied())
        .fold(0.0, f64::max)
        .max(1e-9)
        * 1.35;
    let yt = auto_ticks(false, 0.0, top);
    let mut chart = ChartBuilder::on(&root)
        .caption(&b.title, ("sans-serif", 17))
        .margin(14)
        .x_label_area_size(46)
        .y_label_area_size(72)
        .build_cartesian_2d(
            ticked(0.0, n, (0..b.categories.len()).map(|k| k as f64 + 0.5).collect()),
            ticked(0.0, top, yt.iter().map(|t| t.0).collect()),
        )?;
    let cats = &b.categories;
    let xf = |v: &f64| {
        let k = (*v - 0.5).round();
        if (v - 0.5 - k).abs() < 1e-9 && k >= 0.0 {
            cats.get(k as usize).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let yf = |v: &f64| {
        yt.iter()
            .find(|t| (t.0 - v).abs() < 1e-9 * (1.0 + v.abs()))
            .map(|t| t.1.clone())
            .unwrap_or_default()
    };
    chart
        .configure_mesh()
        .y_desc(b.y_label.as_str())
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(WHITE.mix(0.0))
        .x_desc(b.x_label.as_str())
        .disable_x_mesh()
        .draw()?;
    let g = b.groups.len().max(1) as f64;
    let width = 0.8 / g;
    for (j, (name, values)) in b.groups.iter().enumerate() {
        let col = color(j);
        let rects = values.iter().enumerate().map(move |(k, &v)| {
            let x = k as f64 + 0.1 + j as f64 * width;
            Rectangle::new([(x, 0.0), (x + width * 0.92, v)], col.filled())
        });
        chart
            .draw_series(rects)?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], col.filled()));
        chart.draw_series(values.iter().enumerate().map(|(k, &v)| {
            let x = k as f64 + 0.1 + (j as f64 + 0.46) * width;
            Text::new(
                short(v),
                (x, v + top * 0.01),
                ("sans-serif", 12)
                    .into_font()
                    .color(&BLACK)
                    .pos(plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Center,
                        plotters::style::text_anchor::VPos::Bottom,
                    )),
            )
        }))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()?;
    root.present()
}

/// Grouped bars into `stem.png` and `stem.svg`.
pub fn draw_bars(stem: &Path, title: &str, bars: &Bars, size: (u32, u32)) -> Result<(PathBuf, PathBuf), FigureError> {
    if bars.categories.is_empty() || bars.groups.is_empty() {
        return Err(FigureError::Empty(stem.display().to_string()));
    }
    both(
        stem,
        size,
        &|r| draw_bars_on(r, title, bars).map_err(|e| e.to_string()),
        &|r| draw_bars_on(r, title, bars).map_err(|e| e.to_string()),
    )
}

/// A span on a timeline: its track, nesting depth, start and end (µs), and name.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    /// Track index (row).
    pub track: usize,
    /// Nesting depth within the track (0: outermost).
    pub depth: usize,
    /// Start, µs.
    pub start: f64,
    /// End, µs.
    pub end: f64,
    /// The span's kind (colour and legend).
    pub name: String,
}

/// A timeline: rows of spans, and arrows from (track, time) to (track, time).
#[derive(Debug, Clone, Default)]
pub struct Timeline {
    /// Caption.
    pub title: String,
    /// Row names, top to bottom.
    pub tracks: Vec<String>,
    /// The spans.
    pub bars: Vec<Bar>,
    /// Message arrows: (from track, from µs, to track, to µs).
    pub arrows: Vec<(usize, f64, usize, f64)>,
    /// Span kinds in legend order (colours by position).
    pub kinds: Vec<String>,
}

fn draw_timeline_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    t: &Timeline,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 21).into_font().style(FontStyle::Bold))?;
    let (upper, lower) = root.split_vertically(root.dim_in_pixel().1 - 60);
    let (x0, x1) = t.bars.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
        (a.min(s.start), b.max(s.end))
    });
    let (x0, x1) = if x0.is_finite() {
        (x0, x1.max(x0 + 1.0))
    } else {
        (0.0, 1.0)
    };
    let xt = auto_ticks(false, x0, x1);
    let n = t.tracks.len() as f64;
    let mut chart = ChartBuilder::on(&upper)
        .caption(&t.title, ("sans-serif", 17))
        .margin(14)
        .x_label_area_size(46)
        .y_label_area_size(80)
        .build_cartesian_2d(
            ticked(x0, x1, xt.iter().map(|v| v.0).collect()),
            ticked(0.0, n, (0..t.tracks.len()).map(|k| k as f64 + 0.5).collect()),
        )?;
    let tracks = &t.tracks;
    let yf = |v: &f64| {
        let k = (*v - 0.5).round();
        if (v - 0.5 - k).abs() < 1e-9 && k >= 0.0 {
            // Row 0 at the top.
            tracks.get(tracks.len() - 1 - k as usize).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let xf = |v: &f64| {
        xt.iter()
            .find(|q| (q.0 - v).abs() < 1e-9 * (1.0 + v.abs()))
            .map(|q| q.1.clone())
            .unwrap_or_default()
    };
    chart
        .configure_mesh()
        .x_desc("time since the window's start (µs)")
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .bold_line_style(BLACK.mix(0.08))
        .light_line_style(WHITE.mix(0.0))
        .disable_y_mesh()
        .draw()?;
    let row = |track: usize| (t.tracks.len() - 1 - track) as f64;
    let kind_color = |name: &str| color(t.kinds.iter().position(|k| k == name).unwrap_or(7));
    let mut bars = t.bars.clone();
    bars.sort_by_key(|b| b.depth);
    for b in &bars {
        let inset = 0.08 + 0.1 * b.depth.min(3) as f64;
        let y = row(b.track);
        let col = kind_color(&b.name);
        chart.draw_series(std::iter::once(Rectangle::new(
            [
                (b.start, y + inset),
                (b.end.max(b.start + (x1 - x0) * 0.0015), y + 1.0 - inset),
            ],
            col.filled(),
        )))?;
    }
    for &(ta, xa, tb, xb) in &t.arrows {
        let (ya, yb) = (row(ta) + 0.5, row(tb) + 0.5);
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(xa, ya), (xb, yb)],
            BLACK.mix(0.45).stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Circle::new((xb, yb), 2, BLACK.mix(0.6).filled())))?;
    }
    // The legend: one swatch per kind, in a row under the chart.
    let per = (lower.dim_in_pixel().0 as i32 - 40) / t.kinds.len().max(1) as i32;
    for (k, name) in t.kinds.iter().enumerate() {
        let x = 30 + k as i32 * per;
        lower.draw(&Rectangle::new([(x, 18), (x + 16, 34)], color(k).filled()))?;
        lower.draw(&Text::new(name.as_str(), (x + 22, 18), ("sans-serif", 14).into_font()))?;
    }
    root.present()
}

/// A timeline into `stem.png` and `stem.svg`.
pub fn draw_timeline(
    stem: &Path,
    title: &str,
    t: &Timeline,
    size: (u32, u32),
) -> Result<(PathBuf, PathBuf), FigureError> {
    if t.bars.is_empty() {
        return Err(FigureError::Empty(stem.display().to_string()));
    }
    both(
        stem,
        size,
        &|r| draw_timeline_on(r, title, t).map_err(|e| e.to_string()),
        &|r| draw_timeline_on(r, title, t).map_err(|e| e.to_string()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_labels() {
        assert_eq!(short(0.0), "0");
        assert_eq!(short(50.0), "50");
        assert_eq!(short(2.5), "2.5");
        assert_eq!(short(0.05), "0.05");
        assert_eq!(short(1000.0), "1000");
        assert_eq!(short(1e6), "1e6");
        assert_eq!(short(2.5e7), "2.5e7");
    }

    #[test]
    fn ticks_cover_the_range() {
        let t = auto_ticks(true, 0.5, 3.2);
        assert!(
            t.iter().any(|x| x.1 == "10") && t.iter().any(|x| x.1 == "1000"),
            "{t:?}"
        );
        let t = auto_ticks(false, 0.0, 9.0);
        assert!(t.len() >= 4 && t[0].1 == "0", "{t:?}");
    }

    /// Each kind draws a PNG and an SVG; an empty chart is refused.
    #[test]
    fn charts_bars_and_timelines_are_drawn() {
        let dir = std::env::temp_dir().join(format!("fedaif-plots-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let chart = Chart {
            title: "c".into(),
            x: Axis::log("x"),
            y: Axis::linear("y"),
            lines: vec![Line {
                name: "a".into(),
                points: vec![(1.0, 1.0), (100.0, 3.0)],
                ..Line::default()
            }],
        };
        let (png, svg) = draw_charts(&dir.join("c"), "t", std::slice::from_ref(&chart), (500, 400)).unwrap();
        assert!(std::fs::metadata(png).unwrap().len() > 3000);
        assert!(std::fs::read_to_string(svg).unwrap().contains("<svg"));
        let bars = Bars {
            title: "b".into(),
            y_label: "bytes".into(),
            x_label: "kind".into(),
            categories: vec!["x".into(), "y".into()],
            groups: vec![("g".into(), vec![1.0, 2.0])],
        };
        draw_bars(&dir.join("b"), "t", &bars, (500, 400)).unwrap();
        let tl = Timeline {
            title: "tl".into(),
            tracks: vec!["world".into(), "robot 0".into()],
            bars: vec![Bar {
                track: 1,
                depth: 0,
                start: 0.0,
                end: 10.0,
                name: "act".into(),
            }],
            arrows: vec![(0, 1.0, 1, 2.0)],
            kinds: vec!["act".into()],
        };
        draw_timeline(&dir.join("tl"), "t", &tl, (800, 300)).unwrap();
        let empty = Chart { lines: vec![], ..chart };
        assert!(matches!(
            draw_charts(&dir.join("e"), "t", &[empty], (500, 400)),
            Err(FigureError::Empty(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
