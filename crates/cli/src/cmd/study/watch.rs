//! `study watch`: follow a study until it ends.

use std::collections::BTreeSet;
use std::time::Duration;

use anyhow::bail;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::{Reader, WatchArgs, print_show};

/// Candidates counted as done for a study's progress.
fn finished(s: &flyby_api::StudyShow) -> u64 {
    ["evaluated", "infeasible", "failed"]
        .iter()
        .map(|k| s.candidates.get(*k).copied().unwrap_or(0) as u64)
        .sum()
}

pub(super) async fn watch(a: WatchArgs) -> anyhow::Result<()> {
    let reader = Reader::new(&a.source).await?;
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} {prefix} [{bar:30}] {pos}/{len} candidates {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let say = |line: String| {
        if bar.is_hidden() {
            eprintln!("{line}");
        } else {
            bar.println(line);
        }
    };
    let mut reported: BTreeSet<u32> = BTreeSet::new();
    let mut first = true;
    let s = loop {
        let s = reader.poll(a.id).await?;
        if first {
            say(format!(
                "study {} `{}`: {} generations of {} candidates, task {}",
                s.id,
                flyby_api::printable(&s.name),
                s.generations,
                s.population,
                s.task
            ));
            first = false;
        }
        bar.set_length(u64::from(s.population) * u64::from(s.generations));
        bar.set_position(finished(&s));
        bar.set_prefix(format!(
            "generation {}/{}",
            (s.generations_completed + 1).min(s.generations),
            s.generations
        ));
        for g in &s.generation_log {
            if g.status == "completed" && reported.insert(g.generation) {
                say(format!(
                    "generation {} done: hypervolume {}",
                    g.generation + 1,
                    g.hypervolume.map_or("-".into(), |h| format!("{h:.6}"))
                ));
                bar.set_message(format!(
                    "| HV {}",
                    g.hypervolume.map_or("-".into(), |h| format!("{h:.4}"))
                ));
            }
        }
        if s.status.is_terminal() {
            break s;
        }
        tokio::time::sleep(Duration::from_secs_f64(a.interval_s)).await;
    };
    bar.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        print_show(&s);
    }
    match s.status {
        flyby_api::StudyStatus::Completed => Ok(()),
        flyby_api::StudyStatus::Failed => bail!(
            "study {} failed{}",
            s.id,
            s.failure_reason
                .as_deref()
                .map(|r| format!(": {}", flyby_api::printable(r)))
                .unwrap_or_default()
        ),
        other => bail!("study {} {other}", s.id),
    }
}
