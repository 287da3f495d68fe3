//! Persisted jobs: submitted through the API, run by the service's job runner, surviving
//! restarts (a job left `processing` by a dead process is queued again at start-up).

use serde::{Deserialize, Serialize};
use sqlx::FromRow;
use utoipa::ToSchema;

use super::{Store, StoreError};
use crate::reach::ValueFunctionName;

/// What a job does, as submitted through the API and kept in the store (the `kind` column
/// and the other fields as the `parameters` JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
#[schema(as = JobRequest, example = json!({"kind": "evaluate"}))]
pub enum JobSpec {
    /// Table I on the held-out test events (human, fisac19, ours, ours + filter), stored as
    /// an evaluation run; `GET /v1/jobs/{id}/results` gives the table and per-event rows.
    Evaluate {
        /// The value function listed first (default: `evaluation.scored_by`); every configured
        /// one scores every row.
        #[serde(default)]
        #[schema(example = "comfort")]
        scored_by: Option<ValueFunctionName>,
    },
    /// Import the SPMD tables in a directory on the server, below one of the configured
    /// import roots (`service.import_roots`).
    ImportSpmd {
        /// Directory holding DataFrontTargets, DataWsu and DataLane.
        #[schema(min_length = 1, max_length = 4096)]
        dir: String,
    },
}

impl JobSpec {
    /// Its kind.
    pub fn kind(&self) -> JobKind {
        match self {
            Self::Evaluate { .. } => JobKind::Evaluate,
            Self::ImportSpmd { .. } => JobKind::ImportSpmd,
        }
    }

    /// Its fields other than the kind, as stored in `parameters`.
    fn parameters(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).expect("a job spec serialises");
        v.as_object_mut().map(|o| o.remove("kind"));
        v
    }

    /// From the `kind` column and the `parameters` JSON.
    fn from_columns(kind: &str, parameters: &str) -> Result<Self, StoreError> {
        let bad = |e: String| StoreError::Corrupt(format!("job of kind `{kind}` with parameters {parameters}: {e}"));
        let mut v: serde_json::Value = serde_json::from_str(parameters).map_err(|e| bad(e.to_string()))?;
        let o = v.as_object_mut().ok_or_else(|| bad("not an object".into()))?;
        o.insert("kind".into(), kind.into());
        serde_json::from_value(v).map_err(|e| bad(e.to_string()))
    }
}

/// The kinds of job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum JobKind {
    /// Table I on the test events.
    Evaluate,
    /// An SPMD import.
    ImportSpmd,
}

impl JobKind {
    /// The name in the store, the API and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Evaluate => "evaluate",
            Self::ImportSpmd => "import-spmd",
        }
    }
}

/// The states of a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum JobState {
    /// Waiting to run.
    Enqueued,
    /// Running.
    Processing,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error (see the message).
    Failed,
    /// Stopped on request.
    Canceled,
    /// Left running by a process that died (queued again at the next start).
    Interrupted,
}

impl JobState {
    /// Every state.
    pub const ALL: [Self; 6] =
        [Self::Enqueued, Self::Processing, Self::Succeeded, Self::Failed, Self::Canceled, Self::Interrupted];

    /// The name in the store, the API and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Enqueued => "enqueued",
            Self::Processing => "processing",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Canceled => "canceled",
            Self::Interrupted => "interrupted",
        }
    }

    /// Whether the job has ended.
    pub fn is_finished(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Canceled)
    }

    fn parse(s: &str) -> Result<Self, StoreError> {
        Self::ALL.into_iter().find(|j| j.as_str() == s).ok_or_else(|| StoreError::Corrupt(format!("job state `{s}`")))
    }
}

/// A job.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// Job id (UUID).
    pub id: String,
    /// What it does.
    pub spec: JobSpec,
    /// Where it is.
    pub state: JobState,
    /// Progress in [0, 1].
    pub progress: f64,
    /// The latest message (progress step, error, reason).
    pub message: Option<String>,
    /// Whether cancellation was asked for.
    pub cancel_requested: bool,
    /// The result of a succeeded job.
    pub result: Option<serde_json::Value>,
    /// Submission time.
    pub created_at: String,
    /// Start of the (latest) run.
    pub started_at: Option<String>,
    /// End.
    pub finished_at: Option<String>,
}

impl Job {
    /// Its fields other than the kind (what `parameters` shows).
    pub fn parameters(&self) -> serde_json::Value {
        self.spec.parameters()
    }
}

/// A job as stored.
#[derive(FromRow)]
struct JobRow {
    id: String,
    kind: String,
    status: String,
    parameters: String,
    progress: f64,
    message: Option<String>,
    cancel_requested: bool,
    result: Option<String>,
    created_at: String,
    started_at: Option<String>,
    finished_at: Option<String>,
}

impl TryFrom<JobRow> for Job {
    type Error = StoreError;

    fn try_from(j: JobRow) -> Result<Self, StoreError> {
        Ok(Self {
            spec: JobSpec::from_columns(&j.kind, &j.parameters)?,
            state: JobState::parse(&j.status)?,
            result: j
                .result
                .as_deref()
                .map(serde_json::from_str)
                .transpose()
                .map_err(|e| StoreError::Corrupt(format!("result of job {}: {e}", j.id)))?,
            id: j.id,
            progress: j.progress,
            message: j.message,
            cancel_requested: j.cancel_requested,
            created_at: j.created_at,
            started_at: j.started_at,
            finished_at: j.finished_at,
        })
    }
}

fn job(row: Option<JobRow>) -> Result<Option<Job>, StoreError> {
    row.map(Job::try_from).transpose()
}

const COLUMNS: &str =
    "id, kind, status, parameters, progress, message, cancel_requested, result, created_at, started_at, finished_at";
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

/// The number of jobs in each state (every state, zero included).
pub async fn count_by_state(store: &Store) -> Result<Vec<(JobState, i64)>, StoreError> {
    let counts: Vec<(String, i64)> =
        sqlx::query_as("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetch_all(store.pool()).await?;
    Ok(JobState::ALL
        .into_iter()
        .map(|state| (state, counts.iter().find(|(s, _)| s == state.as_str()).map_or(0, |(_, n)| *n)))
        .collect())
}

/// Stores a new job; returns its id.
pub async fn create(store: &Store, spec: &JobSpec) -> Result<String, StoreError> {
    let id = uuid::Uuid::new_v4().to_string();
    sqlx::query("INSERT INTO jobs (id, kind, status, parameters) VALUES (?, ?, 'enqueued', ?)")
        .bind(&id)
        .bind(spec.kind().as_str())
        .bind(spec.parameters().to_string())
        .execute(store.pool())
        .await?;
    Ok(id)
}

/// One job.
pub async fn get(store: &Store, id: &str) -> Result<Option<Job>, StoreError> {
    job(sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE id = ?"))
        .bind(id)
        .fetch_optional(store.pool())
        .await?)
}

/// A page of jobs, newest first, and the total.
pub async fn list(store: &Store, limit: i64, offset: i64) -> Result<(i64, Vec<Job>), StoreError> {
    let total = sqlx::query_scalar("SELECT COUNT(*) FROM jobs").fetch_one(store.pool()).await?;
    let rows: Vec<JobRow> =
        sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs ORDER BY created_at DESC, id LIMIT ? OFFSET ?"))
            .bind(limit)
            .bind(offset)
            .fetch_all(store.pool())
            .await?;
    Ok((total, rows.into_iter().map(Job::try_from).collect::<Result<_, _>>()?))
}

/// Marks the oldest queued job `processing` and returns it. A row that cannot be read as a
/// job (written by another version, or damaged) is marked `failed` with the reason and the
/// next one is taken, so that it neither blocks the queue nor runs again at every restart.
pub async fn claim_next(store: &Store) -> Result<Option<Job>, StoreError> {
    loop {
        let row: Option<JobRow> = sqlx::query_as(&format!(
            "UPDATE jobs SET status = 'processing', started_at = {NOW}, updated_at = {NOW} WHERE id = \
             (SELECT id FROM jobs WHERE status = 'enqueued' ORDER BY created_at, id LIMIT 1) RETURNING {COLUMNS}"
        ))
        .fetch_optional(store.pool())
        .await?;
        let Some(row) = row else { return Ok(None) };
        let id = row.id.clone();
        match Job::try_from(row) {
            Ok(job) => return Ok(Some(job)),
            Err(e) => {
                sqlx::query(&format!(
                    "UPDATE jobs SET status = 'failed', message = ?, finished_at = {NOW}, updated_at = {NOW} WHERE id = ?"
                ))
                .bind(format!("cannot run: {e}"))
                .bind(&id)
                .execute(store.pool())
                .await?;
            }
        }
    }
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

/// Ends a job in a finished state (`succeeded`, `failed` or `canceled`).
pub async fn finish(
    store: &Store,
    id: &str,
    state: JobState,
    message: &str,
    result: Option<&serde_json::Value>,
) -> Result<(), StoreError> {
    sqlx::query(&format!(
        "UPDATE jobs SET status = ?, message = ?, result = ?, progress = CASE WHEN ? = 'succeeded' THEN 1 ELSE progress END, \
         finished_at = {NOW}, updated_at = {NOW} WHERE id = ?"
    ))
    .bind(state.as_str())
    .bind(message)
    .bind(result.map(|r| r.to_string()))
    .bind(state.as_str())
    .bind(id)
    .execute(store.pool())
    .await?;
    Ok(())
}

/// Asks a job to stop: a queued job is canceled at once, a running one at its next safe
/// point. Returns the job after the request, or `None` if there is no such job.
pub async fn request_cancel(store: &Store, id: &str) -> Result<Option<Job>, StoreError> {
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
