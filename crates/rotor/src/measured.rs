//! UIUC measurement files (static `RPM CT CP`, advance-ratio sweeps
//! `J CT CP eta`) and validation of a rotor against them.

use serde::{Deserialize, Serialize};

use crate::error::{RotorError, read_text};
use crate::text::parse_numeric_rows;
use crate::{RHO_SEA_LEVEL, Rotor};

/// One static measurement.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StaticPoint {
    pub rpm: f64,
    pub ct: f64,
    pub cp: f64,
}

/// One point of an advance-ratio sweep.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    pub j: f64,
    pub ct: f64,
    pub cp: f64,
}

/// A sweep at one rotor speed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    pub rpm: f64,
    pub points: Vec<SweepPoint>,
}

/// Parses a UIUC static file (`RPM CT CP`). Rules: RPM > 0 and increasing, CP > 0.
pub fn parse_static(text: &str, source: &str) -> Result<Vec<StaticPoint>, RotorError> {
    let rows = parse_numeric_rows(text, source, 3, &["RPM", "CT", "CP"], true)?.rows;
    let mut out: Vec<StaticPoint> = Vec::with_capacity(rows.len());
    for (line, v) in rows {
        if v.len() != 3 {
            return Err(RotorError::parse(
                source,
                line,
                "row",
                format!("expected 3 columns, found {}", v.len()),
            ));
        }
        if v[0] <= 0.0 {
            return Err(RotorError::parse(
                source,
                line,
                "RPM",
                format!("{} must be > 0", v[0]),
            ));
        }
        if let Some(p) = out.last()
            && v[0] <= p.rpm
        {
            return Err(RotorError::parse(
                source,
                line,
                "RPM",
                format!("must increase ({} after {})", v[0], p.rpm),
            ));
        }
        if v[2] <= 0.0 {
            return Err(RotorError::parse(
                source,
                line,
                "CP",
                format!("static power coefficient {} must be > 0", v[2]),
            ));
        }
        out.push(StaticPoint {
            rpm: v[0],
            ct: v[1],
            cp: v[2],
        });
    }
    Ok(out)
}

/// Parses a UIUC sweep file (`J CT CP eta`) at `rpm`. Rules: J >= 0 and increasing.
pub fn parse_sweep(text: &str, source: &str, rpm: f64) -> Result<Sweep, RotorError> {
    if !(rpm.is_finite() && rpm > 0.0) {
        return Err(RotorError::parse(source, 0, "RPM", format!("{rpm} must be > 0")));
    }
    let rows = parse_numeric_rows(text, source, 3, &["J", "CT", "CP", "eta"], true)?.rows;
    let mut points: Vec<SweepPoint> = Vec::with_capacity(rows.len());
    for (line, v) in rows {
        if v.len() > 4 {
            return Err(RotorError::parse(
                source,
                line,
                "row",
                format!("expected 3 or 4 columns, found {}", v.len()),
            ));
        }
        if v[0] < 0.0 {
            return Err(RotorError::parse(
                source,
                line,
                "J",
                format!("{} must be >= 0", v[0]),
            ));
        }
        if let Some(p) = points.last()
            && v[0] <= p.j
        {
            return Err(RotorError::parse(
                source,
                line,
                "J",
                format!("must increase ({} after {})", v[0], p.j),
            ));
        }
        points.push(SweepPoint {
            j: v[0],
            ct: v[1],
            cp: v[2],
        });
    }
    Ok(Sweep { rpm, points })
}

/// RPM from a UIUC sweep file name: the number after the last `_` of the stem
/// (`apcsf_10x4.7_kt0836_4014.txt` -> 4014).
pub fn rpm_from_file_name(path: &std::path::Path) -> Option<f64> {
    let stem = path.file_stem()?.to_str()?;
    let last = stem.rsplit('_').next()?;
    let rpm: f64 = last.trim_end_matches("rpm").parse().ok()?;
    (rpm > 0.0).then_some(rpm)
}

/// Diameter in inches from a UIUC prop name (`apcsf_10x4.7...` -> 10).
pub fn diameter_in_from_file_name(path: &std::path::Path) -> Option<f64> {
    let name = path.file_name()?.to_str()?;
    for part in name.split(['_', '-']) {
        if let Some((d, p)) = part.split_once('x')
            && let (Ok(d), Ok(_)) = (d.parse::<f64>(), p.trim_end_matches(".txt").parse::<f64>())
            && d > 0.0
        {
            return Some(d);
        }
    }
    None
}

/// Reads a static file.
pub fn read_static(path: &std::path::Path) -> Result<Vec<StaticPoint>, RotorError> {
    parse_static(&read_text(path)?, &path.display().to_string())
}

/// Reads a sweep file, the RPM taken from its name.
pub fn read_sweep(path: &std::path::Path) -> Result<Sweep, RotorError> {
    let rpm = rpm_from_file_name(path).ok_or_else(|| {
        RotorError::parse(
            &path.display().to_string(),
            0,
            "file name",
            "no RPM in the name (UIUC sweeps end in _<rpm>.txt)",
        )
    })?;
    parse_sweep(&read_text(path)?, &path.display().to_string(), rpm)
}

/// Measured and predicted coefficients at one static point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StaticComparison {
    pub rpm: f64,
    pub ct_measured: f64,
    pub ct_predicted: f64,
    pub cp_measured: f64,
    pub cp_predicted: f64,
}

/// Measured and predicted coefficients at one sweep point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepComparison {
    pub j: f64,
    pub ct_measured: f64,
    pub ct_predicted: f64,
    pub cp_measured: f64,
    pub cp_predicted: f64,
}

/// One sweep compared.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepReport {
    pub rpm: f64,
    pub points: Vec<SweepComparison>,
}

/// The whole comparison (the JSON of `flyby rotor validate --json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationReport {
    pub prop: String,
    #[serde(rename = "static")]
    pub static_points: Vec<StaticComparison>,
    pub sweeps: Vec<SweepReport>,
}

fn omega_of(rpm: f64) -> f64 {
    rpm * std::f64::consts::PI / 30.0
}

/// Runs the rotor at every measured point (sea-level density; CT and CP
/// depend on density only through the Reynolds number).
pub fn validate(
    rotor: &Rotor,
    prop: &str,
    stat: &[StaticPoint],
    sweeps: &[Sweep],
) -> Result<ValidationReport, RotorError> {
    let d = 2.0 * rotor.radius();
    let mut static_points = Vec::with_capacity(stat.len());
    for p in stat {
        let perf = rotor.solve(0.0, omega_of(p.rpm), RHO_SEA_LEVEL)?;
        static_points.push(StaticComparison {
            rpm: p.rpm,
            ct_measured: p.ct,
            ct_predicted: perf.ct,
            cp_measured: p.cp,
            cp_predicted: perf.cp,
        });
    }
    let mut out = Vec::with_capacity(sweeps.len());
    for s in sweeps {
        let n = s.rpm / 60.0;
        let mut points = Vec::with_capacity(s.points.len());
        for p in &s.points {
            let perf = rotor.solve(p.j * n * d, omega_of(s.rpm), RHO_SEA_LEVEL)?;
            points.push(SweepComparison {
                j: p.j,
                ct_measured: p.ct,
                ct_predicted: perf.ct,
                cp_measured: p.cp,
                cp_predicted: perf.cp,
            });
        }
        out.push(SweepReport { rpm: s.rpm, points });
    }
    Ok(ValidationReport {
        prop: prop.to_string(),
        static_points,
        sweeps: out,
    })
}

/// Advance ratio where the measured CT crosses zero (linear between the two
/// points that bracket it), if the sweep crosses.
pub fn measured_zero_thrust_j(points: &[SweepPoint]) -> Option<f64> {
    points.windows(2).find_map(|w| {
        (w[0].ct > 0.0 && w[1].ct <= 0.0).then(|| w[0].j + (w[1].j - w[0].j) * w[0].ct / (w[0].ct - w[1].ct))
    })
}

/// Advance ratio where the predicted thrust is zero at `rpm` (bisection on J
/// in [0, 2]); `None` if thrust does not change sign there.
pub fn predicted_zero_thrust_j(rotor: &Rotor, rpm: f64) -> Result<Option<f64>, RotorError> {
    let n = rpm / 60.0;
    let d = 2.0 * rotor.radius();
    let w = omega_of(rpm);
    let ct = |j: f64| rotor.solve(j * n * d, w, RHO_SEA_LEVEL).map(|p| p.ct);
    // Scan for the first sign change, then bisect.
    let mut lo = 0.0;
    let mut f_lo = ct(lo)?;
    let mut hi = None;
    for i in 1..=40 {
        let j = i as f64 * 0.05;
        let f = ct(j)?;
        if f_lo > 0.0 && f <= 0.0 {
            hi = Some((j, f));
            break;
        }
        lo = j;
        f_lo = f;
    }
    let Some((mut hi, _)) = hi else { return Ok(None) };
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if ct(mid)? > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(Some(0.5 * (lo + hi)))
}
