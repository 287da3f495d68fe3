//! Jobs: submit (202 with `Location`), list, status with progress, cancel.

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::app::jobs::{JobKind, JobSpec};
use crate::eval::EventRow;
use crate::eval::RunSummary;
use crate::jobs::{Job, JobState};
use crate::reach::ValueFunctionName;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::extract::JsonObject;
use crate::service::state::Shared;
use crate::store::evaluations;
use crate::store::jobs;

/// A job's state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobStatus {
    /// Job id.
    pub id: String,
    /// Kind (of this version's kinds; a row written by another version may name another).
    #[schema(value_type = JobKind)]
    pub kind: String,
    /// State.
    pub status: JobState,
    /// Progress in [0, 1].
    #[schema(minimum = 0.0, maximum = 1.0)]
    pub progress: f64,
    /// The latest message.
    pub message: Option<String>,
    /// Whether cancellation was asked for.
    pub cancel_requested: bool,
    /// Parameters.
    #[schema(value_type = Object)]
    pub parameters: serde_json::Value,
    /// Result of a succeeded job; null before.
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// Submitted.
    pub created_at: String,
    /// Started.
    pub started_at: Option<String>,
    /// Finished.
    pub finished_at: Option<String>,
    /// The replica that runs (or ran) it.
    pub replica: Option<String>,
    /// The artifact set it runs with (evaluations: the submitting replica's); null: any.
    pub artifact_set: Option<String>,
    /// How many times a replica claimed it (more than one: a replica died while running it).
    pub attempts: i64,
}

impl From<Job> for JobStatus {
    fn from(j: Job) -> Self {
        Self {
            parameters: j.parameters,
            kind: j.kind,
            result: j.result,
            id: j.id,
            status: j.state,
            progress: j.progress,
            message: j.message,
            cancel_requested: j.cancel_requested,
            replica: j.replica,
            artifact_set: j.artifact_set,
            attempts: j.attempts,
            created_at: j.created_at,
            started_at: j.started_at,
            finished_at: j.finished_at,
        }
    }
}

/// A page of jobs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobPage {
    /// Jobs in all.
    pub total: i64,
    /// This page, newest first.
    pub jobs: Vec<JobStatus>,
    /// Page size.
    pub limit: i64,
    /// Offset.
    pub offset: i64,
}

/// Pagination.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct JobListQuery {
    /// Page size, 1 to 500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<i64>,
    /// Jobs to skip (default 0).
    #[param(minimum = 0)]
    pub offset: Option<i64>,
}

/// Submits a job; it runs in the background and survives restarts.
#[utoipa::path(post, path = "/v1/jobs", tag = "jobs", operation_id = "submit_job", request_body = JobSpec,
    responses(
        (status = 202, description = "Accepted", body = JobStatus,
            headers(("Location" = String, description = "The job's URL, `/v1/jobs/{id}`"))),
        (status = 401, description = "A bearer token is required", body = ErrorBody),
        (status = 404, description = "No importable directory `dir` (it must exist below an import root; both cases answer the same), no job `sweep`, or no policy file below an import root", body = ErrorBody),
        (status = 422, description = "The body has the wrong shape (a wrong type, a missing, unknown or repeated field) or a field a bad value (a configuration key outside the model's sections); or, what no schema can state, a configuration breaks a rule across keys (`Settings` lists them), the `ours` policy is asked for under a configuration without a comfort map, a policy file does not meet the policy contract (the message says what is wrong), a training job is estimated to need more memory than `service.job_memory_mib`, or the evaluation asks for a value function the served set lacks", body = ErrorBody),
        (status = 409, description = "`sweep` names a job that is not a sweep", body = ErrorBody),
        (status = 429, description = "`service.max_queued_jobs` jobs of this kind are already queued", body = ErrorBody),
    ))]
pub async fn submit(State(state): State<Shared>, JsonObject(spec): JsonObject<JobSpec>) -> Result<Response, ApiError> {
    use crate::app::jobs::admission::{Door, Pin};
    // One set for the checks and the pin, whatever a reload swaps in meanwhile.
    let served = state.current();
    if let crate::app::jobs::JobSpec::Evaluate(e) = &spec
        && e.sweep.is_none()
        && !served.is_complete()
    {
        return Err(state.not_served_yet(&served, "an evaluation of the served set"));
    }
    let functions = ValueFunctionName::ALL.into_iter().filter(|n| served.models.value(*n).is_some()).collect();
    let door = Door {
        config: &state.config,
        store: &state.store,
        import_roots: &state.import_roots,
        actions: state.nav.actions.len(),
        pin: Pin::Served { set: &served.set.id, functions },
        gate: &state.cpu,
    };
    let id = door.admit(spec).await.map_err(ApiError::from)?;
    state.job_wake.notify_one();
    let job = jobs::get(&state.store, &id).await?;
    let job = job.ok_or_else(|| ApiError::internal("reading a job", "vanished"))?;
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, format!("/v1/jobs/{id}"))], Json(JobStatus::from(job)))
        .into_response())
}

/// A job id from a path: a UUID in any case, as the store keeps it (lowercase, hyphenated);
/// anything else is a malformed path (400), not an unknown job.
fn job_id(id: &str) -> Result<String, ApiError> {
    uuid::Uuid::parse_str(id).map(|u| u.hyphenated().to_string()).map_err(|_| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            crate::service::error::ErrorCode::InvalidPath,
            format!("`{}` is not a job id (a UUID such as 0b3f4c2e-5d6a-4f7b-8c9d-0e1f2a3b4c5d)", id.escape_debug()),
            Some("id"),
        )
    })
}

/// Lists jobs, newest first.
#[utoipa::path(get, path = "/v1/jobs", tag = "jobs", operation_id = "list_jobs", params(JobListQuery),
    responses((status = 200, description = "A page of jobs", body = JobPage), (status = 422, description = "Bad limit or offset", body = ErrorBody)))]
pub async fn list(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<JobListQuery>, ApiError>,
) -> Result<Json<JobPage>, ApiError> {
    let (limit, offset) = super::page(q.limit, q.offset)?;
    let (total, rows) = jobs::list(&state.store, limit, offset).await?;
    Ok(Json(JobPage { total, jobs: rows.into_iter().map(JobStatus::from).collect(), limit, offset }))
}

/// A job's status, progress and result.
#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs", operation_id = "get_job", params(("id" = uuid::Uuid, Path, description = "Job id (a UUID, any case)")),
    responses((status = 200, description = "The job", body = JobStatus), (status = 400, description = "Not a job id (a UUID)", body = ErrorBody), (status = 404, description = "No such job", body = ErrorBody)))]
pub async fn get(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<String>, ApiError>,
) -> Result<Json<JobStatus>, ApiError> {
    let id = job_id(&id)?;
    let job = jobs::get(&state.store, &id).await?;
    job.map(|j| Json(j.into())).ok_or_else(|| ApiError::not_found(format!("no job {id}")))
}

/// Cancels a job: at once when queued, at its next safe point when running.
#[utoipa::path(post, path = "/v1/jobs/{id}/cancel", tag = "jobs", operation_id = "cancel_job", params(("id" = uuid::Uuid, Path, description = "Job id (a UUID, any case)")),
    responses(
        (status = 202, description = "Cancellation recorded", body = JobStatus,
            headers(("Location" = String, description = "The job's URL, `/v1/jobs/{id}`"))),
        (status = 400, description = "Not a job id (a UUID)", body = ErrorBody),
        (status = 401, description = "A bearer token is required", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 409, description = "The job has already finished", body = ErrorBody),
    ))]
pub async fn cancel(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<String>, ApiError>,
) -> Result<Response, ApiError> {
    let id = job_id(&id)?;
    let before = jobs::get(&state.store, &id).await?;
    let before = before.ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    if before.state.is_finished() {
        return Err(ApiError::conflict(format!("job {id} has already {}", before.state.as_str())));
    }
    let after = jobs::request_cancel(&state.store, &id).await?;
    let after = after.ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, format!("/v1/jobs/{id}"))], Json(JobStatus::from(after)))
        .into_response())
}

/// The results of a finished evaluation job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EvaluationResults {
    /// The job.
    pub job_id: String,
    /// The stored evaluation run (of a sweep's evaluation: its first configuration's).
    pub run_id: i64,
    /// The name of that run's configuration in the sweep; null for an evaluation of the
    /// served set.
    pub configuration: Option<String>,
    /// Table I, the timing and the Markdown table.
    pub summary: RunSummary,
    /// The value function listed first (every configured one scored every row).
    #[schema(example = "comfort")]
    pub scored_by: ValueFunctionName,
    /// The per-event rows (trajectories omitted; see `/v1/pictures/event/{id}`).
    pub rows: Vec<EventRow>,
    /// Every configuration of a sweep's evaluation, by name, the first included (empty for
    /// an evaluation of the served set).
    pub configurations: Vec<ConfigurationResults>,
}

/// One configuration of a sweep's evaluation: its stored run, Table I and rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ConfigurationResults {
    /// Its name in the sweep.
    pub name: String,
    /// Its configuration keys and values (empty for the process's own).
    #[schema(value_type = Object)]
    pub set: serde_json::Value,
    /// Its stored evaluation run.
    pub run_id: i64,
    /// Table I, the timing and the Markdown table.
    pub summary: RunSummary,
    /// The per-event rows (trajectories omitted).
    pub rows: Vec<EventRow>,
}

/// Table I and the per-event rows of a succeeded evaluation job.
#[utoipa::path(get, path = "/v1/jobs/{id}/results", tag = "jobs", operation_id = "job_results", params(("id" = uuid::Uuid, Path, description = "Job id (a UUID, any case)")),
    responses(
        (status = 200, description = "Table I and the per-event rows", body = EvaluationResults),
        (status = 400, description = "Not a job id (a UUID)", body = ErrorBody),
        (status = 404, description = "No such job", body = ErrorBody),
        (status = 409, description = "Not an evaluation job, or not (yet) succeeded", body = ErrorBody),
    ))]
pub async fn results(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<String>, ApiError>,
) -> Result<Json<EvaluationResults>, ApiError> {
    let id = job_id(&id)?;
    let job = jobs::get(&state.store, &id).await?;
    let job = job.ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    if !JobKind::parse(&job.kind).is_ok_and(JobKind::has_results) {
        return Err(ApiError::conflict(format!("job {id} is a {} job; only evaluate jobs have results", job.kind)));
    }
    if job.state != JobState::Succeeded {
        return Err(ApiError::conflict(format!(
            "job {id} is {}; results exist once it has succeeded",
            job.state.as_str()
        )));
    }
    let result = job.result.unwrap_or(serde_json::Value::Null);
    let run_id =
        result["run_id"].as_i64().ok_or_else(|| ApiError::internal("reading a job", "no run id in its result"))?;
    let (run, summary, rows) = stored_run(&state, run_id).await?;
    // A sweep's evaluation stored one run per configuration: each is part of its results.
    let mut configurations = Vec::new();
    for (name, c) in result["configurations"].as_object().into_iter().flatten() {
        let id = c["run_id"].as_i64().ok_or_else(|| ApiError::internal("reading a job", "a run id is missing"))?;
        let (_, summary, rows) = stored_run(&state, id).await?;
        configurations.push(ConfigurationResults {
            name: name.clone(),
            set: c["set"].clone(),
            run_id: id,
            summary,
            rows,
        });
    }
    let configuration = configurations.iter().find(|c| c.run_id == run_id).map(|c| c.name.clone());
    Ok(Json(EvaluationResults {
        job_id: id,
        run_id,
        configuration,
        summary,
        scored_by: run.scored_by,
        rows,
        configurations,
    }))
}

/// Stored run `run_id` with its Table I and rows (one a job's result names: missing is a
/// failure of the server).
async fn stored_run(
    state: &Shared,
    run_id: i64,
) -> Result<(evaluations::RunRecord, RunSummary, Vec<EventRow>), ApiError> {
    let run = evaluations::get_run(&state.store, run_id).await?;
    let run = run.ok_or_else(|| ApiError::internal("reading a run", format!("run {run_id} is missing")))?;
    let (summary, rows) = super::evaluations::of_run(state, &run).await?;
    Ok((run, summary, rows))
}
