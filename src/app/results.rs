//! Evaluation runs in the store: the evaluation's rows and summary to and from the store's
//! columns (the store knows nothing of the evaluation's types).

use crate::eval::{EvalPolicy, EventRow, Pass, RunSummary};
use crate::nav::Ending;
use crate::reach::ValueFunctionName;
use crate::store::evaluations::{self, ResultRecord, RunOrigin};
use crate::store::{Store, StoreError};

fn json<T: serde::Serialize>(v: &T) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(|e| StoreError::Corrupt(e.to_string()))
}

fn record(r: &EventRow) -> Result<ResultRecord, StoreError> {
    Ok(ResultRecord {
        event_id: r.event_id,
        policy: r.policy.as_str().to_owned(),
        seed: r.seed,
        filtered_by: r.filtered_by.map(|f| f.as_str().to_owned()),
        scores: json(&r.scores)?,
        steps: r.steps as i64,
        time_to_goal_s: r.time_to_goal_s,
        time_counted_s: r.time_counted_s,
        collisions: r.collisions as i64,
        goal_reached: r.goal_reached,
        ending: r.ending.as_str().to_owned(),
        filter_interventions: r.filter_interventions as i64,
        pass_clearance: r.pass.map(|p| p.clearance),
        pass_speed_difference: r.pass.map(|p| p.speed_difference),
        trajectory: Some(json(&r.trajectory)?),
    })
}

fn row(r: ResultRecord) -> Result<EventRow, StoreError> {
    let corrupt = |what: &str| StoreError::Corrupt(format!("evaluation row of event {}: {what}", r.event_id));
    fn parse<T: serde::de::DeserializeOwned>(
        text: &str,
        corrupt: impl Fn(&str) -> StoreError,
    ) -> Result<T, StoreError> {
        serde_json::from_str(text).map_err(|e| corrupt(&e.to_string()))
    }
    Ok(EventRow {
        event_id: r.event_id,
        policy: EvalPolicy::parse(&r.policy).map_err(|e| corrupt(&format!("policy `{}`: {e}", r.policy)))?,
        seed: r.seed,
        filtered_by: match r.filtered_by.as_deref() {
            None => None,
            Some(f) => Some(f.parse().map_err(|e: String| corrupt(&e))?),
        },
        scores: parse(&r.scores, corrupt)?,
        steps: r.steps as usize,
        time_to_goal_s: r.time_to_goal_s,
        time_counted_s: r.time_counted_s,
        collisions: r.collisions as usize,
        goal_reached: r.goal_reached,
        ending: Ending::parse(&r.ending).ok_or_else(|| corrupt(&format!("unknown ending `{}`", r.ending)))?,
        filter_interventions: r.filter_interventions as usize,
        pass: match (r.pass_clearance, r.pass_speed_difference) {
            (Some(clearance), Some(speed_difference)) => Some(Pass { clearance, speed_difference }),
            _ => None,
        },
        trajectory: match &r.trajectory {
            Some(t) => parse(t, corrupt)?,
            None => Vec::new(),
        },
    })
}

/// Stores an evaluation run and its rows in one transaction (with a job in `origin`, that
/// job's end too); returns the run id.
pub async fn save_run(
    store: &Store,
    config: &serde_json::Value,
    scored_by: ValueFunctionName,
    summary: &RunSummary,
    rows: &[EventRow],
    origin: RunOrigin<'_>,
) -> Result<i64, StoreError> {
    let summary = serde_json::to_value(summary).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let records = rows.iter().map(record).collect::<Result<Vec<_>, _>>()?;
    evaluations::save(store, config, scored_by, &summary, &records, origin).await
}

/// A stored run's rows (optionally of one event) in event and table order; trajectories only
/// when asked for.
pub async fn run_rows(
    store: &Store,
    run_id: i64,
    event_id: Option<i64>,
    with_trajectories: bool,
) -> Result<Vec<EventRow>, StoreError> {
    let records = evaluations::results(store, run_id, event_id, with_trajectories).await?;
    let mut out = records.into_iter().map(row).collect::<Result<Vec<_>, _>>()?;
    out.sort_by(|a, b| {
        let key = |r: &EventRow| (r.event_id, r.policy, r.seed, r.filtered_by.map(|f| f.as_str()));
        let ((ea, pa, sa, fa), (eb, pb, sb, fb)) = (key(a), key(b));
        (ea, pa.order(), sa, fa).cmp(&(eb, pb.order(), sb, fb))
    });
    Ok(out)
}
