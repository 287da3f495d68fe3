//! Evaluation runs: the configuration, which value function scored them, Table I (as the
//! run's summary) and the per-event rows with their trajectories.

use serde::{Deserialize, Serialize};
use sqlx::Row;
use utoipa::ToSchema;

use super::{Store, StoreError};
use crate::reach::ValueFunctionName;

/// A stored run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunRecord {
    /// Run id.
    pub id: i64,
    /// When it was stored.
    pub created_at: String,
    /// The value function that scored every row.
    pub scored_by: ValueFunctionName,
    /// Table I, the policies that could not be run, the timing.
    #[schema(value_type = Object)]
    pub summary: serde_json::Value,
    /// The artifact set it scored (none for runs stored before sets were recorded).
    pub artifact_set: Option<String>,
    /// What stored it: `cyclesafe evaluate`, `job <id>` (none for runs stored before this
    /// was recorded).
    pub produced_by: Option<String>,
}

/// One stored row of a run, as columns: the evaluation's own types are converted to and from
/// it by the application layer (`app::save_run`, `app::run_rows`); JSON columns are text.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultRecord {
    /// The store's event id.
    pub event_id: i64,
    /// The policy's name.
    pub policy: String,
    /// The training run (seed); none for the human driver.
    pub seed: Option<u64>,
    /// The value function a filtered row's safety filter decided by; none without the filter.
    pub filtered_by: Option<String>,
    /// The scores by value function (JSON).
    pub scores: String,
    /// States scored.
    pub steps: i64,
    /// Time to the goal [s].
    pub time_to_goal_s: Option<f64>,
    /// The time counted in the table [s].
    pub time_counted_s: f64,
    /// States within the collision disc.
    pub collisions: i64,
    /// Whether the goal was reached.
    pub goal_reached: bool,
    /// How the episode ended.
    pub ending: String,
    /// Steps at which the safety filter replaced the action.
    pub filter_interventions: i64,
    /// The pass's clearance [m].
    pub pass_clearance: Option<f64>,
    /// The pass's speed difference [m/s].
    pub pass_speed_difference: Option<f64>,
    /// The trajectory (JSON), when read with trajectories.
    pub trajectory: Option<String>,
}

/// The job a run completes: it succeeds in the run's transaction, if `owner` still holds it.
#[derive(Clone, Copy, Debug)]
pub struct JobCompletion<'a> {
    /// The job.
    pub id: &'a str,
    /// The replica that ran it (its lease holder).
    pub owner: &'a str,
    /// Its closing message.
    pub message: &'a str,
}

/// Where a run came from: the artifact set that produced it and the job it completes.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunOrigin<'a> {
    /// The artifact set's hash.
    pub artifact_set: Option<&'a str>,
    /// The job, when a job ran it.
    pub job: Option<JobCompletion<'a>>,
    /// What stored the run: `cyclesafe evaluate`, `job <id>`.
    pub produced_by: &'a str,
}

/// Stores a run and its rows in one transaction; returns the run id. With a job, the same
/// transaction marks that job succeeded with the run as its result; if the job's lease was
/// lost meanwhile (another replica took it over), nothing is stored and the answer is
/// [`StoreError::LeaseLost`], so that a job's run is stored exactly once.
pub async fn save(
    store: &Store,
    config: &serde_json::Value,
    scored_by: ValueFunctionName,
    summary: &serde_json::Value,
    rows: &[ResultRecord],
    origin: RunOrigin<'_>,
) -> Result<i64, StoreError> {
    let mut tx = store.pool().begin().await?;
    let id: i64 = sqlx::query_scalar(
        "INSERT INTO evaluation_runs (config, scored_by, summary, artifact_set, produced_by) \
         VALUES ($1, $2, $3, $4, $5) RETURNING id",
    )
    .bind(config.to_string())
    .bind(scored_by.as_str())
    .bind(summary.to_string())
    .bind(origin.artifact_set)
    .bind(origin.produced_by)
    .fetch_one(&mut *tx)
    .await?;
    for r in rows {
        sqlx::query(
            "INSERT INTO evaluation_results (run_id, event_id, policy, seed, filtered_by, scores, steps, time_to_goal_s, \
             time_counted_s, collisions, goal_reached, ending, filter_interventions, pass_clearance, \
             pass_speed_difference, trajectory) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16)",
        )
        .bind(id)
        .bind(r.event_id)
        .bind(&r.policy)
        .bind(r.seed.map_or(-1, |s| s as i64))
        .bind(r.filtered_by.as_deref().unwrap_or(""))
        .bind(&r.scores)
        .bind(r.steps)
        .bind(r.time_to_goal_s)
        .bind(r.time_counted_s)
        .bind(r.collisions)
        .bind(super::flag(r.goal_reached))
        .bind(&r.ending)
        .bind(r.filter_interventions)
        .bind(r.pass_clearance)
        .bind(r.pass_speed_difference)
        .bind(r.trajectory.as_deref().unwrap_or("[]"))
        .execute(&mut *tx)
        .await?;
    }
    if let Some(job) = origin.job {
        let result = serde_json::json!({ "run_id": id, "scored_by": scored_by, "summary": summary });
        let message = format!("evaluation run {id}: {}", job.message);
        let end = super::jobs::JobEnd {
            id: job.id,
            by: job.owner,
            state: super::jobs::JobState::Succeeded,
            message: &message,
            result: Some(&result),
            run: Some(id),
        };
        if !super::jobs::finish_on(&mut tx, store.backend(), &end).await? {
            tx.rollback().await?;
            return Err(StoreError::LeaseLost(job.id.to_owned()));
        }
    }
    tx.commit().await?;
    Ok(id)
}

fn run_record(row: &sqlx::any::AnyRow) -> Result<RunRecord, StoreError> {
    let scored_by = match row.try_get::<String, _>("scored_by")?.as_str() {
        "nominal" => ValueFunctionName::Nominal,
        "comfort" => ValueFunctionName::Comfort,
        other => return Err(StoreError::Corrupt(format!("unknown value function `{other}`"))),
    };
    let summary: Option<String> = row.try_get("summary")?;
    Ok(RunRecord {
        id: row.try_get("id")?,
        created_at: row.try_get("created_at")?,
        scored_by,
        summary: match summary {
            Some(s) => serde_json::from_str(&s).map_err(|e| StoreError::Corrupt(e.to_string()))?,
            None => serde_json::Value::Null,
        },
        artifact_set: row.try_get("artifact_set")?,
        produced_by: row.try_get("produced_by")?,
    })
}

const RUN_COLUMNS: &str = "id, created_at, scored_by, summary, artifact_set, produced_by";

/// One run.
pub async fn get_run(store: &Store, id: i64) -> Result<Option<RunRecord>, StoreError> {
    let row = sqlx::query(&format!("SELECT {RUN_COLUMNS} FROM evaluation_runs WHERE id = $1"))
        .bind(id)
        .fetch_optional(store.pool())
        .await?;
    row.as_ref().map(run_record).transpose()
}

/// Runs, newest first: the total and one page.
pub async fn list_runs(store: &Store, limit: i64, offset: i64) -> Result<(i64, Vec<RunRecord>), StoreError> {
    let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM evaluation_runs").fetch_one(store.pool()).await?;
    let rows = sqlx::query(&format!("SELECT {RUN_COLUMNS} FROM evaluation_runs ORDER BY id DESC LIMIT $1 OFFSET $2"))
        .bind(limit)
        .bind(offset)
        .fetch_all(store.pool())
        .await?;
    Ok((total, rows.iter().map(run_record).collect::<Result<_, _>>()?))
}

/// The rows of a run (optionally of one event), in event order; trajectories only when asked
/// for.
pub async fn results(
    store: &Store,
    run_id: i64,
    event_id: Option<i64>,
    with_trajectories: bool,
) -> Result<Vec<ResultRecord>, StoreError> {
    let rows = sqlx::query(
        "SELECT event_id, policy, seed, filtered_by, scores, steps, time_to_goal_s, time_counted_s, collisions, goal_reached, \
         ending, filter_interventions, pass_clearance, pass_speed_difference, \
         CASE WHEN $1 THEN trajectory END AS trajectory FROM evaluation_results \
         WHERE run_id = $2 AND (CAST($3 AS BIGINT) IS NULL OR event_id = $4) ORDER BY event_id",
    )
    .bind(with_trajectories)
    .bind(run_id)
    .bind(event_id)
    .bind(event_id)
    .fetch_all(store.pool())
    .await?;
    rows.iter()
        .map(|row| {
            let seed: i64 = row.try_get("seed")?;
            Ok(ResultRecord {
                event_id: row.try_get("event_id")?,
                policy: row.try_get("policy")?,
                seed: u64::try_from(seed).ok(),
                filtered_by: Some(row.try_get::<String, _>("filtered_by")?).filter(|f| !f.is_empty()),
                scores: row.try_get("scores")?,
                steps: row.try_get("steps")?,
                time_to_goal_s: row.try_get("time_to_goal_s")?,
                time_counted_s: row.try_get("time_counted_s")?,
                collisions: row.try_get("collisions")?,
                goal_reached: row.try_get::<i64, _>("goal_reached")? != 0,
                ending: row.try_get("ending")?,
                filter_interventions: row.try_get("filter_interventions")?,
                pass_clearance: row.try_get("pass_clearance")?,
                pass_speed_difference: row.try_get("pass_speed_difference")?,
                trajectory: row.try_get("trajectory")?,
            })
        })
        .collect()
}

/// The newest run that evaluated `event_id`.
pub async fn latest_run_with_event(store: &Store, event_id: i64) -> Result<Option<i64>, StoreError> {
    Ok(sqlx::query_scalar("SELECT MAX(run_id) FROM evaluation_results WHERE event_id = $1")
        .bind(event_id)
        .fetch_one(store.pool())
        .await?)
}
