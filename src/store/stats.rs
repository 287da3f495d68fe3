//! Figures about the stored events, for `cyclesafe data stats`: enough to compare a
//! synthetic set with a real one.

use serde::Serialize;

use super::{Store, StoreError};
use crate::data::scene::SceneKind;

/// Quantiles of one per-event quantity over the kept events.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Distribution {
    /// What is measured.
    pub name: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Events measured.
    pub n: usize,
    /// Minimum, 10th, 50th and 90th percentiles, maximum.
    pub quantiles: [f64; 5],
    /// Mean.
    pub mean: f64,
}

/// One stored dataset.
#[derive(Clone, Debug, PartialEq, Serialize, sqlx::FromRow)]
pub struct DatasetRow {
    /// Id.
    pub id: i64,
    /// `spmd` or `synthetic`.
    pub source: String,
    /// Where it came from.
    pub path: String,
    /// Rows of DataFrontTargets.
    pub rows_front_targets: i64,
    /// Malformed rows skipped.
    pub malformed_rows: i64,
    /// Tracks found.
    pub events_found: i64,
    /// Tracks kept.
    pub events_kept: i64,
    /// Dropped: maximum range.
    pub dropped_max_range: i64,
    /// Dropped: too short.
    pub dropped_min_duration: i64,
    /// Dropped: right of the road.
    pub dropped_right_side: i64,
    /// When.
    pub created_at: String,
}

/// Everything `data stats` prints.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StoreStats {
    /// The datasets.
    pub datasets: Vec<DatasetRow>,
    /// Kept events per split: train, validation, test.
    pub per_split: [i64; 3],
    /// Events kept and dropped per filter: kept, max_range, min_duration, right_side.
    pub by_status: [i64; 4],
    /// Distributions over kept events.
    pub distributions: Vec<Distribution>,
    /// Scenes per kind.
    pub scenes: SceneStats,
}

/// Scenes per kind (docs/model.md section 6).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SceneStats {
    /// Per kind, in `SceneKind::ALL`'s order: (kind, scenes, kept events in them).
    pub per_kind: Vec<(SceneKind, i64, i64)>,
    /// Events imported before scenes were recorded (each a scene of its own).
    pub without_scene: i64,
}

/// The `q`-quantile of sorted values by linear interpolation.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// A distribution of `values` (NaN-free), or `None` when empty.
pub fn distribution(name: &'static str, unit: &'static str, mut values: Vec<f64>) -> Option<Distribution> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    Some(Distribution {
        name,
        unit,
        n: values.len(),
        quantiles: [0.0, 0.1, 0.5, 0.9, 1.0].map(|q| quantile(&values, q)),
        mean,
    })
}

/// The per-event figures the distributions are made of.
#[derive(sqlx::FromRow)]
struct EventFigures {
    duration_s: f64,
    max_range_m: f64,
    min_range_m: f64,
    min_lateral_m: f64,
    mean_host_speed: Option<f64>,
    mean_cyclist_speed: Option<f64>,
}

/// Gathers the figures.
pub async fn stats(store: &Store) -> Result<StoreStats, StoreError> {
    let pool = store.pool();
    let datasets: Vec<DatasetRow> = sqlx::query_as(
        "SELECT id, source, path, rows_front_targets, malformed_rows, events_found, events_kept, dropped_max_range, \
         dropped_min_duration, dropped_right_side, created_at FROM datasets ORDER BY id",
    )
    .fetch_all(pool)
    .await?;
    let mut per_split = [0i64; 3];
    for (i, name) in ["train", "validation", "test"].iter().enumerate() {
        per_split[i] =
            sqlx::query_scalar("SELECT COUNT(*) FROM splits WHERE split = $1").bind(name).fetch_one(pool).await?;
    }
    let mut by_status = [0i64; 4];
    by_status[0] = sqlx::query_scalar("SELECT COUNT(*) FROM events WHERE status = 'kept'").fetch_one(pool).await?;
    for (i, reason) in ["max_range", "min_duration", "right_side"].iter().enumerate() {
        by_status[i + 1] = sqlx::query_scalar("SELECT COUNT(*) FROM events WHERE dropped_by = $1")
            .bind(reason)
            .fetch_one(pool)
            .await?;
    }
    let rows: Vec<EventFigures> = sqlx::query_as(
        "SELECT duration_s, max_range_m, min_range_m, min_lateral_m, mean_host_speed, mean_cyclist_speed \
         FROM events WHERE status = 'kept'",
    )
    .fetch_all(pool)
    .await?;
    let col = |f: fn(&EventFigures) -> Option<f64>| -> Vec<f64> {
        rows.iter().filter_map(f).filter(|v| v.is_finite()).collect()
    };
    let distributions = [
        distribution("duration", "s", col(|r| Some(r.duration_s))),
        distribution("maximum range", "m", col(|r| Some(r.max_range_m))),
        distribution("minimum range", "m", col(|r| Some(r.min_range_m))),
        distribution("minimum lateral range |dy|", "m", col(|r| Some(r.min_lateral_m))),
        distribution("mean host speed", "m/s", col(|r| r.mean_host_speed)),
        distribution("mean cyclist speed", "m/s", col(|r| r.mean_cyclist_speed)),
    ]
    .into_iter()
    .flatten()
    .collect();
    let mut per_kind = Vec::with_capacity(SceneKind::ALL.len());
    for kind in SceneKind::ALL {
        let scenes: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM scenes WHERE kind = $1")
            .bind(kind.as_str())
            .fetch_one(pool)
            .await?;
        let kept: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM events e JOIN scenes c ON c.id = e.scene_id WHERE c.kind = $1 AND e.status = 'kept'",
        )
        .bind(kind.as_str())
        .fetch_one(pool)
        .await?;
        per_kind.push((kind, scenes, kept));
    }
    let without_scene =
        sqlx::query_scalar("SELECT COUNT(*) FROM events WHERE scene_id IS NULL").fetch_one(pool).await?;
    let scenes = SceneStats { per_kind, without_scene };
    Ok(StoreStats { datasets, per_split, by_status, distributions, scenes })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate() {
        let d = distribution("x", "m", vec![4.0, 1.0, 3.0, 2.0, 5.0]).unwrap();
        assert_eq!(d.quantiles, [1.0, 1.4, 3.0, 4.6, 5.0]);
        assert_eq!(d.mean, 3.0);
        assert!(distribution("x", "m", vec![]).is_none());
    }
}
