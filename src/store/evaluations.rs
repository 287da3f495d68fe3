//! Evaluation runs: the configuration, which value function scored them, Table I (as the
//! run's summary) and the per-event rows with their trajectories.

use serde::{Deserialize, Serialize};
use sqlx::Row;
use utoipa::ToSchema;

use super::{Store, StoreError};
use crate::eval::{EvalPolicy, EventRow, Pass, RunSummary, Score};
use crate::nav::Ending;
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
}

fn to_json<T: Serialize>(v: &T) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Corrupt(e.to_string()))
}

/// Stores a run and its rows in one transaction; returns the run id. With `job` = (id,
/// message), the same transaction marks that job succeeded with the run as its result.
pub async fn save(
    store: &Store,
    config: &serde_json::Value,
    scored_by: ValueFunctionName,
    summary: &RunSummary,
    rows: &[EventRow],
    job: Option<(&str, &str)>,
) -> Result<i64, StoreError> {
    let mut tx = store.pool().begin().await?;
    let summary_text = serde_json::to_string(summary).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let id: i64 =
        sqlx::query_scalar("INSERT INTO evaluation_runs (config, scored_by, summary) VALUES (?, ?, ?) RETURNING id")
            .bind(config.to_string())
            .bind(scored_by.as_str())
            .bind(summary_text)
            .fetch_one(&mut *tx)
            .await?;
    for r in rows {
        sqlx::query(
            "INSERT INTO evaluation_results (run_id, event_id, policy, seed, scores, steps, time_to_goal_s, \
             time_counted_s, collisions, goal_reached, ending, filter_interventions, pass_clearance, \
             pass_speed_difference, trajectory) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(id)
        .bind(r.event_id)
        .bind(r.policy.as_str())
        .bind(r.seed.map_or(-1, |s| s as i64))
        .bind(to_json(&r.scores)?)
        .bind(r.steps as i64)
        .bind(r.time_to_goal_s)
        .bind(r.time_counted_s)
        .bind(r.collisions as i64)
        .bind(r.goal_reached)
        .bind(Ending::as_str(r.ending))
        .bind(r.filter_interventions as i64)
        .bind(r.pass.map(|p| p.clearance))
        .bind(r.pass.map(|p| p.speed_difference))
        .bind(to_json(&r.trajectory)?)
        .execute(&mut *tx)
        .await?;
    }
    if let Some((job_id, message)) = job {
        let result = serde_json::json!({ "run_id": id, "scored_by": scored_by, "summary": summary });
        sqlx::query(
            "UPDATE jobs SET status = 'succeeded', progress = 1, message = ?, result = ?, result_run_id = ?, \
             finished_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now'), updated_at = strftime('%Y-%m-%dT%H:%M:%fZ', 'now') \
             WHERE id = ?",
        )
        .bind(format!("evaluation run {id}: {message}"))
        .bind(result.to_string())
        .bind(id)
        .bind(job_id)
        .execute(&mut *tx)
        .await?;
    }
    tx.commit().await?;
    Ok(id)
}

fn run_record(row: &sqlx::sqlite::SqliteRow) -> Result<RunRecord, StoreError> {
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
    })
}

/// One run.
pub async fn get_run(store: &Store, id: i64) -> Result<Option<RunRecord>, StoreError> {
    let row = sqlx::query("SELECT id, created_at, scored_by, summary FROM evaluation_runs WHERE id = ?")
        .bind(id)
        .fetch_optional(store.pool())
        .await?;
    row.as_ref().map(run_record).transpose()
}

/// Runs, newest first: the total and one page.
pub async fn list_runs(store: &Store, limit: i64, offset: i64) -> Result<(i64, Vec<RunRecord>), StoreError> {
    let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM evaluation_runs").fetch_one(store.pool()).await?;
    let rows =
        sqlx::query("SELECT id, created_at, scored_by, summary FROM evaluation_runs ORDER BY id DESC LIMIT ? OFFSET ?")
            .bind(limit)
            .bind(offset)
            .fetch_all(store.pool())
            .await?;
    Ok((total, rows.iter().map(run_record).collect::<Result<_, _>>()?))
}

/// The rows of a run (optionally of one event), in event and table order; trajectories only
/// when asked for.
pub async fn results(
    store: &Store,
    run_id: i64,
    event_id: Option<i64>,
    with_trajectories: bool,
) -> Result<Vec<EventRow>, StoreError> {
    let rows = sqlx::query(
        "SELECT event_id, policy, seed, scores, steps, time_to_goal_s, time_counted_s, collisions, goal_reached, \
         ending, filter_interventions, pass_clearance, pass_speed_difference, \
         CASE WHEN ? THEN trajectory END AS trajectory FROM evaluation_results \
         WHERE run_id = ? AND (? IS NULL OR event_id = ?) ORDER BY event_id",
    )
    .bind(with_trajectories)
    .bind(run_id)
    .bind(event_id)
    .bind(event_id)
    .fetch_all(store.pool())
    .await?;
    let mut out = Vec::with_capacity(rows.len());
    for row in &rows {
        let policy: String = row.try_get("policy")?;
        let policy =
            EvalPolicy::parse(&policy).ok_or_else(|| StoreError::Corrupt(format!("unknown policy `{policy}`")))?;
        let parse = |text: &str| serde_json::from_str(text).map_err(|e| StoreError::Corrupt(e.to_string()));
        let trajectory: Vec<crate::eval::TrajectoryPoint> = match row.try_get::<Option<String>, _>("trajectory")? {
            Some(t) => serde_json::from_str(&t).map_err(|e| StoreError::Corrupt(e.to_string()))?,
            None => Vec::new(),
        };
        let scores: Vec<Score> = parse(&row.try_get::<String, _>("scores")?)?;
        let seed: i64 = row.try_get("seed")?;
        let pass = match (row.try_get::<Option<f64>, _>("pass_clearance")?, row.try_get("pass_speed_difference")?) {
            (Some(clearance), Some(speed_difference)) => Some(Pass { clearance, speed_difference }),
            _ => None,
        };
        out.push(EventRow {
            event_id: row.try_get("event_id")?,
            policy,
            seed: u64::try_from(seed).ok(),
            scores,
            steps: row.try_get::<i64, _>("steps")? as usize,
            time_to_goal_s: row.try_get("time_to_goal_s")?,
            time_counted_s: row.try_get("time_counted_s")?,
            collisions: row.try_get::<i64, _>("collisions")? as usize,
            goal_reached: row.try_get("goal_reached")?,
            ending: {
                let e: String = row.try_get("ending")?;
                Ending::parse(&e).ok_or_else(|| StoreError::Corrupt(format!("unknown ending `{e}`")))?
            },
            filter_interventions: row.try_get::<i64, _>("filter_interventions")? as usize,
            pass,
            trajectory,
        });
    }
    out.sort_by_key(|r| (r.event_id, EvalPolicy::ALL.iter().position(|p| *p == r.policy), r.seed));
    Ok(out)
}

/// The newest run that evaluated `event_id`.
pub async fn latest_run_with_event(store: &Store, event_id: i64) -> Result<Option<i64>, StoreError> {
    Ok(sqlx::query_scalar("SELECT MAX(run_id) FROM evaluation_results WHERE event_id = ?")
        .bind(event_id)
        .fetch_one(store.pool())
        .await?)
}
