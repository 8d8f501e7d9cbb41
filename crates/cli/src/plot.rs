#![allow(dead_code)] // used by the subcommands as they land
//! Small plotting layer over `plotters` shared by every subcommand that draws:
//! a grid of panels, each with line, marker and shaded-band series. The output
//! format follows the file extension (`.svg`, otherwise PNG). The font is
//! bundled (DejaVu Sans, `assets/fonts/`), so plots need nothing from the system.

use std::path::Path;

use anyhow::{Context, bail};
use plotters::coord::Shift;
use plotters::prelude::*;

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    Line,
    Markers,
}

/// One series of a panel.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    /// Optional shaded band drawn behind the series: (x, low, high).
    pub band: Option<Vec<(f64, f64, f64)>>,
    /// Colour index into the palette; series sharing an index share a colour
    /// (measured markers and the predicted line of one RPM, say).
    pub color: usize,
}

impl Series {
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            style: Style::Line,
            band: None,
            color,
        }
    }
    pub fn markers(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            style: Style::Markers,
            band: None,
            color,
        }
    }
    pub fn with_band(mut self, band: Vec<(f64, f64, f64)>) -> Self {
        self.band = Some(band);
        self
    }
}

/// One panel: axes, labels and its series.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

impl Panel {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
        }
    }
    pub fn push(&mut self, s: Series) -> &mut Self {
        self.series.push(s);
        self
    }
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn ensure_font() -> anyhow::Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| {
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("../../../assets/fonts/DejaVuSans.ttf"),
        )
        .is_ok()
    });
    if !ok {
        bail!("the bundled font could not be loaded");
    }
    Ok(())
}

/// The formats `draw` writes, by file extension.
pub const FORMATS: [&str; 2] = ["svg", "png"];

/// Checks a plot path before any work: a known extension and a writable folder.
pub fn check_path(path: &Path) -> anyhow::Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    if !ext.as_deref().is_some_and(|e| FORMATS.contains(&e)) {
        bail!(
            "plot {}: unknown format; the file name must end in .svg or .png",
            path.display()
        );
    }
    crate::output::check_writable(path, "plot")
}

/// Draws `panels` in a grid of `cols` columns into `path` (SVG or PNG by extension), written
/// under a temporary name and renamed, so a failed plot leaves no partial file.
pub fn draw(path: &Path, panels: &[Panel], cols: usize) -> anyhow::Result<()> {
    check_path(path)?;
    ensure_font()?;
    if panels.is_empty() {
        bail!("nothing to plot");
    }
    let cols = cols.clamp(1, panels.len());
    let rows = panels.len().div_ceil(cols);
    let size = (560 * cols as u32, 420 * rows as u32);
    let is_svg = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    let staged = crate::output::Staged::new(path)?;
    let tmp = staged.path().to_path_buf();
    if is_svg {
        let root = SVGBackend::new(&tmp, size).into_drawing_area();
        draw_on(&root, panels, rows, cols)?;
        root.present()
            .with_context(|| format!("writing {}", path.display()))?;
    } else {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        draw_on(&root, panels, rows, cols)?;
        root.present()
            .with_context(|| format!("writing {}", path.display()))?;
    }
    staged.commit()
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        let pad = if lo.abs() > 0.0 { lo.abs() * 0.05 } else { 1.0 };
        return (lo - pad, hi + pad);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

fn draw_on<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[Panel],
    rows: usize,
    cols: usize,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, panel).map_err(|e| anyhow::anyhow!("plot '{}': {e}", panel.title))?;
    }
    Ok(())
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let xs = panel.series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let (x0, x1) = range(xs);
    let ys = panel.series.iter().flat_map(|s| {
        s.points
            .iter()
            .map(|p| p.1)
            .chain(s.band.iter().flat_map(|b| b.iter().flat_map(|t| [t.1, t.2])))
    });
    let (y0, y1) = range(ys);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style(("sans-serif", 12))
        .draw()?;
    for s in &panel.series {
        let color = PALETTE[s.color % PALETTE.len()];
        if let Some(band) = &s.band {
            let mut poly: Vec<(f64, f64)> = band.iter().map(|t| (t.0, t.2)).collect();
            poly.extend(band.iter().rev().map(|t| (t.0, t.1)));
            chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.2).filled())))?;
        }
        let legend_color = color;
        match s.style {
            Style::Line => chart
                .draw_series(LineSeries::new(s.points.iter().copied(), color.stroke_width(2)))?
                .label(s.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], legend_color.stroke_width(2))
                }),
            Style::Markers => chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?
                .label(s.label.as_str())
                .legend(move |(x, y)| Circle::new((x + 9, y), 3, legend_color.filled())),
        };
    }
    if panel.series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<Panel> {
        let mut p = Panel::new("CT vs RPM", "RPM", "CT");
        p.push(Series::markers(
            "measured",
            vec![(3000.0, 0.10), (4000.0, 0.11)],
            0,
        ));
        p.push(
            Series::line("predicted", vec![(3000.0, 0.098), (4000.0, 0.108)], 0)
                .with_band(vec![(3000.0, 0.09, 0.10), (4000.0, 0.10, 0.11)]),
        );
        vec![p.clone(), p]
    }

    #[test]
    fn svg_has_labels_and_series() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/plot.svg");
        draw(&path, &sample(), 2).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.starts_with("<svg"));
        assert_eq!(svg.matches("CT vs RPM").count(), 2, "one caption per panel");
        assert!(svg.contains("predicted") && svg.contains("measured"));
        assert!(svg.contains("<polyline") && svg.contains("<circle"));
    }

    #[test]
    fn png_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.png");
        draw(&path, &sample(), 1).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    }

    #[test]
    fn empty_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(draw(&dir.path().join("x.svg"), &[], 1).is_err());
    }
}
