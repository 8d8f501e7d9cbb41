//! Retries of transient failures with [`Backoff`] between tries (`flyby-worker`'s capped,
//! seeded-jitter schedule), bounded by a deadline or a stop flag.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use flyby_worker::{Backoff, sleep_unless};

use crate::error::ClientError;

/// Runs a request again while it fails transiently, with [`Backoff`] between tries, until it
/// succeeds, fails for good, the deadline would pass, or the stop flag is set (then the last
/// error is returned). Each give-up and retry is logged.
#[derive(Debug)]
pub struct Retry {
    backoff: Backoff,
    deadline: Option<Instant>,
    stop: Option<Arc<AtomicBool>>,
    quiet: bool,
}

impl Retry {
    /// Retries forever (until success or a final error) with this backoff.
    pub fn new(backoff: Backoff) -> Retry {
        Retry {
            backoff,
            deadline: None,
            stop: None,
            quiet: false,
        }
    }

    /// Logs each retry at `debug` instead of `warn` (a command that reports the final error
    /// itself and should not print a line per try).
    pub fn quiet(mut self) -> Retry {
        self.quiet = true;
        self
    }

    /// Gives up when the next try would start after `deadline`.
    pub fn until(mut self, deadline: Instant) -> Retry {
        self.deadline = Some(deadline);
        self
    }

    /// Gives up when the next try would start more than `budget` from now.
    pub fn within(self, budget: Duration) -> Retry {
        self.until(Instant::now() + budget)
    }

    /// Gives up as soon as `stop` is set (also while waiting).
    pub fn stop_on(mut self, stop: Arc<AtomicBool>) -> Retry {
        self.stop = Some(stop);
        self
    }

    /// `f` until it succeeds or fails with an error that is not [`ClientError::is_transient`].
    pub async fn run<T, F, Fut>(&mut self, what: &str, f: F) -> Result<T, ClientError>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, ClientError>>,
    {
        self.run_if(what, ClientError::is_transient, f).await
    }

    /// `f` until it succeeds or fails with an error for which `retry_if` is false (e.g.
    /// [`ClientError::is_safe_to_resend`] for a request that must not be repeated once the
    /// server may have seen it).
    pub async fn run_if<T, F, Fut, P>(&mut self, what: &str, retry_if: P, mut f: F) -> Result<T, ClientError>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, ClientError>>,
        P: Fn(&ClientError) -> bool,
    {
        loop {
            let err = match f().await {
                Ok(v) => {
                    self.backoff.reset();
                    return Ok(v);
                }
                Err(e) => e,
            };
            if !retry_if(&err) {
                return Err(err);
            }
            let delay = self.backoff.next_delay();
            let tries = self.backoff.tries();
            if self.deadline.is_some_and(|d| Instant::now() + delay > d) {
                if self.quiet {
                    tracing::debug!("{what}: {err}; giving up after {tries} tries");
                } else {
                    tracing::warn!("{what}: {err}; giving up after {tries} tries");
                }
                return Err(err);
            }
            let secs = delay.as_secs_f64();
            if self.quiet {
                tracing::debug!("{what}: {err}; retrying in {secs:.1} s (try {})", tries + 1);
            } else {
                tracing::warn!("{what}: {err}; retrying in {secs:.1} s (try {})", tries + 1);
            }
            if !sleep_unless(delay, self.stop.as_deref()).await {
                return Err(err);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{TransportError, TransportKind};
    use std::sync::atomic::{AtomicU32, Ordering};

    fn refused() -> ClientError {
        ClientError::Transport(TransportError {
            method: "GET".into(),
            url: "http://127.0.0.1:9/v1/studies".into(),
            kind: TransportKind::Connect,
            message: "connection refused".into(),
        })
    }

    #[tokio::test]
    async fn transient_errors_are_retried_until_success() {
        let calls = AtomicU32::new(0);
        let mut r = Retry::new(Backoff::with_limits(
            Duration::from_millis(1),
            Duration::from_millis(4),
            3,
        ));
        let v = r
            .run("test", || async {
                if calls.fetch_add(1, Ordering::Relaxed) < 3 {
                    Err(refused())
                } else {
                    Ok(5)
                }
            })
            .await
            .unwrap();
        assert_eq!((v, calls.load(Ordering::Relaxed)), (5, 4));
    }

    #[tokio::test]
    async fn final_errors_are_not_retried() {
        let calls = AtomicU32::new(0);
        let mut r = Retry::new(Backoff::new(3));
        let e = r
            .run("test", || async {
                calls.fetch_add(1, Ordering::Relaxed);
                Err::<(), _>(ClientError::Api {
                    status: 401,
                    error: flyby_api::ApiError::new(flyby_api::ErrorCode::Unauthorized, "no"),
                    url: "u".into(),
                })
            })
            .await
            .unwrap_err();
        assert_eq!(e.status(), Some(401));
        assert_eq!(calls.load(Ordering::Relaxed), 1);
    }

    #[tokio::test]
    async fn a_deadline_bounds_the_retries() {
        // The rule: no try is scheduled to start after the deadline. A timer may wake a little
        // late on a loaded machine, so each try's start is checked against the deadline plus
        // the lateness of the sleep before it, and a Retry that ignored the deadline would
        // never return (the outer timeout catches that).
        let starts = std::sync::Mutex::new(Vec::new());
        let budget = Duration::from_millis(300);
        let started = Instant::now();
        let deadline = started + budget;
        let mut r = Retry::new(Backoff::with_limits(
            Duration::from_millis(10),
            Duration::from_millis(40),
            3,
        ))
        .until(deadline);
        let e = tokio::time::timeout(
            Duration::from_secs(10),
            r.run("test", || async {
                starts.lock().unwrap().push(Instant::now());
                Err::<(), _>(refused())
            }),
        )
        .await
        .expect("the deadline ends the retries")
        .unwrap_err();
        assert!(e.is_transient());
        let starts = starts.into_inner().unwrap();
        // Delays never exceed 40 ms, so at least budget / 40 ms tries fit before the deadline.
        assert!(starts.len() >= 4, "{} tries", starts.len());
        // The waits are at least 10 ms · (1 - jitter), so the tries are bounded too.
        assert!(starts.len() <= 60, "{} tries", starts.len());
        for w in starts.windows(2) {
            let gap = w[1] - w[0];
            assert!(gap >= Duration::from_millis(1), "tries {gap:?} apart");
        }
        // The last try was scheduled before the deadline: it started within one maximum
        // delay of it, and none started later than timer lateness past it.
        let last = *starts.last().unwrap();
        assert!(
            last + Duration::from_millis(50) > deadline,
            "gave up early: {:?}",
            last - started
        );
        assert!(
            last < deadline + Duration::from_millis(250),
            "a try started {:?} after the deadline",
            last - deadline
        );
    }

    #[tokio::test]
    async fn the_stop_flag_ends_a_wait_at_once() {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(50)).await;
            s.store(true, Ordering::Relaxed);
        });
        let started = Instant::now();
        let mut r = Retry::new(Backoff::with_limits(
            Duration::from_secs(5),
            Duration::from_secs(10),
            3,
        ))
        .stop_on(stop);
        let e = r
            .run("test", || async { Err::<(), _>(refused()) })
            .await
            .unwrap_err();
        assert!(e.is_transient());
        assert!(
            started.elapsed() < Duration::from_secs(2),
            "{:?}",
            started.elapsed()
        );
    }

    #[tokio::test]
    async fn run_if_keeps_requests_that_may_have_arrived_from_being_resent() {
        let calls = AtomicU32::new(0);
        let mut r = Retry::new(Backoff::with_limits(
            Duration::from_millis(1),
            Duration::from_millis(2),
            3,
        ));
        let e = r
            .run_if("submit", ClientError::is_safe_to_resend, || async {
                calls.fetch_add(1, Ordering::Relaxed);
                Err::<(), _>(ClientError::Transport(TransportError {
                    method: "POST".into(),
                    url: "u".into(),
                    kind: TransportKind::Timeout,
                    message: "timed out".into(),
                }))
            })
            .await
            .unwrap_err();
        assert!(e.is_transient());
        assert_eq!(calls.load(Ordering::Relaxed), 1);
    }
}
