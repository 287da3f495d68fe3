//! Persisted jobs: submitted through the API, run by the job runner of whichever replica
//! claims them. A claim holds a lease that the replica renews while it works; a job whose
//! lease expired (its replica died) is claimed again by another. On SQLite (one process), a
//! job left `processing` by a dead process is also queued again at start-up.

use serde::{Deserialize, Serialize};
use sqlx::FromRow;
use utoipa::ToSchema;

use super::{Backend, Store, StoreError};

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

    /// The state of a stored name.
    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|j| j.as_str() == s).ok_or_else(|| format!("job state `{s}`"))
    }
}

/// A job.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// Job id (UUID).
    pub id: String,
    /// Its kind's name (`app::jobs::JobSpec` reads the kind and the parameters back).
    pub kind: String,
    /// Its fields other than the kind, as submitted (JSON).
    pub parameters: serde_json::Value,
    /// Where it is.
    pub state: JobState,
    /// Progress in [0, 1].
    pub progress: f64,
    /// The latest message (progress step, error, reason).
    pub message: Option<String>,
    /// Whether cancellation was asked for.
    pub cancel_requested: bool,
    /// The replica that holds (or last held) it.
    pub replica: Option<String>,
    /// The artifact set it must run with (evaluations: the submitting replica's).
    pub artifact_set: Option<String>,
    /// The job that enqueued it (a sweep's children).
    pub parent: Option<String>,
    /// How many times it was claimed.
    pub attempts: i64,
    /// The result of a succeeded job.
    pub result: Option<serde_json::Value>,
    /// Submission time.
    pub created_at: String,
    /// Start of the (latest) run.
    pub started_at: Option<String>,
    /// End.
    pub finished_at: Option<String>,
}

/// Claims of one job after which a job whose replica stopped again is failed.
pub const MAX_ATTEMPTS: i64 = 3;

/// Who claims, with what, for how long.
#[derive(Clone, Copy, Debug)]
pub struct Claimant<'a> {
    /// The replica.
    pub replica: &'a str,
    /// The artifact set it serves: on a shared (PostgreSQL) store it takes only jobs for that
    /// set (or for any).
    pub artifact_set: &'a str,
    /// How long a claim or renewal holds [s].
    pub lease_s: f64,
    /// The kinds it takes, by name (for a claim; renewals ignore it).
    pub kinds: &'a [&'a str],
    /// Every kind this version knows, by name: rows of other kinds are claimed too, so that
    /// the claimant fails them rather than leaving them to wait forever.
    pub known: &'a [&'a str],
}

/// Where a running job stands for the replica that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Standing {
    /// Still its own; go on.
    Held,
    /// Its own, and this process is stopping: stop at the next safe point; the job goes
    /// back to the queue.
    Releasing,
    /// Its own, and someone asked to cancel it (on any replica).
    CancelRequested,
    /// No longer its own: the lease expired and another replica took the job. Stop, and
    /// record nothing.
    Lost,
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
    cancel_requested: i64,
    lease_owner: Option<String>,
    artifact_set: Option<String>,
    parent: Option<String>,
    attempts: i64,
    result: Option<String>,
    created_at: String,
    started_at: Option<String>,
    finished_at: Option<String>,
}

impl TryFrom<JobRow> for Job {
    type Error = StoreError;

    fn try_from(j: JobRow) -> Result<Self, StoreError> {
        Ok(Self {
            parameters: serde_json::from_str(&j.parameters)
                .map_err(|e| StoreError::Corrupt(format!("parameters of job {}: {e}", j.id)))?,
            kind: j.kind,
            state: JobState::parse(&j.status).map_err(StoreError::Corrupt)?,
            result: j
                .result
                .as_deref()
                .map(serde_json::from_str)
                .transpose()
                .map_err(|e| StoreError::Corrupt(format!("result of job {}: {e}", j.id)))?,
            id: j.id,
            progress: j.progress,
            message: j.message,
            cancel_requested: j.cancel_requested != 0,
            replica: j.lease_owner,
            artifact_set: j.artifact_set,
            parent: j.parent,
            attempts: j.attempts,
            created_at: j.created_at,
            started_at: j.started_at,
            finished_at: j.finished_at,
        })
    }
}

fn job(row: Option<JobRow>) -> Result<Option<Job>, StoreError> {
    row.map(Job::try_from).transpose()
}

const COLUMNS: &str = "id, kind, status, parameters, progress, message, cancel_requested, lease_owner, artifact_set, \
                       parent, attempts, result, created_at, started_at, finished_at";

/// The number of jobs in each state (every state, zero included).
pub async fn count_by_state(store: &Store) -> Result<Vec<(JobState, i64)>, StoreError> {
    let counts: Vec<(String, i64)> =
        sqlx::query_as("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetch_all(store.pool()).await?;
    Ok(JobState::ALL
        .into_iter()
        .map(|state| (state, counts.iter().find(|(s, _)| s == state.as_str()).map_or(0, |(_, n)| *n)))
        .collect())
}

/// The jobs each replica holds now (`processing` under a lease) and has finished.
pub async fn count_by_replica(store: &Store) -> Result<Vec<(String, JobState, i64)>, StoreError> {
    let rows: Vec<(String, String, i64)> = sqlx::query_as(
        "SELECT lease_owner, status, COUNT(*) FROM jobs WHERE lease_owner IS NOT NULL GROUP BY lease_owner, status",
    )
    .fetch_all(store.pool())
    .await?;
    rows.into_iter().map(|(r, s, n)| Ok((r, JobState::parse(&s).map_err(StoreError::Corrupt)?, n))).collect()
}

/// A job to store: its kind's name and its parameters.
#[derive(Clone, Copy, Debug)]
pub struct NewJob<'a> {
    /// The kind's name.
    pub kind: &'a str,
    /// Its fields other than the kind.
    pub parameters: &'a serde_json::Value,
}

/// Stores a new job; returns its id. `artifact_set`: the set it must run with (none: any).
pub async fn create(store: &Store, job: NewJob<'_>, artifact_set: Option<&str>) -> Result<String, StoreError> {
    create_bounded(store, job, artifact_set, i64::MAX).await?.ok_or_else(|| StoreError::Corrupt("no room".into()))
}

/// Stores a new job enqueued by job `parent` (a sweep's child); returns its id.
pub async fn create_child(store: &Store, job: NewJob<'_>, parent: &str) -> Result<String, StoreError> {
    let id = uuid::Uuid::new_v4().to_string();
    sqlx::query("INSERT INTO jobs (id, kind, status, parameters, parent) VALUES ($1, $2, 'enqueued', $3, $4)")
        .bind(&id)
        .bind(job.kind)
        .bind(job.parameters.to_string())
        .bind(parent)
        .execute(store.pool())
        .await?;
    Ok(id)
}

/// The jobs `parent` enqueued, oldest first.
pub async fn children(store: &Store, parent: &str) -> Result<Vec<Job>, StoreError> {
    let rows: Vec<JobRow> =
        sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE parent = $1 ORDER BY created_at, id"))
            .bind(parent)
            .fetch_all(store.pool())
            .await?;
    rows.into_iter().map(Job::try_from).collect()
}

/// Hands job `id`, held by `by`, back to the queue (its process is stopping): queued again
/// with its progress kept, the claim not counted against it; `false` if `by` no longer held it.
pub async fn release(store: &Store, id: &str, by: &str, message: &str) -> Result<bool, StoreError> {
    back_to_queue(store, id, by, message, "CASE WHEN attempts > 0 THEN attempts - 1 ELSE 0 END").await
}

/// Queues job `id`, held by `by`, again after its process died under it: the claim counts
/// (unlike [`release`]), so that a job that keeps killing its process ends failed; `false`
/// if `by` no longer held it.
pub async fn retry(store: &Store, id: &str, by: &str, message: &str) -> Result<bool, StoreError> {
    back_to_queue(store, id, by, message, "attempts").await
}

/// Queues job `id`, held by `by`, again with `message`, its attempts set to `attempts` (an
/// SQL expression of the column).
async fn back_to_queue(store: &Store, id: &str, by: &str, message: &str, attempts: &str) -> Result<bool, StoreError> {
    let now = store.backend().now();
    let done = sqlx::query(&format!(
        "UPDATE jobs SET status = 'enqueued', lease_owner = NULL, lease_until = NULL, updated_at = {now}, \
         attempts = {attempts}, message = $1 WHERE id = $2 AND status = 'processing' AND lease_owner = $3"
    ))
    .bind(message)
    .bind(id)
    .bind(by)
    .execute(store.pool())
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Stores a new job unless `max_queued` jobs of its kind already wait (one statement, so
/// that concurrent submissions cannot overshoot); its id, or `None` when the queue is full.
pub async fn create_bounded(
    store: &Store,
    job: NewJob<'_>,
    artifact_set: Option<&str>,
    max_queued: i64,
) -> Result<Option<String>, StoreError> {
    let id = uuid::Uuid::new_v4().to_string();
    let done = sqlx::query(
        "INSERT INTO jobs (id, kind, status, parameters, artifact_set) SELECT $1, $2, 'enqueued', $3, $4 \
         WHERE (SELECT COUNT(*) FROM jobs WHERE kind = $5 AND status = 'enqueued') < $6",
    )
    .bind(&id)
    .bind(job.kind)
    .bind(job.parameters.to_string())
    .bind(artifact_set)
    .bind(job.kind)
    .bind(max_queued)
    .execute(store.pool())
    .await?;
    Ok((done.rows_affected() == 1).then_some(id))
}

/// The jobs of `kind` that are queued or running, oldest first.
pub async fn active_of_kind(store: &Store, kind: &str) -> Result<Vec<Job>, StoreError> {
    let rows: Vec<JobRow> = sqlx::query_as(&format!(
        "SELECT {COLUMNS} FROM jobs WHERE kind = $1 AND status IN ('enqueued', 'processing', 'interrupted') \
         ORDER BY created_at, id"
    ))
    .bind(kind)
    .fetch_all(store.pool())
    .await?;
    rows.into_iter().map(Job::try_from).collect()
}

/// How many jobs of each kind are queued (the bound `create_bounded` keeps), by kind name.
pub async fn queued_by_kind(store: &Store) -> Result<std::collections::BTreeMap<String, i64>, StoreError> {
    let rows: Vec<(String, i64)> =
        sqlx::query_as("SELECT kind, COUNT(*) FROM jobs WHERE status = 'enqueued' GROUP BY kind")
            .fetch_all(store.pool())
            .await?;
    Ok(rows.into_iter().collect())
}

/// One job.
pub async fn get(store: &Store, id: &str) -> Result<Option<Job>, StoreError> {
    job(sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs WHERE id = $1"))
        .bind(id)
        .fetch_optional(store.pool())
        .await?)
}

/// A page of jobs, newest first, and the total.
pub async fn list(store: &Store, limit: i64, offset: i64) -> Result<(i64, Vec<Job>), StoreError> {
    let total = sqlx::query_scalar("SELECT COUNT(*) FROM jobs").fetch_one(store.pool()).await?;
    let rows: Vec<JobRow> =
        sqlx::query_as(&format!("SELECT {COLUMNS} FROM jobs ORDER BY created_at DESC, id LIMIT $1 OFFSET $2"))
            .bind(limit)
            .bind(offset)
            .fetch_all(store.pool())
            .await?;
    Ok((total, rows.into_iter().map(Job::try_from).collect::<Result<_, _>>()?))
}

/// Claims the oldest job that is queued, or whose lease expired (its replica died), for
/// `by` under a fresh lease; PostgreSQL skips rows another replica is claiming at that
/// moment, so each job goes to exactly one. A row that cannot be read as a job (written by
/// another version, or damaged) is marked `failed` with the reason and the next one is
/// taken, so that it neither blocks the queue nor runs again at every restart. Only jobs of
/// the claimant's kinds are claimed, and rows of a kind this version does not know
/// (`by.known`), which are failed here too, so that they do not wait forever.
pub async fn claim_next(store: &Store, by: Claimant<'_>) -> Result<Option<Job>, StoreError> {
    let b = store.backend();
    let (now, until) = (b.now(), b.now_plus(by.lease_s));
    // A job whose replicas keep dying while they run it (say it exhausts memory) is not
    // handed to the next one forever.
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'failed', lease_until = NULL, finished_at = {now}, updated_at = {now}, \
         message = 'given up: its replica stopped while running it ' || attempts || ' times' \
         WHERE status = 'processing' AND lease_until < {now} AND attempts >= {MAX_ATTEMPTS}"
    ))
    .execute(store.pool())
    .await?;
    loop {
        // Replicas of a shared store take only the jobs of their artifact set; the one
        // process of an SQLite store takes every job (whatever set it was submitted under,
        // it runs with the artifacts there are now, and records them).
        let (only_set, set_filter) = match b {
            Backend::Postgres => (true, " AND (artifact_set IS NULL OR artifact_set = $2)"),
            Backend::Sqlite => (false, ""),
        };
        let sql = format!(
            "UPDATE jobs SET status = 'processing', started_at = {now}, updated_at = {now}, lease_owner = $1, \
             lease_until = {until}, attempts = attempts + 1 WHERE id = \
             (SELECT id FROM jobs WHERE (status = 'enqueued' OR (status = 'processing' AND lease_until < {now})){set_filter} \
             AND (kind IN ({}) OR kind NOT IN ({})) ORDER BY created_at, id LIMIT 1{}) RETURNING {COLUMNS}",
            kind_list(by.kinds),
            kind_list(by.known),
            b.skip_locked()
        );
        let mut query = sqlx::query_as(&sql).bind(by.replica);
        if only_set {
            query = query.bind(by.artifact_set);
        }
        let row: Option<JobRow> = query.fetch_optional(store.pool()).await?;
        let Some(row) = row else { return Ok(None) };
        let id = row.id.clone();
        // A kind this version does not know: failed, saying which it knows (a claimant
        // that names none knows every kind).
        let known = by.known.is_empty() || by.known.contains(&row.kind.as_str());
        let read = if known {
            Job::try_from(row)
        } else {
            Err(StoreError::Corrupt(format!(
                "unknown job kind `{}`; this version runs {}",
                row.kind,
                by.known.join(", ")
            )))
        };
        match read {
            Ok(job) => return Ok(Some(job)),
            Err(e) => {
                sqlx::query(&format!(
                    "UPDATE jobs SET status = 'failed', message = $1, finished_at = {now}, updated_at = {now}, \
                     lease_until = NULL WHERE id = $2"
                ))
                .bind(format!("cannot run: {e}"))
                .bind(&id)
                .execute(store.pool())
                .await?;
            }
        }
    }
}

/// The kinds as an SQL list of literals (a name with anything but letters, digits and `-`
/// is left out: the registry's names need no escaping, and nothing else is spliced in).
fn kind_list(kinds: &[&str]) -> String {
    let plain = |k: &&&str| !k.is_empty() && k.chars().all(|c| c.is_ascii_alphanumeric() || c == '-');
    let names: Vec<String> = kinds.iter().filter(plain).map(|k| format!("'{k}'")).collect();
    if names.is_empty() { "NULL".into() } else { names.join(", ") }
}

/// Renews the lease of job `id` held by `by` (and, with `report`, records its progress and
/// message); says whether it is still held and whether cancellation was asked for.
pub async fn renew(
    store: &Store,
    id: &str,
    by: Claimant<'_>,
    report: Option<(f64, &str)>,
) -> Result<Standing, StoreError> {
    let b = store.backend();
    let (now, until) = (b.now(), b.now_plus(by.lease_s));
    let (set_progress, progress, message) = match report {
        Some((p, m)) => (1, p.clamp(0.0, 1.0), Some(m)),
        None => (0, 0.0, None),
    };
    let cancel: Option<i64> = sqlx::query_scalar(&format!(
        "UPDATE jobs SET lease_until = {until}, updated_at = {now}, \
         progress = CASE WHEN $1 = 1 THEN $2 ELSE progress END, message = CASE WHEN $1 = 1 THEN $3 ELSE message END \
         WHERE id = $4 AND status = 'processing' AND lease_owner = $5 RETURNING cancel_requested"
    ))
    .bind(set_progress)
    .bind(progress)
    .bind(message)
    .bind(id)
    .bind(by.replica)
    .fetch_optional(store.pool())
    .await?;
    Ok(match cancel {
        None => Standing::Lost,
        Some(0) => Standing::Held,
        Some(_) => Standing::CancelRequested,
    })
}

/// Ends job `id` held by `by` in a finished state (`succeeded`, `failed` or `canceled`);
/// `false` (and nothing changed) if the lease was lost meanwhile.
pub async fn finish(
    store: &Store,
    id: &str,
    by: &str,
    state: JobState,
    message: &str,
    result: Option<&serde_json::Value>,
) -> Result<bool, StoreError> {
    let end = JobEnd { id, by, state, message, result, run: None };
    finish_on(&mut *store.pool().acquire().await?, store.backend(), &end).await
}

/// How a held job ends (what [`finish_on`] writes).
#[derive(Clone, Copy, Debug)]
pub struct JobEnd<'a> {
    /// The job.
    pub id: &'a str,
    /// The lease's owner, who must still hold it.
    pub by: &'a str,
    /// A finished state.
    pub state: JobState,
    /// Its message.
    pub message: &'a str,
    /// Its result, if any.
    pub result: Option<&'a serde_json::Value>,
    /// The evaluation run it stored, if any.
    pub run: Option<i64>,
}

/// [`finish`] on `conn`, so that the end shares a transaction with the writes it reports
/// (an evaluation's run and rows: `evaluations::save`); `false` (and nothing changed) if the
/// lease was lost meanwhile.
pub async fn finish_on(conn: &mut sqlx::AnyConnection, backend: Backend, end: &JobEnd<'_>) -> Result<bool, StoreError> {
    let now = backend.now();
    let done = sqlx::query(&format!(
        "UPDATE jobs SET status = $1, message = $2, result = $3, result_run_id = $4, \
         progress = CASE WHEN $5 = 'succeeded' THEN 1 ELSE progress END, \
         finished_at = {now}, updated_at = {now}, lease_until = NULL WHERE id = $6 AND status = 'processing' AND lease_owner = $7"
    ))
    .bind(end.state.as_str())
    .bind(end.message)
    .bind(end.result.map(|r| r.to_string()))
    .bind(end.run)
    .bind(end.state.as_str())
    .bind(end.id)
    .bind(end.by)
    .execute(conn)
    .await?;
    Ok(done.rows_affected() == 1)
}

/// Asks a job to stop: a queued job is canceled at once, a running one (on any replica) at
/// its next safe point. Returns the job after the request, or `None` if there is no such job.
pub async fn request_cancel(store: &Store, id: &str) -> Result<Option<Job>, StoreError> {
    let now = store.backend().now();
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'canceled', message = 'canceled before it started', finished_at = {now} \
         WHERE id = $1 AND status = 'enqueued'"
    ))
    .bind(id)
    .execute(store.pool())
    .await?;
    // A job whose lease expired runs nowhere (its replica died, and none of its artifact set
    // may be left to take it over): canceled at once too.
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'canceled', message = 'canceled; its replica had stopped', finished_at = {now}, \
         lease_until = NULL WHERE id = $1 AND status = 'processing' AND lease_until < {now}"
    ))
    .bind(id)
    .execute(store.pool())
    .await?;
    sqlx::query("UPDATE jobs SET cancel_requested = 1 WHERE id = $1 AND status = 'processing'")
        .bind(id)
        .execute(store.pool())
        .await?;
    let job = get(store, id).await?;
    // A sweep canceled at once (queued, or its process gone) cannot cancel its children
    // itself: they are asked here (a running sweep asks them when it sees the request).
    if job.as_ref().is_some_and(|j| j.state == JobState::Canceled) {
        for child in children(store, id).await?.into_iter().filter(|c| !c.state.is_finished()) {
            Box::pin(request_cancel(store, &child.id)).await?;
        }
    }
    Ok(job)
}

/// Queues again the jobs a dead process left `processing`; returns how many. Only for a
/// store that one process uses (SQLite): on a shared store the other replicas' jobs are
/// running, and a dead replica's jobs come back when their leases expire.
pub async fn requeue_interrupted(store: &Store) -> Result<u64, StoreError> {
    let now = store.backend().now();
    // One whose cancellation was asked for ends canceled instead of running again.
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'canceled', lease_until = NULL, finished_at = {now}, \
         message = 'canceled; interrupted by a restart' WHERE status = 'processing' AND cancel_requested = 1"
    ))
    .execute(store.pool())
    .await?;
    // One that was running at every one of its attempts (it takes its process down, say
    // by exhausting memory) is given up, as on a shared store when its lease expires.
    sqlx::query(&format!(
        "UPDATE jobs SET status = 'failed', lease_until = NULL, finished_at = {now}, updated_at = {now}, \
         message = 'given up: its process stopped while running it ' || attempts || ' times' \
         WHERE status = 'processing' AND attempts >= {MAX_ATTEMPTS}"
    ))
    .execute(store.pool())
    .await?;
    let done = sqlx::query(
        "UPDATE jobs SET status = 'enqueued', progress = 0, lease_until = NULL, \
         message = 'interrupted by a restart; queued again' WHERE status = 'processing'",
    )
    .execute(store.pool())
    .await?;
    Ok(done.rows_affected())
}
