//! `flyby vehicle ...`

use anyhow::Context;
use clap::Subcommand;
use flyby_sim::{Feasibility, FeasibilityLimits, Vehicle, VehicleSpec};

use crate::output::Failure;

/// `vehicle show`'s exit status for a vehicle that breaks a limit (its numbers still printed).
pub const EXIT_INFEASIBLE: u8 = 3;

#[derive(Subcommand)]
pub enum VehicleCommand {
    /// Derived quantities of a vehicle: mass, inertia, rotor limits, hover trim, T/W
    ///
    /// A vehicle that breaks a limit (rotors overlap, tip Mach, thrust-to-weight, motor
    /// current) is still shown, with each broken limit marked (`violations` in --json), and the
    /// command exits with status 3. Other errors (an unreadable or invalid file) exit with 1.
    Show(ShowArgs),
}

#[derive(clap::Args)]
pub struct ShowArgs {
    /// Vehicle TOML file (configs/vehicles/*.toml), or a bundled preset: `quad450` (= `default`), `crazyflie`
    pub file: String,
    /// Print one JSON object to stdout
    #[arg(long)]
    pub json: bool,
}

/// Loads a vehicle file, or a bundled preset by name ([`Vehicle::load`]).
pub fn load_vehicle(file: &str) -> anyhow::Result<Vehicle> {
    Vehicle::load(file).with_context(|| format!("loading vehicle {file}"))
}

pub fn run(command: VehicleCommand) -> anyhow::Result<()> {
    match command {
        VehicleCommand::Show(a) => show(a),
    }
}

fn show(args: ShowArgs) -> anyhow::Result<()> {
    let v = match Vehicle::load(&args.file) {
        Ok(v) => v,
        Err(e) => {
            // A valid design that breaks a limit: its numbers, the limits marked.
            if let Some((spec, f)) = infeasible(&args.file) {
                return show_infeasible(&args, &spec, &f);
            }
            return Err(anyhow::Error::new(e).context(format!("loading vehicle {}", args.file)));
        }
    };
    let d = &v.derived;
    let m = &v.mass;
    let rpm = |w: f64| w * 60.0 / std::f64::consts::TAU;
    if args.json {
        let j = serde_json::json!({
            "name": v.spec.name,
            "origin": v.origin,
            "layout": v.spec.layout,
            "arm_length_m": v.spec.arm_length_m,
            "rotor_radius_m": v.rotor().radius(),
            "blades": v.rotor().blades(),
            "mass_kg": m.total_kg,
            "inertia_kg_m2": m.inertia_kg_m2,
            "mass_breakdown_kg": {
                "central": m.central_kg,
                "arm_each": m.arm_kg,
                "motor_each": m.motor_kg,
                "rotor_each": m.rotor_kg,
            },
            "max_thrust_per_rotor_n": d.max_thrust_per_rotor_n,
            "torque_to_thrust_m": d.torque_to_thrust_m,
            "hover_omega_rad_s": d.hover_omega_rad_s,
            "hover_rpm": rpm(d.hover_omega_rad_s),
            "hover_thrust_per_rotor_n": d.hover_thrust_per_rotor_n,
            "hover_power_w": d.hover_power_w,
            "thrust_to_weight": d.thrust_to_weight,
            "torque_max_xy_nm": d.torque_max_xy_nm,
            "torque_max_z_nm": d.torque_max_z_nm,
            "motor_max_speed_rad_s": d.loaded_max_speed_rad_s,
            "motor_time_constant_s": v.spec.motor.time_constant_s,
            "table_omega_max_rad_s": d.table_omega_max_rad_s,
            "loaded_max_speed_rad_s": d.loaded_max_speed_rad_s,
            "tip_mach": d.tip_mach,
            "hover_electrical_power_w": d.hover_electrical_power_w,
            "hover_current_a": d.hover_current_a,
            "hover_endurance_min": d.hover_endurance_min,
            "full_throttle_current_a": d.full_throttle_current_a,
            "motor": v.motor(),
            "battery": v.battery(),
            "margins": d.feasibility.margins,
            "violations": [],
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!("vehicle {} ({})", v.spec.name, v.origin);
    println!(
        "  layout                {:?}, arm {:.4} m",
        v.spec.layout, v.spec.arm_length_m
    );
    println!(
        "  rotor                 radius {:.4} m, {} blades",
        v.rotor().radius(),
        v.rotor().blades()
    );
    println!(
        "  mass                  {:.4} kg (central {:.4}, arm {:.4} x4, motor {:.4} x4, rotor {:.4} x4)",
        m.total_kg, m.central_kg, m.arm_kg, m.motor_kg, m.rotor_kg
    );
    let i = m.inertia_kg_m2;
    println!(
        "  inertia               Ixx {:.4e}  Iyy {:.4e}  Izz {:.4e} kg m^2",
        i[0], i[1], i[2]
    );
    match (v.motor(), v.battery()) {
        (Some(mo), Some(b)) => {
            println!(
                "  motor                 {} ({:.0} KV, {:.3} ohm, i0 {:.2} A, max {:.1} A, {:.3} kg)",
                mo.name,
                mo.kv_rpm_per_v,
                mo.resistance_ohm,
                mo.no_load_current_a,
                mo.max_current_a,
                mo.mass_kg
            );
            println!(
                "  battery               {} ({}S {:.0} mAh, {:.3} ohm, {:.3} kg)",
                b.name, b.cells, b.capacity_mah, b.internal_resistance_ohm, b.mass_kg
            );
        }
        _ => println!("  motor                 fixed top speed (no electrical model)"),
    }
    println!(
        "  max thrust per rotor  {:.3} N at {:.0} rad/s ({:.0} rpm, tip Mach {:.3})",
        d.max_thrust_per_rotor_n,
        d.loaded_max_speed_rad_s,
        rpm(d.loaded_max_speed_rad_s),
        d.tip_mach
    );
    if let Some(i) = d.full_throttle_current_a {
        println!("  full throttle         {i:.2} A per motor");
    }
    println!("  thrust-to-weight      {:.3}", d.thrust_to_weight);
    println!("  torque-to-thrust      {:.5} m", d.torque_to_thrust_m);
    println!(
        "  hover                 {:.1} rad/s ({:.0} rpm), {:.3} N per rotor, {:.1} W total shaft power",
        d.hover_omega_rad_s,
        rpm(d.hover_omega_rad_s),
        d.hover_thrust_per_rotor_n,
        d.hover_power_w
    );
    if let (Some(p), Some(i), Some(t)) = (
        d.hover_electrical_power_w,
        d.hover_current_a,
        d.hover_endurance_min,
    ) {
        println!("  hover electrical      {p:.1} W from the battery ({i:.2} A), endurance {t:.1} min");
    }
    println!(
        "  torque limits         roll/pitch {:.4} N m, yaw {:.5} N m",
        d.torque_max_xy_nm, d.torque_max_z_nm
    );
    Ok(())
}

/// The spec and its feasibility when `file` (as [`Vehicle::load`] reads it) is a valid design
/// with at least one positive margin; `None` otherwise (the load error stands).
fn infeasible(file: &str) -> Option<(VehicleSpec, Feasibility)> {
    let is_preset = flyby_sim::PRESETS.iter().any(|(n, _)| *n == file);
    let p = std::path::Path::new(file);
    let spec = if !is_preset
        && (file.ends_with(".toml") || file.contains(std::path::MAIN_SEPARATOR) || p.is_file())
    {
        let text = std::fs::read_to_string(p).ok()?;
        VehicleSpec::from_toml_str(&text, file).ok()?
    } else {
        VehicleSpec::preset(file).ok()?
    };
    let f = flyby_sim::feasibility(&spec, &FeasibilityLimits::vehicle()).ok()?;
    (!f.margins.feasible()).then_some((spec, f))
}

/// One broken limit: which, the vehicle's value, the bound it breaks.
#[derive(serde::Serialize)]
struct Violation {
    limit: &'static str,
    /// What is compared, in words, with its unit.
    quantity: &'static str,
    value: f64,
    /// `min` or `max`.
    kind: &'static str,
    bound: f64,
    /// The constraint margin, `required / available - 1` (> 0: broken).
    margin: f64,
}

/// The broken limits, in the order of `Margins::NAMES`.
fn violations(f: &Feasibility) -> Vec<Violation> {
    let lim = FeasibilityLimits::vehicle();
    let g = &f.margins;
    let mut out = Vec::new();
    if g.rotor_clearance > 0.0 {
        out.push(Violation {
            limit: "rotor_clearance",
            quantity: "distance between neighbouring rotor hubs, m",
            value: f.hub_distance_m,
            kind: "min",
            bound: 2.0 * f.rotor_radius_m * (1.0 + lim.rotor_clearance_min),
            margin: g.rotor_clearance,
        });
    }
    if g.tip_mach > 0.0 {
        out.push(Violation {
            limit: "tip_mach",
            quantity: "tip Mach number at the top speed",
            value: f.tip_mach,
            kind: "max",
            bound: lim.tip_mach_max,
            margin: g.tip_mach,
        });
    }
    if g.thrust_to_weight > 0.0 {
        out.push(Violation {
            limit: "thrust_to_weight",
            quantity: "thrust-to-weight at the top speed",
            value: f.thrust_to_weight,
            kind: "min",
            bound: lim.thrust_to_weight_min,
            margin: g.thrust_to_weight,
        });
    }
    if g.motor_current > 0.0 {
        out.push(Violation {
            limit: "motor_current",
            quantity: "full-throttle current per motor, A",
            value: f.full_throttle_current_a.unwrap_or(f64::NAN),
            kind: "max",
            bound: f.max_current_a.unwrap_or(f64::NAN),
            margin: g.motor_current,
        });
    }
    out
}

fn show_infeasible(args: &ShowArgs, spec: &VehicleSpec, f: &Feasibility) -> anyhow::Result<()> {
    let v = violations(f);
    let rpm = |w: f64| w * 60.0 / std::f64::consts::TAU;
    if args.json {
        let j = serde_json::json!({
            "name": spec.name,
            "origin": args.file,
            "layout": spec.layout,
            "arm_length_m": spec.arm_length_m,
            "rotor_radius_m": f.rotor_radius_m,
            "blades": f.blades,
            "mass_kg": f.mass_kg,
            "span_m": f.span_m,
            "hub_distance_m": f.hub_distance_m,
            "max_thrust_per_rotor_n": f.max_thrust_per_rotor_n,
            "hover_omega_rad_s": f.hover_omega_rad_s,
            "hover_rpm": rpm(f.hover_omega_rad_s),
            "hover_power_w": f.hover_shaft_power_w,
            "thrust_to_weight": f.thrust_to_weight,
            "loaded_max_speed_rad_s": f.loaded_max_speed_rad_s,
            "tip_mach": f.tip_mach,
            "hover_electrical_power_w": f.hover_electrical_power_w,
            "hover_current_a": f.hover_current_a,
            "hover_endurance_min": f.hover_endurance_min,
            "full_throttle_current_a": f.full_throttle_current_a,
            "max_current_a": f.max_current_a,
            "margins": f.margins,
            "violations": v,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        let broken = |limit: &str| {
            v.iter().find(|x| x.limit == limit).map_or(String::new(), |x| {
                format!(
                    "   <-- BREAKS {}: {} {:.4} vs {} {:.4}",
                    x.limit, x.quantity, x.value, x.kind, x.bound
                )
            })
        };
        println!(
            "vehicle {} ({}): breaks {} limit(s)",
            spec.name,
            args.file,
            v.len()
        );
        println!(
            "  layout                {:?}, arm {:.4} m, hubs {:.4} m apart{}",
            spec.layout,
            spec.arm_length_m,
            f.hub_distance_m,
            broken("rotor_clearance")
        );
        println!(
            "  rotor                 radius {:.4} m, {} blades",
            f.rotor_radius_m, f.blades
        );
        println!("  mass                  {:.4} kg", f.mass_kg);
        println!(
            "  max thrust per rotor  {:.3} N at {:.0} rad/s ({:.0} rpm)",
            f.max_thrust_per_rotor_n,
            f.loaded_max_speed_rad_s,
            rpm(f.loaded_max_speed_rad_s)
        );
        println!("  tip Mach              {:.3}{}", f.tip_mach, broken("tip_mach"));
        if let (Some(i), Some(max)) = (f.full_throttle_current_a, f.max_current_a) {
            println!(
                "  full throttle         {i:.2} A per motor (limit {max:.2} A){}",
                broken("motor_current")
            );
        }
        println!(
            "  thrust-to-weight      {:.3}{}",
            f.thrust_to_weight,
            broken("thrust_to_weight")
        );
        println!(
            "  hover                 {:.1} rad/s ({:.0} rpm), {:.1} W total shaft power",
            f.hover_omega_rad_s,
            rpm(f.hover_omega_rad_s),
            f.hover_shaft_power_w
        );
        if let (Some(p), Some(i), Some(t)) = (
            f.hover_electrical_power_w,
            f.hover_current_a,
            f.hover_endurance_min,
        ) {
            println!("  hover electrical      {p:.1} W from the battery ({i:.2} A), endurance {t:.1} min");
        }
    }
    let names: Vec<&str> = v.iter().map(|x| x.limit).collect();
    Err(Failure {
        code: EXIT_INFEASIBLE,
        message: format!(
            "vehicle {} breaks {} limit(s): {}",
            args.file,
            v.len(),
            names.join(", ")
        ),
    }
    .into())
}
