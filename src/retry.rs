//! The one retry policy of the project's calls to other processes (the store, the artifact
//! store): exponential backoff with `backon`, from a first wait doubling up to a longest one,
//! for as long as the caller is patient, on the errors another try can change; each retry is
//! logged with what was tried and the error.

use std::fmt::Display;
use std::future::Future;
use std::time::Duration;

use backon::{ExponentialBuilder, Retryable};

/// How a caller retries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Policy {
    /// The first wait.
    pub first: Duration,
    /// The longest wait.
    pub longest: Duration,
    /// How long after the first try no other is started (tries and waits together); then
    /// the last error is returned.
    pub patience: Duration,
}

/// Calls `attempt` until it succeeds, returns an error `transient` calls permanent, or
/// `policy.patience` has passed since the first try.
pub async fn retrying<T, E, F, Fut>(
    what: &str,
    policy: Policy,
    mut transient: impl FnMut(&E) -> bool,
    attempt: F,
) -> Result<T, E>
where
    E: Display,
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, E>>,
{
    let backoff = ExponentialBuilder::default()
        .with_min_delay(policy.first)
        .with_max_delay(policy.longest)
        .with_factor(2.0)
        .without_max_times();
    // Patience is wall time, tries included (a try may itself wait, for a pool's connection
    // say): backon's own total bounds only the sleeps.
    let started = std::time::Instant::now();
    attempt
        .retry(backoff)
        .sleep(tokio::time::sleep)
        .when(move |e| transient(e) && started.elapsed() < policy.patience)
        .notify(|e: &E, wait: Duration| tracing::warn!("{what}: {e}; retrying in {wait:?}"))
        .await
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;

    const QUICK: Policy = Policy {
        first: Duration::from_millis(1),
        longest: Duration::from_millis(4),
        patience: Duration::from_millis(50),
    };

    #[tokio::test]
    async fn transient_errors_are_retried_until_success_and_permanent_ones_not_at_all() {
        let calls = AtomicUsize::new(0);
        let flaky = || async {
            let n = calls.fetch_add(1, Ordering::SeqCst);
            if n < 3 { Err(format!("away {n}")) } else { Ok(n) }
        };
        assert_eq!(retrying("flaky", QUICK, |_: &String| true, flaky).await, Ok(3));
        assert_eq!(calls.load(Ordering::SeqCst), 4);
        calls.store(0, Ordering::SeqCst);
        let refused = || async {
            calls.fetch_add(1, Ordering::SeqCst);
            Err::<(), _>("denied".to_owned())
        };
        assert_eq!(retrying("refused", QUICK, |e: &String| e != "denied", refused).await, Err("denied".into()));
        assert_eq!(calls.load(Ordering::SeqCst), 1, "a permanent error is not retried");
    }

    #[tokio::test]
    async fn patience_bounds_the_wall_time_slow_tries_included() {
        let calls = AtomicUsize::new(0);
        let started = std::time::Instant::now();
        let slow = || async {
            calls.fetch_add(1, Ordering::SeqCst);
            tokio::time::sleep(Duration::from_millis(30)).await;
            Err::<(), _>("away".to_owned())
        };
        assert!(retrying("slow", QUICK, |_: &String| true, slow).await.is_err());
        // Tries of 30 ms within a patience of 50 ms: two, not the many that 50 ms of waits
        // alone would allow.
        assert_eq!(calls.load(Ordering::SeqCst), 2);
        assert!(started.elapsed() < Duration::from_secs(5));
    }

    #[tokio::test]
    async fn patience_bounds_the_waiting() {
        let calls = AtomicUsize::new(0);
        let started = std::time::Instant::now();
        let away = || async {
            calls.fetch_add(1, Ordering::SeqCst);
            Err::<(), _>("away".to_owned())
        };
        assert!(retrying("away", QUICK, |_: &String| true, away).await.is_err());
        // Waits of 1, 2, 4, 4, ... ms within 50 ms in all: more than a few tries, and done soon.
        let n = calls.load(Ordering::SeqCst);
        assert!((5..=60).contains(&n), "{n} tries");
        assert!(started.elapsed() < Duration::from_secs(5));
    }
}
