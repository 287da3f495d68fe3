//! The job runner: takes queued jobs from the store one at a time, runs them off the async
//! runtime, records progress, honours cancellation at safe points, and stores the result.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Deserialize;
use tokio::sync::Notify;

use super::state::Shared;
use crate::data::spmd;
use crate::store::events::{self, ImportOutcome, NewDataset, SplitSettings};
use crate::store::jobs::{self, JobRow};

/// Parameters of an `import-spmd` job.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportParams {
    /// Directory holding the three SPMD tables, on the server.
    pub dir: PathBuf,
}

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

async fn run_one(state: &Shared, job: JobRow) {
    tracing::info!(job = %job.id, kind = %job.kind, "job started");
    let outcome = match job.kind.as_str() {
        "import-spmd" => import(state, &job).await,
        other => Err(format!("unknown job kind `{other}`")),
    };
    let (status, message, result) = match outcome {
        Ok(JobEnd::Done(message, result)) => ("succeeded", message, Some(result)),
        Ok(JobEnd::Canceled(message)) => ("canceled", message, None),
        Err(message) => ("failed", message, None),
    };
    tracing::info!(job = %job.id, status, "job finished: {message}");
    if let Err(e) = jobs::finish(&state.store, &job.id, status, &message, result.as_ref()).await {
        tracing::error!(job = %job.id, "cannot record the job's end: {e}");
    }
}

enum JobEnd {
    Done(String, serde_json::Value),
    Canceled(String),
}

/// Imports SPMD tables; the safe point for cancellation is after reading, before storing
/// (the store write is one transaction).
async fn import(state: &Shared, job: &JobRow) -> Result<JobEnd, String> {
    let params: ImportParams = serde_json::from_str(&job.parameters).map_err(|e| format!("bad parameters: {e}"))?;
    let shared = state.clone();
    let id = job.id.clone();
    let handle = tokio::runtime::Handle::current();
    let dir = params.dir.clone();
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
        spmd::read_spmd_dir(&dir, &shared.config.data, &progress)
    })
    .await
    .map_err(|e| format!("the import panicked: {e}"))?
    .map_err(|e| e.to_string())?;
    let canceled =
        jobs::progress(&state.store, &job.id, 0.95, "storing the events").await.map_err(|e| e.to_string())?;
    if canceled {
        return Ok(JobEnd::Canceled("canceled after reading, before storing; the store is unchanged".into()));
    }
    let dataset =
        NewDataset::from_report("spmd", &params.dir, &report, serde_json::json!({ "data": state.config.data }));
    let split = SplitSettings::from_config(&state.config);
    let outcome = events::import(&state.store, &dataset, &found, split).await.map_err(|e| e.to_string())?;
    let message = match &outcome {
        ImportOutcome::Imported { dataset_id, inserted, duplicates } => {
            format!("stored as dataset {dataset_id}: {inserted} events inserted, {duplicates} already present")
        }
        ImportOutcome::AlreadyImported { dataset_id } => format!("imported before as dataset {dataset_id}; unchanged"),
    };
    Ok(JobEnd::Done(message, serde_json::json!({ "report": report, "outcome": outcome })))
}
