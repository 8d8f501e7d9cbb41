//! Capped exponential backoff with jitter drawn from a seeded generator: two workers started
//! together do not retry in lockstep, and a given seed always gives the same schedule.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// First retry's delay envelope.
pub const BACKOFF_BASE: Duration = Duration::from_millis(250);
/// Longest delay between two tries.
pub const BACKOFF_CAP: Duration = Duration::from_secs(10);

/// Capped exponential backoff with "equal jitter": try n waits a delay drawn uniformly from
/// `[e/2, e]` with `e = min(cap, base * 2^n)`.
#[derive(Clone, Debug)]
pub struct Backoff {
    base: Duration,
    cap: Duration,
    tries: u32,
    rng: StdRng,
}

impl Backoff {
    /// [`BACKOFF_BASE`] doubling up to [`BACKOFF_CAP`], jitter from `seed`.
    pub fn new(seed: u64) -> Backoff {
        Backoff::with_limits(BACKOFF_BASE, BACKOFF_CAP, seed)
    }

    /// Delays from `base` doubling up to `cap` (`cap` at least `base`), jitter from `seed`.
    pub fn with_limits(base: Duration, cap: Duration, seed: u64) -> Backoff {
        Backoff {
            base,
            cap: cap.max(base),
            tries: 0,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    /// The delay before the next try.
    pub fn next_delay(&mut self) -> Duration {
        let envelope = self
            .base
            .checked_mul(1u32 << self.tries.min(20))
            .map_or(self.cap, |d| d.min(self.cap));
        self.tries = self.tries.saturating_add(1);
        let half = envelope / 2;
        half + envelope
            .mul_f64(self.rng.random::<f64>() * 0.5)
            .min(envelope - half)
    }

    /// Back to the first delay (after a success); the jitter stream goes on.
    pub fn reset(&mut self) {
        self.tries = 0;
    }

    /// Delays handed out since the last reset.
    pub fn tries(&self) -> u32 {
        self.tries
    }
}

/// A stable 64-bit hash of a name (FNV-1a), to seed a worker's jitter from its name.
pub fn seed_from_name(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Sleeps `d`, waking early (returning `false`) when `stop` is set.
pub async fn sleep_unless(d: Duration, stop: Option<&AtomicBool>) -> bool {
    let Some(stop) = stop else {
        tokio::time::sleep(d).await;
        return true;
    };
    let end = Instant::now() + d;
    loop {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        let now = Instant::now();
        if now >= end {
            return true;
        }
        tokio::time::sleep((end - now).min(Duration::from_millis(100))).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_doubles_up_to_the_cap_with_bounded_jitter() {
        let mut b = Backoff::with_limits(Duration::from_millis(100), Duration::from_secs(2), 7);
        let delays: Vec<Duration> = (0..12).map(|_| b.next_delay()).collect();
        for (n, d) in delays.iter().enumerate() {
            let envelope = (Duration::from_millis(100) * (1 << n)).min(Duration::from_secs(2));
            assert!(
                *d >= envelope / 2 && *d <= envelope,
                "try {n}: {d:?} outside [{:?}, {envelope:?}]",
                envelope / 2
            );
        }
        assert!(delays.iter().all(|d| *d <= Duration::from_secs(2)));
        // The later ones sit at the cap's band.
        assert!(delays[8..].iter().all(|d| *d >= Duration::from_secs(1)));
        b.reset();
        assert!(b.next_delay() <= Duration::from_millis(100));
    }

    #[test]
    fn the_default_caps_at_ten_seconds_even_after_many_tries() {
        let mut b = Backoff::new(1);
        for _ in 0..100 {
            assert!(b.next_delay() <= BACKOFF_CAP);
        }
        assert_eq!(b.tries(), 100);
    }

    #[test]
    fn a_seed_gives_one_schedule_and_other_seeds_others() {
        let run = |seed| {
            let mut b = Backoff::new(seed);
            (0..10).map(|_| b.next_delay()).collect::<Vec<_>>()
        };
        assert_eq!(run(42), run(42));
        assert_ne!(run(42), run(43));
        assert_eq!(seed_from_name("host-1"), seed_from_name("host-1"));
        assert_ne!(seed_from_name("host-1"), seed_from_name("host-2"));
        // FNV-1a of the empty string is its offset basis: the hash is the documented one.
        assert_eq!(seed_from_name(""), 0xcbf2_9ce4_8422_2325);
    }
}
