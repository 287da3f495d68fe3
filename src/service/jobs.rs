//! The job runner: takes queued jobs from the store one at a time, runs them off the async
//! runtime, records progress, honours cancellation at safe points, and stores the result.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::Notify;

use super::state::Shared;
use std::ops::ControlFlow;

use crate::app::evaluate_test_events;
use crate::data::spmd;
use crate::reach::ValueFunctionName;
use crate::store::events::{self, ImportOutcome};
use crate::store::jobs::{self, Job, JobSpec, JobState};
use crate::store::splits::Split;

/// Runs queued jobs until the process ends; `wake` is notified when a job is submitted.
pub async fn run(state: Shared, wake: Arc<Notify>) {
    match jobs::requeue_interrupted(&state.store).await {
        Ok(0) => {}
        Ok(n) => tracing::info!("{n} job(s) interrupted by the last shutdown queued again"),
        Err(e) => tracing::error!("cannot requeue interrupted jobs: {e}"),
    }
    loop {
        match jobs::claim_next(&state.store).await {
            Ok(Some(job)) => run_one(&state, job).await,
            Ok(None) => {
                let _ = tokio::time::timeout(Duration::from_secs(2), wake.notified()).await;
            }
            Err(e) => {
                tracing::error!("job runner: {e}");
                tokio::time::sleep(Duration::from_secs(2)).await;
            }
        }
    }
}

async fn run_one(state: &Shared, job: Job) {
    let kind = job.spec.kind().as_str();
    tracing::info!(job = %job.id, kind, "job started");
    let outcome = match &job.spec {
        JobSpec::ImportSpmd { dir } => import(state, &job.id, Path::new(dir)).await,
        JobSpec::Evaluate { scored_by } => evaluate(state, &job.id, *scored_by).await,
    };
    let (end, message, result) = match outcome {
        Ok(JobEnd::Recorded(message)) => {
            tracing::info!(job = %job.id, status = "succeeded", "job finished: {message}");
            state.metrics.jobs_finished.with_label_values(&[kind, JobState::Succeeded.as_str()]).inc();
            return;
        }
        Ok(JobEnd::Done(message, result)) => (JobState::Succeeded, message, Some(result)),
        Ok(JobEnd::Canceled(message)) => (JobState::Canceled, message, None),
        Err(message) => (JobState::Failed, message, None),
    };
    tracing::info!(job = %job.id, status = end.as_str(), "job finished: {message}");
    state.metrics.jobs_finished.with_label_values(&[kind, end.as_str()]).inc();
    if let Err(e) = jobs::finish(&state.store, &job.id, end, &message, result.as_ref()).await {
        tracing::error!(job = %job.id, "cannot record the job's end: {e}");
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
async fn evaluate(state: &Shared, job_id: &str, scored_by: Option<ValueFunctionName>) -> Result<JobEnd, String> {
    let scored_by = scored_by.unwrap_or(state.config.evaluation.scored_by);
    if state.value(scored_by).is_none() {
        return Err(format!("the {} value function is not configured", scored_by.as_str()));
    }
    jobs::progress(&state.store, job_id, 0.0, "loading the test events").await.map_err(|e| e.to_string())?;
    // No policy is scored on events it may have been trained on: the splits must be the
    // ones it was trained with (an import since then reassigns them).
    let fp = events::current_fingerprint(&state.store).await.map_err(|e| e.to_string())?;
    if let Some(p) = state.policies.iter().find(|p| p.meta.data_fingerprint != fp) {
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
    let id = job_id.to_owned();
    let handle = tokio::runtime::Handle::current();
    let outcome = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let progress = |f: f64, what: &str| {
            let message = format!("running {what}");
            match handle.block_on(jobs::progress(&shared.store, &id, 0.95 * f, &message)) {
                Ok(true) => ControlFlow::Break(()),
                _ => ControlFlow::Continue(()),
            }
        };
        let policies = shared.policies.iter().map(|p| &**p);
        let s = &shared;
        match evaluate_test_events(&s.config, &s.nav, &s.values, policies, &test, scored_by, progress) {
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
    let run_id =
        crate::app::save_run(&state.store, &config, scored_by, &summary, &evaluation.rows, Some((job_id, &message)))
            .await
            .map_err(|e| e.to_string())?;
    Ok(JobEnd::Recorded(format!("evaluation run {run_id}: {message}")))
}

/// Imports SPMD tables; the safe point for cancellation is after reading, before storing
/// (the store write is one transaction).
async fn import(state: &Shared, job_id: &str, dir: &Path) -> Result<JobEnd, String> {
    // The tables themselves must resolve below the roots too (a symlink in an allowed
    // directory may point anywhere).
    for kind in [spmd::TableKind::FrontTargets, spmd::TableKind::Wsu, spmd::TableKind::Lane] {
        let path = spmd::table::find_table(dir, kind).map_err(|e| e.to_string())?;
        if crate::service::state::below_roots(&path, &state.import_roots).is_none() {
            return Err(format!("{} resolves outside the import roots (service.import_roots)", kind.name()));
        }
    }
    let shared = state.clone();
    let id = job_id.to_owned();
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
            let _ = handle.block_on(jobs::progress(&shared.store, &id, p, &message));
        };
        spmd::read_spmd_dir(&owned, &shared.config.data, &progress)
    })
    .await
    .map_err(|e| format!("the import panicked: {e}"))?
    .map_err(|e| e.to_string())?;
    let canceled = jobs::progress(&state.store, job_id, 0.95, "storing the events").await.map_err(|e| e.to_string())?;
    if canceled {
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
