//! `study compare`: a study's front against a baseline vehicle trained with the same recipe.

use crate::output::Input;
use anyhow::Context;
use flyby_sim::{TableCache, VehicleSpec};

use super::print::plot_front;
use super::reader::Reader;
use super::{CompareArgs, open_reading};

pub(super) async fn compare(a: CompareArgs) -> anyhow::Result<()> {
    if let Some(p) = &a.plot {
        let mut inputs = vec![Input::Database(&a.db.db)];
        let baseline = std::path::Path::new(&a.baseline);
        if baseline.exists() {
            inputs.push(Input::File(baseline));
        }
        crate::output::not_an_input(p, "--plot", &inputs)?;
        crate::plot::check_path(p)?;
    }
    let db = a.db.db.clone();
    let store = open_reading(&db).await?;
    let (_, study) = flyby_study::load_study(&store, a.id).await?;
    let spec = if flyby_sim::PRESETS.iter().any(|(n, _)| *n == a.baseline) {
        VehicleSpec::preset(&a.baseline)?
    } else {
        let text = std::fs::read_to_string(&a.baseline).with_context(|| {
            format!(
                "--baseline `{}`: neither a vehicle preset nor a readable vehicle file",
                a.baseline
            )
        })?;
        VehicleSpec::from_toml_str(&text, &a.baseline)?
    };
    let reader = Reader::Local(store);
    let mut data = reader.plot_data(a.id).await?;
    if data.pareto.front.is_empty() {
        anyhow::bail!("study {} has no evaluated front member yet", a.id);
    }
    let front: Vec<(i64, std::collections::BTreeMap<String, f64>)> = data
        .pareto
        .front
        .iter()
        .map(|m| (m.candidate, m.objectives.clone()))
        .collect();
    let mut bar = super::StepsBar::new(study.train_config.total_steps, "baseline");
    let r = tokio::task::block_in_place(|| {
        flyby_codesign::compare_baseline(
            &study,
            &a.baseline,
            spec,
            &front,
            &TableCache::default(),
            &mut bar,
        )
    })?;
    bar.finish();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        let fmt = |o: &std::collections::BTreeMap<String, f64>| super::print::fmt_objectives(o);
        println!(
            "baseline {} (trained like a candidate, {:.0} s): {}; held-out success {:.2} ({})",
            r.baseline,
            r.wall_s,
            fmt(&r.objectives),
            r.success_rate,
            if r.flies_mission {
                "flies the mission"
            } else {
                "below the study's success_min: does not fly the mission"
            }
        );
        println!(
            "{} of {} front members dominate it",
            r.dominating,
            r.members.len()
        );
        for m in &r.members {
            println!(
                "  candidate {:>5}: {}{}; better in [{}], worse in [{}]",
                m.candidate,
                fmt(&m.objectives),
                if m.dominates { " (dominates)" } else { "" },
                m.better.join(", "),
                m.worse.join(", ")
            );
        }
    }
    if let Some(p) = &a.plot {
        data.baseline = Some((r.baseline.clone(), r.objectives.clone()));
        plot_front(&data, p)?;
    }
    Ok(())
}
