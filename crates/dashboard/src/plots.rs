//! Server-drawn SVG: scatter of two objectives, line charts, parallel coordinates and the
//! to-scale top view of an airframe. Every figure scales with its container (`viewBox`);
//! colours are presentation attributes, so the page's content policy needs no inline styles.

use maud::{Markup, html};

use crate::format::num;

const W: f64 = 640.0;
const H: f64 = 380.0;
const LEFT: f64 = 72.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 14.0;
const BOTTOM: f64 = 48.0;

pub(crate) const FRONT: &str = "#d9480f";
pub(crate) const OTHER: &str = "#adb5bd";
const INK: &str = "#343a40";
const GRID: &str = "#e9ecef";
const SERIES: [&str; 6] = ["#1c7ed6", "#d9480f", "#2f9e44", "#ae3ec9", "#f08c00", "#0c8599"];

/// A linear map of `[lo, hi]` onto `[a, b]`.
#[derive(Clone, Copy)]
struct Scale {
    lo: f64,
    hi: f64,
    a: f64,
    b: f64,
}

impl Scale {
    /// Over `values` (padded by 5 %; a single value gets a unit span).
    fn over(values: impl Iterator<Item = f64>, a: f64, b: f64) -> Scale {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values.filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-12 * (1.0 + lo.abs()) {
            lo -= 0.5;
            hi += 0.5;
        }
        let pad = 0.05 * (hi - lo);
        Scale {
            lo: lo - pad,
            hi: hi + pad,
            a,
            b,
        }
    }

    fn at(&self, v: f64) -> f64 {
        self.a + (v - self.lo) / (self.hi - self.lo) * (self.b - self.a)
    }

    /// Round tick values inside the range (steps of 1, 2 or 5 times a power of ten).
    fn ticks(&self) -> Vec<f64> {
        let span = self.hi - self.lo;
        let raw = span / 5.0;
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .into_iter()
            .map(|m| m * mag)
            .find(|s| span / s <= 6.0)
            .unwrap_or(10.0 * mag);
        let mut t = (self.lo / step).ceil() * step;
        let mut out = Vec::new();
        while t <= self.hi + 1e-9 * step && out.len() < 12 {
            out.push(if t.abs() < 1e-12 * step { 0.0 } else { t });
            t += step;
        }
        out
    }
}

/// An axis label with its unit: `mass_kg [kg]`.
pub(crate) fn label(name: &str, unit: &str) -> String {
    if unit.is_empty() {
        name.to_string()
    } else {
        format!("{name} [{unit}]")
    }
}

fn frame(x: &Scale, y: &Scale, xlabel: &str, ylabel: &str) -> Markup {
    html! {
        @for t in x.ticks() {
            line x1=(x.at(t)) x2=(x.at(t)) y1=(TOP) y2=(H - BOTTOM) stroke=(GRID) {}
            text x=(x.at(t)) y=(H - BOTTOM + 16.0) text-anchor="middle" font-size="11" fill=(INK) { (num(t)) }
        }
        @for t in y.ticks() {
            line x1=(LEFT) x2=(W - RIGHT) y1=(y.at(t)) y2=(y.at(t)) stroke=(GRID) {}
            text x=(LEFT - 6.0) y=(y.at(t) + 4.0) text-anchor="end" font-size="11" fill=(INK) { (num(t)) }
        }
        rect x=(LEFT) y=(TOP) width=(W - LEFT - RIGHT) height=(H - TOP - BOTTOM) fill="none" stroke=(INK) {}
        text x=((LEFT + W - RIGHT) / 2.0) y=(H - 8.0) text-anchor="middle" font-size="13" fill=(INK) { (xlabel) }
        text x="14" y=((TOP + H - BOTTOM) / 2.0) text-anchor="middle" font-size="13" fill=(INK)
            transform=(format!("rotate(-90 14 {})", (TOP + H - BOTTOM) / 2.0)) { (ylabel) }
    }
}

/// A point of a scatter: where, which candidate, and what its tooltip says.
pub(crate) struct Point {
    pub x: f64,
    pub y: f64,
    pub candidate: i64,
    pub tip: String,
}

/// The points of a scatter, by kind.
pub(crate) struct Points {
    /// Evaluated but not feasible (over a margin, or not flying the mission): hollow grey.
    pub infeasible: Vec<Point>,
    /// Feasible, not on the front: grey.
    pub others: Vec<Point>,
    /// The front: orange, on top.
    pub front: Vec<Point>,
}

/// Evaluated candidates in grey under the front members; each point links to its candidate
/// and names it on hover. `join` draws the front as a line through its members in x order
/// (for a study of two objectives, where the front is that curve).
pub(crate) fn scatter(id: &str, points: &Points, xlabel: &str, ylabel: &str, join: bool) -> Markup {
    let (others, front) = (&points.others, &points.front);
    let all = || points.infeasible.iter().chain(others).chain(front);
    let x = Scale::over(all().map(|p| p.x), LEFT, W - RIGHT);
    let y = Scale::over(all().map(|p| p.y), H - BOTTOM, TOP);
    let mut line: Vec<&Point> = front.iter().collect();
    line.sort_by(|a, b| a.x.total_cmp(&b.x));
    let path: String = line
        .iter()
        .map(|p| format!("{:.1},{:.1}", x.at(p.x), y.at(p.y)))
        .collect::<Vec<_>>()
        .join(" ");
    html! {
        svg #(id) .plot viewBox=(format!("0 0 {W} {H}")) role="img" aria-label=(format!("{ylabel} against {xlabel}")) {
            (frame(&x, &y, xlabel, ylabel))
            @for p in &points.infeasible {
                a .point.infeasible href=(format!("/candidates/{}", p.candidate)) data-candidate=(p.candidate) {
                    title { (p.tip) }
                    circle cx=(format!("{:.1}", x.at(p.x))) cy=(format!("{:.1}", y.at(p.y))) r="3.5" fill="none"
                        stroke=(OTHER) stroke-width="1.2" {}
                }
            }
            @for p in others.iter() {
                a .point.other href=(format!("/candidates/{}", p.candidate)) data-candidate=(p.candidate) {
                    title { (p.tip) }
                    circle cx=(format!("{:.1}", x.at(p.x))) cy=(format!("{:.1}", y.at(p.y))) r="3.5" fill=(OTHER) {}
                }
            }
            @if join && line.len() > 1 {
                polyline points=(path) fill="none" stroke=(FRONT) stroke-width="1" stroke-dasharray="4 3" {}
            }
            @for p in front.iter() {
                a .point.front href=(format!("/candidates/{}", p.candidate)) data-candidate=(p.candidate) {
                    title { (p.tip) }
                    circle cx=(format!("{:.1}", x.at(p.x))) cy=(format!("{:.1}", y.at(p.y))) r="6" fill=(FRONT)
                        stroke="white" stroke-width="1.5" {}
                }
            }
        }
    }
}

/// Lines of `(x, y)` series, each named in a legend.
pub(crate) fn lines(id: &str, series: &[(String, Vec<(f64, f64)>)], xlabel: &str, ylabel: &str) -> Markup {
    let pts = || series.iter().flat_map(|(_, s)| s.iter());
    let x = Scale::over(pts().map(|p| p.0), LEFT, W - RIGHT);
    let y = Scale::over(pts().map(|p| p.1), H - BOTTOM, TOP);
    html! {
        svg #(id) .plot viewBox=(format!("0 0 {W} {H}")) role="img" aria-label=(format!("{ylabel} by {xlabel}")) {
            (frame(&x, &y, xlabel, ylabel))
            @for (k, (name, s)) in series.iter().enumerate() {
                @let colour = SERIES[k % SERIES.len()];
                @let path = s.iter().filter(|p| p.0.is_finite() && p.1.is_finite())
                    .map(|p| format!("{:.1},{:.1}", x.at(p.0), y.at(p.1))).collect::<Vec<_>>().join(" ");
                polyline points=(path) fill="none" stroke=(colour) stroke-width="2" {}
                @if s.len() < 60 {
                    @for p in s.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
                        circle cx=(format!("{:.1}", x.at(p.0))) cy=(format!("{:.1}", y.at(p.1))) r="3" fill=(colour) {
                            title { (name) ": " (num(p.1)) " at " (num(p.0)) }
                        }
                    }
                }
                @if series.len() > 1 {
                    rect x=(LEFT + 10.0) y=(TOP + 8.0 + 16.0 * k as f64) width="10" height="10" fill=(colour) {}
                    text x=(LEFT + 26.0) y=(TOP + 17.0 + 16.0 * k as f64) font-size="11" fill=(INK) { (name) }
                }
            }
        }
    }
}

/// Parallel coordinates: one vertical axis per column (its own range), one polyline per row;
/// the highlighted rows (the front) drawn last, in colour.
pub(crate) fn parallel(id: &str, columns: &[String], others: &[Vec<f64>], front: &[Vec<f64>]) -> Markup {
    let n = columns.len().max(2);
    let top = TOP + 28.0;
    let bottom = H - 30.0;
    let gap = (W - 2.0 * 50.0) / (n - 1) as f64;
    let xs: Vec<f64> = (0..columns.len()).map(|k| 50.0 + gap * k as f64).collect();
    let scales: Vec<Scale> = (0..columns.len())
        .map(|k| Scale::over(others.iter().chain(front).map(|r| r[k]), bottom, top))
        .collect();
    let path = |r: &Vec<f64>| -> String {
        r.iter()
            .enumerate()
            .map(|(k, v)| format!("{:.1},{:.1}", xs[k], scales[k].at(*v)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    html! {
        svg #(id) .plot viewBox=(format!("0 0 {W} {H}")) role="img" aria-label="genes and objectives of every candidate" {
            @for r in others {
                polyline points=(path(r)) fill="none" stroke=(OTHER) stroke-width="0.8" stroke-opacity="0.5" {}
            }
            @for r in front {
                polyline points=(path(r)) fill="none" stroke=(FRONT) stroke-width="1.6" {}
            }
            @for (k, c) in columns.iter().enumerate() {
                line x1=(xs[k]) x2=(xs[k]) y1=(top) y2=(bottom) stroke=(INK) {}
                // alternate heights, so neighbouring names do not overlap
                text x=(xs[k]) y=(top - 6.0 - 11.0 * (k % 2) as f64) text-anchor="middle" font-size="10" fill=(INK) { (c) }
                text x=(xs[k] + 3.0) y=(bottom + 12.0) font-size="9" fill=(INK) { (num(scales[k].lo)) }
                text x=(xs[k] + 3.0) y=(top + 9.0) font-size="9" fill=(INK) { (num(scales[k].hi)) }
            }
        }
    }
}

/// The airframe seen from above, to scale (a 10 cm bar gives the scale), nose up: an arm from
/// the centre to each rotor hub at `rotors` (body-frame x forward, y left, m; the layout's
/// `rotor_xy`), a rotor disk of radius `rotor_m` at each, and the body's footprint `body_m`
/// (length along x, width along y).
pub(crate) fn airframe(rotors: &[[f64; 2]], rotor_m: f64, body_m: (f64, f64)) -> Markup {
    let reach = rotors
        .iter()
        .map(|p| p[0].hypot(p[1]))
        .fold(0.5 * body_m.0.max(body_m.1), f64::max)
        + rotor_m;
    let size = 400.0;
    let px = 0.46 * size / reach.max(1e-3);
    let c = size / 2.0;
    // screen x grows to the right (body -y), screen y grows down (body -x)
    let at = |p: &[f64; 2]| (c - p[1] * px, c - p[0] * px);
    let (bl, bw) = body_m;
    html! {
        svg #airframe .plot viewBox=(format!("0 0 {size} {}", size + 30.0)) role="img"
            aria-label=(format!("top view to scale: {} rotors of radius {} m", rotors.len(), num(rotor_m))) {
            @for p in rotors {
                @let (x, y) = at(p);
                line x1=(c) y1=(c) x2=(format!("{x:.1}")) y2=(format!("{y:.1}")) stroke=(INK) stroke-width="6" stroke-linecap="round" {}
            }
            rect x=(format!("{:.1}", c - bw * px / 2.0)) y=(format!("{:.1}", c - bl * px / 2.0))
                width=(format!("{:.1}", bw * px)) height=(format!("{:.1}", bl * px)) rx="4" fill="#495057" {
                title { "body " (num(bl)) " m long, " (num(bw)) " m wide" }
            }
            polygon points=(format!("{c},{:.1} {:.1},{:.1} {:.1},{:.1}", c - bl * px / 2.0 - 12.0, c - 6.0, c - bl * px / 2.0 - 2.0, c + 6.0, c - bl * px / 2.0 - 2.0))
                fill=(FRONT) { title { "nose (+x)" } }
            @for (k, p) in rotors.iter().enumerate() {
                @let (x, y) = at(p);
                circle cx=(format!("{x:.1}")) cy=(format!("{y:.1}")) r=(format!("{:.1}", rotor_m * px))
                    fill="#74c0fc" fill-opacity="0.35" stroke="#1c7ed6" stroke-width="1.5" {
                    title { "rotor " (k + 1) " at (" (num(p[0])) ", " (num(p[1])) ") m, radius " (num(rotor_m)) " m" }
                }
                circle cx=(format!("{x:.1}")) cy=(format!("{y:.1}")) r="4" fill=(INK) {}
            }
            line x1="20" x2=(format!("{:.1}", 20.0 + 0.1 * px)) y1=(size + 15.0) y2=(size + 15.0) stroke=(INK) stroke-width="3" {}
            text x=(format!("{:.1}", 26.0 + 0.1 * px)) y=(size + 19.0) font-size="12" fill=(INK) { "10 cm" }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside_the_range() {
        let s = Scale::over([0.13, 0.97].into_iter(), 0.0, 100.0);
        let t = s.ticks();
        assert!(t.len() >= 3 && t.len() <= 7, "{t:?}");
        for v in &t {
            assert!(*v >= s.lo && *v <= s.hi);
            let r = (v * 10.0).round() / 10.0;
            assert!((v - r).abs() < 1e-9, "{v} is round to 0.1");
        }
        assert!((s.at(s.lo) - 0.0).abs() < 1e-9 && (s.at(s.hi) - 100.0).abs() < 1e-9);
        // one value: a unit span around it
        let one = Scale::over([5.0].into_iter(), 0.0, 1.0);
        assert!(one.lo < 5.0 && one.hi > 5.0);
    }

    #[test]
    fn a_scatter_has_one_link_per_point() {
        let p = |c| Point {
            x: c as f64,
            y: (c * c) as f64,
            candidate: c,
            tip: format!("c{c}"),
        };
        let points = Points {
            infeasible: vec![p(4)],
            others: vec![p(1), p(2)],
            front: vec![p(3)],
        };
        let svg = scatter("front", &points, "a", "b", true).into_string();
        assert_eq!(svg.matches("class=\"point infeasible\"").count(), 1);
        assert_eq!(svg.matches("class=\"point other\"").count(), 2);
        assert_eq!(svg.matches("class=\"point front\"").count(), 1);
        assert!(svg.contains("href=\"/candidates/3\""));
    }
}
