//! Thrust and torque lookup tables over (axial inflow V, rotor speed omega).
//!
//! The V axis is piecewise uniform in three segments: coarse in descent, fine
//! around V = 0 (CT falls steeply over the first few percent of advance ratio,
//! and the zero-inflow row is a grid row exactly), coarse in climb. The omega
//! axis is uniform from 0 to the tip-Mach-0.7 limit. A lookup finds its cell by
//! arithmetic (no search) and interpolates bilinearly in f32; inputs outside the
//! grid are clamped to its edge.
//!
//! Tables travel as bytes ([`RotorTable::to_bytes`] / [`RotorTable::from_bytes`]; a file of
//! [`RotorTable::save`] holds the same bytes): magic, version 2, a JSON header
//! (`format`, `geometry_hash`, grid size, `content_hash`), the grid spec and the f32 values
//! little-endian, so a round trip is bit-exact and a corrupted or foreign blob is refused.
//! Files are written to a temporary file and renamed, so a failed write leaves nothing.
//! Version-1 JSON files (`thrust_n` / `torque_nm` arrays) are still read.

use std::io::Write;
use std::path::Path;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::{Rotor, RotorError};

/// File format identifier and version of saved tables.
pub const TABLE_FORMAT: &str = "flyby-rotor-table";
/// Version 2: binary (magic, version, JSON header with a content hash, f32 pairs); version-1
/// JSON files are still read.
pub const TABLE_VERSION: u32 = 2;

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
    /// within +-2 m/s; 0.5 m/s outside), omega from 0 to tip Mach
    /// [`crate::limits::TIP_MACH_MAX`] (0.7) in 128
    /// cells, sea-level density.
    pub fn for_rotor(rotor: &Rotor) -> TableSpec {
        TableSpec {
            v_min: -10.0,
            v_fine_lo: -2.0,
            v_fine_hi: 2.0,
            v_max: 30.0,
            dv_fine: 0.125,
            dv_coarse: 0.5,
            omega_max: rotor.geometry().omega_at_tip_mach(crate::limits::TIP_MACH_MAX),
            omega_cells: 128,
            rho: crate::RHO_SEA_LEVEL,
        }
    }

    fn cells(span: f64, step: f64, what: &'static str) -> Result<usize, RotorError> {
        let n = span / step;
        let r = n.round();
        if !(r.is_finite() && r <= crate::limits::MAX_TABLE_NODES as f64) {
            return Err(RotorError::invalid(
                what,
                format!("{span} / {step}"),
                format!(
                    "would need {r:.3e} cells, above the limit of {} table nodes (one BEM solve each)",
                    crate::limits::MAX_TABLE_NODES
                ),
            ));
        }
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
        if self.dv_fine <= 0.0 {
            return Err(RotorError::invalid("dv_fine", self.dv_fine, "must be > 0 m/s"));
        }
        if self.dv_coarse < self.dv_fine {
            return Err(RotorError::invalid(
                "dv_coarse",
                self.dv_coarse,
                format!("must be >= dv_fine ({} m/s)", self.dv_fine),
            ));
        }
        if self.omega_max <= 0.0 {
            return Err(RotorError::invalid(
                "omega_max",
                self.omega_max,
                "must be > 0 rad/s",
            ));
        }
        if !(2..=4096).contains(&self.omega_cells) {
            return Err(RotorError::invalid(
                "omega_cells",
                self.omega_cells,
                "must lie in 2..=4096",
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
            return Err(RotorError::invalid(
                "v grid",
                a + b + c + 1,
                "V rows above the limit of 20000",
            ));
        }
        let nodes = (a + b + c + 1) * (self.omega_cells + 1);
        if nodes > crate::limits::MAX_TABLE_NODES {
            return Err(RotorError::invalid(
                "table grid",
                format!("{} V rows x {} omega nodes", a + b + c + 1, self.omega_cells + 1),
                format!(
                    "{nodes} nodes (one BEM solve each) exceed the limit of {}",
                    crate::limits::MAX_TABLE_NODES
                ),
            ));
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

/// Magic bytes at the start of a binary (version 2) table.
const TABLE_MAGIC: &[u8; 8] = b"FLYBYRT\0";

/// The JSON header of a version-2 table.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TableHeader {
    format: String,
    geometry_hash: String,
    n_v: usize,
    n_omega: usize,
    content_hash: String,
}

/// A version-1 (JSON) table file, still readable.
#[derive(Deserialize)]
struct TableFileV1 {
    geometry_hash: String,
    spec: TableSpec,
    thrust_n: Vec<f32>,
    torque_nm: Vec<f32>,
}

/// Bytes of the grid specification block: eight f64 and the omega cell count (u64), LE.
const SPEC_BYTES: usize = 72;

fn spec_bytes(spec: &TableSpec) -> [u8; SPEC_BYTES] {
    let mut out = [0u8; SPEC_BYTES];
    let vals = [
        spec.v_min,
        spec.v_fine_lo,
        spec.v_fine_hi,
        spec.v_max,
        spec.dv_fine,
        spec.dv_coarse,
        spec.omega_max,
        spec.rho,
    ];
    for (k, x) in vals.iter().enumerate() {
        out[8 * k..8 * k + 8].copy_from_slice(&x.to_le_bytes());
    }
    out[64..].copy_from_slice(&(spec.omega_cells as u64).to_le_bytes());
    out
}

fn spec_from_bytes(b: &[u8]) -> TableSpec {
    let f = |k: usize| f64::from_le_bytes(b[8 * k..8 * k + 8].try_into().expect("8 bytes"));
    TableSpec {
        v_min: f(0),
        v_fine_lo: f(1),
        v_fine_hi: f(2),
        v_max: f(3),
        dv_fine: f(4),
        dv_coarse: f(5),
        omega_max: f(6),
        rho: f(7),
        omega_cells: u64::from_le_bytes(b[64..72].try_into().expect("8 bytes")).min(usize::MAX as u64)
            as usize,
    }
}

fn content_hash(geometry_hash: &str, spec: &TableSpec, data: &[[f32; 2]]) -> String {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    h.update(b"flyby-rotor-table/content");
    h.update((geometry_hash.len() as u64).to_le_bytes());
    h.update(geometry_hash.as_bytes());
    h.update(spec_bytes(spec));
    for d in data {
        h.update(d[0].to_bits().to_le_bytes());
        h.update(d[1].to_bits().to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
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

    /// SHA-256 (hex) over the geometry hash, the grid specification and every stored value
    /// (f32 bits): what [`RotorTable::to_bytes`] carries so that a corrupted blob is refused.
    /// Two tables with the same hash hold the same numbers for the same rotor and grid.
    pub fn content_hash(&self) -> String {
        content_hash(&self.geometry_hash, &self.spec, &self.data)
    }

    /// The table as bytes (the same bytes [`RotorTable::save`] writes): an 8-byte magic
    /// `FLYBYRT\0`, the format version (u32 little-endian, [`TABLE_VERSION`]), the length of a
    /// JSON header (u32 LE), the header (`format`, `geometry_hash`, `n_v`, `n_omega`,
    /// `content_hash`), the grid specification as raw numbers (the eight f64 of
    /// [`TableSpec`] in declaration order, then `omega_cells` as u64; raw so that the round
    /// trip is exact), then the `n_v x n_omega` (thrust N, torque N m) pairs row-major as f32
    /// little-endian. A pure function of the table (two calls give identical bytes), and
    /// [`RotorTable::from_bytes`] gives back a bit-identical table.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = TableHeader {
            format: TABLE_FORMAT.into(),
            geometry_hash: self.geometry_hash.clone(),
            n_v: self.n_v,
            n_omega: self.n_omega,
            content_hash: self.content_hash(),
        };
        let header = serde_json::to_vec(&header).expect("a table header always serialises");
        let mut out = Vec::with_capacity(16 + header.len() + SPEC_BYTES + self.data.len() * 8);
        out.extend_from_slice(TABLE_MAGIC);
        out.extend_from_slice(&TABLE_VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&spec_bytes(&self.spec));
        for d in &self.data {
            out.extend_from_slice(&d[0].to_le_bytes());
            out.extend_from_slice(&d[1].to_le_bytes());
        }
        out
    }

    /// Reads bytes written by [`RotorTable::to_bytes`] (or a file of [`RotorTable::save`]).
    /// Refused with [`RotorError::Table`] (file `<bytes>`): another format or version, a
    /// truncated or extended blob, a content hash that does not match the numbers (corrupted),
    /// and with `expect` a geometry hash other than that rotor's (built for another rotor,
    /// airfoil or solver setting).
    pub fn from_bytes(bytes: &[u8], expect: Option<&Rotor>) -> Result<RotorTable, RotorError> {
        Self::decode(bytes, "<bytes>", expect)
    }

    fn decode(bytes: &[u8], name: &str, expect: Option<&Rotor>) -> Result<RotorTable, RotorError> {
        let err = |rule: String| RotorError::Table {
            file: name.to_string(),
            rule,
        };
        if bytes.first() == Some(&b'{') {
            return Self::decode_json_v1(bytes, name, expect);
        }
        if bytes.len() < 16 || &bytes[..8] != TABLE_MAGIC {
            return Err(err(format!(
                "not a rotor table (expected the '{TABLE_FORMAT}' magic bytes or a version-1 JSON table)"
            )));
        }
        let word = |k: usize| u32::from_le_bytes(bytes[k..k + 4].try_into().expect("4 bytes"));
        let version = word(8);
        if version != TABLE_VERSION {
            return Err(err(format!(
                "table version {version} is not supported (this build reads versions 1 and {TABLE_VERSION})"
            )));
        }
        let h_len = word(12) as usize;
        let h_end = 16usize
            .checked_add(h_len)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| {
                err(format!(
                    "truncated: header of {h_len} bytes but {} bytes in all",
                    bytes.len()
                ))
            })?;
        let header: TableHeader =
            serde_json::from_slice(&bytes[16..h_end]).map_err(|e| err(format!("malformed header: {e}")))?;
        if header.format != TABLE_FORMAT {
            return Err(err(format!(
                "format is '{}', expected '{TABLE_FORMAT}'",
                header.format
            )));
        }
        let n = header
            .n_v
            .checked_mul(header.n_omega)
            .filter(|n| *n <= 100_000_000)
            .ok_or_else(|| err("grid size overflows".into()))?;
        let rest = &bytes[h_end..];
        if rest.len() < SPEC_BYTES {
            return Err(err(format!(
                "truncated: no grid specification after the header ({} bytes left)",
                rest.len()
            )));
        }
        let spec = spec_from_bytes(&rest[..SPEC_BYTES]);
        let body = &rest[SPEC_BYTES..];
        if body.len() != n * 8 {
            return Err(err(format!(
                "data is {} bytes, the {} x {} grid needs {} (truncated or extended)",
                body.len(),
                header.n_v,
                header.n_omega,
                n * 8
            )));
        }
        let data: Vec<[f32; 2]> = body
            .chunks_exact(8)
            .map(|c| {
                [
                    f32::from_le_bytes(c[..4].try_into().expect("4 bytes")),
                    f32::from_le_bytes(c[4..].try_into().expect("4 bytes")),
                ]
            })
            .collect();
        let got = content_hash(&header.geometry_hash, &spec, &data);
        if got != header.content_hash {
            return Err(err(format!(
                "content hash {got} does not match the stored {} (corrupted)",
                header.content_hash
            )));
        }
        Self::check_expected(&header.geometry_hash, expect).map_err(err)?;
        let table = Self::from_parts(spec, header.geometry_hash, data).map_err(|e| err(e.to_string()))?;
        if table.n_v != header.n_v || table.n_omega != header.n_omega {
            return Err(err(format!(
                "header grid {} x {} differs from the spec's {} x {}",
                header.n_v, header.n_omega, table.n_v, table.n_omega
            )));
        }
        Ok(table)
    }

    /// Version-1 files: JSON with `thrust_n` / `torque_nm` arrays and no content hash.
    fn decode_json_v1(bytes: &[u8], name: &str, expect: Option<&Rotor>) -> Result<RotorTable, RotorError> {
        let err = |rule: String| RotorError::Table {
            file: name.to_string(),
            rule,
        };
        let v: serde_json::Value =
            serde_json::from_slice(bytes).map_err(|e| err(format!("not JSON: {e}")))?;
        let format = v.get("format").and_then(|f| f.as_str()).unwrap_or("");
        if format != TABLE_FORMAT {
            return Err(err(format!("format is '{format}', expected '{TABLE_FORMAT}'")));
        }
        let version = v.get("version").and_then(|f| f.as_u64()).unwrap_or(0);
        if version != 1 {
            return Err(err(format!(
                "JSON table version {version} is not supported (JSON tables are version 1)"
            )));
        }
        let file: TableFileV1 =
            serde_json::from_value(v).map_err(|e| err(format!("malformed table: {e}")))?;
        Self::check_expected(&file.geometry_hash, expect).map_err(err)?;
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

    fn check_expected(geometry_hash: &str, expect: Option<&Rotor>) -> Result<(), String> {
        match expect {
            Some(rotor) if rotor.geometry_hash() != geometry_hash => Err(format!(
                "geometry hash {geometry_hash} does not match the rotor's {} (built for another rotor, airfoil or solver setting)",
                rotor.geometry_hash()
            )),
            _ => Ok(()),
        }
    }

    /// Writes [`RotorTable::to_bytes`] to `path` atomically (temporary file + rename).
    pub fn save(&self, path: &Path) -> Result<(), RotorError> {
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
        tmp.write_all(&self.to_bytes()).map_err(io("writing"))?;
        tmp.flush().map_err(io("flushing"))?;
        tmp.persist(path)
            .map_err(|e| io("renaming into place")(e.error))?;
        Ok(())
    }

    /// Reads a table saved by [`RotorTable::save`] (the bytes of [`RotorTable::to_bytes`];
    /// version-1 JSON files are still read). With `expect`, the table's geometry hash must
    /// match that rotor's (a table for another rotor, airfoil or solver setting is refused).
    pub fn load(path: &Path, expect: Option<&Rotor>) -> Result<RotorTable, RotorError> {
        let bytes = std::fs::read(path).map_err(|source| RotorError::Io {
            path: path.to_path_buf(),
            action: "reading",
            source,
        })?;
        Self::decode(&bytes, &path.display().to_string(), expect)
    }

    /// Checks that the table holds `rotor`'s solves: re-solves `samples` grid nodes drawn with
    /// `seed`, plus the nodes of largest |thrust| and |torque| (where an inflated value would
    /// matter most), and compares each stored value with the solve (within 1e-4 of the value
    /// plus 1e-6 of the table's largest, f32 rounding and another machine's last bits). For
    /// tables that came from elsewhere (a worker's upload); a table built here needs none.
    /// Errors name the first node that disagrees. The geometry is checked by
    /// [`RotorTable::from_bytes`] with `expect`.
    pub fn verify_nodes(&self, rotor: &Rotor, samples: usize, seed: u64) -> Result<(), RotorError> {
        if rotor.geometry_hash() != self.geometry_hash {
            return Err(RotorError::Table {
                file: "<bytes>".into(),
                rule: "the table was built for another rotor (geometry hash differs)".into(),
            });
        }
        let vs = self.spec.v_nodes()?;
        let ws = self.spec.omega_nodes();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut nodes: Vec<(usize, usize)> = (0..samples)
            .map(|_| (rng.random_range(0..self.n_v), rng.random_range(0..self.n_omega)))
            .collect();
        for col in 0..2 {
            let at = (0..self.data.len())
                .max_by(|&a, &b| self.data[a][col].abs().total_cmp(&self.data[b][col].abs()))
                .unwrap_or(0);
            nodes.push((at / self.n_omega, at % self.n_omega));
        }
        let scale = [
            self.max_abs_thrust() as f64,
            self.data.iter().map(|d| d[1].abs()).fold(0.0, f32::max) as f64,
        ];
        for (i, j) in nodes {
            let (v, w) = (vs[i], ws[j]);
            let exact = rotor.solve(v, w, self.spec.rho)?;
            let stored = self.data[i * self.n_omega + j];
            for (k, (name, want)) in [("thrust", exact.thrust_n), ("torque", exact.torque_nm)]
                .into_iter()
                .enumerate()
            {
                let got = f64::from(stored[k]);
                if (got - want).abs() > 1e-4 * want.abs() + 1e-6 * scale[k] {
                    return Err(RotorError::Table {
                        file: "<bytes>".into(),
                        rule: format!(
                            "node (V {v} m/s, omega {w} rad/s) holds {name} {got}, the BEM solve gives {want}"
                        ),
                    });
                }
            }
        }
        Ok(())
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
    ///
    /// Every point whose thrust or torque error exceeds [`JUMP_SCAN_ERR`] is
    /// also checked for a discontinuity of the exact solution inside its cell:
    /// the solver is sampled along the four segments from the point to its
    /// cell's corners (the values the bilinear lookup combines), and a step
    /// that stands out is bisected 30 times (to ~2e-11 of the segment). A jump that
    /// survives the bisection is a real discontinuity of the BEM solution (an
    /// element switching between two roots, see `bem.rs`), which no continuous
    /// interpolant can follow; such points are reported separately.
    pub fn check_accuracy_in(
        &self,
        rotor: &Rotor,
        points: usize,
        seed: u64,
        v_range: (f64, f64),
    ) -> Result<AccuracyReport, RotorError> {
        use rayon::prelude::*;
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
        // Points are drawn serially (the seed fixes them), solved in parallel
        // (each independently, in order: the report does not depend on the
        // thread count).
        let draws: Vec<(f64, f64)> = (0..points)
            .map(|_| {
                let v = rng.random_range(v_lo..v_hi);
                let w = rng.random_range(0.0..self.spec.omega_max);
                (v, w)
            })
            .collect();
        let samples: Vec<Sample> = draws
            .par_iter()
            .map(|&(v, w)| {
                let exact = rotor.solve(v, w, self.spec.rho)?;
                let (t, q) = self.lookup(v as f32, w as f32);
                Ok(Sample {
                    v,
                    w,
                    t: exact.thrust_n,
                    q: exact.torque_nm,
                    tl: t as f64,
                    ql: q as f64,
                })
            })
            .collect::<Result<_, RotorError>>()?;
        let t_err = |s: &Sample| (s.t.abs() > threshold).then(|| ((s.tl - s.t) / s.t).abs());
        let q_err = |s: &Sample| (s.q.abs() > q_threshold).then(|| ((s.ql - s.q) / s.q).abs());
        // Discontinuity scan of the points with a large error.
        let jumps: Vec<Option<Jump>> = samples
            .par_iter()
            .map(|s| {
                let big = t_err(s).unwrap_or(0.0) > JUMP_SCAN_ERR || q_err(s).unwrap_or(0.0) > JUMP_SCAN_ERR;
                if big {
                    self.solver_jump(rotor, s.v, s.w, threshold, q_threshold)
                } else {
                    Ok(None)
                }
            })
            .collect::<Result<_, RotorError>>()?;
        let r2 = |truth: fn(&Sample) -> f64, pred: fn(&Sample) -> f64| {
            let mean = samples.iter().map(truth).sum::<f64>() / samples.len() as f64;
            let ss_tot: f64 = samples.iter().map(|s| (truth(s) - mean).powi(2)).sum();
            let ss_res: f64 = samples.iter().map(|s| (truth(s) - pred(s)).powi(2)).sum();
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
            thrust_r2: r2(|s| s.t, |s| s.tl),
            torque_r2: r2(|s| s.q, |s| s.ql),
            worst_v: 0.0,
            worst_omega: 0.0,
            torque_counted: 0,
            thrust_max_rel_err_smooth: 0.0,
            torque_max_rel_err_smooth: 0.0,
            worst_smooth_v: 0.0,
            worst_smooth_omega: 0.0,
            worst_torque_v: 0.0,
            worst_torque_omega: 0.0,
            jump_points: 0,
            max_solver_jump_rel: 0.0,
            jump_v_max: None,
        };
        for (s, jump) in samples.iter().zip(&jumps) {
            if let Some(j) = jump {
                rep.jump_points += 1;
                rep.max_solver_jump_rel = rep.max_solver_jump_rel.max(j.thrust_rel.max(j.torque_rel));
                rep.jump_v_max = Some(rep.jump_v_max.map_or(s.v, |m: f64| m.max(s.v)));
            }
            if let Some(et) = t_err(s) {
                rep.counted += 1;
                rep.thrust_mean_rel_err += et;
                if et > rep.thrust_max_rel_err {
                    rep.thrust_max_rel_err = et;
                    rep.worst_v = s.v;
                    rep.worst_omega = s.w;
                }
                if jump.is_none() && et > rep.thrust_max_rel_err_smooth {
                    rep.thrust_max_rel_err_smooth = et;
                    rep.worst_smooth_v = s.v;
                    rep.worst_smooth_omega = s.w;
                }
            }
            if let Some(eq) = q_err(s) {
                rep.torque_counted += 1;
                rep.torque_mean_rel_err += eq;
                if eq > rep.torque_max_rel_err {
                    rep.torque_max_rel_err = eq;
                    rep.worst_torque_v = s.v;
                    rep.worst_torque_omega = s.w;
                }
                if jump.is_none() {
                    rep.torque_max_rel_err_smooth = rep.torque_max_rel_err_smooth.max(eq);
                }
            }
        }
        rep.thrust_mean_rel_err /= rep.counted.max(1) as f64;
        rep.torque_mean_rel_err /= rep.torque_counted.max(1) as f64;
        Ok(rep)
    }

    /// The cell (V and omega node intervals) containing (v, w).
    fn cell(&self, v: f64, w: f64) -> Result<([f64; 2], [f64; 2]), RotorError> {
        let vs = self.spec.v_nodes()?;
        let i = vs.partition_point(|&x| x <= v).clamp(1, vs.len() - 1);
        let dw = self.spec.omega_max / self.spec.omega_cells as f64;
        let j = ((w / dw) as usize).min(self.spec.omega_cells - 1);
        Ok(([vs[i - 1], vs[i]], [j as f64 * dw, (j + 1) as f64 * dw]))
    }

    /// The largest discontinuity of the exact solution on the segments from
    /// (v, w) to the corners of its cell, relative to the point's |T| and |Q|
    /// (floored at the 5 % thresholds); `None` when there is none.
    fn solver_jump(
        &self,
        rotor: &Rotor,
        v: f64,
        w: f64,
        t_floor: f64,
        q_floor: f64,
    ) -> Result<Option<Jump>, RotorError> {
        const N: usize = 48;
        let ([va, vb], [wa, wb]) = self.cell(v, w)?;
        let rho = self.spec.rho;
        let at = |s: f64, c: (f64, f64)| -> Result<[f64; 2], RotorError> {
            let p = rotor.solve(v + s * (c.0 - v), w + s * (c.1 - w), rho)?;
            Ok([p.thrust_n, p.torque_nm])
        };
        let here = at(0.0, (v, w))?;
        let scale = [here[0].abs().max(t_floor), here[1].abs().max(q_floor)];
        let mut found = [0.0f64; 2];
        for corner in [(va, wa), (va, wb), (vb, wa), (vb, wb)] {
            let vals: Vec<[f64; 2]> = (0..=N)
                .map(|k| at(k as f64 / N as f64, corner))
                .collect::<Result<_, _>>()?;
            for c in 0..2 {
                let mut d: Vec<f64> = vals.windows(2).map(|p| (p[1][c] - p[0][c]).abs()).collect();
                let (k, &dmax) = d
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .expect("N > 0 steps");
                d.sort_by(f64::total_cmp);
                let median = d[N / 2];
                if dmax < 1e-3 * scale[c] || dmax < 8.0 * median {
                    continue;
                }
                // Bisect the step: a continuous function's difference vanishes
                // with the interval, a jump does not.
                let (mut s0, mut s1) = (k as f64 / N as f64, (k + 1) as f64 / N as f64);
                let (mut f0, mut f1) = (vals[k][c], vals[k + 1][c]);
                for _ in 0..30 {
                    let sm = 0.5 * (s0 + s1);
                    let fm = at(sm, corner)?[c];
                    if (fm - f0).abs() >= (f1 - fm).abs() {
                        (s1, f1) = (sm, fm);
                    } else {
                        (s0, f0) = (sm, fm);
                    }
                }
                let jump = (f1 - f0).abs() / scale[c];
                if jump >= 1e-3 {
                    found[c] = found[c].max(jump);
                }
            }
        }
        Ok((found[0] > 0.0 || found[1] > 0.0).then_some(Jump {
            thrust_rel: found[0],
            torque_rel: found[1],
        }))
    }
}

/// Points whose table error exceeds this are scanned for a discontinuity of
/// the exact solution in their cell.
pub(crate) const JUMP_SCAN_ERR: f64 = 0.005;

struct Sample {
    v: f64,
    w: f64,
    t: f64,
    q: f64,
    tl: f64,
    ql: f64,
}

struct Jump {
    thrust_rel: f64,
    torque_rel: f64,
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
    /// Where the largest torque error occurred (m/s, rad/s).
    pub worst_torque_v: f64,
    pub worst_torque_omega: f64,
    /// Max relative errors over the counted points whose cell holds no
    /// discontinuity of the exact solution (the interpolation error proper).
    pub thrust_max_rel_err_smooth: f64,
    pub torque_max_rel_err_smooth: f64,
    /// Where the largest of those thrust errors occurred (m/s, rad/s).
    pub worst_smooth_v: f64,
    pub worst_smooth_omega: f64,
    /// Sampled points whose cell holds a discontinuity of the exact solution.
    pub jump_points: usize,
    /// Largest such discontinuity, relative to the point's |T| or |Q|.
    pub max_solver_jump_rel: f64,
    /// The highest inflow V (m/s) among those points; `None` when there are none.
    pub jump_v_max: Option<f64>,
}
