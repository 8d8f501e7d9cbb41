//! What study commands print and draw: a study's summary, objectives, the front's plot.

use std::path::Path;

use super::reader::PlotData;
use crate::plot::{self, Panel, Series};

pub(super) fn print_show(s: &flyby_api::StudyShow) {
    use flyby_api::printable;
    println!("study {} `{}`: {}", s.id, printable(&s.name), s.status);
    if let Some(o) = &s.owner {
        println!("  owner: {}", printable(o));
    }
    if let Some(r) = &s.failure_reason {
        println!("  reason: {}", printable(r));
    }
    println!(
        "  generations {}/{}, candidates finished {} (population {}), task {}",
        s.generations_completed, s.generations, s.candidates_evaluated, s.population, s.task
    );
    let counts: Vec<String> = s.candidates.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("  candidates: {}", counts.join(", "));
    if !s.completed_by.is_empty() {
        let by: Vec<String> = s
            .completed_by
            .iter()
            .map(|(w, n)| format!("{n} by {}", printable(w)))
            .collect();
        println!("  results: {}", by.join(", "));
    }
    println!(
        "  training: {} environment steps; inherit {}{}",
        s.env_steps_total,
        s.inherit,
        if s.inherit == "none" {
            String::new()
        } else {
            format!(" ({} candidates start from a relative's policy)", s.inherited)
        }
    );
    if let Some(r) = &s.racing {
        let rungs: Vec<String> = r.rungs.iter().map(|v| format!("{v}")).collect();
        println!(
            "  racing: rungs at {} of the budget, the better {} of each rung trains on",
            rungs.join(", "),
            r.keep
        );
    }
    for f in &s.failure_reasons {
        println!(
            "  {} x failed or infeasible: {}",
            f.candidates,
            printable(&f.reason)
        );
    }
    for g in &s.generation_log {
        println!(
            "  generation {:>3}: {:<9} {} candidates, hypervolume {}",
            g.generation,
            g.status,
            g.candidates,
            g.hypervolume.map_or("-".into(), |h| format!("{h:.6}"))
        );
    }
    for o in &s.objectives {
        println!(
            "  best {} ({}): {}",
            o.name,
            o.direction,
            s.best.get(&o.name).map_or("-".into(), |v| format!("{v:.4}"))
        );
    }
}

pub(super) fn print_candidates(list: &flyby_api::CandidateList) {
    println!(
        "{:>6} {:>4} {:<11} {:>10} {:>12} {:>8}  objectives",
        "id", "gen", "status", "from", "env steps", "fidelity"
    );
    for c in &list.candidates {
        println!(
            "{:>6} {:>4} {:<11} {:>10} {:>12} {:>8}  {}",
            c.id,
            c.generation,
            c.status,
            match (&c.inherited_from, c.job_id) {
                (Some(i), _) => i.candidate.to_string(),
                (None, Some(_)) => "scratch".to_string(),
                (None, None) => "-".to_string(),
            },
            c.env_steps.map_or("-".into(), |s| s.to_string()),
            c.fidelity.map_or("-".into(), |f| format!("{f}")),
            c.objectives.as_ref().map_or_else(
                || c.failure_reason
                    .as_deref()
                    .map_or(String::new(), |r| flyby_api::printable(r).into_owned()),
                fmt_objectives
            )
        );
    }
}

pub(super) fn fmt_objectives(o: &std::collections::BTreeMap<String, f64>) -> String {
    o.iter()
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Units objective names may end in (`_kg`, `_wh`, ...), as written on an axis.
const UNITS: [(&str, &str); 21] = [
    ("kg", "kg"),
    ("g", "g"),
    ("min", "min"),
    ("s", "s"),
    ("ms", "ms"),
    ("h", "h"),
    ("m", "m"),
    ("mm", "mm"),
    ("cm", "cm"),
    ("km", "km"),
    ("mps", "m/s"),
    ("wh", "Wh"),
    ("mah", "mAh"),
    ("w", "W"),
    ("v", "V"),
    ("n", "N"),
    ("j", "J"),
    ("hz", "Hz"),
    ("deg", "deg"),
    ("rad", "rad"),
    ("pct", "%"),
];

/// An objective's name as an axis label: words spaced, the unit suffix (if any) in
/// parentheses: `energy_per_lap_wh` is `energy per lap (Wh)`, `success_rate` is `success rate`.
pub(super) fn axis_label(name: &str) -> String {
    let unit = name.rsplit_once('_').and_then(|(quantity, suffix)| {
        let unit = UNITS.iter().find(|(s, _)| s.eq_ignore_ascii_case(suffix))?.1;
        (!quantity.is_empty()).then_some((quantity, unit))
    });
    match unit {
        Some((quantity, unit)) => format!("{} ({unit})", quantity.replace('_', " ")),
        None => name.replace('_', " "),
    }
}

pub(super) fn plot_front(data: &PlotData, out: &Path) -> anyhow::Result<()> {
    let p = &data.pareto;
    let all = &data.evaluated;
    let names: Vec<&str> = p.objectives.iter().map(|o| o.name.as_str()).collect();
    let mut panels = Vec::new();
    let pairs: Vec<(usize, usize)> = if names.len() == 1 {
        Vec::new()
    } else {
        (0..names.len())
            .flat_map(|i| ((i + 1)..names.len()).map(move |j| (i, j)))
            .collect()
    };
    for (i, j) in pairs {
        let (xl, yl) = (axis_label(names[i]), axis_label(names[j]));
        let mut panel = Panel::new(format!("{yl} vs {xl}"), xl, yl);
        let evaluated: Vec<(f64, f64)> = all
            .iter()
            .filter_map(|o| Some((*o.get(names[i])?, *o.get(names[j])?)))
            .collect();
        panel.push(Series::markers("evaluated, feasible", evaluated, 7));
        // Each member with its standard errors (0, so no bar, where none is stored).
        let stderr = |m: &flyby_api::FrontMember, name: &str| {
            m.objective_stderr
                .get(name)
                .copied()
                .filter(|e| e.is_finite() && *e > 0.0)
                .unwrap_or(0.0)
        };
        let mut front: Vec<((f64, f64), (f64, f64))> = p
            .front
            .iter()
            .filter_map(|m| {
                let pt = (*m.objectives.get(names[i])?, *m.objectives.get(names[j])?);
                Some((pt, (stderr(m, names[i]), stderr(m, names[j]))))
            })
            .collect();
        front.sort_by(|a, b| a.0.0.total_cmp(&b.0.0));
        type Xy = Vec<(f64, f64)>;
        let (points, errors): (Xy, Xy) = front.into_iter().unzip();
        let series = if errors.iter().any(|&(ex, ey)| ex > 0.0 || ey > 0.0) {
            Series::markers("Pareto front (±1 s.e.)", points, 0).with_errors(errors)
        } else {
            Series::markers("Pareto front", points, 0)
        };
        panel.push(series);
        if let Some((name, o)) = &data.baseline
            && let (Some(x), Some(y)) = (o.get(names[i]), o.get(names[j]))
        {
            panel.push(Series::baseline(format!("baseline {name}"), (*x, *y)));
        }
        panels.push(panel);
    }
    let hv = &data.hypervolume;
    let mut hv_panel = Panel::new("hypervolume by generation", "generation", "hypervolume").with_integer_x();
    hv_panel.push(Series::line(
        "hypervolume",
        hv.iter().map(|(g, h)| (f64::from(*g + 1), *h)).collect(),
        1,
    ));
    panels.push(hv_panel);
    let cols = panels.len().min(2);
    plot::draw(out, &panels, cols)?;
    eprintln!("wrote {} ({} front members)", out.display(), p.front.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::axis_label;

    #[test]
    fn axis_labels_carry_units() {
        for (name, label) in [
            ("position_rmse_m", "position rmse (m)"),
            ("energy_per_lap_wh", "energy per lap (Wh)"),
            ("hover_endurance_min", "hover endurance (min)"),
            ("flight_endurance_min", "flight endurance (min)"),
            ("mission_energy_wh", "mission energy (Wh)"),
            ("max_tilt_deg", "max tilt (deg)"),
            ("lap_time_s", "lap time (s)"),
            ("hover_electrical_power_w", "hover electrical power (W)"),
            ("mass_kg", "mass (kg)"),
            ("span_m", "span (m)"),
            ("success_rate", "success rate"),
            ("mean_return", "mean return"),
            ("m", "m"),
            ("_m", " m"),
            ("", ""),
        ] {
            assert_eq!(axis_label(name), label, "{name}");
        }
    }
}
