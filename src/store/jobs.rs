//! Persisted jobs: submitted through the API, run by the service's job runner, surviving
//! restarts (a job left `processing` by a dead process is queued again at start-up).

use serde::{Deserialize, Serialize};
use sqlx::FromRow;
use utoipa::ToSchema;

use super::{Store, StoreError};

/// A job as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, FromRow, ToSchema)]
pub struct JobRow {
    /// Job id (UUID).
    pub id: String,
    /// What it does, e.g. `import-spmd`.
    pub kind: String,
    /// `enqueued`, `processing`, `succeeded`, `failed`, `canceled` or `interrupted`.
    pub status: String,
    /// Its parameters (JSON text).
    pub parameters: String,
    /// Progress in [0, 1].
    pub progress: f64,
    /// The latest message (progress step, error, reason).
    pub message: Option<String>,
    /// Whether cancellation was asked for.
    pub cancel_requested: bool,
    /// The result (JSON text) of a succeeded job.
    pub result: Option<String>,
    /// Submission time.
    pub created_at: String,
    /// Start of the (latest) run.
    pub started_at: Option<String>,
    /// End.
    pub finished_at: Option<String>,
}

const COLUMNS: &str =
    "id, kind, status, parameters, progress, message, cancel_requested, result, created_at, started_at, finished_at";
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

/// Every job status.
pub const STATUSES: [&str; 6] = ["enqueued", "processing", "succeeded", "failed", "canceled", "interrupted"];

/// The number of jobs per status (statuses without jobs are left out).
pub async fn count_by_status(store: &Store) -> Result<Vec<(String, i64)>, StoreError> {
    Ok(sqlx::query_as("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetch_all(store.pool()).await?)
}

/// Stores a new job; returns its id.
pub async fn create(store: &Store, kind: &str, parameters: &serde_json::Value) -> Result<String, StoreError> {
    let id = uuid::Uuid::new_v4().to_string();
    sqlx::query("INSERT INTO jobs (id, kind, status, parameters) VALUES (?, ?, 'enqueued', ?)")
        .bind(&id)
        .bind(kind)
        .bind(parameters.to_string())
        .execute(store.pool())
        .await?;
    Ok(id)
}

/// One job.
pub async fn get(store: &Store, id: &str) -> Result<Option<JobRow>, StoreError> {
    Ok(sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE id = ?"))
        .bind(id)
        .fetch_optional(store.pool())
        .await?)
}

/// A page of jobs, newest first, and the total.
pub async fn list(store: &Store, limit: i64, offset: i64) -> Result<(i64, Vec<JobRow>), StoreError> {
    let total = sqlx::query_scalar("SELECT COUNT(*) FROM jobs").fetch_one(store.pool()).await?;
    let rows = sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs ORDER BY created_at DESC, id LIMIT ? OFFSET ?"))
        .bind(limit)
        .bind(offset)
        .fetch_all(store.pool())
        .await?;
    Ok((total, rows))
}

/// Marks the oldest queued job `processing` and returns it.
pub async fn claim_next(store: &Store) -> Result<Option<JobRow>, StoreError> {
    Ok(sqlx::query_as(&format!(
        "UPDATE jobs SET status = 'processing', started_at = {NOW}, updated_at = {NOW} WHERE id = \
         (SELECT id FROM jobs WHERE status = 'enqueued' ORDER BY created_at, id LIMIT 1) RETURNING {COLUMNS}"
    ))
    .fetch_optional(store.pool())
    .await?)
}

/// Records progress; returns whether cancellation was asked for.
pub async fn progress(store: &Store, id: &str, progress: f64, message: &str) -> Result<bool, StoreError> {
    let cancel: Option<bool> = sqlx::query_scalar(&format!(
        "UPDATE jobs SET progress = ?, message = ?, updated_at = {NOW} WHERE id = ? RETURNING cancel_requested"
    ))
    .bind(progress.clamp(0.0, 1.0))
    .bind(message)
    .bind(id)
    .fetch_optional(store.pool())
    .await?;
    Ok(cancel.unwrap_or(false))
}

/// Ends a job with `status` (`succeeded`, `failed` or `canceled`).
pub async fn finish(
    store: &Store,
    id: &str,
    status: &str,
    message: &str,
    result: Option<&serde_json::Value>,
) -> Result<(), StoreError> {
    sqlx::query(&format!(
        "UPDATE jobs SET status = ?, message = ?, result = ?, progress = CASE WHEN ? = 'succeeded' THEN 1 ELSE progress END, \
         finished_at = {NOW}, updated_at = {NOW} WHERE id = ?"
    ))
    .bind(status)
    .bind(message)
    .bind(result.map(|r| r.to_string()))
    .bind(status)
    .bind(id)
    .execute(store.pool())
    .await?;
    Ok(())
}

/// Asks a job to stop: a queued job is canceled at once, a running one at its next safe
/// point. Returns the job after the request, or `None` if there is no such job.
pub async fn request_cancel(store: &Store, id: &str) -> Result<Option<JobRow>, StoreError> {
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'canceled', message = 'canceled before it started', finished_at = {NOW} \
         WHERE id = ? AND status = 'enqueued'"
    ))
    .bind(id)
    .execute(store.pool())
    .await?;
    sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND status = 'processing'")
        .bind(id)
        .execute(store.pool())
        .await?;
    get(store, id).await
}

/// Queues again the jobs a dead process left `processing`; returns how many.
pub async fn requeue_interrupted(store: &Store) -> Result<u64, StoreError> {
    let done = sqlx::query(
        "UPDATE jobs SET status = 'enqueued', progress = 0, message = 'interrupted by a restart; queued again' \
         WHERE status = 'processing'",
    )
    .execute(store.pool())
    .await?;
    Ok(done.rows_affected())
}
