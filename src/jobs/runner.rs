//! The job runner (docs/architecture.md, "Jobs"): claims queued jobs of the kinds it runs
//! under a lease it renews, runs as many at once as its slots allow (one slot per
//! CPU-bound job; coordinators such as a sweep take none), records progress, honours
//! cancellation (asked on any replica) at safe points, stores the result only while it
//! still holds the lease, and at shutdown hands its jobs back to the queue at their next
//! safe point. What a job does is a body ([`Bodies`]), written in `app/`.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Duration;

use tokio::sync::{Notify, watch};
use tokio::task::JoinSet;

use super::{Claimant, Job, JobState, KindInfo, Standing};
use crate::store::jobs;
use crate::store::replicas::{self, Replica};
use crate::store::{Backend, Store};

/// How a body ended.
#[derive(Debug)]
pub enum JobEnd {
    /// Succeeded, and its end was recorded with its result (in one transaction).
    Recorded(String),
    /// Succeeded with this message and result.
    Done(String, serde_json::Value),
    /// Stopped at a safe point (cancellation, a lost lease or a shutdown); the message
    /// says what was kept.
    Canceled(String),
    /// Its process died under it (a child killed, say by the kernel's OOM killer): queued
    /// again while it has attempts left ([`super::MAX_ATTEMPTS`]), failed after that.
    Crashed(String),
    /// Not for this process after all (it switched away from the artifact set the job is
    /// pinned to): back to the queue for a replica that serves it, the claim counted (so
    /// that a job no replica takes ends, [`super::MAX_ATTEMPTS`]).
    HandBack(String),
}

/// A body's outcome: its end, or the error that failed it.
pub type Outcome = Result<JobEnd, String>;

/// What jobs do: one body per kind, chosen by the job's spec.
pub trait Bodies: Send + Sync + 'static {
    /// Runs `job`, checking `lease` at its safe points.
    fn run(&self, job: Job, lease: Lease) -> Pin<Box<dyn Future<Output = Outcome> + Send>>;
}

/// What the runner tells whoever watches it (metrics, logs).
#[derive(Clone, Copy, Debug)]
pub enum RunnerEvent {
    /// A job of this kind was claimed.
    Claimed(&'static str),
    /// A job of this kind ended in this state.
    Finished(&'static str, JobState),
}

/// Who runs jobs, with what, and how many at once.
pub struct Runner {
    /// The store the queue is in.
    pub store: Store,
    /// This process as the replicas table shows it.
    pub me: Replica,
    /// The artifacts it serves (recorded beside it), as JSON.
    pub parts: serde_json::Value,
    /// How long a claim or renewal holds [s].
    pub lease_s: f64,
    /// The kinds it claims.
    pub kinds: Vec<KindInfo>,
    /// Every kind this version knows (the registry): a job of another kind is claimed and
    /// failed, so that it does not wait forever.
    pub known: Vec<KindInfo>,
    /// How many CPU-bound jobs it runs at once.
    pub slots: usize,
    /// Told of claims and ends.
    pub observe: Arc<dyn Fn(RunnerEvent) + Send + Sync>,
    /// The artifact set it serves at the moment of a claim (a server's changes with a
    /// reload; a worker serves none): jobs pinned to another set are left to others.
    pub serving: Arc<dyn Fn() -> String + Send + Sync>,
}

/// Coordinating jobs (a sweep waiting on its children) a runner holds at once beside its
/// slots.
const MAX_COORDINATORS: usize = 8;

/// Who a lease belongs to.
struct Holder {
    replica: String,
    lease_s: f64,
}

impl Holder {
    fn claimant<'a>(&'a self, artifact_set: &'a str, kinds: &'a [&'a str], known: &'a [&'a str]) -> Claimant<'a> {
        Claimant { replica: &self.replica, artifact_set, lease_s: self.lease_s, kinds, known }
    }
}

impl Runner {
    /// Runs jobs until `shutdown` turns true; then asks the running ones to stop at their
    /// next safe point (each goes back to the queue) and returns once they have. `wake` is
    /// notified when a job is submitted here.
    pub async fn run(self, bodies: Arc<dyn Bodies>, wake: Arc<Notify>, mut shutdown: watch::Receiver<bool>) {
        if let Err(e) = replicas::register(&self.store, &self.me, &self.parts).await {
            tracing::error!("cannot record this process in the store's replicas: {e}");
        }
        let every = Duration::from_secs_f64(self.lease_s / 3.0);
        let _heartbeat = {
            let (store, id) = (self.store.clone(), self.me.id.clone());
            AbortOnDrop(tokio::spawn(async move {
                loop {
                    tokio::time::sleep(every).await;
                    if let Err(e) = replicas::heartbeat(&store, &id).await {
                        tracing::warn!("cannot renew this process's record: {e}");
                    }
                }
            }))
        };
        // One process per SQLite store runs jobs: whatever it left running died with it. (A
        // runner of no kinds, a server whose jobs workers run, leaves the queue alone.)
        if self.store.backend() == Backend::Sqlite && !self.kinds.is_empty() {
            match jobs::requeue_interrupted(&self.store).await {
                Ok(0) => {}
                Ok(n) => tracing::info!("{n} job(s) interrupted by the last shutdown queued again"),
                Err(e) => tracing::error!("cannot requeue interrupted jobs: {e}"),
            }
        }
        let holder = Arc::new(Holder { replica: self.me.id.clone(), lease_s: self.lease_s });
        // Poll at least every third of a lease: jobs submitted elsewhere and jobs of a dead
        // replica are taken up in time.
        let poll = every.min(Duration::from_secs(2));
        let mut running: JoinSet<()> = JoinSet::new();
        // Each running job's task, whether it holds a CPU slot, and its stop flag.
        let mut stops: Vec<(tokio::task::Id, bool, Arc<AtomicU8>)> = Vec::new();
        let (mut cpu, mut coordinators) = (0usize, 0usize);
        let known: Vec<&str> = self.known.iter().map(|k| k.name).collect();
        while !*shutdown.borrow() {
            let kinds: Vec<&str> = self
                .kinds
                .iter()
                .filter(|k| if k.uses_cpu { cpu < self.slots } else { coordinators < MAX_COORDINATORS })
                .map(|k| k.name)
                .collect();
            let serving = (self.serving)();
            let claimed = if kinds.is_empty() {
                Ok(None)
            } else {
                jobs::claim_next(&self.store, holder.claimant(&serving, &kinds, &known)).await
            };
            match claimed {
                Ok(Some(job)) => {
                    // A kind this version does not know runs (and fails at once) as a
                    // CPU-bound one.
                    let info = self.known.iter().find(|k| k.name == job.kind).copied().unwrap_or(UNKNOWN);
                    let uses_cpu = info.uses_cpu;
                    *(if uses_cpu { &mut cpu } else { &mut coordinators }) += 1;
                    let stop = Arc::new(AtomicU8::new(GO_ON));
                    let lease = Lease {
                        store: self.store.clone(),
                        id: job.id.clone(),
                        holder: holder.clone(),
                        stop: stop.clone(),
                    };
                    let (bodies, observe) = (bodies.clone(), self.observe.clone());
                    let handle = running.spawn(async move { run_one(&*bodies, &*observe, info, job, lease).await });
                    stops.push((handle.id(), uses_cpu, stop));
                    continue;
                }
                Ok(None) => {}
                Err(e) => tracing::error!("job runner: {e}"),
            }
            tokio::select! {
                Some(done) = running.join_next_with_id() => {
                    let id = match done {
                        Ok((id, ())) => id,
                        Err(e) => {
                            // Its lease lapses and another process takes the job over.
                            tracing::error!("a job's task ended abnormally: {e}");
                            e.id()
                        }
                    };
                    if let Some(k) = stops.iter().position(|(t, _, _)| *t == id) {
                        let (_, uses_cpu, _) = stops.swap_remove(k);
                        *(if uses_cpu { &mut cpu } else { &mut coordinators }) -= 1;
                    }
                }
                _ = tokio::time::timeout(poll, wake.notified()) => {}
                // A dropped sender means no shutdown will ever be asked for.
                _ = async { if shutdown.changed().await.is_err() { std::future::pending::<()>().await } } => {}
            }
        }
        if !running.is_empty() {
            tracing::info!("stopping: {} running job(s) go back to the queue at their next safe point", running.len());
        }
        for (_, _, stop) in &stops {
            stop.fetch_max(RELEASE, Ordering::Relaxed);
        }
        while running.join_next().await.is_some() {}
    }
}

/// Aborts a task when dropped.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// A running job's link to the store: renews its lease in the background and tells the
/// body whether to go on.
#[derive(Clone)]
pub struct Lease {
    store: Store,
    id: String,
    holder: Arc<Holder>,
    /// Raised once this process stops, cancellation was asked for or the lease was lost.
    stop: Arc<AtomicU8>,
}

const GO_ON: u8 = 0;
const RELEASE: u8 = 1;
const CANCEL: u8 = 2;
const LOST: u8 = 3;

impl Lease {
    /// The job's id.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The process that holds it.
    pub fn replica(&self) -> &str {
        &self.holder.replica
    }

    /// Where the job stands, as last heard.
    pub fn standing(&self) -> Standing {
        match self.stop.load(Ordering::Relaxed) {
            GO_ON => Standing::Held,
            RELEASE => Standing::Releasing,
            CANCEL => Standing::CancelRequested,
            _ => Standing::Lost,
        }
    }

    /// Records what the store said (a standing only ever worsens); the standing now.
    pub fn note(&self, standing: Standing) -> Standing {
        let code = match standing {
            Standing::Held => GO_ON,
            Standing::Releasing => RELEASE,
            Standing::CancelRequested => CANCEL,
            Standing::Lost => LOST,
        };
        self.stop.fetch_max(code, Ordering::Relaxed);
        self.standing()
    }

    /// Records progress and renews the lease; where the job stands. A store that does not
    /// answer this once is no reason to fail the job: the background renewal tries again,
    /// and the standing known so far holds.
    pub async fn progress(&self, progress: f64, message: &str) -> Standing {
        let by = self.holder.claimant("", &[], &[]);
        match jobs::renew(&self.store, &self.id, by, Some((progress, message))).await {
            Ok(standing) => self.note(standing),
            Err(e) => {
                tracing::warn!(job = %self.id, "cannot record the job's progress: {e}");
                self.standing()
            }
        }
    }

    /// Renews the lease every third of it until dropped.
    fn keep(&self) -> AbortOnDrop {
        let lease = self.clone();
        AbortOnDrop(tokio::spawn(async move {
            let every = Duration::from_secs_f64(lease.holder.lease_s / 3.0);
            loop {
                tokio::time::sleep(every).await;
                match jobs::renew(&lease.store, &lease.id, lease.holder.claimant("", &[], &[]), None).await {
                    Ok(standing) => {
                        lease.note(standing);
                    }
                    Err(e) => tracing::warn!(job = %lease.id, "cannot renew the job's lease: {e}"),
                }
            }
        }))
    }
}

/// How long a runner waits for a store that is away (a restart) to record a job's end.
const STORE_PATIENCE: Duration = Duration::from_secs(60);

/// Whether a job queued again keeps the claim it was given among its attempts.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Claim {
    /// It counts (the process died under it, or it was not for this process).
    Counted,
    /// It does not (its process is stopping).
    NotCounted,
}

/// Queues job `id`, held by `replica`, again with `message`, waiting out a store that is away.
async fn requeue(lease: &Lease, id: &str, replica: &str, message: &str, claim: Claim) {
    let again = || async move {
        match claim {
            Claim::Counted => jobs::retry(&lease.store, id, replica, message).await,
            Claim::NotCounted => jobs::release(&lease.store, id, replica, message).await,
        }
    };
    match crate::store::retrying("queueing a job again", STORE_PATIENCE, again).await {
        Ok(true) => tracing::info!(job = %id, "job queued again: {message}"),
        Ok(false) => tracing::warn!(job = %id, "job not queued again: another replica holds it now"),
        Err(e) => tracing::error!(job = %id, "cannot queue the job again (its lease will expire): {e}"),
    }
}

/// What the runner and metrics call a job of a kind this version does not know.
const UNKNOWN: KindInfo = KindInfo { name: "unknown", uses_cpu: true };

async fn run_one(
    bodies: &dyn Bodies,
    observe: &(dyn Fn(RunnerEvent) + Send + Sync),
    info: KindInfo,
    job: Job,
    lease: Lease,
) {
    let kind = info.name;
    let (id, replica, attempts) = (job.id.clone(), lease.replica().to_owned(), job.attempts);
    tracing::info!(job = %id, kind = job.kind.as_str(), attempt = job.attempts, %replica, "job started");
    observe(RunnerEvent::Claimed(kind));
    let _renewing = lease.keep();
    let outcome = bodies.run(job, lease.clone()).await;
    // Recorded in the body's own transaction while the lease was held: done, whatever a
    // renewal after the commit says.
    if let Ok(JobEnd::Recorded(message)) = &outcome {
        tracing::info!(job = %id, status = "succeeded", "job finished: {message}");
        observe(RunnerEvent::Finished(kind, JobState::Succeeded));
        return;
    }
    // A process that died under a job being canceled or handed back: what was asked of it
    // stands (it is not an attempt that failed).
    let outcome = match (outcome, lease.standing()) {
        (Ok(JobEnd::Crashed(why)), Standing::Releasing | Standing::CancelRequested) => {
            Ok(JobEnd::Canceled(format!("stopped: {why}")))
        }
        (outcome, _) => outcome,
    };
    match lease.standing() {
        Standing::Lost => {
            tracing::warn!(job = %id, "job given up: its lease expired and another replica took it over");
            return;
        }
        Standing::Held if matches!(outcome, Ok(JobEnd::HandBack(_))) => {
            let Ok(JobEnd::HandBack(message)) = outcome else { unreachable!("matched above") };
            requeue(&lease, &id, &replica, &message, Claim::Counted).await;
            return;
        }
        Standing::Releasing if matches!(outcome, Ok(JobEnd::Canceled(_) | JobEnd::HandBack(_))) => {
            let message = format!("handed back by {replica}, which stopped; queued again");
            requeue(&lease, &id, &replica, &message, Claim::NotCounted).await;
            return;
        }
        _ => {}
    }
    let outcome = match outcome {
        Ok(JobEnd::Crashed(why)) if attempts < super::MAX_ATTEMPTS => {
            let message = format!("{why}; queued again (attempt {attempts} of {})", super::MAX_ATTEMPTS);
            requeue(&lease, &id, &replica, &message, Claim::Counted).await;
            return;
        }
        Ok(JobEnd::Crashed(why)) => Err(format!("given up after {attempts} attempts: {why}")),
        other => other,
    };
    let (end, message, result) = match outcome {
        Ok(JobEnd::Recorded(_) | JobEnd::Crashed(_)) => unreachable!("handled above"),
        // Asked to cancel meanwhile: that stands.
        Ok(JobEnd::HandBack(_)) => {
            (JobState::Canceled, "canceled before it ran (its replica had switched artifact sets)".to_owned(), None)
        }
        Ok(JobEnd::Done(message, result)) => (JobState::Succeeded, message, Some(result)),
        Ok(JobEnd::Canceled(message)) => (JobState::Canceled, message, None),
        Err(message) => (JobState::Failed, message, None),
    };
    let finish = || jobs::finish(&lease.store, &id, &replica, end, &message, result.as_ref());
    match crate::store::retrying("recording a job's end", STORE_PATIENCE, finish).await {
        Ok(true) => {
            tracing::info!(job = %id, status = end.as_str(), "job finished: {message}");
            observe(RunnerEvent::Finished(kind, end));
        }
        Ok(false) => tracing::warn!(job = %id, "job's end not recorded: another replica holds it now"),
        Err(e) => tracing::error!(job = %id, "cannot record the job's end: {e}"),
    }
}
