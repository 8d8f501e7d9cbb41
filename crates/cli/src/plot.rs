#![allow(dead_code)] // used by the subcommands as they land
//! Small plotting layer over `plotters` shared by every subcommand that draws:
//! a grid of panels, each with line, marker and shaded-band series. The output
//! format follows the file extension (`.svg`, otherwise PNG). The font is
//! bundled (DejaVu Sans, `assets/fonts/`), so plots need nothing from the system.

use std::path::Path;

use anyhow::{Context, bail};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    Line,
    Markers,
    /// One reference point drawn as a large black cross (a baseline design, say).
    Baseline,
}

/// One series of a panel.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    /// Optional shaded band drawn behind the series: (x, low, high).
    pub band: Option<Vec<(f64, f64, f64)>>,
    /// Optional error per point, (x_err, y_err), drawn as bars of ±err around it; a bar whose
    /// error is 0, negative or not finite is skipped, and so are points beyond the list.
    pub errors: Option<Vec<(f64, f64)>>,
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
            errors: None,
            color,
        }
    }
    pub fn markers(label: impl Into<String>, points: Vec<(f64, f64)>, color: usize) -> Self {
        Self {
            label: label.into(),
            points,
            style: Style::Markers,
            band: None,
            errors: None,
            color,
        }
    }
    /// A single marked reference point with its own legend entry, drawn as a black cross.
    pub fn baseline(label: impl Into<String>, point: (f64, f64)) -> Self {
        Self {
            label: label.into(),
            points: vec![point],
            style: Style::Baseline,
            band: None,
            errors: None,
            color: 0,
        }
    }
    pub fn with_band(mut self, band: Vec<(f64, f64, f64)>) -> Self {
        self.band = Some(band);
        self
    }
    /// Error bars: (x_err, y_err) per point, in the order of `points`.
    pub fn with_errors(mut self, errors: Vec<(f64, f64)>) -> Self {
        self.errors = Some(errors);
        self
    }
    /// The error of point `k` as drawn: (x_err, y_err), each 0 where there is no bar.
    fn error_at(&self, k: usize) -> (f64, f64) {
        let clean = |e: f64| if e.is_finite() && e > 0.0 { e } else { 0.0 };
        self.errors
            .as_ref()
            .and_then(|e| e.get(k))
            .map_or((0.0, 0.0), |&(ex, ey)| (clean(ex), clean(ey)))
    }
}

/// One panel: axes, labels and its series.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// The x axis counts whole things (generations, say): ticks only at integers, each shown
    /// once, and the axis spans half a unit beyond the first and last integer.
    pub integer_x: bool,
}

impl Panel {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            integer_x: false,
        }
    }
    pub fn push(&mut self, s: Series) -> &mut Self {
        self.series.push(s);
        self
    }
    /// Integer ticks on the x axis (see `integer_x`).
    pub fn with_integer_x(mut self) -> Self {
        self.integer_x = true;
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

/// The smallest and largest finite value, if any.
fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    lo.is_finite().then_some((lo, hi))
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let Some((lo, hi)) = extent(values) else {
        return (0.0, 1.0);
    };
    if hi - lo < 1e-12 {
        let pad = if lo.abs() > 0.0 { lo.abs() * 0.05 } else { 1.0 };
        return (lo - pad, hi + pad);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

/// An axis range for integer ticks: half a unit beyond the first and last integer, so the
/// ticks (multiples of a step of at least 1) fall on integers only.
fn integer_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    match extent(values) {
        Some((lo, hi)) => (lo.floor() - 0.5, hi.ceil() + 0.5),
        None => (0.5, 1.5),
    }
}

/// How many x tick labels an integer axis over `x0..x1` (from `integer_range`) gets: one per
/// integer, at most 10.
fn integer_ticks(x0: f64, x1: f64) -> usize {
    let n = (x1 - 0.5).round() - (x0 + 0.5).round() + 1.0;
    if n.is_finite() {
        n.clamp(1.0, 10.0) as usize
    } else {
        1
    }
}

/// The tick label of an integer axis; empty off the integers.
fn integer_label(x: f64) -> String {
    if (x - x.round()).abs() < 1e-6 {
        format!("{}", x.round() as i64)
    } else {
        String::new()
    }
}

/// The segments of the error bars around `p`: a bar of ±err along each axis whose error is
/// above 0, each with end caps `cap` (data units, per axis) long on either side.
fn error_segments(p: (f64, f64), err: (f64, f64), cap: (f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let (x, y) = p;
    let (ex, ey) = err;
    let mut segs = Vec::new();
    if ex > 0.0 {
        segs.push(vec![(x - ex, y), (x + ex, y)]);
        for end in [x - ex, x + ex] {
            segs.push(vec![(end, y - cap.1), (end, y + cap.1)]);
        }
    }
    if ey > 0.0 {
        segs.push(vec![(x, y - ey), (x, y + ey)]);
        for end in [y - ey, y + ey] {
            segs.push(vec![(x - cap.0, end), (x + cap.0, end)]);
        }
    }
    segs
}

/// Legend geometry (pixels): swatch width, gap to the text, space between entries, row height.
const LEGEND_SWATCH: i32 = 18;
const LEGEND_GAP: i32 = 5;
const LEGEND_SPACING: i32 = 14;
const LEGEND_ROW: i32 = 16;
/// Half the length of an error bar's end cap, in pixels.
const ERROR_CAP: f64 = 3.0;

/// Lays legend entries of `widths` pixels out in rows no wider than `width` (an entry wider
/// than that gets a row of its own): each entry's (row, x offset in its row), and each row's width.
fn legend_layout(widths: &[i32], width: i32) -> (Vec<(usize, i32)>, Vec<i32>) {
    let mut places = Vec::with_capacity(widths.len());
    let mut rows: Vec<i32> = Vec::new();
    for &w in widths {
        let fits = rows.last().is_some_and(|&r| r + LEGEND_SPACING + w <= width);
        if fits {
            let last = rows.len() - 1;
            places.push((last, rows[last] + LEGEND_SPACING));
            rows[last] += LEGEND_SPACING + w;
        } else {
            places.push((rows.len(), 0));
            rows.push(w);
        }
    }
    (places, rows)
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

/// A series' legend swatch centred vertically on `y`, starting at `x`.
fn draw_swatch<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    s: &Series,
    (x, y): (i32, i32),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let color = PALETTE[s.color % PALETTE.len()];
    let mid = x + LEGEND_SWATCH / 2;
    match s.style {
        Style::Line => area.draw(&PathElement::new(
            vec![(x, y), (x + LEGEND_SWATCH, y)],
            color.stroke_width(2),
        )),
        Style::Markers => {
            if s.errors.is_some() {
                area.draw(&PathElement::new(
                    vec![(x + 2, y), (x + LEGEND_SWATCH - 2, y)],
                    color.mix(0.6).stroke_width(1),
                ))?;
                area.draw(&PathElement::new(
                    vec![(mid, y - 6), (mid, y + 6)],
                    color.mix(0.6).stroke_width(1),
                ))?;
            }
            area.draw(&Circle::new((mid, y), 3, color.filled()))
        }
        Style::Baseline => area.draw(&Cross::new((mid, y), 5, BLACK.stroke_width(2))),
    }
}

/// A panel's axes, (x0, x1) and (y0, y1): every point with its error bars, and the bands.
fn axis_ranges(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let xs = panel.series.iter().flat_map(|s| {
        s.points.iter().enumerate().flat_map(move |(k, p)| {
            let (ex, _) = s.error_at(k);
            [p.0 - ex, p.0 + ex]
        })
    });
    let (x0, x1) = if panel.integer_x {
        integer_range(xs)
    } else {
        range(xs)
    };
    let ys = panel.series.iter().flat_map(|s| {
        s.points
            .iter()
            .enumerate()
            .flat_map(move |(k, p)| {
                let (_, ey) = s.error_at(k);
                [p.1 - ey, p.1 + ey]
            })
            .chain(s.band.iter().flat_map(|b| b.iter().flat_map(|t| [t.1, t.2])))
    });
    ((x0, x1), range(ys))
}

/// Draws one panel: the title, then the legend in a strip of its own between the title and
/// the chart (so it never covers data), then the chart.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let ((x0, x1), (y0, y1)) = axis_ranges(panel);
    let title_font = TextStyle::from(("sans-serif", 18.0).into_font());
    let body = area.margin(10, 0, 0, 0).titled(&panel.title, title_font)?;
    let labelled: Vec<&Series> = panel.series.iter().filter(|s| !s.label.is_empty()).collect();
    let body = if labelled.is_empty() {
        body
    } else {
        let font = TextStyle::from(("sans-serif", 11.0).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
        let width = body.dim_in_pixel().0 as i32;
        let mut widths = Vec::with_capacity(labelled.len());
        for s in &labelled {
            let (w, _) = body.estimate_text_size(&s.label, &font)?;
            widths.push(LEGEND_SWATCH + LEGEND_GAP + w as i32);
        }
        let (places, rows) = legend_layout(&widths, width - 20);
        let (legend, rest) = body.split_vertically(rows.len() as i32 * LEGEND_ROW + 4);
        for (s, &(row, dx)) in labelled.iter().zip(&places) {
            let x = (width - rows[row]) / 2 + dx;
            let y = 2 + row as i32 * LEGEND_ROW + LEGEND_ROW / 2;
            draw_swatch(&legend, s, (x, y))?;
            legend.draw_text(&s.label, &font, (x + LEGEND_SWATCH + LEGEND_GAP, y))?;
        }
        rest
    };

    let mut chart = ChartBuilder::on(&body)
        .margin(10)
        .margin_top(if labelled.is_empty() { 0 } else { 4 })
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let int_fmt = |x: &f64| integer_label(*x);
    {
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 12));
        if panel.integer_x {
            mesh.x_labels(integer_ticks(x0, x1)).x_label_formatter(&int_fmt);
        }
        mesh.draw()?;
    }
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let cap = (
        ERROR_CAP * (x1 - x0) / f64::from(pw.max(1)),
        ERROR_CAP * (y1 - y0) / f64::from(ph.max(1)),
    );
    for s in &panel.series {
        let color = PALETTE[s.color % PALETTE.len()];
        if let Some(band) = &s.band {
            let mut poly: Vec<(f64, f64)> = band.iter().map(|t| (t.0, t.2)).collect();
            poly.extend(band.iter().rev().map(|t| (t.0, t.1)));
            chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.2).filled())))?;
        }
        if s.errors.is_some() {
            let style = color.mix(0.6).stroke_width(1);
            let bars: Vec<PathElement<(f64, f64)>> = s
                .points
                .iter()
                .enumerate()
                .flat_map(|(k, &p)| error_segments(p, s.error_at(k), cap))
                .map(|seg| PathElement::new(seg, style))
                .collect();
            chart.draw_series(bars)?;
        }
        match s.style {
            Style::Line => {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), color.stroke_width(2)))?;
            }
            Style::Markers => {
                chart.draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
            }
            Style::Baseline => {
                chart.draw_series(s.points.iter().map(|&p| Cross::new(p, 6, BLACK.stroke_width(2))))?;
            }
        }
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

    fn svg_of(panels: &[Panel]) -> String {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.svg");
        draw(&path, panels, 1).unwrap();
        std::fs::read_to_string(&path).unwrap()
    }

    /// The text of every `<text>` element, trimmed.
    fn texts(svg: &str) -> Vec<String> {
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let body = &t[t.find('>')? + 1..];
                Some(body[..body.find("</text>")?].trim().to_string())
            })
            .collect()
    }

    /// The value of attribute `name` in the opening tag that starts `tag`.
    fn attr(tag: &str, name: &str) -> Option<f64> {
        let head = &tag[..tag.find('>')?];
        let key = format!(" {name}=\"");
        let start = head.find(&key)? + key.len();
        head[start..start + head[start..].find('"')?].parse().ok()
    }

    fn lines(svg: &str) -> usize {
        svg.matches("<polyline").count() + svg.matches("<line").count()
    }

    #[test]
    fn error_bars_add_segments_and_widen_the_range() {
        let pts = vec![(1.0, 10.0), (2.0, 12.0), (3.0, 11.0)];
        // An unlabelled frame fixes both axes, so the grids match and only the bars differ.
        let frame = Series::markers("", vec![(0.0, 0.0), (4.0, 20.0)], 7);
        let mut plain = Panel::new("front", "x", "y");
        plain.push(frame.clone());
        plain.push(Series::markers("front", pts.clone(), 0));
        let mut barred = Panel::new("front", "x", "y");
        barred.push(frame);
        barred.push(Series::markers("front", pts, 0).with_errors(vec![
            (0.1, 0.5),
            (0.0, 0.0),
            (f64::NAN, 0.2),
        ]));
        let (a, b) = (svg_of(&[plain]), svg_of(&[barred]));
        // Point 0: two bars with two caps each (6), point 1: none, point 2: one bar, two caps (3);
        // and the legend's swatch gains a cross of two segments.
        assert_eq!(
            lines(&b),
            lines(&a) + 9 + 2,
            "bars, caps and the legend's error swatch"
        );

        // The bars widen the axes: a bar reaching past every point stays inside them.
        let mut p = Panel::new("wide", "x", "y");
        p.push(
            Series::markers("w", vec![(1.0, 1.0), (2.0, 2.0)], 0).with_errors(vec![(5.0, 0.5), (0.0, 0.0)]),
        );
        let ((x0, x1), (y0, y1)) = axis_ranges(&p);
        assert!(x0 < -4.0 && x1 > 6.0, "{x0}..{x1}");
        assert!(y0 < 0.5 && y0 > 0.0 && y1 > 2.0 && y1 < 2.5, "{y0}..{y1}");

        let s = Series::markers("s", vec![(0.0, 0.0)], 0).with_errors(vec![(1.0, -1.0)]);
        assert_eq!(s.error_at(0), (1.0, 0.0));
        assert_eq!(s.error_at(5), (0.0, 0.0));
        assert_eq!(error_segments((0.0, 0.0), (1.0, 0.0), (0.1, 0.1)).len(), 3);
        assert!(error_segments((0.0, 0.0), (0.0, 0.0), (0.1, 0.1)).is_empty());
    }

    #[test]
    fn integer_x_ticks_are_whole_and_unique() {
        let mut p = Panel::new("hv", "generation", "hypervolume").with_integer_x();
        p.push(Series::line(
            "hypervolume",
            vec![(1.0, 100.0), (2.0, 200.0), (3.0, 300.0)],
            1,
        ));
        let t = texts(&svg_of(&[p]));
        for k in ["1", "2", "3"] {
            assert_eq!(t.iter().filter(|x| *x == k).count(), 1, "tick {k} once in {t:?}");
        }
        assert!(!t.iter().any(|x| x == "1.5" || x == "0" || x == "4"), "{t:?}");
        assert_eq!(integer_range([1.0, 3.0].into_iter()), (0.5, 3.5));
        assert_eq!(integer_ticks(0.5, 3.5), 3);
        assert_eq!(integer_ticks(0.5, 100.5), 10);
        assert_eq!(integer_ticks(0.5, 1.5), 1);
        assert_eq!(integer_label(2.0000000001), "2");
        assert_eq!(integer_label(1.5), "");
    }

    #[test]
    fn baseline_is_a_labelled_cross() {
        let mut p = Panel::new("front", "x", "y");
        p.push(Series::markers("front", vec![(1.0, 1.0), (2.0, 2.0)], 0));
        p.push(Series::baseline("baseline", (1.5, 1.2)));
        let svg = svg_of(&[p]);
        assert!(texts(&svg).iter().any(|t| t == "baseline"));
        // A cross is two lines; one in the legend and one in the chart.
        assert!(svg.matches("<line").count() >= 4);
    }

    #[test]
    fn legend_sits_above_the_data() {
        let mut p = Panel::new("front", "x", "y");
        // Points filling the top-right corner, where the legend used to go.
        let pts: Vec<(f64, f64)> = (0..50).map(|k| (f64::from(k), f64::from(k % 10))).collect();
        p.push(Series::markers("evaluated", pts, 7));
        p.push(Series::markers("Pareto front", vec![(49.0, 9.0)], 0));
        let svg = svg_of(&[p]);
        let label_y = svg
            .split("<text")
            .find(|t| t.contains("\nevaluated\n"))
            .and_then(|t| attr(t, "y"))
            .expect("legend entry");
        let circles: Vec<f64> = svg
            .split("<circle")
            .skip(1)
            .filter_map(|c| attr(c, "cy"))
            .collect();
        assert_eq!(circles.len(), 51 + 2, "points and two swatches");
        let in_legend = circles
            .iter()
            .filter(|&&cy| cy <= label_y + f64::from(LEGEND_ROW))
            .count();
        assert_eq!(in_legend, 2, "only the swatches are level with the legend");
    }

    #[test]
    fn legend_layout_wraps_rows() {
        let (places, rows) = legend_layout(&[100, 100, 100], 250);
        assert_eq!(places, vec![(0, 0), (0, 100 + LEGEND_SPACING), (1, 0)]);
        assert_eq!(rows, vec![200 + LEGEND_SPACING, 100]);
        let (places, rows) = legend_layout(&[400], 250);
        assert_eq!((places, rows), (vec![(0, 0)], vec![400]));
    }
}
