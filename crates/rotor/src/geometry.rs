//! Blade geometry: radial stations (r/R, c/R, twist) in the UIUC format, tip and
//! hub radius and blade count, plus the parametric blade used for co-design.

use serde::{Deserialize, Serialize};

use crate::error::RotorError;
use crate::limits;
use crate::text::{Rows, parse_numeric_rows};

/// One radial station of a blade.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Station {
    /// Radial position as a fraction of the tip radius, in (0, 1].
    pub r_over_r: f64,
    /// Chord as a fraction of the tip radius, >= 0.
    pub c_over_r: f64,
    /// Geometric twist (pitch) angle of the chord line to the rotor plane, degrees.
    pub beta_deg: f64,
}

/// Blade geometry ready for a BEM solve.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BladeGeometry {
    /// Tip radius, m.
    pub radius_m: f64,
    /// Hub (root cut-out) radius, m: where the blade's first station sits.
    pub hub_radius_m: f64,
    /// Number of blades (>= 1).
    pub blades: u32,
    /// Stations from root to tip, r/R strictly increasing.
    pub stations: Vec<Station>,
}

/// Parses UIUC geometry text (`r/R  c/R  beta` columns, an optional header line).
/// `source` names the file in error messages.
pub fn parse_uiuc_geometry(text: &str, source: &str) -> Result<Vec<Station>, RotorError> {
    let Rows { rows, .. } = parse_numeric_rows(text, source, 3, &["r/R", "c/R", "beta"], true)?;
    let mut out = Vec::with_capacity(rows.len());
    let mut prev: Option<f64> = None;
    for (line, v) in rows {
        if v.len() != 3 {
            return Err(RotorError::parse(
                source,
                line,
                "row",
                format!("expected 3 columns (r/R, c/R, beta deg), found {}", v.len()),
            ));
        }
        let (r, c, b) = (v[0], v[1], v[2]);
        if !(r > 0.0 && r <= 1.0 + 1e-9) {
            return Err(RotorError::parse(
                source,
                line,
                "r/R",
                format!("{r} must lie in (0, 1]"),
            ));
        }
        if let Some(p) = prev
            && r <= p
        {
            return Err(RotorError::parse(
                source,
                line,
                "r/R",
                format!("must increase strictly from station to station ({r} after {p})"),
            ));
        }
        if c < 0.0 {
            return Err(RotorError::parse(
                source,
                line,
                "c/R",
                format!("chord {c} must not be negative"),
            ));
        }
        if !(b > -90.0 && b < 90.0) {
            return Err(RotorError::parse(
                source,
                line,
                "beta",
                format!("{b} deg must lie in (-90, 90)"),
            ));
        }
        prev = Some(r);
        out.push(Station {
            r_over_r: r.min(1.0),
            c_over_r: c,
            beta_deg: b,
        });
    }
    if out.len() < 2 {
        return Err(RotorError::parse(
            source,
            0,
            "stations",
            "need at least 2 stations",
        ));
    }
    if out.iter().all(|s| s.c_over_r == 0.0) {
        return Err(RotorError::parse(source, 0, "c/R", "every chord is zero"));
    }
    Ok(out)
}

impl BladeGeometry {
    /// Builds and checks a geometry. The hub radius is the first station's radius.
    pub fn new(stations: Vec<Station>, radius_m: f64, blades: u32) -> Result<Self, RotorError> {
        check_radius(radius_m)?;
        check_blades(blades)?;
        let first = stations
            .first()
            .ok_or_else(|| RotorError::invalid("stations", 0, "need at least 2 stations"))?;
        if stations.len() < 2 {
            return Err(RotorError::invalid(
                "stations",
                stations.len(),
                "need at least 2 stations",
            ));
        }
        for w in stations.windows(2) {
            if w[1].r_over_r <= w[0].r_over_r {
                return Err(RotorError::invalid(
                    "r/R",
                    w[1].r_over_r,
                    "must increase strictly",
                ));
            }
        }
        for s in &stations {
            if s.c_over_r < 0.0 || !s.c_over_r.is_finite() {
                return Err(RotorError::invalid(
                    "c/R",
                    s.c_over_r,
                    "chord must not be negative",
                ));
            }
            if !s.beta_deg.is_finite() || s.beta_deg.abs() >= 90.0 {
                return Err(RotorError::invalid(
                    "beta",
                    s.beta_deg,
                    "must lie in (-90, 90) deg",
                ));
            }
        }
        Ok(Self {
            radius_m,
            hub_radius_m: first.r_over_r * radius_m,
            blades,
            stations,
        })
    }

    /// Reads a UIUC geometry file.
    pub fn from_uiuc_file(path: &std::path::Path, radius_m: f64, blades: u32) -> Result<Self, RotorError> {
        let text = crate::error::read_text(path)?;
        let stations = parse_uiuc_geometry(&text, &path.display().to_string())?;
        Self::new(stations, radius_m, blades)
    }

    /// Linear interpolation of (c/R, beta deg) at r/R (clamped to the stations).
    pub fn at(&self, r_over_r: f64) -> (f64, f64) {
        let s = &self.stations;
        if r_over_r <= s[0].r_over_r {
            return (s[0].c_over_r, s[0].beta_deg);
        }
        for w in s.windows(2) {
            if r_over_r <= w[1].r_over_r {
                let t = (r_over_r - w[0].r_over_r) / (w[1].r_over_r - w[0].r_over_r);
                return (
                    w[0].c_over_r + t * (w[1].c_over_r - w[0].c_over_r),
                    w[0].beta_deg + t * (w[1].beta_deg - w[0].beta_deg),
                );
            }
        }
        let l = s[s.len() - 1];
        (l.c_over_r, l.beta_deg)
    }

    /// Tip Mach-number limited rotor speed, rad/s (speed of sound 340.3 m/s).
    pub fn omega_at_tip_mach(&self, mach: f64) -> f64 {
        limits::omega_at_tip_mach(self.radius_m, mach)
    }
}

/// The measured-geometry radius rule ([`limits::MEASURED_RADIUS_M`]: `0.005 < R <= 5` m).
pub(crate) fn check_radius(radius_m: f64) -> Result<(), RotorError> {
    if !limits::measured_radius_ok(radius_m) {
        let (lo, hi) = limits::MEASURED_RADIUS_M;
        return Err(RotorError::invalid(
            "radius_m",
            radius_m,
            format!("tip radius of a measured blade must lie in ({lo}, {hi}] m"),
        ));
    }
    Ok(())
}

/// The measured-geometry blade-count rule ([`limits::MEASURED_BLADES`]).
pub(crate) fn check_blades(blades: u32) -> Result<(), RotorError> {
    if !limits::MEASURED_BLADES.contains(&blades) {
        return Err(RotorError::invalid(
            "blades",
            blades,
            format!("blade count {}", limits::describe_int(&limits::MEASURED_BLADES)),
        ));
    }
    Ok(())
}

/// The co-design blade: a base blade shape scaled in radius and chord, with the
/// twist shifted by a constant pitch change, and a blade count of 2 to 4 (ranges in
/// [`crate::limits`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParametricBlade {
    /// Tip radius, m (the base shape's stations scale with it).
    pub radius_m: f64,
    /// Multiplier on every station's chord (c/R), > 0.
    pub chord_scale: f64,
    /// Added to every station's twist, degrees (positive = more pitch).
    pub pitch_delta_deg: f64,
    /// Number of blades, 2..=4.
    pub blades: u32,
}

impl Default for ParametricBlade {
    /// The base blade itself: APC 10x4.7 SF (radius 0.127 m, 2 blades).
    fn default() -> Self {
        Self {
            radius_m: 0.127,
            chord_scale: 1.0,
            pitch_delta_deg: 0.0,
            blades: 2,
        }
    }
}

impl ParametricBlade {
    /// Checks the parameters against the one set of documented ranges
    /// ([`limits::PARAMETRIC_RADIUS_M`] 0.02..0.5 m, [`limits::CHORD_SCALE`] 0.25..4,
    /// [`limits::PITCH_DELTA_DEG`] -20..20 deg, [`limits::BLADES`] 2..=4). The error names
    /// the field and the range.
    pub fn validate(&self) -> Result<(), RotorError> {
        for (field, v, range, unit) in [
            ("radius_m", self.radius_m, limits::PARAMETRIC_RADIUS_M, "m"),
            ("chord_scale", self.chord_scale, limits::CHORD_SCALE, ""),
            (
                "pitch_delta_deg",
                self.pitch_delta_deg,
                limits::PITCH_DELTA_DEG,
                "deg",
            ),
        ] {
            if !limits::contains(range, v) {
                return Err(RotorError::invalid(field, v, limits::describe(range, unit)));
            }
        }
        if !limits::BLADES.contains(&self.blades) {
            return Err(RotorError::invalid(
                "blades",
                self.blades,
                format!("blade count {}", limits::describe_int(&limits::BLADES)),
            ));
        }
        Ok(())
    }

    /// The base blade itself (APC 10x4.7 SF: radius 0.127 m, chord scale 1, no pitch
    /// change, 2 blades); the same as `ParametricBlade::default()`.
    pub fn apc_10x4_7() -> ParametricBlade {
        ParametricBlade::default()
    }

    /// Applies the parameters to a base shape.
    pub fn apply(&self, base: &[Station]) -> Result<BladeGeometry, RotorError> {
        self.validate()?;
        let stations = base
            .iter()
            .map(|s| Station {
                r_over_r: s.r_over_r,
                c_over_r: s.c_over_r * self.chord_scale,
                beta_deg: s.beta_deg + self.pitch_delta_deg,
            })
            .collect();
        BladeGeometry::new(stations, self.radius_m, self.blades)
    }
}
