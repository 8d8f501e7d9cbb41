//! `flyby-rotor`: rotor aerodynamics for FlyBy.
//!
//! - geometry: blade stations (UIUC format: r/R, c/R, beta), tip and hub radius, blade
//!   count; the parametric co-design blade (a base shape scaled by radius and chord scale,
//!   a constant pitch change, 2-4 blades);
//! - airfoils: polars (XFOIL / airfoiltools tables, CCBlade.jl `.dat` detected from the
//!   content), extension to +-180 deg, interpolation in alpha and Re, the analytic airfoil
//!   (thin-airfoil slope 2 pi up to a stall cl, quadratic drag), bundled XFOIL polars of
//!   E63, NACA 4412 and Clark-Y (`data/SOURCES.md`);
//! - [`Rotor::solve`]: a blade-element momentum solve with Prandtl tip and hub
//!   losses that always converges (bracketed residual in the inflow angle,
//!   Ning 2014) or returns an error;
//! - tables: thrust/torque lookup tables over (axial inflow, rotor speed) with
//!   O(1) bilinear lookup, saved in a checked binary format, with their accuracy check;
//! - limits: the documented parameter ranges (parametric blade, measured
//!   geometry, tip Mach limits, table size), one home for each rule;
//! - measurements: UIUC static and J-sweep files, validation against them, zero-thrust J.
//!
//! Units are SI throughout: m, m/s, rad/s, N, N m, W, kg/m^3. Sign conventions:
//! `v_axial` is the inflow along the rotor axis, positive in climb (air arriving
//! from the front), negative in descent; `omega >= 0`.
//!
//! The crate does no I/O except in the functions named `from_file` / `read_*` / `load` /
//! `save`; a solve never touches files. It knows nothing of vehicles, the CLI or plotting.
//! Measured accuracy, speed and the validation against UIUC data are in BENCHMARKS.md
//! ("Rotor").
//!
//! # The solve
//! Propeller convention, the inflow angle phi as the one unknown per element. Momentum is
//! written with the magnitude of the mass flux, so one set of relations covers climb, hover
//! and descent:
//!
//! ```text
//! v_i = k |U_a|,   a' / (1 - a') = k',   k = sigma' Cn / (4 F sin^2 phi)
//! R(phi) = sin(phi) / G - (V / (omega r)) cos(phi) (1 + k'),   G = U_a / V
//! ```
//!
//! The residual is Ning's (2014). It is scanned for a sign change per quadrant (24
//! samples); a bracketing interval is split in 8 from the outer side, so the outermost of
//! several close roots is taken, and solved with Brent's method. A root is accepted only if
//! |R| < 1e-7 and the velocities are consistent (a sign change across a jump is rejected),
//! otherwise the next interval or quadrant is tried; no root anywhere is
//! `RotorError::NoConvergence` naming the radius and operating point. Zero inflow uses its
//! own exact residual `s sin^2 phi = sigma' Cn / (4 F)` (no division by V), omega = 0 its own
//! angular balance, and V = omega = 0 gives zero load. Quadrants are scanned from +-90 deg
//! towards phi = 0 because BEM has a spurious root at phi -> 0 (swirl cancelling the blade
//! speed when the disk flow stagnates).
//!
//! # Model decisions
//! - **Empirical branch only where momentum theory fails.** The closure is a local thrust
//!   coefficient C(a_t) in the turbine sense (a_t > 0 when the rotor slows the oncoming
//!   flow). A thrusting propeller in climb or hover has a_t < 0: pure momentum theory,
//!   whatever the induction (the paper's "a > 0.4 -> Buhl" rule is not used). Buhl's
//!   empirical curve is used only for 0.4 < a_t <= 1.672, a rotor descending into its own
//!   wake (turbulent-wake state and the adjacent vortex-ring region); below it windmill
//!   brake momentum, above it momentum again. The curve is F times Buhl's quadratic at
//!   F = 1, so C(a_t) is continuous across every state; pure momentum theory leaves a gap
//!   at a_t = 1 (C = 2 on one side, 0 on the other) and thrust would jump as elements change
//!   state with the descent rate. Small jumps remain in descent at low rotor speed, where
//!   BEM has two roots and the scan order picks the one continuing hover: they limit the
//!   table's accuracy in descent.
//! - **Post-stall extension:** Viterna-Corrigan from each end of the polar data to +-90 deg,
//!   flat plate (`0.7 cd_max sin a cos a`, `cd_max sin^2 a + cd_min |cos a|`) beyond, with
//!   `cd_max = 1.11 + 0.018 AR`, AR = 5. Polars are resampled on a 0.25 deg grid over
//!   +-180 deg; the grid takes data wherever the polar has them, so the extension never
//!   leaks into the data range. A polar must cover at least -2..+6 deg to be extended;
//!   `Extension::None` (CLI `--no-extrapolate`) turns any solve needing other angles into
//!   `RotorError::PolarCoverage`.
//! - **Reynolds number** from the relative speed without induction,
//!   `rho sqrt(V^2 + (omega r)^2) c / mu` with mu = 1.81e-5 Pa s, per element and operating
//!   point: it keeps the residual a smooth function of phi. Between polars cl and cd are
//!   interpolated linearly in ln Re; above the highest the highest is used; below the lowest
//!   (default `LowReynolds::LaminarDrag`) the lowest polar's drag is scaled as laminar skin
//!   friction, `cd (Re_min / Re)^0.5` (Blasius; the CCBlade.jl / DuctAPE.jl skin-friction
//!   correction with the laminar exponent), held below Re = 10^4, lift unchanged. Without it
//!   small props, whose chord Re lies below every polar, have no Reynolds dependence at all.
//!   `--low-re nearest` restores the nearest polar.
//! - **Mach:** Prandtl-Glauert on the section lift, `cl / sqrt(1 - M^2)` with
//!   `M = sqrt(V^2 + (omega r)^2) / 340.3 m/s` (capped at 0.9), on by default
//!   (`--no-mach-correction`); tip Mach <= 0.7 by construction of the tables.
//! - **Rotational augmentation** (stall delay, `--rotation-correction snel|du-selig`) is
//!   available and off by default: Snel et al. 1994 (`f = 3 (c/r)^2`) or Du & Selig 1998
//!   (a = b = d = 1, `Lambda = Omega R / W_tip`), moving cl towards the 2 pi line through
//!   the polar's zero-lift angle, only where the polar lies below it, fading from 30 deg to
//!   0 at 90 deg (CCBlade.jl's `rotation_correction`); Du-Selig's drag reduction is weighted
//!   by the separated share of the lift so the attached range keeps its drag. It does not
//!   lower the errors against the measured props, so it is not adopted.
//! - **Elements:** 40 midpoints of a sine-spaced division of [hub, tip] (finer towards the
//!   tip where F falls), chord and twist interpolated linearly between the UIUC stations;
//!   the hub radius is the first station. UIUC beta is the chord line's angle to the rotor
//!   plane, r/R and c/R as given.
//! - **Default airfoil: Eppler E63 XFOIL polars** (Ncrit 9, Re 50k/100k/200k). The APC Slow
//!   Flyer blade is a thin, strongly cambered low-Re section; of the bundled polars the E63
//!   (4.3 % thick, highly cambered, designed for Re ~ 1e5) is the closest shape, and the
//!   blade's chord Re at the measured speeds lies inside the polars' range. It was chosen for
//!   shape and Re, not fitted; `--airfoil naca4412|clarky|analytic|FILE...` swaps it.
//! - **One set of model settings for every prop** (`SolverOptions::default()`: 40 elements,
//!   tip and hub loss, E63, Viterna, laminar drag below the lowest polar, Prandtl-Glauert, no
//!   rotational augmentation). A correction is adopted only if it is standard and lowers the
//!   errors on both measured props overall (the study is in BENCHMARKS.md). Known miss: the
//!   APC 10x4.7 SF's zero-thrust advance ratio is predicted too low. At zero thrust
//!   induction vanishes, so this is pure section data: the real sections reach zero lift at
//!   a lower angle than any bundled XFOIL polar at these Re (laminar separation on the
//!   pressure side at negative alpha). No physical correction available closes this
//!   (rotational augmentation acts at high alpha, not at zero lift), so it is reported
//!   rather than hidden by shifting alpha_0.
//!
//! # Lookup tables
//! V nodes are piecewise uniform (0.5 m/s in [-10, -2] and [2, 30], 0.125 m/s within
//! +-2 m/s, V = 0 a node exactly); omega is uniform in 128 cells from 0 to tip Mach 0.7; f32
//! (thrust, torque) pairs row-major. The cell index is arithmetic on three segments (no
//! search); inputs clamp to the edge. Tables are built in parallel with rayon, each node an
//! independent solve, so the result does not depend on the thread count.
//!
//! `RotorTable::to_bytes` / `from_bytes` (what `save` / `load` write and read, and what the
//! store keeps) are a versioned binary layout: magic, the format version, a JSON header
//! (geometry hash, grid size, SHA-256 content hash), the grid spec and the f32 values
//! little-endian, so a round trip is bit-exact and a corrupted, truncated or foreign blob is
//! refused; version-1 JSON files are still read. The geometry
//! hash is SHA-256 over the geometry, solver settings, solver algorithm version and
//! resampled airfoil data, so a table built for another rotor, airfoil or setting is refused
//! by `RotorTable::load(path, Some(&rotor))`; it is also the table's key in caches, the store
//! and the service.
//!
//! **Accuracy** is measured where |T| > 5 % of the table's max |T| (torque where |Q| > 5 % of
//! its max: torque crosses zero while thrust is large when the rotor windmills, and a
//! relative error there means nothing). Points with an error above 0.5 % are scanned for a
//! discontinuity of the exact solution in their cell (segments from the point to the four
//! corners, a standing-out step bisected until only a jump can survive); the report gives
//! the max over the remaining "continuous" points separately. The BEM solution does jump: in
//! descent (vortex-ring / turbulent-wake states), and on rotors whose root stalls also in
//! climb, an element has two roots over a range of inflow (attached and near-stall: static
//! stall hysteresis), and the scan order follows one branch until it ends at a fold. No
//! interpolant follows a step, so the accuracy target is judged on the continuous cells.
//!
//! # One home for each rule
//! The limits module holds the parametric blade's ranges (radius 0.02-0.5 m, chord scale
//! 0.25-4, pitch change -20..20 deg, 2-4 blades; `ParametricBlade::validate` is the only
//! check, and the simulator and the co-design genome bounds read the same constants),
//! measured blades' own wider rule, `TIP_MACH_MAX` = 0.7 (the top of every default table and
//! a vehicle constraint), `SOLVE_TIP_MACH_MAX` = 0.95 (an operating point whose tip moves
//! faster is refused by `Rotor::solve`: outside the model, not extrapolated) and
//! `MAX_TABLE_NODES` = 10^6 (`TableSpec::validate` refuses a larger grid before allocating
//! it). Numeric-table readers share one parser whose errors name file, line and column.

mod airfoil;
mod bem;
mod error;
mod geometry;
pub mod limits;
pub mod measured;
mod table;
mod text;

use serde::{Deserialize, Serialize};
use sha2::Digest;

pub use airfoil::{
    Airfoil, AnalyticAirfoil, CD_MAX, Extension, LOW_RE_FLOOR, LowReynolds, Polar, parse_polar,
};
pub use bem::FlowState;
pub use error::{RotorError, read_text};
pub use geometry::{BladeGeometry, ParametricBlade, Station, parse_uiuc_geometry};
pub use table::{AccuracyReport, RotorTable, TABLE_FORMAT, TABLE_VERSION, TableSpec};

/// Sea-level standard air density, kg/m^3.
pub const RHO_SEA_LEVEL: f64 = 1.225;
/// Dynamic viscosity of air at 15-20 C, Pa s.
pub const MU_AIR: f64 = 1.81e-5;

/// The UIUC geometry of the APC 10x4.7 Slow Flyer (see `data/SOURCES.md`).
pub const APC_10X4_7_GEOMETRY: &str = include_str!("../data/apcsf_10x4.7_geom.txt");

/// Model settings of the solver. The defaults are the one set used for every
/// propeller in validation (ARCHITECTURE.md says why).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverOptions {
    /// Number of blade elements between hub and tip (midpoints of a
    /// sine-spaced division, finer towards the tip).
    pub elements: usize,
    /// Prandtl tip loss.
    pub tip_loss: bool,
    /// Prandtl hub loss.
    pub hub_loss: bool,
    /// Air dynamic viscosity for the Reynolds number, Pa s.
    pub mu: f64,
    /// Rotational augmentation (stall delay) of the inboard sections. Off by
    /// default: it raised the DA4002's over-predicted static thrust from
    /// +10..+21 % to +30..+45 % while moving the APC's by under 1 % (BENCHMARKS.md).
    #[serde(default)]
    pub augmentation: RotationalAugmentation,
    /// Reynolds numbers below the lowest polar's (default: laminar drag scaling).
    #[serde(default = "default_low_re")]
    pub low_reynolds: LowReynolds,
    /// Prandtl-Glauert compressibility correction of the section lift (default on).
    #[serde(default = "default_true")]
    pub mach_correction: bool,
}

fn default_low_re() -> LowReynolds {
    LowReynolds::LaminarDrag
}

fn default_true() -> bool {
    true
}

/// Rotational augmentation models (the section lift of a rotating blade
/// exceeds the 2-D polar's once the flow separates, most at small r/c).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum RotationalAugmentation {
    /// The 2-D polars as they are.
    #[default]
    None,
    /// Snel, Houwink & Bosschers (1994): cl += 3 (c/r)^2 (cl_linear - cl).
    Snel,
    /// Du & Selig (1998), as in CCBlade.jl's `rotation_correction(DuSelig)`.
    DuSelig,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            elements: 40,
            tip_loss: true,
            hub_loss: true,
            mu: MU_AIR,
            augmentation: RotationalAugmentation::None,
            low_reynolds: LowReynolds::LaminarDrag,
            mach_correction: true,
        }
    }
}

/// The default airfoil: bundled XFOIL polars of the Eppler E63 (see ARCHITECTURE.md).
pub const DEFAULT_AIRFOIL: &str = "e63";

#[derive(Clone, Debug)]
struct Element {
    sec: bem::Section,
    dr: f64,
}

/// Blade geometry + airfoil model + solver settings, ready to solve.
#[derive(Clone, Debug)]
pub struct Rotor {
    geometry: BladeGeometry,
    airfoil: Airfoil,
    options: SolverOptions,
    elements: Vec<Element>,
    rot: bem::Rotor1,
    hash: String,
}

/// Integrated performance at one operating point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Performance {
    /// Axial inflow, m/s.
    pub v_axial: f64,
    /// Rotor speed, rad/s.
    pub omega: f64,
    /// Air density, kg/m^3.
    pub rho: f64,
    /// Thrust along the axis (positive = propulsive, against the inflow), N.
    pub thrust_n: f64,
    /// Aerodynamic (drag) torque resisting the rotation, N m.
    pub torque_nm: f64,
    /// Shaft power torque * omega, W.
    pub power_w: f64,
    /// Thrust coefficient T / (rho n^2 D^4), n in rev/s (UIUC convention); 0 when omega = 0.
    pub ct: f64,
    /// Power coefficient P / (rho n^3 D^5); 0 when omega = 0.
    pub cp: f64,
    /// Advance ratio J = V / (n D); 0 when omega = 0.
    pub j: f64,
    /// Propulsive efficiency T V / P when V > 0 and P > 0, otherwise 0.
    pub efficiency: f64,
}

/// Loads on one blade element (per unit span, all blades together).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ElementLoad {
    /// Element radius, m, and its width, m.
    pub r_m: f64,
    pub dr_m: f64,
    pub chord_m: f64,
    /// Inflow angle and angle of attack, deg.
    pub phi_deg: f64,
    pub alpha_deg: f64,
    /// Relative speed, m/s, and chord Reynolds number.
    pub w_ms: f64,
    pub reynolds: f64,
    pub cl: f64,
    pub cd: f64,
    /// Prandtl tip x hub loss factor.
    pub loss_factor: f64,
    /// Induced axial velocity (along the slipstream) and swirl at the disk, m/s.
    pub v_induced_ms: f64,
    pub v_swirl_ms: f64,
    /// Thrust per unit span, N/m, and torque per unit span, N m / m.
    pub thrust_per_m: f64,
    pub torque_per_m: f64,
    pub state: FlowState,
}

impl Rotor {
    /// Builds a rotor from a geometry, an airfoil model and solver settings.
    pub fn new(
        geometry: BladeGeometry,
        airfoil: Airfoil,
        options: SolverOptions,
    ) -> Result<Rotor, RotorError> {
        if !(4..=400).contains(&options.elements) {
            return Err(RotorError::invalid(
                "elements",
                options.elements,
                "must lie in 4..=400",
            ));
        }
        if !(options.mu.is_finite() && options.mu > 0.0) {
            return Err(RotorError::invalid(
                "mu",
                options.mu,
                "viscosity must be positive",
            ));
        }
        geometry::check_radius(geometry.radius_m)?;
        geometry::check_blades(geometry.blades)?;
        let r_tip = geometry.radius_m;
        let r_hub = geometry.hub_radius_m;
        let last = geometry.stations[geometry.stations.len() - 1].r_over_r * r_tip;
        let n = options.elements;
        // Sine spacing: edges r_i = r_hub + (r_last - r_hub) sin(pi/2 i/n).
        let edge =
            |i: usize| r_hub + (last - r_hub) * (std::f64::consts::FRAC_PI_2 * i as f64 / n as f64).sin();
        let mut elements = Vec::with_capacity(n);
        for i in 0..n {
            let (r0, r1) = (edge(i), edge(i + 1));
            let r = 0.5 * (r0 + r1);
            let (c_over_r, beta_deg) = geometry.at(r / r_tip);
            let chord = c_over_r * r_tip;
            elements.push(Element {
                sec: bem::Section {
                    r,
                    chord,
                    beta: beta_deg.to_radians(),
                    sigma_p: geometry.blades as f64 * chord / (2.0 * std::f64::consts::PI * r),
                },
                dr: r1 - r0,
            });
        }
        let rot = bem::Rotor1 {
            blades: geometry.blades as f64,
            r_tip,
            r_hub,
            tip_loss: options.tip_loss,
            hub_loss: options.hub_loss,
            mu: options.mu,
            augmentation: options.augmentation,
            low_re: options.low_reynolds,
            mach: options.mach_correction,
        };
        let mut h = sha2::Sha256::new();
        // Bumped whenever the solver's algorithm changes, so old tables are refused.
        h.update(b"flyby-rotor/bem-3");
        h.update(serde_json::to_vec(&geometry).unwrap_or_default());
        h.update(serde_json::to_vec(&options).unwrap_or_default());
        airfoil.hash_into(&mut h);
        let hash = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
        Ok(Rotor {
            geometry,
            airfoil,
            options,
            elements,
            rot,
            hash,
        })
    }

    /// The bundled default: UIUC APC 10x4.7 SF geometry (radius 0.127 m, 2 blades)
    /// with the default airfoil and solver settings. Needs no files.
    pub fn apc_10x4_7() -> Rotor {
        Self::parametric(&ParametricBlade::default()).expect("the bundled APC 10x4.7 SF data are valid")
    }

    /// The bundled base blade (APC 10x4.7 SF shape) scaled for co-design.
    pub fn parametric(p: &ParametricBlade) -> Result<Rotor, RotorError> {
        let base = geometry::parse_uiuc_geometry(APC_10X4_7_GEOMETRY, "<built-in>/apcsf_10x4.7_geom.txt")?;
        let geom = p.apply(&base)?;
        Rotor::new(geom, Airfoil::builtin(DEFAULT_AIRFOIL)?, SolverOptions::default())
    }

    /// Tip radius, m.
    pub fn radius(&self) -> f64 {
        self.geometry.radius_m
    }

    /// Number of blades.
    pub fn blades(&self) -> u32 {
        self.geometry.blades
    }

    /// The blade geometry.
    pub fn geometry(&self) -> &BladeGeometry {
        &self.geometry
    }

    /// The airfoil model.
    pub fn airfoil(&self) -> &Airfoil {
        &self.airfoil
    }

    /// The solver settings.
    pub fn options(&self) -> &SolverOptions {
        &self.options
    }

    /// Rotor speed at tip Mach [`limits::TIP_MACH_MAX`] (0.7, the top of a default
    /// table), rad/s.
    pub fn omega_max(&self) -> f64 {
        self.geometry.omega_at_tip_mach(limits::TIP_MACH_MAX)
    }

    /// SHA-256 (hex) over the geometry, airfoil data and solver settings: a
    /// table built from this rotor carries it.
    pub fn geometry_hash(&self) -> &str {
        &self.hash
    }

    /// Disk area, m^2.
    pub fn disk_area(&self) -> f64 {
        std::f64::consts::PI * self.geometry.radius_m.powi(2)
    }

    /// Thrust, torque, power and coefficients at axial inflow `v_axial` (m/s),
    /// rotor speed `omega` (rad/s, >= 0) and air density `rho` (kg/m^3).
    pub fn solve(&self, v_axial: f64, omega: f64, rho: f64) -> Result<Performance, RotorError> {
        self.solve_inner(v_axial, omega, rho, None)
    }

    /// Like [`Rotor::solve`], also returning the loads on every element.
    pub fn solve_with_elements(
        &self,
        v_axial: f64,
        omega: f64,
        rho: f64,
    ) -> Result<(Performance, Vec<ElementLoad>), RotorError> {
        let mut loads = Vec::with_capacity(self.elements.len());
        let perf = self.solve_inner(v_axial, omega, rho, Some(&mut loads))?;
        Ok((perf, loads))
    }

    fn solve_inner(
        &self,
        v: f64,
        omega: f64,
        rho: f64,
        mut loads: Option<&mut Vec<ElementLoad>>,
    ) -> Result<Performance, RotorError> {
        if !v.is_finite() || v.abs() > 300.0 {
            return Err(RotorError::invalid(
                "v_axial",
                v,
                "must be finite, |V| <= 300 m/s",
            ));
        }
        if !(omega.is_finite() && omega >= 0.0) {
            return Err(RotorError::invalid(
                "omega",
                omega,
                "must be finite and >= 0 rad/s",
            ));
        }
        let tip_mach = v.hypot(omega * self.rot.r_tip) / limits::SPEED_OF_SOUND;
        if tip_mach > limits::SOLVE_TIP_MACH_MAX {
            return Err(RotorError::invalid(
                "omega",
                omega,
                format!(
                    "the tip would move at Mach {tip_mach:.3} (V = {v} m/s, R = {} m); the model holds up to Mach {} (omega <= {:.1} rad/s at this V)",
                    self.rot.r_tip,
                    limits::SOLVE_TIP_MACH_MAX,
                    ((limits::SOLVE_TIP_MACH_MAX * limits::SPEED_OF_SOUND).powi(2) - v * v)
                        .max(0.0)
                        .sqrt()
                        / self.rot.r_tip
                ),
            ));
        }
        if !(rho.is_finite() && rho > 0.0 && rho < 10.0) {
            return Err(RotorError::invalid(
                "rho",
                rho,
                "air density must lie in (0, 10) kg/m^3",
            ));
        }
        let b = self.rot.blades;
        let (lo, hi) = self.airfoil.valid_range_deg();
        let (mut thrust, mut torque) = (0.0, 0.0);
        for el in &self.elements {
            let s =
                bem::solve_element(&el.sec, &self.rot, &self.airfoil, v, omega, rho).ok_or_else(|| {
                    RotorError::NoConvergence {
                        r_m: el.sec.r,
                        v_axial: v,
                        omega,
                        reason: "the residual has no valid root in any inflow-angle quadrant".into(),
                    }
                })?;
            let alpha_deg = s.alpha.to_degrees();
            if s.state != Some(FlowState::Still) && !(lo - 1e-9..=hi + 1e-9).contains(&alpha_deg) {
                return Err(RotorError::PolarCoverage {
                    file: self.airfoil.name().to_string(),
                    min_deg: lo,
                    max_deg: hi,
                    rule: format!(
                        "the solve needs alpha = {alpha_deg:.2} deg at r = {:.4} m (V = {v}, omega = {omega}); \
                         enable the extension or supply wider polars",
                        el.sec.r
                    ),
                });
            }
            if !(s.np.is_finite() && s.tp.is_finite()) {
                return Err(RotorError::NoConvergence {
                    r_m: el.sec.r,
                    v_axial: v,
                    omega,
                    reason: "non-finite element load".into(),
                });
            }
            thrust += b * s.np * el.dr;
            torque += b * s.tp * el.sec.r * el.dr;
            if let Some(l) = loads.as_deref_mut() {
                l.push(ElementLoad {
                    r_m: el.sec.r,
                    dr_m: el.dr,
                    chord_m: el.sec.chord,
                    phi_deg: s.phi.to_degrees(),
                    alpha_deg,
                    w_ms: s.w,
                    reynolds: s.re,
                    cl: s.cl,
                    cd: s.cd,
                    loss_factor: s.f,
                    v_induced_ms: s.v_induced,
                    v_swirl_ms: s.v_swirl,
                    thrust_per_m: b * s.np,
                    torque_per_m: b * s.tp * el.sec.r,
                    state: s.state.unwrap_or(FlowState::Momentum),
                });
            }
        }
        let power = torque * omega;
        let n = omega / (2.0 * std::f64::consts::PI);
        let d = 2.0 * self.geometry.radius_m;
        let (ct, cp, j) = if n > 0.0 {
            (
                thrust / (rho * n * n * d.powi(4)),
                power / (rho * n.powi(3) * d.powi(5)),
                v / (n * d),
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        let efficiency = if v > 0.0 && power > 0.0 {
            thrust * v / power
        } else {
            0.0
        };
        Ok(Performance {
            v_axial: v,
            omega,
            rho,
            thrust_n: thrust,
            torque_nm: torque,
            power_w: power,
            ct,
            cp,
            j,
            efficiency,
        })
    }
}

#[cfg(test)]
mod root_rule_tests {
    use super::*;

    /// Brute force, independent of the solver's scan: every valid root of an
    /// element's residual on a 20,000-point grid over (0, 90 deg), outermost
    /// first. The solver must return the outermost one (its documented rule),
    /// also where several roots fall inside one of its scan intervals (the
    /// E63's stall wiggles give three hover roots within 2.2 deg inboard).
    #[test]
    fn solver_takes_the_outermost_root_of_each_element() {
        let rotor = Rotor::apc_10x4_7();
        let mut multi = 0;
        for (v, rpm) in [(0.0, 3000.0), (0.0, 5000.0), (0.0, 7000.0), (3.0, 5000.0)] {
            let omega = rpm * std::f64::consts::PI / 30.0;
            for el in &rotor.elements {
                let sol = bem::solve_element(&el.sec, &rotor.rot, &rotor.airfoil, v, omega, 1.225).unwrap();
                let roots = bem::all_roots_q1(&el.sec, &rotor.rot, &rotor.airfoil, v, omega, 1.225, 20_000);
                assert!(!roots.is_empty(), "r = {}", el.sec.r);
                if roots.len() > 1 {
                    multi += 1;
                }
                assert!(
                    (sol.phi - roots[0]).abs() < 1e-7,
                    "V {v} rpm {rpm} r {}: solver phi {} deg, outermost root {} deg (all {:?})",
                    el.sec.r,
                    sol.phi.to_degrees(),
                    roots[0].to_degrees(),
                    roots.iter().map(|r| r.to_degrees()).collect::<Vec<_>>()
                );
            }
        }
        // The case the rule is about occurs on this rotor.
        assert!(multi > 0);
    }
}
