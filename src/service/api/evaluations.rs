//! Stored evaluation runs, whoever stored them (`cyclesafe evaluate`, an evaluation job, a
//! sweep's evaluation): a page of them, and one with Table I and its per-event rows.

use axum::Json;
use axum::extract::{Path, Query, State};
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::jobs::JobListQuery;
use crate::eval::{EventRow, RunSummary, TableSettings};
use crate::reach::ValueFunctionName;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;
use crate::store::evaluations::{self, RunRecord};

/// A stored run, without its rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EvaluationInfo {
    /// Run id.
    pub id: i64,
    /// When it was stored.
    pub created_at: String,
    /// The value function listed first.
    pub scored_by: ValueFunctionName,
    /// The artifact set it scored (null for runs stored before sets were recorded).
    pub artifact_set: Option<String>,
    /// What stored it: `cyclesafe evaluate`, `job <id>` (null for runs stored before this was
    /// recorded).
    pub produced_by: Option<String>,
    /// Test events it covers (null when its summary is of an older shape).
    pub events: Option<u64>,
    /// Its link: `/v1/evaluations/{id}`.
    pub href: String,
}

impl From<&RunRecord> for EvaluationInfo {
    fn from(r: &RunRecord) -> Self {
        Self {
            id: r.id,
            created_at: r.created_at.clone(),
            scored_by: r.scored_by,
            artifact_set: r.artifact_set.clone(),
            produced_by: r.produced_by.clone(),
            events: r.summary["events"].as_u64(),
            href: format!("/v1/evaluations/{}", r.id),
        }
    }
}

/// A page of stored runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EvaluationPage {
    /// Runs in all.
    pub total: i64,
    /// This page, newest first.
    pub runs: Vec<EvaluationInfo>,
    /// Page size.
    pub limit: i64,
    /// Offset.
    pub offset: i64,
}

/// The stored evaluation runs, newest first.
#[utoipa::path(get, path = "/v1/evaluations", tag = "evaluations", operation_id = "list_evaluations", params(JobListQuery),
    responses((status = 200, description = "A page of runs", body = EvaluationPage), (status = 422, description = "Bad limit or offset", body = ErrorBody)))]
pub async fn list(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<JobListQuery>, ApiError>,
) -> Result<Json<EvaluationPage>, ApiError> {
    let (limit, offset) = super::page(q.limit, q.offset)?;
    let (total, runs) = evaluations::list_runs(&state.store, limit, offset).await?;
    Ok(Json(EvaluationPage { total, runs: runs.iter().map(EvaluationInfo::from).collect(), limit, offset }))
}

/// One stored run: Table I and its per-event rows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Evaluation {
    /// The run.
    #[serde(flatten)]
    pub info: EvaluationInfo,
    /// Table I, the timing and the Markdown table.
    pub summary: RunSummary,
    /// The per-event rows (trajectories omitted; see `/v1/pictures/event/{id}?run=`).
    pub rows: Vec<EventRow>,
}

/// The summary and rows of stored run `run` (a summary of an older shape is made again from
/// its stored rows, with today's table settings).
pub async fn of_run(state: &Shared, run: &RunRecord) -> Result<(RunSummary, Vec<EventRow>), ApiError> {
    let rows = crate::app::run_rows(&state.store, run.id, None, false).await?;
    let summary: RunSummary = match serde_json::from_value(run.summary.clone()) {
        Ok(s) => s,
        Err(_) => crate::eval::summary_of_rows(&rows, &TableSettings::from_config(&state.config.evaluation), 0.0),
    };
    Ok((summary, rows))
}

/// One stored run with Table I and its per-event rows.
#[utoipa::path(get, path = "/v1/evaluations/{id}", tag = "evaluations", operation_id = "get_evaluation",
    params(("id" = i64, Path, description = "Run id")),
    responses(
        (status = 200, description = "Table I and the per-event rows", body = Evaluation),
        (status = 400, description = "Not a run id (an integer)", body = ErrorBody),
        (status = 404, description = "No such run", body = ErrorBody),
    ))]
pub async fn get(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<i64>, ApiError>,
) -> Result<Json<Evaluation>, ApiError> {
    let run = evaluations::get_run(&state.store, id).await?;
    let run = run.ok_or_else(|| ApiError::not_found(format!("no evaluation run {id}")))?;
    let (summary, rows) = of_run(&state, &run).await?;
    Ok(Json(Evaluation { info: EvaluationInfo::from(&run), summary, rows }))
}
