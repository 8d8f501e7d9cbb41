//! Curriculum manager (paper Algorithm 2, lines 15-19): the success rate over a
//! window of the most recent episodes played at the current level; when the
//! window is full and the rate exceeds the level's threshold (Table II, from the
//! environment) the level advances and the window restarts.

use std::collections::VecDeque;

use crate::env::{Episode, VecEnv};

#[derive(Clone, Debug)]
pub struct Curriculum {
    pub enabled: bool,
    pub window: usize,
    recent: VecDeque<bool>,
    level: usize,
}

impl Curriculum {
    pub fn new(enabled: bool, window: usize, start_level: usize) -> Curriculum {
        Curriculum {
            enabled,
            window: window.max(1),
            recent: VecDeque::with_capacity(window),
            level: start_level,
        }
    }

    pub fn level(&self) -> usize {
        self.level
    }

    /// Record finished episodes (those played at another level are ignored).
    pub fn record(&mut self, episodes: &[Episode]) {
        for ep in episodes.iter().filter(|e| e.level == self.level) {
            if self.recent.len() == self.window {
                self.recent.pop_front();
            }
            self.recent.push_back(ep.success);
        }
    }

    /// Success rate over the current window (0 when empty).
    pub fn success_rate(&self) -> f64 {
        if self.recent.is_empty() {
            0.0
        } else {
            self.recent.iter().filter(|&&s| s).count() as f64 / self.recent.len() as f64
        }
    }

    pub fn window_full(&self) -> bool {
        self.recent.len() >= self.window
    }

    /// Advance the environment's level if the criterion holds; returns the new level if it changed.
    pub fn maybe_advance(&mut self, env: &mut dyn VecEnv) -> Option<usize> {
        let next = self.advance(env.num_levels(), |l| env.level_success_threshold(l))?;
        env.set_level(next);
        Some(next)
    }

    /// The advance rule without an environment (the GPU trainer's envs live on the device):
    /// with `levels` levels and `threshold(level)` the level's success threshold, advance when
    /// enabled, below the last level, the window is full and its rate exceeds the threshold.
    /// Returns the new level; the caller applies it to its environments.
    pub fn advance(&mut self, levels: usize, threshold: impl Fn(usize) -> f32) -> Option<usize> {
        if !self.enabled || self.level + 1 >= levels || !self.window_full() {
            return None;
        }
        if self.success_rate() > threshold(self.level) as f64 {
            self.level += 1;
            self.recent.clear();
            tracing::info!(level = self.level, "curriculum advanced");
            Some(self.level)
        } else {
            None
        }
    }
}
