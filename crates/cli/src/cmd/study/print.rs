//! What study commands print and draw: a study's summary, objectives, the front's plot.

use std::path::Path;

use super::reader::PlotData;
use crate::plot::{self, Panel, Series};

pub(super) fn print_show(s: &flyby_api::StudyShow) {
    println!("study {} `{}`: {}", s.id, s.name, s.status);
    if let Some(r) = &s.failure_reason {
        println!("  reason: {r}");
    }
    println!(
        "  generations {}/{}, candidates finished {} (population {}), task {}",
        s.generations_completed, s.generations, s.candidates_evaluated, s.population, s.task
    );
    let counts: Vec<String> = s.candidates.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("  candidates: {}", counts.join(", "));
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

pub(super) fn fmt_objectives(o: &std::collections::BTreeMap<String, f64>) -> String {
    o.iter()
        .map(|(k, v)| format!("{k} {v:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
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
        let pts =
            |set: &mut dyn Iterator<Item = &std::collections::BTreeMap<String, f64>>| -> Vec<(f64, f64)> {
                set.filter_map(|o| Some((*o.get(names[i])?, *o.get(names[j])?)))
                    .collect()
            };
        let mut panel = Panel::new(format!("{} vs {}", names[j], names[i]), names[i], names[j]);
        panel.push(Series::markers("evaluated", pts(&mut all.iter()), 7));
        let mut front = pts(&mut p.front.iter().map(|m| &m.objectives));
        front.sort_by(|a, b| a.0.total_cmp(&b.0));
        panel.push(Series::markers("Pareto front", front, 0));
        panels.push(panel);
    }
    let hv = &data.hypervolume;
    let mut hv_panel = Panel::new("hypervolume by generation", "generation", "hypervolume");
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
