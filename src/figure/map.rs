//! Maps of a scalar field on the unit square: the field as a heat map on a shared colour
//! scale, with robots' paths, their waypoints and samples drawn over it, and a colour
//! bar (PNG and SVG, like the rest of [`crate::figure`]).

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::{FigureError, PALETTE, register_fonts};

/// One map: a field on a `side × side` grid of cell centres over the unit square, and
/// what the robots did.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldPanel {
    /// Caption above the map.
    pub title: String,
    /// Cells per side.
    pub side: usize,
    /// `side²` values, row by row (y outer, from y = 0), x inner.
    pub values: Vec<f64>,
    /// Each robot's path (its start, then its waypoints), in robot order; drawn in the
    /// robot's colour.
    pub paths: Vec<Vec<[f64; 2]>>,
    /// Sample locations with the robot that took each.
    pub samples: Vec<(usize, [f64; 2])>,
}

const MAP_SIZE: u32 = 430;
const BAR_WIDTH: u32 = 150;

fn check(name: &str, panels: &[FieldPanel]) -> Result<(f64, f64), FigureError> {
    if panels.is_empty() {
        return Err(FigureError::Empty(name.into()));
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in panels {
        let bad = |what: String| FigureError::Value {
            figure: name.into(),
            panel: p.title.clone(),
            what,
        };
        if p.side == 0 || p.values.len() != p.side * p.side {
            return Err(bad(format!("{} values for a {s}×{s} grid", p.values.len(), s = p.side)));
        }
        if let Some(v) = p.values.iter().find(|v| !v.is_finite()) {
            return Err(bad(format!("the field has the value {v}")));
        }
        let off = |q: &[f64; 2]| !(q[0].is_finite() && q[1].is_finite());
        if p.paths.iter().flatten().any(off) || p.samples.iter().any(|(_, q)| off(q)) {
            return Err(bad("a path or sample has a non-finite coordinate".into()));
        }
        for v in &p.values {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if hi - lo < 1e-12 {
        hi = lo + 1.0;
    }
    Ok((lo, hi))
}

fn colour(v: f64, (lo, hi): (f64, f64)) -> RGBColor {
    ViridisRGB::get_color_normalized(v, lo, hi)
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    value_label: &str,
    panels: &[FieldPanel],
    range: (f64, f64),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22).into_font().style(FontStyle::Bold))?;
    let maps_width = MAP_SIZE * panels.len() as u32;
    let (maps, bar) = root.split_horizontally(maps_width);
    for (area, p) in maps.split_evenly((1, panels.len())).iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(&p.title, ("sans-serif", 17))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(40)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(6)
            .y_labels(6)
            .x_desc("x")
            .y_desc("y")
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 13))
            .draw()?;
        let h = 1.0 / p.side as f64;
        chart.draw_series(p.values.iter().enumerate().map(|(k, &v)| {
            let (x, y) = ((k % p.side) as f64 * h, (k / p.side) as f64 * h);
            Rectangle::new([(x, y), (x + h, y + h)], colour(v, range).filled())
        }))?;
        chart.draw_series(
            p.samples
                .iter()
                .map(|(_, q)| Circle::new((q[0], q[1]), 2, BLACK.mix(0.7).filled())),
        )?;
        for (r, path) in p.paths.iter().enumerate() {
            let c = PALETTE[(r + 1) % PALETTE.len()];
            let pts: Vec<(f64, f64)> = path.iter().map(|q| (q[0], q[1])).collect();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(format!("robot {r}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
            chart.draw_series(pts.iter().skip(1).map(|&q| Circle::new(q, 4, c.filled())))?;
            if let Some(&start) = pts.first() {
                chart.draw_series(std::iter::once(TriangleMarker::new(start, 7, WHITE.filled())))?;
                chart.draw_series(std::iter::once(TriangleMarker::new(start, 5, c.filled())))?;
            }
        }
        if !p.paths.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font(("sans-serif", 12))
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK.mix(0.4))
                .draw()?;
        }
    }
    // The colour bar.
    let (lo, hi) = range;
    let mut chart = ChartBuilder::on(&bar)
        .margin_top(40)
        .margin_bottom(46)
        .margin_left(14)
        .margin_right(4)
        .set_label_area_size(LabelAreaPosition::Right, 80)
        .build_cartesian_2d(0.0..1.0, lo..hi)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(7)
        .y_desc(value_label)
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .draw()?;
    let steps = 100;
    chart.draw_series((0..steps).map(|k| {
        let a = lo + (hi - lo) * k as f64 / steps as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / steps as f64;
        Rectangle::new([(0.0, a), (1.0, b)], colour((a + b) / 2.0, range).filled())
    }))?;
    root.present()
}

/// Draw `panels` side by side on one colour scale (labelled `value_label`) under `title`
/// into `stem.png` and `stem.svg` (the directory must exist) and return the two paths.
/// Robots' paths start at a triangle; their waypoints are filled circles, their samples
/// small grey dots.
pub fn draw_fields(
    stem: &Path,
    title: &str,
    value_label: &str,
    panels: &[FieldPanel],
) -> Result<(PathBuf, PathBuf), FigureError> {
    register_fonts();
    let name = stem.display().to_string();
    let range = check(&name, panels)?;
    let size = (MAP_SIZE * panels.len() as u32 + BAR_WIDTH, MAP_SIZE + 40);
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let fail = |path: &Path, e: &dyn std::fmt::Display| FigureError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        draw_on(&root, title, value_label, panels, range).map_err(|e| fail(&png, &e))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        draw_on(&root, title, value_label, panels, range).map_err(|e| fail(&svg, &e))?;
    }
    Ok((png, svg))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel(side: usize) -> FieldPanel {
        FieldPanel {
            title: "field".into(),
            side,
            values: (0..side * side).map(|k| (k as f64).sin()).collect(),
            paths: vec![vec![[0.1, 0.1], [0.5, 0.4], [0.9, 0.8]], vec![[0.9, 0.1], [0.2, 0.7]]],
            samples: vec![(0, [0.3, 0.25]), (1, [0.55, 0.4])],
        }
    }

    /// A map is written as PNG and SVG; a grid of the wrong size, a NaN value or a
    /// non-finite path point is refused naming the panel, and nothing is written.
    #[test]
    fn maps_are_written_and_bad_fields_refused() {
        let dir = std::env::temp_dir().join(format!("fedaif-map-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (png, svg) = draw_fields(&dir.join("ok"), "t", "value", &[panel(8), panel(8)]).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert!(bytes.len() > 5_000, "{} bytes", bytes.len());
        assert!(std::fs::read_to_string(&svg).unwrap().contains("robot 1"));
        let mut short = panel(8);
        short.values.pop();
        let err = draw_fields(&dir.join("short"), "t", "v", &[short]).unwrap_err();
        assert!(err.to_string().contains("63 values for a 8×8 grid"), "{err}");
        let mut nan = panel(4);
        nan.values[3] = f64::NAN;
        let err = draw_fields(&dir.join("nan"), "t", "v", &[nan]).unwrap_err();
        assert!(err.to_string().contains("NaN"), "{err}");
        let mut off = panel(4);
        off.paths[1][0] = [f64::INFINITY, 0.0];
        let err = draw_fields(&dir.join("off"), "t", "v", &[off]).unwrap_err();
        assert!(err.to_string().contains("non-finite"), "{err}");
        assert!(!dir.join("short.png").exists() && !dir.join("nan.png").exists());
        assert!(matches!(
            draw_fields(&dir.join("e"), "t", "v", &[]),
            Err(FigureError::Empty(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
