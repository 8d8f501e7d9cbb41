//! Effect of each optional model correction on the UIUC validation of both
//! measured propellers (APC 10x4.7 SF, DA4002 5x3.75): the table in
//! BENCHMARKS.md ("Rotor", model corrections). Reads `../shared/data` beside
//! the checkout, else the repo's `tests/data`. Run: `cargo run --release -p flyby-rotor --example model_study`.

use std::path::PathBuf;

use flyby_rotor::measured::{self, Sweep};
use flyby_rotor::{
    Airfoil, BladeGeometry, LowReynolds, RotationalAugmentation, Rotor, SolverOptions, parse_uiuc_geometry,
};

/// The reference data: `../shared/data` beside the checkout when it is there (CI), else the
/// copy in the repo's `tests/data` (a fresh clone).
fn data_root() -> PathBuf {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if shared.is_dir() {
        shared
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data")
    }
}

fn props_dir() -> PathBuf {
    data_root().join("props")
}

fn files(prefix: &str, contains: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(props_dir())
        .expect("reference data: props/")
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy().into_owned();
            n.starts_with(prefix) && n.contains(contains)
        })
        .collect();
    v.sort();
    v
}

struct Prop {
    name: &'static str,
    radius: f64,
    stations: Vec<flyby_rotor::Station>,
    stat: Vec<measured::StaticPoint>,
    sweeps: Vec<Sweep>,
}

fn load(name: &'static str, radius: f64) -> Prop {
    let g = &files(name, "geometry")[0];
    let text = std::fs::read_to_string(g).unwrap();
    Prop {
        name,
        radius,
        stations: parse_uiuc_geometry(&text, "geom").unwrap(),
        stat: measured::read_static(&files(name, "static")[0]).unwrap(),
        sweeps: files(name, "Jsweep")
            .iter()
            .map(|p| measured::read_sweep(p).unwrap())
            .collect(),
    }
}

fn main() {
    if std::env::var("PITCH_SENSITIVITY").is_ok() {
        pitch_sensitivity();
        return;
    }
    let props = [load("apcsf_10x4.7", 0.127), load("da4002_5x3.75", 0.0635)];
    // The model before the corrections: nearest polar below its Re, no Mach correction.
    let base = SolverOptions {
        low_reynolds: LowReynolds::Nearest,
        mach_correction: false,
        ..SolverOptions::default()
    };
    let configs: Vec<(&str, SolverOptions)> = vec![
        ("baseline", base),
        (
            "du-selig",
            SolverOptions {
                augmentation: RotationalAugmentation::DuSelig,
                ..base
            },
        ),
        (
            "snel",
            SolverOptions {
                augmentation: RotationalAugmentation::Snel,
                ..base
            },
        ),
        (
            "laminar-drag",
            SolverOptions {
                low_reynolds: LowReynolds::LaminarDrag,
                ..base
            },
        ),
        (
            "mach",
            SolverOptions {
                mach_correction: true,
                ..base
            },
        ),
        (
            "du-selig+laminar+mach",
            SolverOptions {
                augmentation: RotationalAugmentation::DuSelig,
                low_reynolds: LowReynolds::LaminarDrag,
                mach_correction: true,
                ..base
            },
        ),
        (
            "snel+laminar+mach",
            SolverOptions {
                augmentation: RotationalAugmentation::Snel,
                low_reynolds: LowReynolds::LaminarDrag,
                mach_correction: true,
                ..base
            },
        ),
        (
            "laminar+mach (new default)",
            SolverOptions {
                low_reynolds: LowReynolds::LaminarDrag,
                mach_correction: true,
                ..base
            },
        ),
        (
            "default, 80 elements",
            SolverOptions {
                elements: 80,
                ..SolverOptions::default()
            },
        ),
    ];
    let airfoil = std::env::args().nth(1).unwrap_or_else(|| "e63".into());
    println!(
        "| prop | config | static CT err % (mean abs) | static CP err % (mean abs) | CT growth meas/pred % | sweep max abs dCT (J<=0.5) | sweep rms dCT | zero-thrust J meas / pred (per sweep) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (label, opt) in &configs {
        for p in &props {
            let geom = BladeGeometry::new(p.stations.clone(), p.radius, 2).unwrap();
            let rotor = Rotor::new(geom, Airfoil::builtin(&airfoil).unwrap(), *opt).unwrap();
            let r = measured::validate(&rotor, p.name, &p.stat, &p.sweeps).unwrap();
            let ect: Vec<f64> = r
                .static_points
                .iter()
                .map(|s| 100.0 * (s.ct_predicted / s.ct_measured - 1.0))
                .collect();
            let ecp: Vec<f64> = r
                .static_points
                .iter()
                .map(|s| 100.0 * (s.cp_predicted / s.cp_measured - 1.0))
                .collect();
            let (f, l) = (&r.static_points[0], r.static_points.last().unwrap());
            let gm = 100.0 * (l.ct_measured / f.ct_measured - 1.0);
            let gp = 100.0 * (l.ct_predicted / f.ct_predicted - 1.0);
            let mut maxd: f64 = 0.0;
            let (mut ss, mut n) = (0.0, 0.0);
            for s in &r.sweeps {
                for q in s.points.iter().filter(|q| q.j <= 0.5) {
                    let d = q.ct_predicted - q.ct_measured;
                    maxd = maxd.max(d.abs());
                    ss += d * d;
                    n += 1.0;
                }
            }
            let mut zj = Vec::new();
            for s in &p.sweeps {
                if let Some(jm) = measured::measured_zero_thrust_j(&s.points) {
                    let jp = measured::predicted_zero_thrust_j(&rotor, s.rpm)
                        .unwrap()
                        .unwrap_or(f64::NAN);
                    zj.push(format!("{:.0}: {jm:.3}/{jp:.3}", s.rpm));
                }
            }
            let mm = |v: &[f64]| {
                (
                    v.iter().copied().fold(f64::INFINITY, f64::min),
                    v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                )
            };
            let (a, b) = mm(&ect);
            let (c, d) = mm(&ecp);
            let mabs = |v: &[f64]| v.iter().map(|x| x.abs()).sum::<f64>() / v.len() as f64;
            let (ma, mc) = (mabs(&ect), mabs(&ecp));
            println!(
                "| {} | {label} | {a:+.1}..{b:+.1} ({ma:.1}) | {c:+.1}..{d:+.1} ({mc:.1}) | {gm:+.1} / {gp:+.1} | {maxd:.4} | {:.4} | {} |",
                p.name,
                (ss / n).sqrt(),
                zj.join(", ")
            );
        }
    }
}

/// Diagnostic, not a model setting: how far the APC's section data or twist
/// would have to move (a constant twist offset is equivalent to shifting the
/// zero-lift angle) to reach the measured zero-thrust J and static CT.
fn pitch_sensitivity() {
    let p = load("apcsf_10x4.7", 0.127);
    for d in [0.0, 1.0, 2.0, 3.0, 4.0] {
        let st: Vec<_> = p
            .stations
            .iter()
            .map(|s| flyby_rotor::Station {
                beta_deg: s.beta_deg + d,
                ..*s
            })
            .collect();
        let geom = BladeGeometry::new(st, p.radius, 2).unwrap();
        let rotor = Rotor::new(geom, Airfoil::builtin("e63").unwrap(), SolverOptions::default()).unwrap();
        let r = measured::validate(&rotor, p.name, &p.stat, &p.sweeps).unwrap();
        let e: Vec<f64> = r
            .static_points
            .iter()
            .map(|s| 100.0 * (s.ct_predicted / s.ct_measured - 1.0))
            .collect();
        let ep: Vec<f64> = r
            .static_points
            .iter()
            .map(|s| 100.0 * (s.cp_predicted / s.cp_measured - 1.0))
            .collect();
        let j = measured::predicted_zero_thrust_j(&rotor, 6513.0)
            .unwrap()
            .unwrap_or(f64::NAN);
        println!(
            "twist {d:+.0} deg: static CT err {:+.1}..{:+.1} %, CP err {:+.1}..{:+.1} %, zero-thrust J at 6513 RPM {j:.3} (measured 0.661)",
            e.iter().copied().fold(f64::INFINITY, f64::min),
            e.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ep.iter().copied().fold(f64::INFINITY, f64::min),
            ep.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
    }
}
