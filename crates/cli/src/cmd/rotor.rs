//! `flyby rotor ...`: BEM solves, lookup tables and validation against measured
//! UIUC propeller data.

use crate::args::{finite_f64, int_in, non_negative_f64, positive_f64};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use flyby_rotor::measured::{self, Sweep};
use flyby_rotor::{
    Airfoil, AnalyticAirfoil, BladeGeometry, Extension, LowReynolds, Polar, RotationalAugmentation, Rotor,
    RotorTable, SolverOptions, TableSpec,
};

use crate::plot::{self, Panel, Series};

#[derive(Subcommand)]
pub enum RotorCommand {
    /// Solve one operating point (thrust, torque, power, CT, CP, efficiency)
    Solve(SolveArgs),
    /// Build, save, load and check a thrust/torque lookup table
    Table(TableArgs),
    /// Compare the model with measured UIUC static and advance-ratio data
    Validate(ValidateArgs),
}

/// Which rotor: a UIUC geometry file (default: the bundled APC 10x4.7 SF) and an airfoil.
#[derive(Args, Clone)]
pub struct RotorArgs {
    /// UIUC geometry file (r/R c/R beta); default: the bundled APC 10x4.7 SF
    #[arg(long)]
    pub geometry: Option<PathBuf>,
    /// Propeller diameter in inches (default: from the geometry file name, e.g. 10x4.7 -> 10)
    #[arg(long, allow_negative_numbers = true, value_parser = positive_f64)]
    pub diameter_in: Option<f64>,
    /// Number of blades
    #[arg(long, default_value_t = 2, allow_negative_numbers = true)]
    pub blades: i64,
    /// Airfoil: a built-in section (e63, naca4412, clarky, analytic) or polar files
    /// (XFOIL/airfoiltools or CCBlade .dat), one per Reynolds number; repeatable
    #[arg(long = "airfoil")]
    pub airfoil: Vec<String>,
    /// Do not extend polars past their data: a solve needing other angles is an error
    #[arg(long)]
    pub no_extrapolate: bool,
    /// Number of blade elements, 1..=10000
    #[arg(long, default_value_t = SolverOptions::default().elements, allow_negative_numbers = true,
          value_parser = |s: &str| int_in(s, 1, 10_000).map(|v| v as usize))]
    pub elements: usize,
    /// Rotational augmentation (stall delay) of the inboard sections: none, snel, du-selig
    #[arg(long, value_enum, default_value_t = AugmentationArg::None)]
    pub rotation_correction: AugmentationArg,
    /// Reynolds numbers below the lowest polar: laminar-drag (cd ~ Re^-0.5) or nearest
    #[arg(long, value_enum, default_value_t = LowReArg::LaminarDrag)]
    pub low_re: LowReArg,
    /// Switch off the Prandtl-Glauert correction of the section lift
    #[arg(long)]
    pub no_mach_correction: bool,
}

/// `--rotation-correction` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum AugmentationArg {
    None,
    Snel,
    DuSelig,
}

/// `--low-re` values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LowReArg {
    Nearest,
    LaminarDrag,
}

impl RotorArgs {
    pub fn build(&self) -> anyhow::Result<Rotor> {
        if self.blades <= 0 {
            bail!("--blades {}: blade count must be a positive integer", self.blades);
        }
        let blades = u32::try_from(self.blades).context("--blades: too large")?;
        let stations = match &self.geometry {
            Some(p) => {
                let text = flyby_rotor::read_text(p)?;
                flyby_rotor::parse_uiuc_geometry(&text, &p.display().to_string())?
            }
            None => flyby_rotor::parse_uiuc_geometry(
                flyby_rotor::APC_10X4_7_GEOMETRY,
                "<built-in>/apcsf_10x4.7_geom.txt",
            )?,
        };
        let d_in = match (self.diameter_in, &self.geometry) {
            (Some(d), _) => d,
            (None, None) => 10.0,
            (None, Some(p)) => measured::diameter_in_from_file_name(p).with_context(|| {
                format!(
                    "{}: no diameter in the file name (like 10x4.7); give --diameter-in",
                    p.display()
                )
            })?,
        };
        let geometry = BladeGeometry::new(stations, d_in * 0.0254 / 2.0, blades)?;
        let airfoil = self.airfoil()?;
        let options = SolverOptions {
            elements: self.elements,
            augmentation: match self.rotation_correction {
                AugmentationArg::None => RotationalAugmentation::None,
                AugmentationArg::Snel => RotationalAugmentation::Snel,
                AugmentationArg::DuSelig => RotationalAugmentation::DuSelig,
            },
            low_reynolds: match self.low_re {
                LowReArg::Nearest => LowReynolds::Nearest,
                LowReArg::LaminarDrag => LowReynolds::LaminarDrag,
            },
            mach_correction: !self.no_mach_correction,
            ..SolverOptions::default()
        };
        Ok(Rotor::new(geometry, airfoil, options)?)
    }

    fn airfoil(&self) -> anyhow::Result<Airfoil> {
        let ext = if self.no_extrapolate {
            Extension::None
        } else {
            Extension::Viterna
        };
        match self.airfoil.as_slice() {
            [] => Ok(Airfoil::builtin(flyby_rotor::DEFAULT_AIRFOIL)?),
            [one] if one == "analytic" => Ok(Airfoil::analytic(&AnalyticAirfoil::default())?),
            [one] if ["e63", "naca4412", "clarky"].contains(&one.as_str()) => Ok(Airfoil::builtin(one)?),
            files => {
                let polars = files
                    .iter()
                    .map(|f| Polar::from_file(Path::new(f)))
                    .collect::<Result<Vec<_>, _>>()?;
                let name = Path::new(&files[0])
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                Ok(Airfoil::from_polars(&name, &polars, ext)?)
            }
        }
    }
}

#[derive(Args)]
pub struct SolveArgs {
    #[command(flatten)]
    pub rotor: RotorArgs,
    /// Axial inflow, m/s (positive = climb)
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = finite_f64)]
    pub v: f64,
    /// Rotor speed, RPM (finite, >= 0)
    #[arg(long, conflicts_with = "omega", allow_negative_numbers = true, value_parser = non_negative_f64)]
    pub rpm: Option<f64>,
    /// Rotor speed, rad/s (finite, >= 0)
    #[arg(long, allow_negative_numbers = true, value_parser = non_negative_f64)]
    pub omega: Option<f64>,
    /// Air density, kg/m^3 (finite, > 0)
    #[arg(long, default_value_t = flyby_rotor::RHO_SEA_LEVEL, allow_negative_numbers = true,
          value_parser = positive_f64)]
    pub rho: f64,
    /// Also print the per-element loads
    #[arg(long)]
    pub elements_out: bool,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct TableArgs {
    #[command(flatten)]
    pub rotor: RotorArgs,
    /// Load this table (checked against the rotor's geometry hash) instead of building one
    #[arg(long)]
    pub load: Option<PathBuf>,
    /// Save the table here (written to a temporary file, then renamed)
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Measure the table against full solves at random off-grid points
    #[arg(long)]
    pub check: bool,
    /// Number of random points for --check, 1..=1000000
    #[arg(long, default_value_t = 2000, allow_negative_numbers = true,
          value_parser = |s: &str| int_in(s, 1, 1_000_000).map(|v| v as usize))]
    pub points: usize,
    /// Seed of the random points (an integer >= 0)
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 0, u64::MAX))]
    pub seed: u64,
    /// Grid: number of cells along omega (default 128), 1..=100000; the grid may have at most
    /// 1000000 nodes
    #[arg(long, allow_negative_numbers = true, value_parser = |s: &str| int_in(s, 1, 100_000).map(|v| v as usize))]
    pub omega_cells: Option<usize>,
    /// Grid: V step outside the fine segment, m/s (default 0.5; finite, > 0)
    #[arg(long, allow_negative_numbers = true, value_parser = positive_f64)]
    pub dv_coarse: Option<f64>,
    /// Grid: V step within the fine segment around V = 0, m/s (default 0.125; finite, > 0)
    #[arg(long, allow_negative_numbers = true, value_parser = positive_f64)]
    pub dv_fine: Option<f64>,
    /// Restrict --check to inflows from this V (m/s, finite)
    #[arg(long, allow_negative_numbers = true, value_parser = finite_f64)]
    pub check_v_min: Option<f64>,
    /// Restrict --check to inflows up to this V (m/s, finite)
    #[arg(long, allow_negative_numbers = true, value_parser = finite_f64)]
    pub check_v_max: Option<f64>,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct ValidateArgs {
    #[command(flatten)]
    pub rotor: RotorArgs,
    /// UIUC static file (RPM CT CP)
    #[arg(long = "static")]
    pub static_file: PathBuf,
    /// UIUC advance-ratio sweep file (J CT CP eta; RPM from the name); repeatable
    #[arg(long = "sweep")]
    pub sweeps: Vec<PathBuf>,
    /// Print one JSON object
    #[arg(long)]
    pub json: bool,
    /// Draw CT and CP vs RPM (static) and vs J (sweeps); SVG or PNG by extension
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

pub fn run(command: RotorCommand) -> anyhow::Result<()> {
    match command {
        RotorCommand::Solve(a) => solve(a),
        RotorCommand::Table(a) => table(a),
        RotorCommand::Validate(a) => validate(a),
    }
}

fn solve(a: SolveArgs) -> anyhow::Result<()> {
    let rotor = a.rotor.build()?;
    let omega = match (a.rpm, a.omega) {
        (Some(r), _) => r * std::f64::consts::PI / 30.0,
        (None, Some(w)) => w,
        (None, None) => bail!("give --rpm or --omega"),
    };
    let (perf, loads) = rotor.solve_with_elements(a.v, omega, a.rho).context("solving")?;
    if a.json {
        let mut v = serde_json::to_value(&perf)?;
        if a.elements_out {
            v["elements"] = serde_json::to_value(&loads)?;
        }
        println!("{}", serde_json::to_string(&v)?);
        return Ok(());
    }
    println!(
        "V = {:.3} m/s, omega = {:.2} rad/s ({:.0} RPM), rho = {:.4} kg/m^3",
        perf.v_axial,
        perf.omega,
        perf.omega * 30.0 / std::f64::consts::PI,
        perf.rho
    );
    println!(
        "thrust {:.4} N  torque {:.5} N m  power {:.3} W  CT {:.5}  CP {:.5}  J {:.4}  eta {:.4}",
        perf.thrust_n, perf.torque_nm, perf.power_w, perf.ct, perf.cp, perf.j, perf.efficiency
    );
    if a.elements_out {
        println!(
            "{:>8} {:>8} {:>8} {:>8} {:>9} {:>7} {:>7} {:>6} {:>8} {:>9} state",
            "r_m", "phi_deg", "alpha", "W_ms", "Re", "cl", "cd", "F", "vi_ms", "dT/dr"
        );
        for l in &loads {
            println!(
                "{:8.4} {:8.3} {:8.3} {:8.2} {:9.0} {:7.3} {:7.4} {:6.3} {:8.3} {:9.3} {:?}",
                l.r_m,
                l.phi_deg,
                l.alpha_deg,
                l.w_ms,
                l.reynolds,
                l.cl,
                l.cd,
                l.loss_factor,
                l.v_induced_ms,
                l.thrust_per_m,
                l.state
            );
        }
    }
    Ok(())
}

fn table(a: TableArgs) -> anyhow::Result<()> {
    let rotor = a.rotor.build()?;
    let t0 = std::time::Instant::now();
    let table = match &a.load {
        Some(p) => RotorTable::load(p, Some(&rotor)).with_context(|| format!("loading {}", p.display()))?,
        None => {
            let d = TableSpec::for_rotor(&rotor);
            let spec = TableSpec {
                omega_cells: a.omega_cells.unwrap_or(d.omega_cells),
                dv_coarse: a.dv_coarse.unwrap_or(d.dv_coarse),
                dv_fine: a.dv_fine.unwrap_or(d.dv_fine),
                ..d
            };
            // TableSpec::validate (inside build) refuses an oversized grid before allocating
            RotorTable::build(&rotor, &spec).context("building the table")?
        }
    };
    let build_s = t0.elapsed().as_secs_f64();
    if let Some(out) = &a.out {
        table
            .save(out)
            .with_context(|| format!("saving {}", out.display()))?;
    }
    let report = if a.check {
        let pb = indicatif::ProgressBar::new_spinner();
        pb.set_message(format!("checking {} random points against full solves", a.points));
        pb.enable_steady_tick(std::time::Duration::from_millis(200));
        let (lo, hi) = table.v_range();
        let range = (
            a.check_v_min.unwrap_or(lo as f64),
            a.check_v_max.unwrap_or(hi as f64),
        );
        if range.0 >= range.1 {
            bail!(
                "--check-v-min {} must be below --check-v-max {} (the table covers {lo}..{hi} m/s)",
                range.0,
                range.1
            );
        }
        let r = table
            .check_accuracy_in(&rotor, a.points, a.seed, range)
            .context("checking the table")?;
        pb.finish_and_clear();
        Some(r)
    } else {
        None
    };
    let spec = table.spec();
    if a.json {
        let v = serde_json::json!({
            "geometry_hash": table.geometry_hash(),
            "v_range": [spec.v_min, spec.v_max],
            "omega_max": spec.omega_max,
            "nodes": spec.v_nodes()?.len() * (spec.omega_cells + 1),
            "seconds": build_s,
            "accuracy": report,
        });
        println!("{}", serde_json::to_string(&v)?);
        return Ok(());
    }
    println!(
        "table: V {:.2}..{:.2} m/s ({} rows, {} m/s fine within {:.2}..{:.2}), omega 0..{:.1} rad/s ({} cols), {} in {:.2} s",
        spec.v_min,
        spec.v_max,
        spec.v_nodes()?.len(),
        spec.dv_fine,
        spec.v_fine_lo,
        spec.v_fine_hi,
        spec.omega_max,
        spec.omega_cells + 1,
        if a.load.is_some() { "loaded" } else { "built" },
        build_s
    );
    println!("geometry hash {}", table.geometry_hash());
    if let Some(out) = &a.out {
        println!("saved {}", out.display());
    }
    if let Some(r) = report {
        println!(
            "accuracy on {} random points ({} with |T| > {:.3} N, {} with |Q| above 5 % of max):",
            r.points, r.counted, r.thrust_threshold_n, r.torque_counted
        );
        println!(
            "  thrust: max rel err {:.4} %, mean {:.4} %, R^2 {:.7} (worst at V = {:.3} m/s, omega = {:.1} rad/s)",
            100.0 * r.thrust_max_rel_err,
            100.0 * r.thrust_mean_rel_err,
            r.thrust_r2,
            r.worst_v,
            r.worst_omega
        );
        println!(
            "  torque: max rel err {:.4} %, mean {:.4} %, R^2 {:.7}",
            100.0 * r.torque_max_rel_err,
            100.0 * r.torque_mean_rel_err,
            r.torque_r2
        );
        println!(
            "  where the exact solution is continuous: thrust max {:.4} % (at V = {:.3} m/s, omega = {:.1} rad/s), torque max {:.4} %",
            100.0 * r.thrust_max_rel_err_smooth,
            r.worst_smooth_v,
            r.worst_smooth_omega,
            100.0 * r.torque_max_rel_err_smooth
        );
        if let Some(v_top) = r.jump_v_max {
            println!(
                "  {} points lie in cells where the BEM solution itself jumps (an element switching between two roots), all at V <= {:.2} m/s: largest jump {:.2} % of |T| or |Q|",
                r.jump_points,
                v_top,
                100.0 * r.max_solver_jump_rel
            );
        }
    }
    Ok(())
}

fn prop_name(p: &Path) -> String {
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // `apcsf_10x4.7__uiuc-geometry__...` or `apcsf_10x4.7_geom.txt`
    let first = name.split("__").next().unwrap_or(&name);
    first
        .trim_end_matches(".txt")
        .trim_end_matches("_geom")
        .to_string()
}

fn validate(a: ValidateArgs) -> anyhow::Result<()> {
    let rotor = a.rotor.build()?;
    let stat = measured::read_static(&a.static_file)?;
    let sweeps: Vec<Sweep> = a
        .sweeps
        .iter()
        .map(|p| measured::read_sweep(p))
        .collect::<Result<_, _>>()?;
    // Without --geometry the model is the bundled APC 10x4.7 SF.
    let prop = a
        .rotor
        .geometry
        .as_deref()
        .map_or_else(|| "apcsf_10x4.7".to_string(), prop_name);
    let report = measured::validate(&rotor, &prop, &stat, &sweeps).context("running the model")?;
    if let Some(path) = &a.plot {
        draw(path, &report).with_context(|| format!("plotting {}", path.display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let pct = |p: f64, m: f64| 100.0 * (p - m) / m;
    println!(
        "{}: R = {:.4} m, {} blades, airfoil {}, {} elements",
        prop,
        rotor.radius(),
        rotor.blades(),
        rotor.airfoil().name(),
        rotor.options().elements
    );
    println!("static");
    println!(
        "{:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "RPM", "CT_meas", "CT_pred", "CT_err%", "CP_meas", "CP_pred", "CP_err%"
    );
    for s in &report.static_points {
        println!(
            "{:7.0} {:8.4} {:8.4} {:+8.2} {:8.4} {:8.4} {:+8.2}",
            s.rpm,
            s.ct_measured,
            s.ct_predicted,
            pct(s.ct_predicted, s.ct_measured),
            s.cp_measured,
            s.cp_predicted,
            pct(s.cp_predicted, s.cp_measured)
        );
    }
    for (sw, data) in report.sweeps.iter().zip(&sweeps) {
        println!("sweep at {:.0} RPM", sw.rpm);
        println!(
            "{:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "J", "CT_meas", "CT_pred", "CT_err", "CT_err%", "CP_meas", "CP_pred", "CP_err%"
        );
        for p in &sw.points {
            println!(
                "{:6.3} {:8.4} {:8.4} {:+8.4} {:+8.1} {:8.4} {:8.4} {:+8.1}",
                p.j,
                p.ct_measured,
                p.ct_predicted,
                p.ct_predicted - p.ct_measured,
                pct(p.ct_predicted, p.ct_measured),
                p.cp_measured,
                p.cp_predicted,
                pct(p.cp_predicted, p.cp_measured)
            );
        }
        let jm = measured::measured_zero_thrust_j(&data.points);
        let jp = measured::predicted_zero_thrust_j(&rotor, sw.rpm)?;
        match (jm, jp) {
            (Some(m), Some(p)) => println!(
                "zero-thrust J: measured {m:.3}, predicted {p:.3} (diff {:+.3})",
                p - m
            ),
            (None, Some(p)) => println!("zero-thrust J: predicted {p:.3} (not reached in the measurement)"),
            (Some(m), None) => println!("zero-thrust J: measured {m:.3}, predicted none in J <= 2"),
            (None, None) => {}
        }
    }
    Ok(())
}

fn draw(path: &Path, r: &measured::ValidationReport) -> anyhow::Result<()> {
    let mut ct_s = Panel::new(format!("{}: static CT", r.prop), "RPM", "CT");
    let mut cp_s = Panel::new(format!("{}: static CP", r.prop), "RPM", "CP");
    let pts = |f: &dyn Fn(&measured::StaticComparison) -> (f64, f64)| r.static_points.iter().map(f).collect();
    ct_s.push(Series::markers("measured", pts(&|s| (s.rpm, s.ct_measured)), 0));
    ct_s.push(Series::line("predicted", pts(&|s| (s.rpm, s.ct_predicted)), 0));
    cp_s.push(Series::markers("measured", pts(&|s| (s.rpm, s.cp_measured)), 1));
    cp_s.push(Series::line("predicted", pts(&|s| (s.rpm, s.cp_predicted)), 1));
    let mut panels = vec![ct_s, cp_s];
    if !r.sweeps.is_empty() {
        let mut ct_j = Panel::new(format!("{}: CT vs J", r.prop), "J", "CT");
        let mut cp_j = Panel::new(format!("{}: CP vs J", r.prop), "J", "CP");
        for (i, s) in r.sweeps.iter().enumerate() {
            let m = |f: &dyn Fn(&measured::SweepComparison) -> (f64, f64)| s.points.iter().map(f).collect();
            ct_j.push(Series::markers(
                format!("{:.0} RPM meas.", s.rpm),
                m(&|p| (p.j, p.ct_measured)),
                i,
            ));
            ct_j.push(Series::line(
                format!("{:.0} RPM BEM", s.rpm),
                m(&|p| (p.j, p.ct_predicted)),
                i,
            ));
            cp_j.push(Series::markers(
                format!("{:.0} RPM meas.", s.rpm),
                m(&|p| (p.j, p.cp_measured)),
                i,
            ));
            cp_j.push(Series::line(
                format!("{:.0} RPM BEM", s.rpm),
                m(&|p| (p.j, p.cp_predicted)),
                i,
            ));
        }
        panels.push(ct_j);
        panels.push(cp_j);
    }
    // Draw beside the target, then rename: a failed plot leaves no partial file.
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("svg");
    let tmp = path.with_extension(format!("partial-{}.{ext}", std::process::id()));
    let res = plot::draw(&tmp, &panels, 2).and_then(|()| {
        std::fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
    });
    if res.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    res
}
