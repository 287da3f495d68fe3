//! Dynamic batching in front of a model, after text-embeddings-inference's design: requests
//! wait in a bounded queue; one batching task per model takes what is queued (up to
//! `max_rows` rows, waiting at most `max_wait` for more once it has something), runs the
//! model once on all of it and answers each request with its own rows.
//!
//! A request is refused (429) only when the queue is full. The batching task is a task of the
//! async runtime, so that handing a request over costs no thread switch; a batch of at most
//! [`INLINE_ROWS`] rows (tens of microseconds of model time) runs on it, a larger one on the
//! blocking pool. A request larger than `max_rows` runs alone.

use std::sync::Arc;
use std::time::{Duration, Instant};

use prometheus::{Histogram, IntCounter, IntGauge};
use tokio::sync::mpsc::error::TrySendError;
use tokio::sync::{mpsc, oneshot};

use super::metrics::Metrics;

/// Batches of at most this many rows run on the batching task itself.
pub const INLINE_ROWS: usize = 64;

/// How a batcher batches (`service.batching`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchSettings {
    /// Requests that may wait in the queue; beyond it they are refused.
    pub queue: usize,
    /// Most rows per model call (a single larger request runs alone).
    pub max_rows: usize,
    /// How long the batching task waits for more requests once it holds some.
    pub max_wait: Duration,
}

/// Why a request was not answered.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BatchError {
    /// The queue is full: retry later.
    #[error("the {model} queue is full")]
    Full {
        /// The model's name.
        model: String,
    },
    /// The model failed on the batch this request was part of.
    #[error("{0}")]
    Failed(String),
    /// The batching task is gone (the service is shutting down).
    #[error("the {model} batcher has stopped")]
    Stopped {
        /// The model's name.
        model: String,
    },
}

/// What a model does with all the rows of a batch: one output per input row, in order.
pub type RunBatch<S, T> = Arc<dyn Fn(&[S]) -> Result<Vec<T>, String> + Send + Sync>;

struct Request<S, T> {
    rows: Vec<S>,
    queued: Instant,
    reply: Reply<T>,
}

struct BatchMetrics {
    depth: IntGauge,
    rows: Histogram,
    queued: Histogram,
    rejected: IntCounter,
}

/// The sending side of one model's queue.
pub struct Batcher<S, T> {
    model: String,
    tx: mpsc::Sender<Request<S, T>>,
    depth: IntGauge,
    rejected: IntCounter,
}

impl<S: Send + Sync + 'static, T: Send + 'static> Batcher<S, T> {
    /// Starts the batching task of `model` (its name in metrics and errors) on the current
    /// runtime.
    pub fn spawn(model: &str, settings: BatchSettings, metrics: &Metrics, run: RunBatch<S, T>) -> Self {
        let m = BatchMetrics {
            depth: metrics.batch_queue_depth.with_label_values(&[model]),
            rows: metrics.batch_rows.with_label_values(&[model]),
            queued: metrics.batch_queue_seconds.with_label_values(&[model]),
            rejected: metrics.batch_rejected.with_label_values(&[model]),
        };
        let (tx, rx) = mpsc::channel(settings.queue);
        let (depth, rejected) = (m.depth.clone(), m.rejected.clone());
        tokio::spawn(work(rx, settings, m, run));
        Self { model: model.to_owned(), tx, depth, rejected }
    }

    /// Queues `rows` and waits for their outputs, in order.
    pub async fn submit(&self, rows: Vec<S>) -> Result<Vec<T>, BatchError> {
        let (reply, answer) = oneshot::channel();
        // Count before sending so that the batcher's decrement never comes first.
        self.depth.inc();
        if let Err(e) = self.tx.try_send(Request { rows, queued: Instant::now(), reply }) {
            self.depth.dec();
            return Err(match e {
                TrySendError::Full(_) => {
                    self.rejected.inc();
                    BatchError::Full { model: self.model.clone() }
                }
                TrySendError::Closed(_) => BatchError::Stopped { model: self.model.clone() },
            });
        }
        match answer.await {
            Ok(r) => r.map_err(BatchError::Failed),
            Err(_) => Err(BatchError::Stopped { model: self.model.clone() }),
        }
    }
}

/// The batching task: until every sender is gone, take a batch, run it, answer it.
async fn work<S: Send + Sync + 'static, T: Send + 'static>(
    mut rx: mpsc::Receiver<Request<S, T>>,
    settings: BatchSettings,
    m: BatchMetrics,
    run: RunBatch<S, T>,
) {
    let mut held: Option<Request<S, T>> = None;
    loop {
        let first = match held.take() {
            Some(r) => r,
            None => match rx.recv().await {
                Some(r) => {
                    m.depth.dec();
                    r
                }
                None => return,
            },
        };
        let mut rows = first.rows.len();
        let mut batch = vec![first];
        // Let the handlers that are ready to run queue their requests first: under load this
        // fills the batch at the cost of one trip through the scheduler.
        tokio::task::yield_now().await;
        let deadline = tokio::time::Instant::now() + settings.max_wait;
        while rows < settings.max_rows {
            let next = match rx.try_recv() {
                Ok(r) => r,
                Err(_) if settings.max_wait.is_zero() => break,
                Err(_) => match tokio::time::timeout_at(deadline, rx.recv()).await {
                    Ok(Some(r)) => r,
                    Ok(None) | Err(_) => break,
                },
            };
            m.depth.dec();
            if rows + next.rows.len() > settings.max_rows {
                held = Some(next);
                break;
            }
            rows += next.rows.len();
            batch.push(next);
        }
        // A request whose client has gone (a timeout) is not computed.
        batch.retain(|r| !r.reply.is_closed());
        if batch.is_empty() {
            continue;
        }
        let rows = batch.iter().map(|r| r.rows.len()).sum();
        let now = Instant::now();
        for r in &batch {
            m.queued.observe(now.duration_since(r.queued).as_secs_f64());
        }
        m.rows.observe(rows as f64);
        let mut inputs = Vec::with_capacity(rows);
        let mut replies = Vec::with_capacity(batch.len());
        for r in batch {
            replies.push((r.rows.len(), r.reply));
            inputs.extend(r.rows);
        }
        let outputs = if rows <= INLINE_ROWS {
            // A panicking model fails its batch, as on the blocking pool, and the batcher goes on.
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&inputs)))
                .unwrap_or_else(|_| Err("the model panicked".to_owned()))
        } else {
            let run = run.clone();
            tokio::task::spawn_blocking(move || run(&inputs))
                .await
                .unwrap_or_else(|_| Err("the model panicked".to_owned()))
        };
        answer(replies, rows, outputs);
    }
}

/// Each request gets its slice of the outputs (or the batch's error).
type Reply<T> = oneshot::Sender<Result<Vec<T>, String>>;

fn answer<T>(replies: Vec<(usize, Reply<T>)>, rows: usize, outputs: Result<Vec<T>, String>) {
    let outputs = outputs.and_then(|o| {
        if o.len() == rows { Ok(o) } else { Err(format!("the model gave {} outputs for {rows} inputs", o.len())) }
    });
    match outputs {
        Ok(o) => {
            let mut o = o.into_iter();
            for (n, reply) in replies {
                // A request whose client went away is simply not answered.
                let _ = reply.send(Ok(o.by_ref().take(n).collect()));
            }
        }
        Err(m) => {
            for (_, reply) in replies {
                let _ = reply.send(Err(m.clone()));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    use super::*;

    fn settings(queue: usize, max_rows: usize, wait_ms: u64) -> BatchSettings {
        BatchSettings { queue, max_rows, max_wait: Duration::from_millis(wait_ms) }
    }

    /// A model that doubles its input and records the size of every call.
    fn doubler(calls: Arc<std::sync::Mutex<Vec<usize>>>) -> RunBatch<i64, i64> {
        Arc::new(move |xs: &[i64]| {
            calls.lock().unwrap().push(xs.len());
            Ok(xs.iter().map(|x| 2 * x).collect())
        })
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn concurrent_requests_share_a_call_and_get_their_own_rows() {
        let calls = Arc::new(std::sync::Mutex::new(Vec::new()));
        let b = Arc::new(Batcher::spawn("t", settings(64, 1000, 50), &Metrics::new(), doubler(calls.clone())));
        let tasks: Vec<_> = (0..20i64)
            .map(|i| {
                let b = b.clone();
                tokio::spawn(async move { (i, b.submit(vec![i, i + 100, i + 200]).await) })
            })
            .collect();
        for t in tasks {
            let (i, out) = t.await.unwrap();
            assert_eq!(out.unwrap(), vec![2 * i, 2 * (i + 100), 2 * (i + 200)]);
        }
        let calls = calls.lock().unwrap();
        assert_eq!(calls.iter().sum::<usize>(), 60);
        // With a 50 ms wait, 20 requests sent at once cannot need 20 calls.
        assert!(calls.len() < 20, "calls {calls:?}");
    }

    #[tokio::test]
    async fn batches_respect_max_rows_and_a_large_request_runs_alone() {
        let calls = Arc::new(std::sync::Mutex::new(Vec::new()));
        let b = Arc::new(Batcher::spawn("t", settings(64, 4, 20), &Metrics::new(), doubler(calls.clone())));
        let small: Vec<_> = (0..6)
            .map(|i| {
                let b = b.clone();
                tokio::spawn(async move { b.submit(vec![i, i]).await })
            })
            .collect();
        let big = b.submit((0..9).collect()).await.unwrap();
        assert_eq!(big, (0..9).map(|x| 2 * x).collect::<Vec<_>>());
        for t in small {
            t.await.unwrap().unwrap();
        }
        let calls = calls.lock().unwrap();
        assert!(calls.iter().all(|&n| n <= 4 || n == 9), "calls {calls:?}");
        assert!(calls.contains(&9));
        assert_eq!(calls.iter().sum::<usize>(), 21);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_full_queue_refuses_and_the_rest_are_answered() {
        // The model blocks until released, so the queue fills.
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let release_rx = std::sync::Mutex::new(release_rx);
        let run: RunBatch<i64, i64> = Arc::new(move |xs: &[i64]| {
            release_rx.lock().unwrap().recv().ok();
            Ok(xs.to_vec())
        });
        let metrics = Metrics::new();
        let b = Arc::new(Batcher::spawn("t", settings(2, 1, 0), &metrics, run));
        let answered = Arc::new(AtomicUsize::new(0));
        let mut tasks = Vec::new();
        for i in 0..3 {
            let (b, answered) = (b.clone(), answered.clone());
            tasks.push(tokio::spawn(async move {
                let out = b.submit(vec![i]).await;
                answered.fetch_add(1, Ordering::SeqCst);
                out
            }));
            // Let the worker take the first request before the queue is filled.
            tokio::time::sleep(Duration::from_millis(30)).await;
        }
        // One request is in the model, two wait in the queue: the next one is refused.
        assert_eq!(b.submit(vec![9]).await, Err(BatchError::Full { model: "t".into() }));
        assert_eq!(answered.load(Ordering::SeqCst), 0);
        for _ in 0..3 {
            release_tx.send(()).unwrap();
        }
        for (i, t) in tasks.into_iter().enumerate() {
            assert_eq!(t.await.unwrap().unwrap(), vec![i as i64]);
        }
        assert!(metrics.render().contains("cyclesafe_batch_rejected_total{model=\"t\"} 1"));
    }

    #[tokio::test]
    async fn a_failing_model_fails_every_request_of_its_batch() {
        let run: RunBatch<i64, i64> = Arc::new(|_| Err("no".into()));
        let b = Batcher::spawn("t", settings(4, 8, 0), &Metrics::new(), run);
        assert_eq!(b.submit(vec![1]).await, Err(BatchError::Failed("no".into())));
        let short: RunBatch<i64, i64> = Arc::new(|_| Ok(vec![]));
        let b = Batcher::spawn("t", settings(4, 8, 0), &Metrics::new(), short);
        assert!(matches!(b.submit(vec![1]).await, Err(BatchError::Failed(m)) if m.contains("0 outputs for 1 inputs")));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_request_that_does_not_fit_waits_for_the_next_batch() {
        // The first request occupies the model until released; two of 3 rows then queue
        // behind it with max_rows 4: the second cannot join the first's batch and is held.
        let calls = Arc::new(std::sync::Mutex::new(Vec::new()));
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let release_rx = std::sync::Mutex::new(release_rx);
        let seen = calls.clone();
        let run: RunBatch<i64, i64> = Arc::new(move |xs: &[i64]| {
            seen.lock().unwrap().push(xs.to_vec());
            if xs == [0] {
                release_rx.lock().unwrap().recv().ok();
            }
            Ok(xs.iter().map(|x| x + 1000).collect())
        });
        let b = Arc::new(Batcher::spawn("t", settings(8, 4, 0), &Metrics::new(), run));
        let first = {
            let b = b.clone();
            tokio::spawn(async move { b.submit(vec![0]).await })
        };
        tokio::time::sleep(Duration::from_millis(50)).await;
        let second = {
            let b = b.clone();
            tokio::spawn(async move { b.submit(vec![1, 2, 3]).await })
        };
        tokio::time::sleep(Duration::from_millis(20)).await;
        let third = {
            let b = b.clone();
            tokio::spawn(async move { b.submit(vec![4, 5, 6]).await })
        };
        tokio::time::sleep(Duration::from_millis(20)).await;
        release_tx.send(()).unwrap();
        assert_eq!(first.await.unwrap().unwrap(), vec![1000]);
        assert_eq!(second.await.unwrap().unwrap(), vec![1001, 1002, 1003]);
        let third = tokio::time::timeout(Duration::from_secs(5), third).await.expect("the held request is answered");
        assert_eq!(third.unwrap().unwrap(), vec![1004, 1005, 1006]);
        let calls = calls.lock().unwrap();
        assert_eq!(*calls, vec![vec![0], vec![1, 2, 3], vec![4, 5, 6]], "the held request ran next, alone");
    }

    #[tokio::test]
    async fn large_batches_run_on_the_blocking_pool_and_a_panic_fails_only_its_batch() {
        let run: RunBatch<i64, i64> = Arc::new(|xs: &[i64]| {
            assert!(xs[0] >= 0, "negative input");
            Ok(xs.iter().map(|x| 2 * x).collect())
        });
        let b = Batcher::spawn("t", settings(8, 1000, 0), &Metrics::new(), run);
        let big: Vec<i64> = (0..(INLINE_ROWS as i64 + 36)).collect();
        assert_eq!(b.submit(big.clone()).await.unwrap(), big.iter().map(|x| 2 * x).collect::<Vec<_>>());
        // A panic, inline and on the pool: that batch fails, the next one is answered.
        assert_eq!(b.submit(vec![-1]).await, Err(BatchError::Failed("the model panicked".into())));
        let mut bad = big.clone();
        bad[0] = -1;
        assert_eq!(b.submit(bad).await, Err(BatchError::Failed("the model panicked".into())));
        assert_eq!(b.submit(vec![3]).await.unwrap(), vec![6]);
    }
}
