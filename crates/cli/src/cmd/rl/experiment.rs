//! `flyby experiment NAME`: one of the paper's training studies (flyby-codesign's catalogue and
//! loop) with a progress bar, each run's policy and metrics kept, and the plot.

use anyhow::Context;
use flyby_codesign::{self as codesign, ExperimentHooks, RunOutcome, Variant, mean_band};
use flyby_rl::TrainConfig;
use indicatif::{ProgressBar, ProgressStyle};

use super::{ExperimentArgs, env_config_from, metrics_path, vehicle_from};
use crate::plot::{self, Panel, Series};

/// The CLI's side of an experiment: the progress bar, and each run's policy and metrics lines
/// written under `--out`; a write error ends the experiment.
struct Hooks<'a> {
    args: &'a ExperimentArgs,
    bar: ProgressBar,
    error: Option<anyhow::Error>,
}

impl Hooks<'_> {
    fn keep(&self, variant: &Variant, seed: u64, r: &RunOutcome) -> anyhow::Result<()> {
        let slug: String = variant
            .label
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        let out = self
            .args
            .out
            .join(format!("{}-{slug}-s{seed}.safetensors", self.args.name));
        r.policy.save(&out)?;
        let mut lines = String::new();
        for l in &r.lines {
            lines.push_str(&l.to_string());
            lines.push('\n');
        }
        crate::output::write_atomic(&metrics_path(&out), lines.as_bytes())
    }
}

impl ExperimentHooks for Hooks<'_> {
    fn run_started(&mut self, variant: &Variant, seed: u64) {
        self.bar.set_message(format!("{} seed {seed}", variant.label));
    }
    fn run_finished(&mut self, variant: &Variant, seed: u64, outcome: &RunOutcome) {
        match self.keep(variant, seed, outcome) {
            Ok(()) => self.bar.inc(1),
            Err(e) => self.error = Some(e),
        }
    }
    fn cancelled(&mut self) -> bool {
        self.error.is_some()
    }
}

pub fn experiment(args: ExperimentArgs) -> anyhow::Result<()> {
    let base = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    let variants = codesign::experiment_variants(&args.name, &base, args.steps)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let vehicle = vehicle_from(&args.env, None)?;
    let env_cfg = env_config_from(&args.env, None)?;
    let total_runs = variants.len() as u64 * args.seeds;
    let bar = ProgressBar::new(total_runs);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs {msg}")
            .expect("template"),
    );
    let mut hooks = Hooks {
        args: &args,
        bar,
        error: None,
    };
    let results = codesign::run_experiment(&variants, &vehicle, &env_cfg, args.seeds, &mut hooks)?;
    if let Some(e) = hooks.error.take() {
        return Err(e);
    }
    hooks.bar.finish_and_clear();
    let mut p_ret = Panel::new(
        format!("{}: episode return", args.name),
        "environment steps",
        "mean return",
    );
    let mut p_second = if args.name == "curriculum" {
        Panel::new("success rate (window)", "environment steps", "success rate")
    } else if args.name == "episode-length" {
        Panel::new("episode length", "environment steps", "mean length (steps)")
    } else {
        Panel::new("success rate (window)", "environment steps", "success rate")
    };
    let mut p_level = Panel::new("curriculum level", "environment steps", "level");
    let mut summary = Vec::new();
    for (k, v) in results.iter().enumerate() {
        let (label, runs) = (&v.label, &v.runs);
        let (m, b) = mean_band(runs, |u| u.mean_return);
        p_ret.push(Series::line(label.clone(), m.clone(), k).with_band(b));
        let (m2, b2) = if args.name == "episode-length" {
            mean_band(runs, |u| u.mean_length)
        } else {
            mean_band(runs, |u| Some(u.success_rate))
        };
        p_second.push(Series::line(label.clone(), m2.clone(), k).with_band(b2));
        let (m3, b3) = mean_band(runs, |u| Some(u.next_level as f64));
        p_level.push(Series::line(label.clone(), m3, k).with_band(b3));
        let (success, _) = mean_band(runs, |u| Some(u.success_rate));
        let (length, _) = mean_band(runs, |u| u.mean_length);
        summary.push(serde_json::json!({
            "variant": label,
            "final_mean_return": m.last().map(|p| p.1),
            "final_success_rate": success.last().map(|p| p.1),
            "final_mean_length": length.last().map(|p| p.1),
        }));
    }
    let mut panels = vec![p_ret, p_second];
    if args.name == "curriculum" {
        panels.push(p_level);
    }
    let plot_path = args.out.join(format!("{}.svg", args.name));
    plot::draw(&plot_path, &panels, panels.len())?;
    println!(
        "{}",
        serde_json::json!({ "experiment": args.name, "plot": plot_path, "variants": summary })
    );
    Ok(())
}
