//! Thrust and torque lookup tables over (axial inflow V, rotor speed omega).
//!
//! The V axis is piecewise uniform in three segments: coarse in descent, fine
//! around V = 0 (CT falls steeply over the first few percent of advance ratio,
//! and the zero-inflow row is a grid row exactly), coarse in climb. The omega
//! axis is uniform from 0 to the tip-Mach-0.7 limit. A lookup finds its cell by
//! arithmetic (no search) and interpolates bilinearly in f32; inputs outside the
//! grid are clamped to its edge.
//!
//! Files are JSON: `{"format": "flyby-rotor-table", "version": 1,
//! "geometry_hash": ..., "spec": ..., "thrust_n": [...], "torque_nm": [...]}`,
//! written to a temporary file and renamed, so a failed write leaves nothing.

use std::io::Write;
use std::path::Path;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::{Rotor, RotorError};

/// File format identifier and version of saved tables.
pub const TABLE_FORMAT: &str = "flyby-rotor-table";
pub const TABLE_VERSION: u32 = 1;

/// Grid specification. V nodes: `v_min + i dv_coarse` up to `v_fine_lo`, then
/// `dv_fine` steps to `v_fine_hi`, then `dv_coarse` steps to `v_max`; every
/// boundary must be a whole number of steps from its neighbour, and V = 0 must
/// be a node of the fine segment. Omega nodes: `omega_cells + 1` from 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableSpec {
    /// Lowest (descent) inflow, m/s (< 0).
    pub v_min: f64,
    /// Fine segment bounds, m/s (v_min <= v_fine_lo < 0 < v_fine_hi <= v_max).
    pub v_fine_lo: f64,
    pub v_fine_hi: f64,
    /// Highest (climb) inflow, m/s.
    pub v_max: f64,
    /// Step inside the fine segment, m/s.
    pub dv_fine: f64,
    /// Step of the coarse segments, m/s.
    pub dv_coarse: f64,
    /// Top rotor speed, rad/s.
    pub omega_max: f64,
    /// Number of cells along omega.
    pub omega_cells: usize,
    /// Air density the table is built for, kg/m^3.
    pub rho: f64,
}

impl TableSpec {
    /// The default grid for a rotor: V from -10 to +30 m/s (fine, 0.125 m/s,
    /// within +-2 m/s; 0.5 m/s outside), omega from 0 to tip Mach 0.7 in 128
    /// cells, sea-level density.
    pub fn for_rotor(rotor: &Rotor) -> TableSpec {
        TableSpec {
            v_min: -10.0,
            v_fine_lo: -2.0,
            v_fine_hi: 2.0,
            v_max: 30.0,
            dv_fine: 0.125,
            dv_coarse: 0.5,
            omega_max: rotor.omega_max(),
            omega_cells: 128,
            rho: crate::RHO_SEA_LEVEL,
        }
    }

    fn cells(span: f64, step: f64, what: &'static str) -> Result<usize, RotorError> {
        let n = span / step;
        let r = n.round();
        if span < 0.0 || (n - r).abs() > 1e-6 {
            return Err(RotorError::invalid(
                what,
                format!("{span} / {step}"),
                "segment length must be a whole number of steps",
            ));
        }
        Ok(r as usize)
    }

    /// Checks the rules above; returns the cell counts of the three V segments.
    pub fn validate(&self) -> Result<[usize; 3], RotorError> {
        let f = [
            self.v_min,
            self.v_fine_lo,
            self.v_fine_hi,
            self.v_max,
            self.dv_fine,
            self.dv_coarse,
            self.omega_max,
            self.rho,
        ];
        if f.iter().any(|v| !v.is_finite()) {
            return Err(RotorError::invalid(
                "table spec",
                format!("{self:?}"),
                "all values must be finite",
            ));
        }
        if !(self.v_min <= self.v_fine_lo
            && self.v_fine_lo < 0.0
            && self.v_fine_hi > 0.0
            && self.v_fine_hi <= self.v_max)
        {
            return Err(RotorError::invalid(
                "v bounds",
                format!(
                    "{} {} {} {}",
                    self.v_min, self.v_fine_lo, self.v_fine_hi, self.v_max
                ),
                "need v_min <= v_fine_lo < 0 < v_fine_hi <= v_max",
            ));
        }
        if !(self.dv_fine > 0.0 && self.dv_coarse >= self.dv_fine) {
            return Err(RotorError::invalid(
                "dv",
                self.dv_fine,
                "need 0 < dv_fine <= dv_coarse",
            ));
        }
        if !(self.omega_max > 0.0 && (2..=4096).contains(&self.omega_cells)) {
            return Err(RotorError::invalid(
                "omega grid",
                self.omega_max,
                "need omega_max > 0, 2..=4096 cells",
            ));
        }
        if self.rho <= 0.0 {
            return Err(RotorError::invalid("rho", self.rho, "must be > 0"));
        }
        let a = Self::cells(self.v_fine_lo - self.v_min, self.dv_coarse, "descent segment")?;
        let b = Self::cells(self.v_fine_hi - self.v_fine_lo, self.dv_fine, "fine segment")?;
        let c = Self::cells(self.v_max - self.v_fine_hi, self.dv_coarse, "climb segment")?;
        Self::cells(
            -self.v_fine_lo,
            self.dv_fine,
            "zero-inflow row (V = 0 must be a node)",
        )?;
        if a + b + c + 1 > 20_000 {
            return Err(RotorError::invalid("v grid", a + b + c + 1, "at most 20000 rows"));
        }
        Ok([a, b, c])
    }

    /// The V nodes, m/s (V = 0 among them exactly).
    pub fn v_nodes(&self) -> Result<Vec<f64>, RotorError> {
        let [a, b, c] = self.validate()?;
        let mut v = Vec::with_capacity(a + b + c + 1);
        for i in 0..a {
            v.push(self.v_min + i as f64 * self.dv_coarse);
        }
        let zero_index = (-self.v_fine_lo / self.dv_fine).round() as usize;
        for i in 0..b {
            v.push(if i == zero_index {
                0.0
            } else {
                self.v_fine_lo + i as f64 * self.dv_fine
            });
        }
        for i in 0..=c {
            v.push(self.v_fine_hi + i as f64 * self.dv_coarse);
        }
        if b == 0 {
            v.push(0.0);
        }
        Ok(v)
    }

    /// The omega nodes, rad/s.
    pub fn omega_nodes(&self) -> Vec<f64> {
        (0..=self.omega_cells)
            .map(|i| self.omega_max * i as f64 / self.omega_cells as f64)
            .collect()
    }
}

/// A precomputed thrust/torque table with O(1) bilinear lookup.
#[derive(Clone, Debug)]
pub struct RotorTable {
    spec: TableSpec,
    geometry_hash: String,
    n_omega: usize,
    n_v: usize,
    // Lookup constants (f32).
    v0: f32,
    v1: f32,
    v2: f32,
    v3: f32,
    inv_coarse: f32,
    inv_fine: f32,
    base1: f32,
    base2: f32,
    inv_domega: f32,
    omega_max: f32,
    /// Row-major [v][omega] pairs (thrust N, torque N m).
    data: Vec<[f32; 2]>,
}

#[derive(Serialize, Deserialize)]
struct TableFile {
    format: String,
    version: u32,
    geometry_hash: String,
    spec: TableSpec,
    thrust_n: Vec<f32>,
    torque_nm: Vec<f32>,
}

impl RotorTable {
    /// Solves the rotor at every grid node. Any node that cannot be solved is an
    /// error (naming the point), so a table never holds a NaN.
    pub fn build(rotor: &Rotor, spec: &TableSpec) -> Result<RotorTable, RotorError> {
        use rayon::prelude::*;
        let vs = spec.v_nodes()?;
        let ws = spec.omega_nodes();
        // Rows in parallel; every node is an independent solve, so the result
        // does not depend on the thread count.
        let rows: Vec<Vec<[f32; 2]>> = vs
            .par_iter()
            .map(|&v| {
                ws.iter()
                    .map(|&w| {
                        rotor
                            .solve(v, w, spec.rho)
                            .map(|p| [p.thrust_n as f32, p.torque_nm as f32])
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<_, _>>()?;
        let data: Vec<[f32; 2]> = rows.into_iter().flatten().collect();
        tracing::debug!(nodes = data.len(), "rotor table built");
        Self::from_parts(spec.clone(), rotor.geometry_hash().to_string(), data)
    }

    fn from_parts(
        spec: TableSpec,
        geometry_hash: String,
        data: Vec<[f32; 2]>,
    ) -> Result<RotorTable, RotorError> {
        let [a, b, _c] = spec.validate()?;
        let n_v = spec.v_nodes()?.len();
        let n_omega = spec.omega_cells + 1;
        if data.len() != n_v * n_omega {
            return Err(RotorError::invalid(
                "table data",
                data.len(),
                format!("expected {} values", n_v * n_omega),
            ));
        }
        if data.iter().any(|d| !(d[0].is_finite() && d[1].is_finite())) {
            return Err(RotorError::invalid(
                "table data",
                "NaN/inf",
                "every value must be finite",
            ));
        }
        Ok(RotorTable {
            v0: spec.v_min as f32,
            v1: spec.v_fine_lo as f32,
            v2: spec.v_fine_hi as f32,
            v3: spec.v_max as f32,
            inv_coarse: (1.0 / spec.dv_coarse) as f32,
            inv_fine: (1.0 / spec.dv_fine) as f32,
            base1: a as f32,
            base2: (a + b) as f32,
            inv_domega: (spec.omega_cells as f64 / spec.omega_max) as f32,
            omega_max: spec.omega_max as f32,
            n_omega,
            n_v,
            spec,
            geometry_hash,
            data,
        })
    }

    /// (thrust N, torque N m) at axial inflow `v_axial` (m/s) and rotor speed
    /// `omega` (rad/s), bilinear, clamped to the grid. A NaN input gives NaN
    /// out (it is propagated, never created).
    #[inline]
    pub fn lookup(&self, v_axial: f32, omega: f32) -> (f32, f32) {
        // Fractional row index along V (piecewise uniform, no search).
        let v = v_axial.clamp(self.v0, self.v3);
        let x = if v < self.v1 {
            (v - self.v0) * self.inv_coarse
        } else if v < self.v2 {
            self.base1 + (v - self.v1) * self.inv_fine
        } else {
            self.base2 + (v - self.v2) * self.inv_coarse
        };
        let x = x.clamp(0.0, (self.n_v - 1) as f32);
        let i = (x as usize).min(self.n_v - 2);
        let tx = x - i as f32;
        let y = (omega.clamp(0.0, self.omega_max) * self.inv_domega).clamp(0.0, (self.n_omega - 1) as f32);
        let j = (y as usize).min(self.n_omega - 2);
        let ty = y - j as f32;
        let k = i * self.n_omega + j;
        let d = &self.data;
        let (p00, p01, p10, p11) = (d[k], d[k + 1], d[k + self.n_omega], d[k + self.n_omega + 1]);
        let lerp2 = |c: usize| {
            let a = p00[c] + ty * (p01[c] - p00[c]);
            let b = p10[c] + ty * (p11[c] - p10[c]);
            a + tx * (b - a)
        };
        (lerp2(0), lerp2(1))
    }

    /// Rotor speed at the top of the grid, rad/s.
    pub fn omega_max(&self) -> f32 {
        self.omega_max
    }

    /// (lowest, highest) axial inflow of the grid, m/s.
    pub fn v_range(&self) -> (f32, f32) {
        (self.v0, self.v3)
    }

    /// The grid specification.
    pub fn spec(&self) -> &TableSpec {
        &self.spec
    }

    /// Hash of the rotor the table was built from ([`Rotor::geometry_hash`]).
    pub fn geometry_hash(&self) -> &str {
        &self.geometry_hash
    }

    /// Largest |thrust| in the table, N.
    pub fn max_abs_thrust(&self) -> f32 {
        self.data.iter().map(|d| d[0].abs()).fold(0.0, f32::max)
    }

    /// The stored node value at (row, column) (thrust N, torque N m).
    pub fn node(&self, v_index: usize, omega_index: usize) -> Option<[f32; 2]> {
        (v_index < self.n_v && omega_index < self.n_omega)
            .then(|| self.data[v_index * self.n_omega + omega_index])
    }

    /// Writes the table as JSON to `path` atomically (temporary file + rename).
    pub fn save(&self, path: &Path) -> Result<(), RotorError> {
        let file = TableFile {
            format: TABLE_FORMAT.into(),
            version: TABLE_VERSION,
            geometry_hash: self.geometry_hash.clone(),
            spec: self.spec.clone(),
            thrust_n: self.data.iter().map(|d| d[0]).collect(),
            torque_nm: self.data.iter().map(|d| d[1]).collect(),
        };
        let io = |action: &'static str| {
            move |source| RotorError::Io {
                path: path.to_path_buf(),
                action,
                source,
            }
        };
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(io("creating a temporary file beside"))?;
        let json = serde_json::to_vec(&file).map_err(|e| RotorError::Table {
            file: path.display().to_string(),
            rule: format!("serialising: {e}"),
        })?;
        tmp.write_all(&json).map_err(io("writing"))?;
        tmp.flush().map_err(io("flushing"))?;
        tmp.persist(path)
            .map_err(|e| io("renaming into place")(e.error))?;
        Ok(())
    }

    /// Reads a table saved by [`RotorTable::save`]. With `expect`, the table's
    /// geometry hash must match that rotor's (a table for another rotor, airfoil
    /// or solver setting is refused).
    pub fn load(path: &Path, expect: Option<&Rotor>) -> Result<RotorTable, RotorError> {
        let text = crate::error::read_text(path)?;
        let name = path.display().to_string();
        let err = |rule: String| RotorError::Table {
            file: name.clone(),
            rule,
        };
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| err(format!("not JSON: {e}")))?;
        let format = v.get("format").and_then(|f| f.as_str()).unwrap_or("");
        if format != TABLE_FORMAT {
            return Err(err(format!("format is '{format}', expected '{TABLE_FORMAT}'")));
        }
        let version = v.get("version").and_then(|f| f.as_u64()).unwrap_or(0);
        if version != TABLE_VERSION as u64 {
            return Err(err(format!(
                "table version {version} is not supported (this build reads version {TABLE_VERSION})"
            )));
        }
        let file: TableFile = serde_json::from_value(v).map_err(|e| err(format!("malformed table: {e}")))?;
        if let Some(rotor) = expect
            && rotor.geometry_hash() != file.geometry_hash
        {
            return Err(err(format!(
                "geometry hash {} does not match the rotor's {} (built for another rotor, airfoil or solver setting)",
                file.geometry_hash,
                rotor.geometry_hash()
            )));
        }
        if file.thrust_n.len() != file.torque_nm.len() {
            return Err(err("thrust and torque arrays differ in length".into()));
        }
        let data = file
            .thrust_n
            .iter()
            .zip(&file.torque_nm)
            .map(|(&t, &q)| [t, q])
            .collect();
        Self::from_parts(file.spec, file.geometry_hash, data).map_err(|e| err(e.to_string()))
    }

    /// Measures the table against full solves at `points` random (seeded)
    /// off-grid operating points spread uniformly over the grid.
    pub fn check_accuracy(
        &self,
        rotor: &Rotor,
        points: usize,
        seed: u64,
    ) -> Result<AccuracyReport, RotorError> {
        self.check_accuracy_in(rotor, points, seed, (self.spec.v_min, self.spec.v_max))
    }

    /// [`RotorTable::check_accuracy`] restricted to inflows in `v_range` (m/s);
    /// the 5 % thresholds still refer to the whole table.
    pub fn check_accuracy_in(
        &self,
        rotor: &Rotor,
        points: usize,
        seed: u64,
        v_range: (f64, f64),
    ) -> Result<AccuracyReport, RotorError> {
        if points == 0 {
            return Err(RotorError::invalid("points", 0, "need at least one point"));
        }
        let v_lo = v_range.0.max(self.spec.v_min);
        let v_hi = v_range.1.min(self.spec.v_max);
        if v_lo >= v_hi || v_lo.is_nan() || v_hi.is_nan() {
            return Err(RotorError::invalid(
                "v_range",
                format!("{v_range:?}"),
                "must overlap the table's V range",
            ));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let threshold = 0.05 * self.max_abs_thrust() as f64;
        let q_threshold = 0.05 * self.data.iter().map(|d| d[1].abs()).fold(0.0, f32::max) as f64;
        let mut samples = Vec::with_capacity(points);
        for _ in 0..points {
            let v = rng.random_range(v_lo..v_hi);
            let w = rng.random_range(0.0..self.spec.omega_max);
            let exact = rotor.solve(v, w, self.spec.rho)?;
            let (t, q) = self.lookup(v as f32, w as f32);
            samples.push((v, w, exact.thrust_n, exact.torque_nm, t as f64, q as f64));
        }
        let r2 = |idx_true: usize, idx_pred: usize| {
            let get = |s: &(f64, f64, f64, f64, f64, f64), i: usize| [s.0, s.1, s.2, s.3, s.4, s.5][i];
            let mean = samples.iter().map(|s| get(s, idx_true)).sum::<f64>() / samples.len() as f64;
            let ss_tot: f64 = samples.iter().map(|s| (get(s, idx_true) - mean).powi(2)).sum();
            let ss_res: f64 = samples
                .iter()
                .map(|s| (get(s, idx_true) - get(s, idx_pred)).powi(2))
                .sum();
            if ss_tot > 0.0 { 1.0 - ss_res / ss_tot } else { 1.0 }
        };
        let mut rep = AccuracyReport {
            points,
            counted: 0,
            thrust_threshold_n: threshold,
            thrust_max_rel_err: 0.0,
            thrust_mean_rel_err: 0.0,
            torque_max_rel_err: 0.0,
            torque_mean_rel_err: 0.0,
            thrust_r2: r2(2, 4),
            torque_r2: r2(3, 5),
            worst_v: 0.0,
            worst_omega: 0.0,
            torque_counted: 0,
        };
        let mut q_counted = 0usize;
        for &(v, w, t, q, tl, ql) in &samples {
            if t.abs() > threshold {
                rep.counted += 1;
                let et = ((tl - t) / t).abs();
                if et > rep.thrust_max_rel_err {
                    rep.thrust_max_rel_err = et;
                    rep.worst_v = v;
                    rep.worst_omega = w;
                }
                rep.thrust_mean_rel_err += et;
            }
            if q.abs() > q_threshold {
                q_counted += 1;
                let eq = ((ql - q) / q).abs();
                rep.torque_max_rel_err = rep.torque_max_rel_err.max(eq);
                rep.torque_mean_rel_err += eq;
            }
        }
        rep.thrust_mean_rel_err /= rep.counted.max(1) as f64;
        rep.torque_mean_rel_err /= q_counted.max(1) as f64;
        rep.torque_counted = q_counted;
        Ok(rep)
    }
}

/// Table accuracy against the full solve on random off-grid points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AccuracyReport {
    /// Random points sampled, and how many had |T| above the threshold.
    pub points: usize,
    pub counted: usize,
    /// 5 % of the table's largest |thrust|, N.
    pub thrust_threshold_n: f64,
    /// Points with |Q| above 5 % of the table's largest |torque| (torque
    /// errors are measured there: torque passes through zero while thrust is
    /// large when the rotor windmills, where a relative error means nothing).
    pub torque_counted: usize,
    /// Relative errors over the counted points.
    pub thrust_max_rel_err: f64,
    pub thrust_mean_rel_err: f64,
    pub torque_max_rel_err: f64,
    pub torque_mean_rel_err: f64,
    /// Coefficient of determination over all sampled points.
    pub thrust_r2: f64,
    pub torque_r2: f64,
    /// Where the largest thrust error occurred (m/s, rad/s).
    pub worst_v: f64,
    pub worst_omega: f64,
}
