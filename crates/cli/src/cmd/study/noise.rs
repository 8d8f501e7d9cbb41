//! `study noise`: objective noise of a study's centre genome.

use anyhow::bail;
use flyby_sim::TableCache;

use super::NoiseArgs;

pub(super) fn noise(a: NoiseArgs) -> anyhow::Result<()> {
    if !(2..=flyby_codesign::MAX_TRAINING_SEEDS as u64).contains(&a.seeds) {
        bail!(
            "--seeds must lie in 2..={} (got {})",
            flyby_codesign::MAX_TRAINING_SEEDS,
            a.seeds
        );
    }
    let study = flyby_codesign::Study::from_path(&a.file)?;
    let x = study.center_genome();
    let seeds: Vec<u64> = (1..=a.seeds).collect();
    let mut bar = super::StepsBar::new(study.train_config.total_steps, "one seed");
    let r = flyby_codesign::objective_noise(&study, &x, &seeds, &TableCache::default(), &mut bar)?;
    bar.finish();
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        println!(
            "genome {} over seeds {:?} ({:.0} s)",
            serde_json::Value::Object(r.genome.clone()),
            r.seeds,
            r.wall_s
        );
        println!(
            "  over training seeds (each scored on {} episodes):",
            r.eval_episodes
        );
        for (k, o) in &r.objectives {
            println!(
                "    {k}: mean {:.4}, std {:.4}; std error of a 3-seed mean {:.4} (values {:?})",
                o.mean, o.std, o.std_error_of_mean["3"], o.values
            );
        }
        println!("  over evaluation seeds alone (one policy):");
        for (k, o) in &r.evaluation_only {
            println!(
                "    {k}: mean {:.4}, std {:.4} (values {:?})",
                o.mean, o.std, o.values
            );
        }
    }
    Ok(())
}
