//! `flyby train`: one PPO run with a progress bar, checkpoints and staged output files.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, bail};
use flyby_codesign::{
    self as codesign, CodesignError, PeriodicEval, Recipe, RunSpec, StopReason, TrainHooks,
};
use flyby_rl::{EvalReport, Policy, TrainConfig, UpdateMetrics};
use flyby_sim::Task;
use indicatif::{ProgressBar, ProgressStyle};

use super::{TrainArgs, checkpoint_path, env_config_from, metrics_path, vehicle_from};
use crate::output::Staged;
use crate::plot::{self, Panel, Series};

type Curve = Vec<(f64, f64)>;

/// The configuration: `--config` if given, else the task's recommended one; flags override.
fn build_config(args: &TrainArgs, recipe: &Recipe) -> anyhow::Result<TrainConfig> {
    let mut cfg = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => recipe.config.clone(),
    };
    if let Some(v) = args.steps {
        cfg.total_steps = v;
    }
    if let Some(v) = args.curriculum {
        cfg.curriculum = v;
    }
    if let Some(v) = args.level {
        cfg.start_level = v;
    }
    if let Some(v) = args.envs {
        cfg.num_envs = v;
    }
    if let Some(v) = args.lr {
        cfg.learning_rate = v;
    }
    if let Some(v) = args.ent_coef {
        cfg.ent_coef = v;
    }
    if let Some(v) = args.normalize_obs {
        cfg.normalize_obs = v;
    }
    if let Some(v) = args.normalize_reward {
        cfg.normalize_reward = v;
    }
    cfg.validate("command-line flags")?;
    Ok(cfg)
}

/// The CLI's side of a training run: progress bar, metrics lines to a staged file, checkpoints
/// beside the output, and SIGINT / SIGTERM as cancellation.
struct CliHooks {
    bar: ProgressBar,
    metrics: Option<Staged>,
    checkpoint: Option<PathBuf>,
    stop: Arc<AtomicBool>,
    started: Instant,
    last_ret: Option<f64>,
    error: Option<anyhow::Error>,
}

impl TrainHooks for CliHooks {
    fn update(&mut self, m: &UpdateMetrics, line: &serde_json::Value, eval: Option<&EvalReport>) {
        self.last_ret = m.mean_return.or(self.last_ret);
        self.bar.set_position(m.steps);
        self.bar.set_message(format!(
            "{:.0} steps/s | return {} | success {:.2} | level {}",
            m.steps_per_s,
            self.last_ret.map_or("-".into(), |r: f64| format!("{r:.1}")),
            m.success_rate,
            m.next_level
        ));
        if let Some(r) = eval {
            let confirm = line["eval_confirm_success_rate"]
                .as_f64()
                .map_or(String::new(), |c| {
                    format!(", confirmed on fresh episodes: {c:.2}")
                });
            let msg = format!(
                "update {} ({} steps, {:.1} s): eval success {:.2}, return {:.1}{confirm}",
                m.update,
                m.steps,
                self.started.elapsed().as_secs_f64(),
                r.success_rate,
                r.mean_return
            );
            if self.bar.is_hidden() {
                eprintln!("{msg}");
            } else {
                self.bar.println(msg);
            }
        }
        if let Some(f) = &mut self.metrics
            && self.error.is_none()
        {
            let w = f.writer();
            // whole lines, so the file can be followed while training runs
            if let Err(e) = serde_json::to_writer(&mut *w, line)
                .map_err(std::io::Error::from)
                .and_then(|_| w.write_all(b"\n"))
                .and_then(|_| w.flush())
            {
                self.error = Some(anyhow::Error::new(e).context("writing the metrics file"));
            }
        }
    }

    fn checkpoint(&mut self, policy: &Policy) -> Result<(), CodesignError> {
        match &self.checkpoint {
            Some(path) => policy
                .save(path)
                .map_err(|e| CodesignError::Checkpoint(e.to_string())),
            None => Ok(()),
        }
    }

    fn cancelled(&mut self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.error.is_some()
    }
}

fn progress_bar(total: u64, show: bool) -> ProgressBar {
    let bar = if show {
        ProgressBar::new(total)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {human_pos}/{human_len} steps {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

fn curves(metrics: &[UpdateMetrics]) -> (Curve, Curve, Curve) {
    let ret = metrics
        .iter()
        .filter_map(|m| m.mean_return.map(|r| (m.steps as f64, r)))
        .collect();
    let succ = metrics.iter().map(|m| (m.steps as f64, m.success_rate)).collect();
    let lvl = metrics
        .iter()
        .map(|m| (m.steps as f64, m.next_level as f64))
        .collect();
    (ret, succ, lvl)
}

pub fn train(args: TrainArgs) -> anyhow::Result<()> {
    let task = Task::from_name(&args.task).with_context(|| format!("task `{}`", args.task))?;
    let recipe = Recipe::for_task(&task);
    let cfg = build_config(&args, &recipe)?;
    let vehicle = vehicle_from(&args.env, None)?;
    let env_cfg = env_config_from(&args.env, None)?;
    let eval = match args.eval_every {
        Some(0) => None,
        Some(every) => Some(PeriodicEval {
            every,
            episodes: args.eval_episodes.unwrap_or(recipe.eval.episodes),
            stop_at: args.stop_at.unwrap_or(recipe.eval.stop_at),
        }),
        // No --config: the task's recipe, stop rule included. With a config of one's own the
        // run evaluates only when asked.
        None if args.config.is_none() => Some(PeriodicEval {
            episodes: args.eval_episodes.unwrap_or(recipe.eval.episodes),
            stop_at: args.stop_at.unwrap_or(recipe.eval.stop_at),
            ..recipe.eval
        }),
        None => {
            if args.stop_at.is_some() || args.eval_episodes.is_some() {
                bail!("--stop-at and --eval-episodes need --eval-every (they apply to periodic evaluation)");
            }
            None
        }
    };
    if let Some(e) = &eval {
        e.validate("command-line flags")?;
    }
    // Everything that can be checked is checked before training starts.
    crate::output::check_writable(&args.out, "--out")?;
    if let Some(p) = &args.plot {
        crate::plot::check_path(p).context("--plot")?;
    }
    let mpath = metrics_path(&args.out);
    let ckpt = checkpoint_path(&args.out);
    let backend = args.backend.open()?;
    let stop = crate::signals::stop_flag()?;
    let mut hooks = CliHooks {
        bar: progress_bar(cfg.num_updates() as u64 * cfg.batch_size() as u64, true),
        metrics: Some(Staged::new(&mpath)?),
        checkpoint: (args.checkpoint_every > 0).then(|| ckpt.clone()),
        stop,
        started: Instant::now(),
        last_ret: None,
        error: None,
    };
    let spec = RunSpec {
        task_name: &args.task,
        task: &task,
        vehicle: &vehicle,
        env_cfg: &env_cfg,
        cfg,
        seed: args.seed,
        start: Default::default(),
        checkpoint_every: args.checkpoint_every,
        eval,
    };
    let r = match codesign::train_on(&backend, &spec, &mut hooks) {
        Ok(r) => r,
        Err(CodesignError::Diverged(d)) => {
            hooks.bar.abandon();
            let source = &d.source;
            let kept = match &d.last_good {
                Some(p) => {
                    p.save(&ckpt)?;
                    format!("; the last good policy is in {}", ckpt.display())
                }
                None => String::new(),
            };
            bail!(
                "training stopped: {source}{kept} ({} left unchanged)",
                args.out.display()
            );
        }
        Err(e) => {
            hooks.bar.abandon();
            return Err(e.into());
        }
    };
    hooks.bar.finish_and_clear();
    if let Some(e) = hooks.error.take() {
        return Err(e);
    }
    if r.stop == StopReason::Cancelled {
        let ck = if ckpt.exists() {
            format!("; the latest checkpoint is in {}", ckpt.display())
        } else {
            String::new()
        };
        bail!(
            "interrupted after {} updates{ck} ({} left unchanged)",
            r.metrics.len(),
            args.out.display()
        );
    }
    // Output files only now, each atomically.
    r.policy.save(&args.out)?;
    if let Some(m) = hooks.metrics.take() {
        m.commit()?;
    }
    if ckpt.exists() {
        std::fs::remove_file(&ckpt).with_context(|| format!("removing the checkpoint {}", ckpt.display()))?;
    }
    let last = r.metrics.last();
    if let Some(path) = &args.plot {
        let (ret, succ, lvl) = curves(&r.metrics);
        let mut p1 = Panel::new(
            format!("{}: episode return", args.task),
            "environment steps",
            "mean return",
        );
        p1.push(Series::line("return", ret, 0));
        let mut p2 = Panel::new(
            "success rate and level",
            "environment steps",
            "success rate / level",
        );
        p2.push(Series::line("success rate (window)", succ, 1));
        p2.push(Series::line("curriculum level", lvl, 2));
        plot::draw(path, &[p1, p2], 2)?;
    }
    let summary = serde_json::json!({
        "policy": args.out,
        "metrics": mpath,
        "config": args.config.as_ref().map_or_else(|| format!("embedded:{}", recipe.config_name), |p| p.display().to_string()),
        "steps": last.map_or(0, |m| m.steps),
        "updates": r.metrics.len(),
        "wall_s": r.wall_s,
        "mean_return": last.and_then(|m| m.mean_return),
        "success_rate": last.map(|m| m.success_rate),
        "level": last.map(|m| m.next_level),
        "eval_success_rate": r.eval.map(|e| e.success_rate),
        "stopped_early": r.stop == StopReason::Target,
        "backend": backend.kind(),
        "adapter": backend.gpu().map(|g| g.info().to_string()),
    });
    if args.json {
        println!("{summary}");
    } else {
        eprintln!(
            "trained {} steps in {:.1} s on {backend} -> {} (level {}, window success {:.2}{})",
            last.map_or(0, |m| m.steps),
            r.wall_s,
            args.out.display(),
            last.map_or(0, |m| m.next_level),
            last.map_or(0.0, |m| m.success_rate),
            r.eval
                .map_or(String::new(), |e| format!(", eval success {:.2}", e.success_rate)),
        );
    }
    Ok(())
}
