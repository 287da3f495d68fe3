//! The job runner: takes queued jobs from the store one at a time, runs them off the async
//! runtime, records progress, honours cancellation at safe points, and stores the result.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Deserialize;
use tokio::sync::Notify;

use super::state::Shared;
use std::ops::ControlFlow;

use crate::config::ValueFunctionName;
use crate::data::spmd;
use crate::eval::{EvalInputs, PassSettings, TableSettings, evaluate_with_table, yardsticks};
use crate::nav::{PolicyId, QFunction};
use crate::store::evaluations;
use crate::store::events::{self, ImportOutcome, NewDataset, SplitSettings};
use crate::store::jobs::{self, JobRow};
use crate::store::splits::Split;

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
        "evaluate" => evaluate(state, &job).await,
        other => Err(format!("unknown job kind `{other}`")),
    };
    let (status, message, result) = match outcome {
        Ok(JobEnd::Recorded(message)) => {
            tracing::info!(job = %job.id, status = "succeeded", "job finished: {message}");
            state.metrics.jobs_finished.with_label_values(&[&job.kind, "succeeded"]).inc();
            return;
        }
        Ok(JobEnd::Done(message, result)) => ("succeeded", message, Some(result)),
        Ok(JobEnd::Canceled(message)) => ("canceled", message, None),
        Err(message) => ("failed", message, None),
    };
    tracing::info!(job = %job.id, status, "job finished: {message}");
    state.metrics.jobs_finished.with_label_values(&[&job.kind, status]).inc();
    if let Err(e) = jobs::finish(&state.store, &job.id, status, &message, result.as_ref()).await {
        tracing::error!(job = %job.id, "cannot record the job's end: {e}");
    }
}

enum JobEnd {
    /// Succeeded, and its end was recorded with its result (in one transaction).
    Recorded(String),
    Done(String, serde_json::Value),
    Canceled(String),
}

/// Parameters of an `evaluate` job.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluateParams {
    /// The value function listed first (default: `evaluation.scored_by`); every configured
    /// one scores every row.
    #[serde(default)]
    pub scored_by: Option<ValueFunctionName>,
}

/// Runs Table I on the test split and stores it as an evaluation run; the safe points for
/// cancellation are between policies (nothing is stored until the end, in one transaction).
async fn evaluate(state: &Shared, job: &JobRow) -> Result<JobEnd, String> {
    let params: EvaluateParams = serde_json::from_str(&job.parameters).map_err(|e| format!("bad parameters: {e}"))?;
    let scored_by = params.scored_by.unwrap_or(state.config.evaluation.scored_by);
    if state.value(scored_by).is_none() {
        return Err(format!("the {} value function is not configured", scored_by.as_str()));
    }
    jobs::progress(&state.store, &job.id, 0.0, "loading the test events").await.map_err(|e| e.to_string())?;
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
    let id = job.id.clone();
    let handle = tokio::runtime::Handle::current();
    let outcome = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let scenarios = crate::nav::env::scenarios(test.iter().map(|e| (&e.event, e.id)), &shared.nav);
        if scenarios.is_empty() {
            return Err("the store holds no test events".to_owned());
        }
        let e = &shared.config.evaluation;
        let comfort = shared.comfort.as_ref().map(|c| &c.value);
        let inputs = EvalInputs {
            scenarios: &scenarios,
            nav: &shared.nav,
            yardsticks: yardsticks(scored_by, &shared.nominal.value, comfort).map_err(|e| e.to_string())?,
            policies: shared
                .policies
                .iter()
                .filter_map(|p| {
                    let own = &shared.value(p.meta.value_function)?.value;
                    Some((PolicyId { name: p.meta.name, seed: p.meta.seed }, &p.q as &dyn QFunction, own))
                })
                .collect(),
            filter: (shared.vehicle, shared.config.navigation.filter.epsilon),
            passes: PassSettings::from_config(e),
        };
        let progress = |f: f64, what: &str| {
            let message = format!("running {what}");
            match handle.block_on(jobs::progress(&shared.store, &id, 0.95 * f, &message)) {
                Ok(true) => ControlFlow::Break(()),
                _ => ControlFlow::Continue(()),
            }
        };
        match evaluate_with_table(&inputs, &TableSettings::from_config(e), progress) {
            Ok(done) => Ok(Some(done)),
            Err(err) if err.to_string().starts_with(crate::eval::CANCELLED) => Ok(None),
            Err(err) => Err(err.to_string()),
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
        evaluations::save(&state.store, &config, scored_by, &summary, &evaluation.rows, Some((&job.id, &message)))
            .await
            .map_err(|e| e.to_string())?;
    Ok(JobEnd::Recorded(format!("evaluation run {run_id}: {message}")))
}

/// Imports SPMD tables; the safe point for cancellation is after reading, before storing
/// (the store write is one transaction).
async fn import(state: &Shared, job: &JobRow) -> Result<JobEnd, String> {
    let params: ImportParams = serde_json::from_str(&job.parameters).map_err(|e| format!("bad parameters: {e}"))?;
    // The tables themselves must resolve below the roots too (a symlink in an allowed
    // directory may point anywhere).
    for kind in [spmd::TableKind::FrontTargets, spmd::TableKind::Wsu, spmd::TableKind::Lane] {
        let path = spmd::table::find_table(&params.dir, kind).map_err(|e| e.to_string())?;
        if crate::service::state::below_roots(&path, &state.import_roots).is_none() {
            return Err(format!("{} resolves outside the import roots (service.import_roots)", kind.name()));
        }
    }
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
