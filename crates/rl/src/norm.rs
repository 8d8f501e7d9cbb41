//! Running observation normalisation (mean and variance over every observation
//! seen in training, merged batch by batch in a fixed order; f64 statistics).

use serde::{Deserialize, Serialize};

/// Smallest normalised-observation clip accepted from a file.
pub(crate) const MIN_CLIP: f64 = 1.0;
/// Largest normalised-observation clip accepted from a file.
pub(crate) const MAX_CLIP: f64 = 1000.0;
/// Largest |mean| of a stored observation statistic.
pub(crate) const MAX_ABS_MEAN: f64 = 1e12;
/// Largest stored observation variance.
pub(crate) const MAX_VAR: f64 = 1e24;
/// Largest stored sample count.
pub(crate) const MAX_COUNT: f64 = 1e15;

/// Running mean / variance per observation component.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
    /// Normalised values are clipped to `[-clip, clip]`.
    pub clip: f64,
    scale: Vec<f32>,
    shift: Vec<f32>,
}

impl ObsNorm {
    pub fn new(dim: usize) -> ObsNorm {
        let mut n = ObsNorm {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            clip: 10.0,
            scale: vec![1.0; dim],
            shift: vec![0.0; dim],
        };
        n.refresh();
        n
    }

    /// Rebuild from stored statistics (a policy file).
    pub fn from_stats(mean: Vec<f64>, var: Vec<f64>, count: f64, clip: f64) -> ObsNorm {
        let dim = mean.len();
        let mut n = ObsNorm {
            mean,
            var,
            count,
            clip,
            scale: vec![1.0; dim],
            shift: vec![0.0; dim],
        };
        n.refresh();
        n
    }

    /// [`ObsNorm::from_stats`] for untrusted statistics: `mean` and `var` of one length,
    /// means finite with |mean| <= [`MAX_ABS_MEAN`], variances finite in [0, [`MAX_VAR`]],
    /// `count` finite in (0, [`MAX_COUNT`]], `clip` finite in [[`MIN_CLIP`], [`MAX_CLIP`]].
    /// The error is `(field, value, rule)`.
    pub fn try_from_stats(
        mean: Vec<f64>,
        var: Vec<f64>,
        count: f64,
        clip: f64,
    ) -> Result<ObsNorm, (String, String, String)> {
        let e = |f: String, v: f64, rule: String| Err((f, v.to_string(), rule));
        if mean.len() != var.len() {
            return Err((
                "var".into(),
                format!("{} values", var.len()),
                format!("must have as many values as `mean` ({})", mean.len()),
            ));
        }
        if !(clip.is_finite() && (MIN_CLIP..=MAX_CLIP).contains(&clip)) {
            return e(
                "clip".into(),
                clip,
                format!("must be finite and in [{MIN_CLIP}, {MAX_CLIP}]"),
            );
        }
        if !(count.is_finite() && count > 0.0 && count <= MAX_COUNT) {
            return e(
                "count".into(),
                count,
                format!("must be finite and in (0, {MAX_COUNT:e}]"),
            );
        }
        for (j, &m) in mean.iter().enumerate() {
            if !(m.is_finite() && m.abs() <= MAX_ABS_MEAN) {
                return e(
                    format!("mean[{j}]"),
                    m,
                    format!("must be finite with |mean| <= {MAX_ABS_MEAN:e}"),
                );
            }
        }
        for (j, &v) in var.iter().enumerate() {
            if !(v.is_finite() && (0.0..=MAX_VAR).contains(&v)) {
                return e(
                    format!("var[{j}]"),
                    v,
                    format!("must be finite and in [0, {MAX_VAR:e}]"),
                );
            }
        }
        Ok(ObsNorm::from_stats(mean, var, count, clip))
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    fn refresh(&mut self) {
        for j in 0..self.mean.len() {
            let s = 1.0 / (self.var[j] + 1e-8).sqrt();
            self.scale[j] = s as f32;
            self.shift[j] = (-self.mean[j] * s) as f32;
        }
    }

    /// Merge a batch of `rows` observations (Chan et al.'s parallel update).
    pub fn update(&mut self, obs: &[f32], rows: usize) {
        let d = self.dim();
        if rows == 0 {
            return;
        }
        let n = rows as f64;
        for j in 0..d {
            let m = (0..rows).map(|r| obs[r * d + j] as f64).sum::<f64>() / n;
            let v = (0..rows)
                .map(|r| (obs[r * d + j] as f64 - m).powi(2))
                .sum::<f64>()
                / n;
            let tot = self.count + n;
            let delta = m - self.mean[j];
            self.mean[j] += delta * n / tot;
            let m2 = self.var[j] * self.count + v * n + delta * delta * self.count * n / tot;
            self.var[j] = m2 / tot;
        }
        self.count += n;
        self.refresh();
    }

    /// `out = clip((obs - mean) / sqrt(var + 1e-8))`, row by row. Never panics: a clip
    /// that is not a positive number (only reachable through [`ObsNorm::from_stats`] with
    /// unchecked values; files go through [`ObsNorm::try_from_stats`]) gives 0.
    pub fn normalize(&self, obs: &[f32], out: &mut [f32]) {
        let d = self.dim();
        let c = self.clip as f32;
        let c = if c > 0.0 { c } else { 0.0 };
        for (orow, irow) in out.chunks_exact_mut(d).zip(obs.chunks_exact(d)) {
            for j in 0..d {
                orow[j] = (irow[j] * self.scale[j] + self.shift[j]).max(-c).min(c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_stats_match_two_pass() {
        let data: Vec<f32> = (0..300)
            .map(|i| ((i * 7919) % 101) as f32 * 0.1 - 3.0 + (i % 3) as f32)
            .collect();
        let mut n = ObsNorm::new(3);
        for chunk in data.chunks(3 * 17) {
            n.update(chunk, chunk.len() / 3);
        }
        for j in 0..3 {
            let xs: Vec<f64> = data.iter().skip(j).step_by(3).map(|&v| v as f64).collect();
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64;
            // the prior (count 1e-4, var 1) perturbs the result by ~1e-6 relative
            assert!((n.mean[j] - m).abs() < 1e-5, "{} {}", n.mean[j], m);
            assert!((n.var[j] - v).abs() < 1e-5 * v.max(1.0), "{} {}", n.var[j], v);
        }
        let mut out = vec![0.0; 3];
        n.normalize(&[n.mean[0] as f32, 1e9, -1e9], &mut out);
        assert!(out[0].abs() < 1e-5 && out[1] == 10.0 && out[2] == -10.0);
    }
}

/// Reward scaling by the running standard deviation of the discounted return
/// (as gym's `NormalizeReward`): `r / sqrt(var(G) + 1e-8)` with `G_e <- gamma G_e + r`
/// per env, reset when an episode ends. Statistics in f64, updated per step in env order.
#[derive(Clone, Debug, PartialEq)]
pub struct RewardNorm {
    gamma: f64,
    ret: Vec<f64>,
    mean: f64,
    var: f64,
    count: f64,
}

impl RewardNorm {
    pub fn new(num_envs: usize, gamma: f64) -> RewardNorm {
        RewardNorm {
            gamma,
            ret: vec![0.0; num_envs],
            mean: 0.0,
            var: 1.0,
            count: 1e-4,
        }
    }

    /// Scale one step's rewards in place; `done[e]` resets env e's accumulator after the step.
    pub fn apply(&mut self, reward: &mut [f32], done: &[bool]) {
        let n = reward.len() as f64;
        for (g, r) in self.ret.iter_mut().zip(reward.iter()) {
            *g = self.gamma * *g + *r as f64;
        }
        let m = self.ret.iter().sum::<f64>() / n;
        let v = self.ret.iter().map(|g| (g - m).powi(2)).sum::<f64>() / n;
        let tot = self.count + n;
        let delta = m - self.mean;
        self.mean += delta * n / tot;
        self.var = (self.var * self.count + v * n + delta * delta * self.count * n / tot) / tot;
        self.count = tot;
        let scale = 1.0 / (self.var + 1e-8).sqrt();
        for r in reward.iter_mut() {
            *r = (*r as f64 * scale) as f32;
        }
        for (g, d) in self.ret.iter_mut().zip(done) {
            if *d {
                *g = 0.0;
            }
        }
    }

    /// Current scale factor.
    pub fn scale(&self) -> f64 {
        1.0 / (self.var + 1e-8).sqrt()
    }
}

#[cfg(test)]
mod reward_tests {
    use super::*;

    #[test]
    fn constant_reward_scale_matches_return_std() {
        // Two envs, one always 1, one always 0; gamma 0 -> G = r, var -> 0.25 after many steps.
        let mut rn = RewardNorm::new(2, 0.0);
        for _ in 0..10_000 {
            let mut r = [1.0f32, 0.0];
            rn.apply(&mut r, &[false, false]);
        }
        assert!((rn.scale() - 2.0).abs() < 1e-3, "{}", rn.scale());
        let mut r = [1.0f32, 0.0];
        rn.apply(&mut r, &[true, false]);
        assert!((r[0] - 2.0).abs() < 1e-3 && r[1] == 0.0);
    }
}
