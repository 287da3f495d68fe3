//! The job runner: claims queued jobs from the store one at a time under a lease it renews,
//! runs them off the async runtime, records progress, honours cancellation (asked on any
//! replica) at safe points, and stores the result only while it still holds the lease.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

use super::state::Shared;
use std::ops::ControlFlow;

use crate::app::evaluate_test_events;
use crate::data::spmd;
use crate::jobs::{Job, JobSpec, JobState, Standing};
use crate::reach::ValueFunctionName;
use crate::store::evaluations::{JobCompletion, RunOrigin};
use crate::store::events::{self, ImportOutcome};
use crate::store::jobs;
use crate::store::replicas::{self, Replica};
use crate::store::splits::Split;
use crate::store::{Backend, StoreError};

/// Runs queued jobs until the process ends; `wake` is notified when a job is submitted.
/// Records this replica in the store (and renews it) so that the others can see which
/// artifact set it serves.
pub async fn run(state: Shared, wake: Arc<Notify>, address: String) {
    let me = Replica {
        id: state.replica.clone(),
        artifact_set: state.artifact_set.id.clone(),
        address,
        version: env!("CARGO_PKG_VERSION").into(),
        started_at: String::new(),
        seen_at: String::new(),
    };
    let parts = serde_json::to_value(&state.artifact_set.parts).unwrap_or_default();
    if let Err(e) = replicas::register(&state.store, &me, &parts).await {
        tracing::error!("cannot record this replica in the store: {e}");
    }
    let heartbeat = {
        let state = state.clone();
        tokio::spawn(async move {
            let every = Duration::from_secs_f64(state.config.service.job_lease_s / 3.0);
            loop {
                tokio::time::sleep(every).await;
                if let Err(e) = replicas::heartbeat(&state.store, &state.replica).await {
                    tracing::warn!("cannot renew this replica's record: {e}");
                }
            }
        })
    };
    // One process per SQLite store: whatever it left running died with it.
    if state.store.backend() == Backend::Sqlite {
        match jobs::requeue_interrupted(&state.store).await {
            Ok(0) => {}
            Ok(n) => tracing::info!("{n} job(s) interrupted by the last shutdown queued again"),
            Err(e) => tracing::error!("cannot requeue interrupted jobs: {e}"),
        }
    }
    let _heartbeat = AbortOnDrop(heartbeat);
    // Poll at least every third of a lease: jobs submitted to other replicas and jobs of a
    // dead replica are taken up in time.
    let poll = Duration::from_secs_f64((state.config.service.job_lease_s / 3.0).min(2.0));
    loop {
        match jobs::claim_next(&state.store, state.claimant()).await {
            Ok(Some(job)) => run_one(&state, job).await,
            Ok(None) => {
                let _ = tokio::time::timeout(poll, wake.notified()).await;
            }
            Err(e) => {
                tracing::error!("job runner: {e}");
                tokio::time::sleep(poll).await;
            }
        }
    }
}

/// Aborts a task when dropped (when the runner is aborted at shutdown).
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// A running job's link to the store: renews its lease in the background and tells the
/// work whether to go on.
#[derive(Clone)]
struct Lease {
    state: Shared,
    id: String,
    /// Set once cancellation was asked for or the lease was lost.
    stop: Arc<AtomicU8>,
}

const GO_ON: u8 = 0;
const CANCEL: u8 = 1;
const LOST: u8 = 2;

impl Lease {
    fn standing(&self) -> Standing {
        match self.stop.load(Ordering::Relaxed) {
            GO_ON => Standing::Held,
            CANCEL => Standing::CancelRequested,
            _ => Standing::Lost,
        }
    }

    fn note(&self, standing: Standing) -> Standing {
        let code = match standing {
            Standing::Held => GO_ON,
            Standing::CancelRequested => CANCEL,
            Standing::Lost => LOST,
        };
        self.stop.fetch_max(code, Ordering::Relaxed);
        self.standing()
    }

    /// Records progress and renews the lease; where the job stands. A store that does not
    /// answer this once is no reason to fail the job: the background renewal tries again,
    /// and the standing known so far holds.
    async fn progress(&self, progress: f64, message: &str) -> Result<Standing, String> {
        match jobs::renew(&self.state.store, &self.id, self.state.claimant(), Some((progress, message))).await {
            Ok(standing) => Ok(self.note(standing)),
            Err(e) => {
                tracing::warn!(job = %self.id, "cannot record the job's progress: {e}");
                Ok(self.standing())
            }
        }
    }

    /// Renews the lease every third of it until dropped.
    fn keep(&self) -> AbortOnDrop {
        let lease = self.clone();
        AbortOnDrop(tokio::spawn(async move {
            let every = Duration::from_secs_f64(lease.state.config.service.job_lease_s / 3.0);
            loop {
                tokio::time::sleep(every).await;
                match jobs::renew(&lease.state.store, &lease.id, lease.state.claimant(), None).await {
                    Ok(standing) => {
                        lease.note(standing);
                    }
                    Err(e) => tracing::warn!(job = %lease.id, "cannot renew the job's lease: {e}"),
                }
            }
        }))
    }
}

async fn run_one(state: &Shared, job: Job) {
    let kind = job.spec.kind().as_str();
    tracing::info!(job = %job.id, kind, attempt = job.attempts, replica = %state.replica, "job started");
    state.metrics.jobs_claimed.inc();
    let lease = Lease { state: state.clone(), id: job.id.clone(), stop: Arc::new(AtomicU8::new(GO_ON)) };
    let _renewing = lease.keep();
    let outcome = match &job.spec {
        JobSpec::ImportSpmd { dir } => import(state, &lease, Path::new(dir)).await,
        JobSpec::Evaluate { scored_by } => evaluate(state, &lease, *scored_by).await,
    };
    // Recorded in the run's own transaction while the lease was held: done, whatever a
    // renewal after the commit says.
    if let Ok(JobEnd::Recorded(message)) = &outcome {
        tracing::info!(job = %job.id, status = "succeeded", "job finished: {message}");
        state.metrics.jobs_finished.with_label_values(&[kind, JobState::Succeeded.as_str()]).inc();
        return;
    }
    if lease.standing() == Standing::Lost {
        tracing::warn!(job = %job.id, "job given up: its lease expired and another replica took it over");
        return;
    }
    let (end, message, result) = match outcome {
        Ok(JobEnd::Recorded(_)) => unreachable!("handled above"),
        Ok(JobEnd::Done(message, result)) => (JobState::Succeeded, message, Some(result)),
        Ok(JobEnd::Canceled(message)) => (JobState::Canceled, message, None),
        Err(message) => (JobState::Failed, message, None),
    };
    match jobs::finish(&state.store, &job.id, &state.replica, end, &message, result.as_ref()).await {
        Ok(true) => {
            tracing::info!(job = %job.id, status = end.as_str(), "job finished: {message}");
            state.metrics.jobs_finished.with_label_values(&[kind, end.as_str()]).inc();
        }
        Ok(false) => tracing::warn!(job = %job.id, "job's end not recorded: another replica holds it now"),
        Err(e) => tracing::error!(job = %job.id, "cannot record the job's end: {e}"),
    }
}

enum JobEnd {
    /// Succeeded, and its end was recorded with its result (in one transaction).
    Recorded(String),
    Done(String, serde_json::Value),
    Canceled(String),
}

/// Runs Table I on the test split and stores it as an evaluation run; the safe points for
/// cancellation are between policies (nothing is stored until the end, in one transaction).
async fn evaluate(state: &Shared, lease: &Lease, scored_by: Option<ValueFunctionName>) -> Result<JobEnd, String> {
    let job_id = lease.id.as_str();
    let scored_by = scored_by.unwrap_or(state.config.evaluation.scored_by);
    if state.models.value(scored_by).is_none() {
        return Err(format!("the {} value function is not configured", scored_by.as_str()));
    }
    if lease.progress(0.0, "loading the test events").await? != Standing::Held {
        return Ok(JobEnd::Canceled("canceled before it started; nothing was stored".into()));
    }
    // No policy is scored on events it may have been trained on: the splits must be the
    // ones it was trained with (an import since then reassigns them).
    let fp = events::current_fingerprint(&state.store).await.map_err(|e| e.to_string())?;
    if let Some(p) = state.models.policies.iter().find(|p| p.meta.data_fingerprint != fp) {
        return Err(format!(
            "the store's events changed since the {} policy was trained (an import reassigns the splits); \
             run `cyclesafe precompute` and restart the service",
            p.meta.name.as_str()
        ));
    }
    let test = events::load_split(&state.store, Split::Test).await.map_err(|e| e.to_string())?;
    // The evaluation is CPU work like any other: it waits for a slot.
    let permit = state.cpu.wait().await.map_err(|e| e.to_string())?;
    let shared = state.clone();
    let held = lease.clone();
    let handle = tokio::runtime::Handle::current();
    let outcome = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let progress = |f: f64, what: &str| {
            let message = format!("running {what}");
            match handle.block_on(held.progress(0.95 * f, &message)).unwrap_or_else(|_| held.standing()) {
                Standing::Held => ControlFlow::Continue(()),
                Standing::CancelRequested | Standing::Lost => ControlFlow::Break(()),
            }
        };
        let policies = shared.models.policies.iter().map(|p| &**p);
        let s = &shared;
        match evaluate_test_events(&s.config, &s.nav, &s.models.values, policies, &test, scored_by, progress) {
            Ok(done) => Ok(Some(done)),
            Err(err) if err.is::<crate::eval::Cancelled>() => Ok(None),
            Err(err) => Err(format!("{err:#}")),
        }
    })
    .await
    .map_err(|e| format!("the evaluation panicked: {e}"))??;
    let Some((evaluation, summary)) = outcome else {
        return Ok(JobEnd::Canceled("canceled between policies; nothing was stored".into()));
    };
    let config = serde_json::to_value(&state.config).map_err(|e| e.to_string())?;
    // The run, its rows and the job's end in one transaction: a crash leaves either nothing
    // (the job runs again) or everything.
    let message = format!(
        "{} events x {} rows of Table I ({} seeds each) in {:.2} s",
        summary.events,
        summary.tables.first().map_or(0, |t| t.rows.len()),
        summary.seeds,
        summary.wall_time_s
    );
    let origin = RunOrigin {
        artifact_set: Some(&state.artifact_set.id),
        job: Some(JobCompletion { id: job_id, owner: &state.replica, message: &message }),
    };
    let run_id = match crate::app::save_run(&state.store, &config, scored_by, &summary, &evaluation.rows, origin).await
    {
        Ok(id) => id,
        Err(StoreError::LeaseLost(_)) => {
            lease.note(Standing::Lost);
            return Ok(JobEnd::Canceled("lease lost; nothing was stored".into()));
        }
        Err(e) => return Err(e.to_string()),
    };
    Ok(JobEnd::Recorded(format!("evaluation run {run_id}: {message}")))
}

/// Imports SPMD tables; the safe point for cancellation is after reading, before storing
/// (the store write is one transaction).
async fn import(state: &Shared, lease: &Lease, dir: &Path) -> Result<JobEnd, String> {
    // The tables themselves must resolve below the roots too (a symlink in an allowed
    // directory may point anywhere).
    for kind in [spmd::TableKind::FrontTargets, spmd::TableKind::Wsu, spmd::TableKind::Lane] {
        let path = spmd::table::find_table(dir, kind).map_err(|e| e.to_string())?;
        if crate::app::import::below_roots(&path, &state.import_roots).is_none() {
            return Err(format!("{} resolves outside the import roots (service.import_roots)", kind.name()));
        }
    }
    let shared = state.clone();
    let held = lease.clone();
    let handle = tokio::runtime::Handle::current();
    let owned = dir.to_owned();
    let (found, report) = tokio::task::spawn_blocking(move || {
        let last = std::cell::Cell::new(Instant::now());
        let progress = |kind: spmd::TableKind, rows: u64, read: u64, total: u64| {
            if last.get().elapsed() < Duration::from_millis(500) {
                return;
            }
            last.set(Instant::now());
            // Three tables, a third of the progress each.
            let table = match kind {
                spmd::TableKind::FrontTargets => 0.0,
                spmd::TableKind::Wsu => 1.0,
                spmd::TableKind::Lane => 2.0,
            };
            let p = (table + read as f64 / total.max(1) as f64) / 3.0 * 0.95;
            let message = format!("reading {}: {rows} rows", kind.name());
            let _ = handle.block_on(held.progress(p, &message));
        };
        spmd::read_spmd_dir(&owned, &shared.config.data, &progress)
    })
    .await
    .map_err(|e| format!("the import panicked: {e}"))?
    .map_err(|e| e.to_string())?;
    if lease.progress(0.95, "storing the events").await? != Standing::Held {
        return Ok(JobEnd::Canceled("canceled after reading, before storing; the store is unchanged".into()));
    }
    let outcome =
        crate::app::store_import(&state.config, &state.store, "spmd", dir, &found, &report, serde_json::json!({}))
            .await
            .map_err(|e| e.to_string())?;
    let message = match &outcome {
        ImportOutcome::Imported { dataset_id, inserted, duplicates } => {
            format!("stored as dataset {dataset_id}: {inserted} events inserted, {duplicates} already present")
        }
        ImportOutcome::AlreadyImported { dataset_id } => format!("imported before as dataset {dataset_id}; unchanged"),
    };
    Ok(JobEnd::Done(message, serde_json::json!({ "report": report, "outcome": outcome })))
}
