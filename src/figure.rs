//! Figures drawn by the program: panels of lines with points and 95% confidence bars,
//! written as PNG and SVG (plotters, with the DejaVu Sans font embedded, so nothing
//! depends on the fonts of the machine).
//!
//! A figure is a row of [`Panel`]s; a series keeps its colour in every panel of the
//! figure (colours go by the order in which series names first appear).

pub mod map;

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

/// One line of a panel: points `(x, y, ci)` with `ci` the half-width of a 95%
/// confidence bar (0 draws none).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// The points, in x order.
    pub points: Vec<(f64, f64, f64)>,
    /// Drawn dashed (a baseline).
    pub dashed: bool,
    /// Points and bars only, no line (categorical values).
    pub points_only: bool,
}

/// One chart of a figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// X-axis label (with unit).
    pub x_label: String,
    /// Y-axis label (with unit).
    pub y_label: String,
    /// A base-10 logarithmic y axis (every y must be positive).
    pub log_y: bool,
    /// Names of categorical x values: x = k is labelled `categories[k]` (empty: a
    /// numeric axis).
    pub categories: Vec<String>,
    /// The lines.
    pub series: Vec<Series>,
}

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Nothing to draw.
    #[error("figure {0}: no points to draw")]
    Empty(String),
    /// A value that cannot be placed on the axis.
    #[error("figure {figure}, panel {panel:?}: {what}")]
    Value {
        /// The figure.
        figure: String,
        /// The panel.
        panel: String,
        /// What is wrong.
        what: String,
    },
    /// The drawing backend failed (for example, the file could not be written).
    #[error("drawing {}: {message}", path.display())]
    Draw {
        /// The file.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

/// The colours of series, in order (shared by every figure of the crate).
pub(crate) const PALETTE: [RGBColor; 10] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x8c, 0x56, 0x4b),
    RGBColor(0x17, 0xbe, 0xcf),
    RGBColor(0x7f, 0x7f, 0x7f),
    RGBColor(0x00, 0x00, 0x00),
    RGBColor(0xbc, 0xbd, 0x22),
];

const PANEL_SIZE: (u32, u32) = (520, 420);

/// Register the embedded fonts with plotters (once per process; every figure of the
/// crate calls it).
pub(crate) fn register_fonts() {
    static FONTS: Once = Once::new();
    FONTS.call_once(|| {
        // The embedded DejaVu fonts parse; a failure here is a broken build.
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("the embedded DejaVu Sans font does not parse"));
        plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold())
            .unwrap_or_else(|_| panic!("the embedded DejaVu Sans Bold font does not parse"));
    });
}

/// The axis value of `y` (its base-10 logarithm on a log axis).
fn axis_y(log_y: bool, y: f64) -> f64 {
    if log_y { y.log10() } else { y }
}

/// Check every value of `panels` and return the names of the series in order of first
/// appearance (the colour order).
fn check(name: &str, panels: &[Panel]) -> Result<Vec<String>, FigureError> {
    if panels.iter().all(|p| p.series.iter().all(|s| s.points.is_empty())) {
        return Err(FigureError::Empty(name.into()));
    }
    let mut names: Vec<String> = Vec::new();
    for p in panels {
        for s in &p.series {
            if !names.contains(&s.name) {
                names.push(s.name.clone());
            }
            for &(x, y, ci) in &s.points {
                let bad = if !x.is_finite() || !y.is_finite() || !ci.is_finite() || ci < 0.0 {
                    Some(format!("series {:?} has the point ({x}, {y} ± {ci})", s.name))
                } else if p.log_y && y <= 0.0 {
                    Some(format!("series {:?}: y = {y} on a logarithmic axis", s.name))
                } else {
                    None
                };
                if let Some(what) = bad {
                    return Err(FigureError::Value {
                        figure: name.into(),
                        panel: p.title.clone(),
                        what,
                    });
                }
            }
        }
    }
    Ok(names)
}

/// The upper corner whose quarter of the chart holds fewer points.
fn legend_position(p: &Panel, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> SeriesLabelPosition {
    let (xm, ym) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let count = |left: bool| {
        p.series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|q| axis_y(p.log_y, q.1) > ym && (q.0 < xm) == left)
            .count()
    };
    if count(true) <= count(false) {
        SeriesLabelPosition::UpperLeft
    } else {
        SeriesLabelPosition::UpperRight
    }
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    panels: &[Panel],
    names: &[String],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22).into_font().style(FontStyle::Bold))?;
    let areas = root.split_evenly((1, panels.len()));
    for (area, p) in areas.iter().zip(panels) {
        let pts = || p.series.iter().flat_map(|s| s.points.iter());
        let (mut x0, mut x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| (a.min(q.0), b.max(q.0)));
        let (mut y0, mut y1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
            let lo = if p.log_y {
                (q.1 - q.2).max(q.1 * 1e-3)
            } else {
                q.1 - q.2
            };
            (a.min(axis_y(p.log_y, lo)), b.max(axis_y(p.log_y, q.1 + q.2)))
        });
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        let xpad = ((x1 - x0) * 0.06).max(0.3);
        let ypad = ((y1 - y0) * 0.08).max(if p.log_y { 0.1 } else { 1e-9 });
        let (x0, x1, y0, y1) = (x0 - xpad, x1 + xpad, y0 - ypad, y1 + ypad);
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(66)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        let log_y = p.log_y;
        // Decimals for about five labelled steps over the axis.
        let step = (y1 - y0) / 5.0;
        let y_decimals = if step > 0.0 {
            (-step.log10().floor()).clamp(0.0, 6.0) as usize
        } else {
            2
        };
        let y_fmt = move |v: &f64| {
            if log_y {
                // Two significant digits.
                let x = 10f64.powf(*v);
                let e = x.log10().floor() as i32;
                let unit = 10f64.powi(e - 1);
                let r = (x / unit).round() * unit;
                let d = (1 - e).max(0) as usize;
                format!("{r:.d$}")
            } else {
                format!("{v:.y_decimals$}")
            }
        };
        let cats = &p.categories;
        let x_fmt = |v: &f64| {
            if (v - v.round()).abs() >= 1e-9 {
                String::new()
            } else if cats.is_empty() {
                format!("{v:.0}")
            } else {
                usize::try_from(v.round() as i64)
                    .ok()
                    .and_then(|k| cats.get(k))
                    .cloned()
                    .unwrap_or_default()
            }
        };
        let mut mesh = chart.configure_mesh();
        if !cats.is_empty() {
            mesh.x_labels(cats.len() * 2 + 1);
        }
        mesh.x_desc(p.x_label.as_str())
            .y_desc(p.y_label.as_str())
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
        for s in &p.series {
            let k = names.iter().position(|n| n == &s.name).unwrap_or(0);
            let color = PALETTE[k % PALETTE.len()];
            let line: Vec<(f64, f64)> = s.points.iter().map(|q| (q.0, axis_y(log_y, q.1))).collect();
            let style = color.stroke_width(2);
            let drawn = if s.points_only {
                chart.draw_series(line.iter().map(|&(x, y)| Circle::new((x, y), 5, color.filled())))?
            } else if s.dashed {
                chart.draw_series(DashedLineSeries::new(line.clone(), 6, 4, style))?
            } else {
                chart.draw_series(LineSeries::new(line.clone(), style))?
            };
            drawn
                .label(s.name.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(2)));
            chart.draw_series(line.iter().map(|&(x, y)| Circle::new((x, y), 3, color.filled())))?;
            chart.draw_series(s.points.iter().filter(|q| q.2 > 0.0).map(|q| {
                let lo = if log_y { (q.1 - q.2).max(q.1 * 1e-3) } else { q.1 - q.2 };
                ErrorBar::new_vertical(
                    q.0,
                    axis_y(log_y, lo),
                    axis_y(log_y, q.1),
                    axis_y(log_y, q.1 + q.2),
                    color,
                    8,
                )
            }))?;
        }
        chart
            .configure_series_labels()
            .position(legend_position(p, (x0, x1), (y0, y1)))
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()?;
    }
    root.present()
}

/// Draw `panels` side by side under `title` into `stem.png` and `stem.svg` (the
/// directory must exist) and return the two paths.
pub fn draw(stem: &Path, title: &str, panels: &[Panel]) -> Result<(PathBuf, PathBuf), FigureError> {
    register_fonts();
    let name = stem.display().to_string();
    let names = check(&name, panels)?;
    let size = (PANEL_SIZE.0 * panels.len() as u32, PANEL_SIZE.1 + 40);
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let fail = |path: &Path, e: &dyn std::fmt::Display| FigureError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        draw_on(&root, title, panels, &names).map_err(|e| fail(&png, &e))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        draw_on(&root, title, panels, &names).map_err(|e| fail(&svg, &e))?;
    }
    Ok((png, svg))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel(log_y: bool, ys: &[f64]) -> Panel {
        Panel {
            title: "t".into(),
            x_label: "n".into(),
            y_label: "y".into(),
            log_y,
            categories: Vec::new(),
            series: vec![Series {
                name: "a".into(),
                points: ys.iter().enumerate().map(|(i, &y)| (i as f64, y, 0.1)).collect(),
                dashed: false,
                points_only: false,
            }],
        }
    }

    /// A figure is written as a PNG with its signature and an SVG with text in it; bad
    /// values are refused naming the series, and nothing is written for them.
    #[test]
    fn figures_are_written_and_bad_values_refused() {
        let dir = std::env::temp_dir().join(format!("fedaif-figure-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (png, svg) = draw(
            &dir.join("ok"),
            "title",
            &[panel(false, &[1.0, 2.0]), panel(true, &[0.5, 50.0])],
        )
        .unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(bytes.len() > 5_000, "{} bytes", bytes.len());
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("<svg") && text.contains("title"), "{text:.200}");
        let err = draw(&dir.join("log"), "x", &[panel(true, &[1.0, 0.0])]).unwrap_err();
        assert!(err.to_string().contains("logarithmic"), "{err}");
        assert!(!dir.join("log.png").exists());
        let err = draw(&dir.join("nan"), "x", &[panel(false, &[f64::NAN])]).unwrap_err();
        assert!(err.to_string().contains("series \"a\""), "{err}");
        let err = draw(&dir.join("empty"), "x", &[panel(false, &[])]).unwrap_err();
        assert!(matches!(err, FigureError::Empty(_)), "{err}");
        let err = draw(&dir.join("no/such/dir/x"), "x", &[panel(false, &[1.0])]).unwrap_err();
        assert!(matches!(err, FigureError::Draw { .. }), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
