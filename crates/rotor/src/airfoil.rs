//! Airfoil section data: polars read from XFOIL / airfoiltools and CCBlade.jl
//! `.dat` files, their extension past stall to +-180 deg, interpolation in angle
//! of attack and Reynolds number, and a built-in analytic airfoil.
//!
//! Every polar is resampled once onto a uniform 0.25 deg grid over [-180, 180]
//! deg, so an evaluation is an O(1) index and two linear interpolations per
//! Reynolds number; between polars the coefficients are interpolated linearly
//! in ln(Re), and outside the polars' Re range the nearest polar is used (no
//! extrapolation in Re).
//!
//! Extension past the data (documented method): from the polar's last point at
//! each end, Viterna-Corrigan (`cl = A1 sin 2a + A2 cos^2 a / sin a`,
//! `cd = B1 sin^2 a + B2 cos a`, `B1 = cd_max`, A2/B2 matched to the end point) up
//! to +-90 deg; beyond +-90 deg (flow from the trailing edge) a flat plate,
//! `cl = 0.7 cd_max sin a cos a`, `cd = cd_max sin^2 a + cd_min |cos a|`, which is
//! continuous with Viterna at +-90 deg and has zero lift at +-180 deg (the 0.7
//! factor for reversed flow follows AirfoilPrep / CCBlade). `cd_max = 1.11 +
//! 0.018 AR` with blade aspect ratio AR = 5, a typical propeller blade (R/c at
//! 0.75 R of the APC 10x4.7 SF is 5.1), gives 1.20.

use serde::{Deserialize, Serialize};

use crate::error::RotorError;
use crate::text::parse_numeric_rows;

/// Grid step of the resampled polars, degrees.
const STEP_DEG: f64 = 0.25;
const N_GRID: usize = 1441; // -180..=180 step 0.25
/// Maximum drag coefficient of the post-stall extension (see module docs).
pub const CD_MAX: f64 = 1.2;

/// One polar as read from a file: angle of attack (deg), cl, cd, at one Re.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Polar {
    /// Where it came from (file name), for error messages.
    pub source: String,
    /// Reynolds number, if the file states it.
    pub reynolds: Option<f64>,
    pub alpha_deg: Vec<f64>,
    pub cl: Vec<f64>,
    pub cd: Vec<f64>,
}

impl Polar {
    /// Angle range covered by the data, degrees.
    pub fn alpha_range(&self) -> (f64, f64) {
        (self.alpha_deg[0], self.alpha_deg[self.alpha_deg.len() - 1])
    }

    /// Reads a polar file (format detected from its content, see [`parse_polar`]).
    pub fn from_file(path: &std::path::Path) -> Result<Self, RotorError> {
        let text = crate::error::read_text(path)?;
        parse_polar(&text, &path.display().to_string())
    }
}

/// The Reynolds number a polar's header states, with its line.
fn header_reynolds(header: &[(usize, String)]) -> Option<(usize, f64)> {
    for (no, line) in header {
        let lower = line.to_ascii_lowercase();
        // XFOIL: "Mach =   0.000     Re =     0.100 e 6     Ncrit =   9.000"
        if let Some(pos) = line.find("Re =") {
            let rest: Vec<&str> = line[pos + 4..].split_whitespace().collect();
            if let Some(m) = rest.first().and_then(|t| t.parse::<f64>().ok()) {
                let exp = if rest.get(1) == Some(&"e") {
                    rest.get(2).and_then(|t| t.parse::<i32>().ok()).unwrap_or(0)
                } else {
                    0
                };
                return Some((*no, m * 10f64.powi(exp)));
            }
        }
        // airfoiltools / pyBEMT: "Reynolds number    500000"
        if let Some(pos) = lower.find("reynolds number") {
            let rest = &line[pos + "reynolds number".len()..];
            if let Some(v) = rest
                .split_whitespace()
                .find_map(|t| t.trim_matches(':').parse::<f64>().ok())
            {
                return Some((*no, v));
            }
        }
    }
    None
}

/// Parses a polar. Two formats are recognised:
/// - CCBlade.jl `.dat`: line 1 a title, line 2 the Reynolds number, line 3 the
///   Mach number, then rows `alpha(rad) cl cd`;
/// - XFOIL / airfoiltools (and pyBEMT) tables: header lines (the Reynolds number
///   read from `Re = 0.100 e 6` or `Reynolds number 500000`), then rows
///   `alpha(deg) cl cd ...` (extra columns ignored).
///
/// Rules: alpha strictly increasing, cd > 0, at least 5 rows.
pub fn parse_polar(text: &str, source: &str) -> Result<Polar, RotorError> {
    let nonblank: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i + 1, l.trim()))
        .take(3)
        .collect();
    let single_number = |s: &str| {
        let t: Vec<&str> = s.split_whitespace().collect();
        t.len() == 1 && t[0].parse::<f64>().is_ok()
    };
    let ccblade = nonblank.len() == 3
        && !single_number(nonblank[0].1)
        && single_number(nonblank[1].1)
        && single_number(nonblank[2].1);
    let (rows, reynolds, radians) = if ccblade {
        let re: f64 = nonblank[1].1.trim().parse().unwrap_or(f64::NAN);
        if !(re.is_finite() && re > 0.0) {
            return Err(RotorError::parse(
                source,
                nonblank[1].0,
                "Reynolds number",
                format!("must be a finite number > 0 (got `{}`)", nonblank[1].1.trim()),
            ));
        }
        let skip_to = nonblank[2].0;
        let body: String = text
            .lines()
            .enumerate()
            .map(|(i, l)| if i < skip_to { "" } else { l })
            .collect::<Vec<_>>()
            .join("\n");
        let r = parse_numeric_rows(&body, source, 3, &["alpha (rad)", "cl", "cd"], false)?;
        (r.rows, Some(re), true)
    } else {
        let r = parse_numeric_rows(text, source, 3, &["alpha (deg)", "cl", "cd"], false)?;
        let re = match header_reynolds(&r.header) {
            Some((line, re)) if !(re.is_finite() && re > 0.0) => {
                return Err(RotorError::parse(
                    source,
                    line,
                    "Reynolds number",
                    format!("must be a finite number > 0 (got {re})"),
                ));
            }
            found => found.map(|(_, re)| re),
        };
        (r.rows, re, false)
    };
    let mut alpha = Vec::with_capacity(rows.len());
    let mut cl = Vec::with_capacity(rows.len());
    let mut cd = Vec::with_capacity(rows.len());
    for (line, v) in &rows {
        let a = if radians { v[0].to_degrees() } else { v[0] };
        if !(-180.0 - 1e-6..=180.0 + 1e-6).contains(&a) {
            let given = if radians {
                format!("{} rad (the file's unit; {a:.1} deg)", v[0])
            } else {
                format!("{a} deg")
            };
            return Err(RotorError::parse(
                source,
                *line,
                "alpha",
                format!("{given} outside [-180, 180] deg"),
            ));
        }
        if let Some(&p) = alpha.last()
            && a <= p
        {
            return Err(RotorError::parse(
                source,
                *line,
                "alpha",
                format!("must increase strictly ({a} deg after {p} deg)"),
            ));
        }
        if v[2] <= 0.0 {
            return Err(RotorError::parse(
                source,
                *line,
                "cd",
                format!("drag coefficient {} must be > 0", v[2]),
            ));
        }
        if v[1].abs() > 5.0 || v[2] > 5.0 {
            return Err(RotorError::parse(
                source,
                *line,
                "cl/cd",
                "coefficient magnitude above 5 is not physical",
            ));
        }
        alpha.push(a.clamp(-180.0, 180.0));
        cl.push(v[1]);
        cd.push(v[2]);
    }
    if alpha.len() < 5 {
        return Err(RotorError::parse(
            source,
            0,
            "rows",
            format!("need at least 5 rows, found {}", alpha.len()),
        ));
    }
    Ok(Polar {
        source: source.to_string(),
        reynolds,
        alpha_deg: alpha,
        cl,
        cd,
    })
}

/// How angles outside a polar's data are handled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Extension {
    /// Viterna-Corrigan to +-90 deg and a flat plate beyond (module docs).
    #[default]
    Viterna,
    /// No extension: a solve that needs an angle outside the data is an error.
    None,
}

/// How Reynolds numbers below the lowest polar's are handled (above the highest
/// one the highest polar is used in either case).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum LowReynolds {
    /// The lowest polar as it is (no Reynolds-number dependence below it).
    #[default]
    Nearest,
    /// The lowest polar with its drag scaled as laminar skin friction,
    /// cd (Re_min / Re)^0.5 (Blasius flat plate, cf ~ Re^-0.5; the "skin
    /// friction" Reynolds correction of CCBlade.jl / DuctAPE.jl with the
    /// laminar exponent), down to Re = 10^4 and held below; lift unchanged.
    LaminarDrag,
}

/// Lowest Reynolds number the laminar drag scaling is carried to.
pub const LOW_RE_FLOOR: f64 = 1.0e4;

/// One resampled polar on the uniform grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Grid {
    ln_re: f64,
    cl: Vec<f64>,
    cd: Vec<f64>,
    /// Zero-lift angle (rad: the upward zero crossing of cl within +-10 deg)
    /// and lift-curve slope (per rad: least squares over -2..+6 deg, the range
    /// every extended polar must cover).
    alpha0: f64,
    slope: f64,
}

/// Attached-flow range of the linear lift fit, degrees.
const FIT_RANGE_DEG: (f64, f64) = (-2.0, 6.0);

/// Least-squares line cl = slope (alpha - alpha0) through the grid points in
/// [`FIT_RANGE_DEG`]; returns (alpha0 rad, slope per rad).
fn linear_fit(cl: &[f64]) -> (f64, f64) {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (i, &y) in cl.iter().enumerate() {
        let a_deg = -180.0 + i as f64 * STEP_DEG;
        if a_deg < FIT_RANGE_DEG.0 - 1e-9 || a_deg > FIT_RANGE_DEG.1 + 1e-9 {
            continue;
        }
        let x = a_deg.to_radians();
        n += 1.0;
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
    }
    let den = n * sxx - sx * sx;
    let slope = if den.abs() > 1e-12 {
        (n * sxy - sx * sy) / den
    } else {
        0.0
    };
    if slope <= 1e-6 {
        return (0.0, 0.0);
    }
    let intercept = (sy - slope * sx) / n;
    // Zero-lift angle: the first upward zero crossing of cl within +-10 deg
    // (robust where the polar is not straight); the fit's root otherwise.
    let i0 = ((180.0 - 10.0) / STEP_DEG) as usize;
    let i1 = ((180.0 + 10.0) / STEP_DEG) as usize;
    for i in i0..i1.min(cl.len() - 1) {
        if cl[i] <= 0.0 && cl[i + 1] > 0.0 {
            let t = -cl[i] / (cl[i + 1] - cl[i]);
            let a_deg = -180.0 + (i as f64 + t) * STEP_DEG;
            return (a_deg.to_radians(), slope);
        }
    }
    (-intercept / slope, slope)
}

impl Grid {
    #[inline]
    fn eval(&self, alpha_deg: f64) -> (f64, f64) {
        let x = ((alpha_deg + 180.0) / STEP_DEG).clamp(0.0, (N_GRID - 1) as f64);
        let i = (x as usize).min(N_GRID - 2);
        let t = x - i as f64;
        (
            self.cl[i] + t * (self.cl[i + 1] - self.cl[i]),
            self.cd[i] + t * (self.cd[i + 1] - self.cd[i]),
        )
    }
}

/// An airfoil model ready for the solver: cl and cd as functions of angle of
/// attack (any angle) and Reynolds number.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Airfoil {
    name: String,
    grids: Vec<Grid>,
    /// Angles covered by real data in every polar (deg); outside it the values
    /// come from the extension.
    data_range_deg: (f64, f64),
    extension: Extension,
    /// Whether every polar states its Reynolds number (false for the analytic
    /// airfoil), so a Reynolds-number scaling below the lowest one is defined.
    #[serde(default)]
    reynolds_known: bool,
}

/// The analytic airfoil's parameters: thin-airfoil lift with a linear range up
/// to stall, quadratic drag, and the same post-stall extension as the polars.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AnalyticAirfoil {
    /// Zero-lift angle, deg (negative for a cambered section).
    pub alpha0_deg: f64,
    /// Lift-curve slope, per radian (thin-airfoil theory: 2 pi).
    pub cl_alpha: f64,
    /// Positive and negative stall lift coefficients.
    pub cl_max: f64,
    pub cl_min: f64,
    /// Minimum drag and the drag rise: cd = cd0 + k (cl - cl_cd0)^2.
    pub cd0: f64,
    pub k_drag: f64,
    pub cl_cd0: f64,
}

impl Default for AnalyticAirfoil {
    /// A thin cambered propeller section (about 4 % camber) at Re ~ 1e5.
    fn default() -> Self {
        Self {
            alpha0_deg: -4.0,
            cl_alpha: 2.0 * std::f64::consts::PI,
            cl_max: 1.2,
            cl_min: -0.5,
            cd0: 0.02,
            k_drag: 0.02,
            cl_cd0: 0.4,
        }
    }
}

/// Linear interpolation in sorted `xs` (clamped at the ends).
fn lerp_table(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    if x <= xs[0] {
        return ys[0];
    }
    let n = xs.len();
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    let i = xs.partition_point(|&v| v <= x).clamp(1, n - 1);
    let t = (x - xs[i - 1]) / (xs[i] - xs[i - 1]);
    ys[i - 1] + t * (ys[i] - ys[i - 1])
}

/// Viterna-Corrigan through (a_s, cl_s, cd_s) evaluated at `a` (radians), valid
/// between the anchor and +-90 deg.
fn viterna(a: f64, a_s: f64, cl_s: f64, cd_s: f64) -> (f64, f64) {
    let (ss, cs) = a_s.sin_cos();
    let a1 = CD_MAX / 2.0;
    let a2 = (cl_s - CD_MAX * ss * cs) * ss / (cs * cs);
    let b2 = (cd_s - CD_MAX * ss * ss) / cs;
    let (sa, ca) = a.sin_cos();
    let cl = if sa.abs() < 1e-9 {
        cl_s
    } else {
        a1 * (2.0 * a).sin() + a2 * ca * ca / sa
    };
    let cd = CD_MAX * sa * sa + b2 * ca;
    (cl, cd)
}

fn flat_plate(a: f64, cd_min: f64) -> (f64, f64) {
    let (sa, ca) = a.sin_cos();
    (0.7 * CD_MAX * sa * ca, CD_MAX * sa * sa + cd_min * ca.abs())
}

fn resample(p: &Polar, extension: Extension) -> Grid {
    let (lo, hi) = p.alpha_range();
    let n = p.alpha_deg.len();
    let cd_min = p.cd.iter().copied().fold(f64::INFINITY, f64::min);
    let mut cl = Vec::with_capacity(N_GRID);
    let mut cd = Vec::with_capacity(N_GRID);
    for i in 0..N_GRID {
        let a_deg = -180.0 + i as f64 * STEP_DEG;
        let (l, d) = if a_deg >= lo && a_deg <= hi {
            (
                lerp_table(&p.alpha_deg, &p.cl, a_deg),
                lerp_table(&p.alpha_deg, &p.cd, a_deg),
            )
        } else if extension == Extension::None {
            // Never used by a successful solve (the solver checks the data range);
            // the clamped end value keeps the grid finite.
            let j = if a_deg > hi { n - 1 } else { 0 };
            (p.cl[j], p.cd[j])
        } else {
            let a = a_deg.to_radians();
            if a_deg > hi {
                if a_deg <= 90.0 {
                    viterna(a, hi.to_radians(), p.cl[n - 1], p.cd[n - 1])
                } else if hi >= 90.0 {
                    flat_plate_blend(a, hi, p.cl[n - 1], p.cd[n - 1], cd_min, 180.0)
                } else {
                    flat_plate(a, cd_min)
                }
            } else if a_deg >= -90.0 {
                viterna(a, lo.to_radians(), p.cl[0], p.cd[0])
            } else if lo <= -90.0 {
                flat_plate_blend(a, lo, p.cl[0], p.cd[0], cd_min, -180.0)
            } else {
                flat_plate(a, cd_min)
            }
        };
        cl.push(l);
        cd.push(d.max(1e-4));
    }
    let (alpha0, slope) = linear_fit(&cl);
    Grid {
        ln_re: p.reynolds.unwrap_or(1e5).ln(),
        cl,
        cd,
        alpha0,
        slope,
    }
}

/// Data that already reach past 90 deg: blend linearly from the last point to
/// the flat plate's value at +-180 deg.
fn flat_plate_blend(a: f64, edge_deg: f64, cl_e: f64, cd_e: f64, cd_min: f64, end_deg: f64) -> (f64, f64) {
    let (clf, cdf) = flat_plate(end_deg.to_radians(), cd_min);
    let span = end_deg - edge_deg;
    let t = if span.abs() < 1e-9 {
        1.0
    } else {
        (a.to_degrees() - edge_deg) / span
    };
    (cl_e + t * (clf - cl_e), cd_e + t * (cdf - cd_e))
}

impl Airfoil {
    /// Builds an airfoil from polars of one section at several Reynolds numbers.
    ///
    /// Rules: at least one polar; with more than one, each must state its
    /// Reynolds number and no two may share one; to be extended past stall each
    /// polar must cover the attached-flow range, at least -2..+6 deg.
    pub fn from_polars(name: &str, polars: &[Polar], extension: Extension) -> Result<Self, RotorError> {
        if polars.is_empty() {
            return Err(RotorError::invalid("polars", 0, "need at least one polar"));
        }
        let mut sorted: Vec<&Polar> = polars.iter().collect();
        if polars.len() > 1 {
            for p in &sorted {
                if p.reynolds.is_none() {
                    return Err(RotorError::parse(
                        &p.source,
                        0,
                        "Reynolds number",
                        "not stated in the file; needed to interpolate between several polars",
                    ));
                }
            }
            sorted.sort_by(|a, b| {
                a.reynolds
                    .partial_cmp(&b.reynolds)
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
            for w in sorted.windows(2) {
                if w[0].reynolds == w[1].reynolds {
                    return Err(RotorError::parse(
                        &w[1].source,
                        0,
                        "Reynolds number",
                        format!("{:?} duplicates {}", w[1].reynolds, w[0].source),
                    ));
                }
            }
        }
        let mut range = (-180.0f64, 180.0f64);
        for p in &sorted {
            let (lo, hi) = p.alpha_range();
            if extension == Extension::Viterna && (lo > -2.0 || hi < 6.0) {
                return Err(RotorError::PolarCoverage {
                    file: p.source.clone(),
                    min_deg: lo,
                    max_deg: hi,
                    rule: "extension past stall needs data over at least -2..+6 deg".into(),
                });
            }
            range = (range.0.max(lo), range.1.min(hi));
        }
        if extension == Extension::Viterna {
            range = (-180.0, 180.0);
        }
        Ok(Self {
            name: name.to_string(),
            grids: sorted.iter().map(|p| resample(p, extension)).collect(),
            data_range_deg: range,
            extension,
            reynolds_known: sorted.iter().all(|p| p.reynolds.is_some()),
        })
    }

    /// The built-in analytic airfoil (no Reynolds-number dependence).
    pub fn analytic(p: &AnalyticAirfoil) -> Result<Self, RotorError> {
        if !(p.cl_alpha > 0.0 && p.cl_max > 0.0 && p.cl_min < 0.0 && p.cd0 > 0.0 && p.k_drag >= 0.0) {
            return Err(RotorError::invalid(
                "analytic airfoil",
                format!("{p:?}"),
                "need cl_alpha > 0, cl_max > 0 > cl_min, cd0 > 0, k_drag >= 0",
            ));
        }
        let a_lo = p.alpha0_deg + (p.cl_min / p.cl_alpha).to_degrees();
        let a_hi = p.alpha0_deg + (p.cl_max / p.cl_alpha).to_degrees();
        let n = (((a_hi - a_lo) / STEP_DEG).ceil() as usize).max(8);
        let mut polar = Polar {
            source: "built-in analytic airfoil".into(),
            reynolds: None,
            alpha_deg: Vec::new(),
            cl: Vec::new(),
            cd: Vec::new(),
        };
        for i in 0..=n {
            let a = a_lo + (a_hi - a_lo) * i as f64 / n as f64;
            let cl = p.cl_alpha * (a - p.alpha0_deg).to_radians();
            polar.alpha_deg.push(a);
            polar.cl.push(cl);
            polar.cd.push(p.cd0 + p.k_drag * (cl - p.cl_cd0).powi(2));
        }
        let mut af = Self::from_polars("analytic", &[polar], Extension::Viterna)?;
        af.name = "analytic".into();
        Ok(af)
    }

    /// Bundled XFOIL polars (Ncrit 9, Re 50k, 100k, 200k) of one of the built-in
    /// sections: "e63", "naca4412" or "clarky".
    pub fn builtin(name: &str) -> Result<Self, RotorError> {
        let files: [(&str, &str); 3] = match name {
            "e63" => [
                ("xf-e63-il-50000.txt", include_str!("../data/xf-e63-il-50000.txt")),
                (
                    "xf-e63-il-100000.txt",
                    include_str!("../data/xf-e63-il-100000.txt"),
                ),
                (
                    "xf-e63-il-200000.txt",
                    include_str!("../data/xf-e63-il-200000.txt"),
                ),
            ],
            "naca4412" => [
                (
                    "xf-naca4412-il-50000.txt",
                    include_str!("../data/xf-naca4412-il-50000.txt"),
                ),
                (
                    "xf-naca4412-il-100000.txt",
                    include_str!("../data/xf-naca4412-il-100000.txt"),
                ),
                (
                    "xf-naca4412-il-200000.txt",
                    include_str!("../data/xf-naca4412-il-200000.txt"),
                ),
            ],
            "clarky" => [
                (
                    "xf-clarky-il-50000.txt",
                    include_str!("../data/xf-clarky-il-50000.txt"),
                ),
                (
                    "xf-clarky-il-100000.txt",
                    include_str!("../data/xf-clarky-il-100000.txt"),
                ),
                (
                    "xf-clarky-il-200000.txt",
                    include_str!("../data/xf-clarky-il-200000.txt"),
                ),
            ],
            other => {
                return Err(RotorError::invalid(
                    "airfoil",
                    other,
                    "built-in sections are e63, naca4412, clarky, analytic",
                ));
            }
        };
        let polars = files
            .iter()
            .map(|(f, t)| parse_polar(t, &format!("<built-in>/{f}")))
            .collect::<Result<Vec<_>, _>>()?;
        Self::from_polars(name, &polars, Extension::Viterna)
    }

    /// Name of the section ("e63", "analytic", or the name given).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Angles (deg) where the coefficients come from data or an extension the
    /// solver may use: (-180, 180) when extended.
    pub fn valid_range_deg(&self) -> (f64, f64) {
        self.data_range_deg
    }

    /// How the polars were extended.
    pub fn extension(&self) -> Extension {
        self.extension
    }

    /// Reynolds numbers of the polars (empty-equivalent `[1e5]` when unknown).
    pub fn reynolds_numbers(&self) -> Vec<f64> {
        self.grids.iter().map(|g| g.ln_re.exp()).collect()
    }

    /// Lift and drag coefficients at angle of attack `alpha` (radians, any value;
    /// wrapped to [-pi, pi]) and Reynolds number `re`.
    #[inline]
    pub fn eval(&self, alpha: f64, re: f64) -> (f64, f64) {
        let mut a = alpha.to_degrees();
        if !(-180.0..=180.0).contains(&a) {
            a = (a + 180.0).rem_euclid(360.0) - 180.0;
        }
        let g = &self.grids;
        if g.len() == 1 {
            return g[0].eval(a);
        }
        let x = re.max(1.0).ln();
        if x <= g[0].ln_re {
            return g[0].eval(a);
        }
        let last = g.len() - 1;
        if x >= g[last].ln_re {
            return g[last].eval(a);
        }
        let mut i = 1;
        while i < last && g[i].ln_re < x {
            i += 1;
        }
        let t = (x - g[i - 1].ln_re) / (g[i].ln_re - g[i - 1].ln_re);
        let (l0, d0) = g[i - 1].eval(a);
        let (l1, d1) = g[i].eval(a);
        (l0 + t * (l1 - l0), d0 + t * (d1 - d0))
    }

    /// Like [`Airfoil::eval`], with the Reynolds-number handling below the
    /// lowest polar chosen by `low_re`; also returns the attached-range lift
    /// line at this Re, (alpha0 rad, slope per rad), interpolated like cl.
    #[inline]
    pub fn eval_with(&self, alpha: f64, re: f64, low_re: LowReynolds) -> (f64, f64, f64, f64) {
        let (cl, mut cd) = self.eval(alpha, re);
        let g = &self.grids;
        let x = re.max(1.0).ln();
        if low_re == LowReynolds::LaminarDrag && !g.is_empty() && self.reynolds_known && x < g[0].ln_re {
            let r = re.max(LOW_RE_FLOOR).ln();
            if r < g[0].ln_re {
                cd *= (0.5 * (g[0].ln_re - r)).exp();
            }
        }
        let (a0, m) = self.linear_lift(re);
        (cl, cd, a0, m)
    }

    /// Zero-lift angle (rad) and lift-curve slope (per rad) of the attached
    /// range at Reynolds number `re` (linear in ln Re between the polars).
    pub fn linear_lift(&self, re: f64) -> (f64, f64) {
        let g = &self.grids;
        let x = re.max(1.0).ln();
        if g.len() == 1 || x <= g[0].ln_re {
            return (g[0].alpha0, g[0].slope);
        }
        let last = g.len() - 1;
        if x >= g[last].ln_re {
            return (g[last].alpha0, g[last].slope);
        }
        let mut i = 1;
        while i < last && g[i].ln_re < x {
            i += 1;
        }
        let t = (x - g[i - 1].ln_re) / (g[i].ln_re - g[i - 1].ln_re);
        (
            g[i - 1].alpha0 + t * (g[i].alpha0 - g[i - 1].alpha0),
            g[i - 1].slope + t * (g[i].slope - g[i - 1].slope),
        )
    }

    /// Feeds the model's defining numbers to a hasher (for table fingerprints).
    pub(crate) fn hash_into(&self, h: &mut impl sha2::Digest) {
        h.update(self.name.as_bytes());
        h.update(format!("{:?}", self.extension).as_bytes());
        for g in &self.grids {
            h.update(g.ln_re.to_le_bytes());
            for (l, d) in g.cl.iter().zip(&g.cd) {
                h.update(l.to_le_bytes());
                h.update(d.to_le_bytes());
            }
        }
    }
}
