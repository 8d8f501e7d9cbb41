//! `flyby vehicle ...`

use anyhow::Context;
use clap::Subcommand;
use flyby_sim::Vehicle;

#[derive(Subcommand)]
pub enum VehicleCommand {
    /// Derived quantities of a vehicle: mass, inertia, rotor limits, hover trim, T/W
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
    let v = load_vehicle(&args.file)?;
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
