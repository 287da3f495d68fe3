//! Datasets, cyclist events and their samples.

use serde::Serialize;
use sqlx::{AnyConnection, AnyPool, Row};

use super::splits::{self, Split};
use super::{Store, StoreError, placeholders};
use crate::data::event::{CyclistEvent, DropReason, Sample};
use crate::data::scene::{self, SceneKind, SceneRule};

/// A dataset about to be stored.
#[derive(Clone, Debug)]
pub struct NewDataset {
    /// `spmd` or `synthetic`.
    pub source: &'static str,
    /// Where it was read from.
    pub path: String,
    /// sha256 over the tables' text.
    pub content_sha256: String,
    /// Import parameters (JSON).
    pub parameters: serde_json::Value,
    /// Data rows per table: DataFrontTargets, DataWsu, DataLane.
    pub rows: [u64; 3],
    /// Malformed rows skipped.
    pub malformed_rows: u64,
}

impl NewDataset {
    /// The dataset of an import report.
    pub fn from_report(
        source: &'static str,
        path: &std::path::Path,
        report: &crate::data::spmd::ImportReport,
        parameters: serde_json::Value,
    ) -> Self {
        Self {
            source,
            path: path.display().to_string(),
            content_sha256: report.content_sha256.clone(),
            parameters,
            rows: report.rows,
            malformed_rows: report.malformed_rows,
        }
    }
}

/// How scenes are grouped and splits drawn (whole scenes go to one split).
#[derive(Clone, Copy, Debug)]
pub struct SplitSettings {
    /// Seed.
    pub seed: u64,
    /// Size of the test split.
    pub test_events: usize,
    /// Fraction of the rest that is validation.
    pub validation_fraction: f64,
    /// Which tracks make one scene.
    pub scenes: SceneRule,
}

/// What an import did to the store.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum ImportOutcome {
    /// A new dataset.
    Imported {
        /// Its id.
        dataset_id: i64,
        /// Events inserted.
        inserted: usize,
        /// Events already in the store (same device, trip, obstacle id and start) and skipped.
        duplicates: usize,
    },
    /// The same data was imported before; nothing changed.
    AlreadyImported {
        /// The earlier dataset's id.
        dataset_id: i64,
    },
}

/// Stores a dataset and its events atomically (in one write transaction, serialised with
/// other imports), then recomputes the splits. Importing the same content twice changes
/// nothing; an error (or a killed process) changes nothing.
pub async fn import(
    store: &Store,
    dataset: &NewDataset,
    events: &[CyclistEvent],
    split: SplitSettings,
) -> Result<ImportOutcome, StoreError> {
    let mut tx = store.backend().begin_write(store.pool()).await?;
    let existing: Option<i64> = sqlx::query_scalar("SELECT id FROM datasets WHERE content_sha256 = $1")
        .bind(&dataset.content_sha256)
        .fetch_optional(&mut *tx)
        .await?;
    if let Some(dataset_id) = existing {
        tx.rollback().await?;
        return Ok(ImportOutcome::AlreadyImported { dataset_id });
    }
    let dropped = |r: DropReason| events.iter().filter(|e| e.dropped_by == Some(r)).count() as i64;
    let kept = events.iter().filter(|e| e.dropped_by.is_none()).count() as i64;
    let dataset_id: i64 = sqlx::query_scalar(
        "INSERT INTO datasets (source, path, content_sha256, parameters, rows_front_targets, rows_wsu, rows_lane, \
         malformed_rows, events_found, events_kept, dropped_max_range, dropped_min_duration, dropped_right_side) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13) RETURNING id",
    )
    .bind(dataset.source)
    .bind(&dataset.path)
    .bind(&dataset.content_sha256)
    .bind(dataset.parameters.to_string())
    .bind(dataset.rows[0] as i64)
    .bind(dataset.rows[1] as i64)
    .bind(dataset.rows[2] as i64)
    .bind(dataset.malformed_rows as i64)
    .bind(events.len() as i64)
    .bind(kept)
    .bind(dropped(DropReason::MaxRange))
    .bind(dropped(DropReason::MinDuration))
    .bind(dropped(DropReason::RightSide))
    .fetch_one(&mut *tx)
    .await?;
    // The scenes first; then the events in the order they were read, so that their row ids
    // (the order training reads them in) do not depend on the grouping.
    let mut scene_of = vec![0i64; events.len()];
    let mut stored_in: std::collections::BTreeMap<i64, usize> = std::collections::BTreeMap::new();
    for members in scene::group(events, &split.scenes) {
        let scene_id =
            insert_scene(&mut tx, dataset_id, &members.iter().map(|&i| &events[i]).collect::<Vec<_>>()).await?;
        for &i in &members {
            scene_of[i] = scene_id;
        }
        stored_in.insert(scene_id, 0);
    }
    let (mut inserted, mut duplicates) = (0, 0);
    for (event, &scene_id) in events.iter().zip(&scene_of) {
        if insert_event(&mut tx, dataset_id, event, scene_id).await? {
            inserted += 1;
            *stored_in.entry(scene_id).or_default() += 1;
        } else {
            duplicates += 1;
        }
    }
    for (scene_id, _) in stored_in.into_iter().filter(|(_, n)| *n == 0) {
        // Every track of it was stored before (under that import's scene).
        sqlx::query("DELETE FROM scenes WHERE id = $1").bind(scene_id).execute(&mut *tx).await?;
    }
    splits::recompute(&mut tx, split.seed, split.test_events, split.validation_fraction).await?;
    tx.commit().await?;
    Ok(ImportOutcome::Imported { dataset_id, inserted, duplicates })
}

/// Inserts the scene of `members` (one trip's tracks, in order of first detection); its id.
async fn insert_scene(conn: &mut AnyConnection, dataset_id: i64, members: &[&CyclistEvent]) -> Result<i64, StoreError> {
    let first = members[0];
    let end = members.iter().map(|e| e.end_time_cs).max().unwrap_or(first.end_time_cs);
    Ok(sqlx::query_scalar(
        "INSERT INTO scenes (dataset_id, device, trip, start_time_cs, end_time_cs, cyclists, kind) \
         VALUES ($1, $2, $3, $4, $5, $6, $7) RETURNING id",
    )
    .bind(dataset_id)
    .bind(first.device)
    .bind(first.trip)
    .bind(first.start_time_cs)
    .bind(end)
    .bind(members.len() as i64)
    .bind(scene::classify(members).as_str())
    .fetch_one(&mut *conn)
    .await?)
}

/// Inserts one event of scene `scene_id` (and its samples when kept); `false` if it is
/// already stored.
async fn insert_event(
    conn: &mut AnyConnection,
    dataset_id: i64,
    e: &CyclistEvent,
    scene_id: i64,
) -> Result<bool, StoreError> {
    let s = e.summary();
    let id: Option<i64> = sqlx::query_scalar(
        "INSERT INTO events (dataset_id, device, trip, obstacle_id, start_time_cs, end_time_cs, samples, \
         duration_s, max_range_m, min_range_m, min_lateral_m, mean_host_speed, mean_cyclist_speed, status, dropped_by, \
         scene_id) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16) ON CONFLICT DO NOTHING RETURNING id",
    )
    .bind(dataset_id)
    .bind(e.device)
    .bind(e.trip)
    .bind(e.obstacle_id)
    .bind(e.start_time_cs)
    .bind(e.end_time_cs)
    .bind(e.samples.len() as i64)
    .bind(s.duration_s)
    .bind(s.max_range_m)
    .bind(s.min_range_m)
    .bind(s.min_lateral_m)
    .bind(s.mean_host_speed)
    .bind(s.mean_cyclist_speed)
    .bind(if e.dropped_by.is_none() { "kept" } else { "dropped" })
    .bind(e.dropped_by.map(DropReason::as_str))
    .bind(scene_id)
    .fetch_optional(&mut *conn)
    .await?;
    let Some(event_id) = id else { return Ok(false) };
    if e.dropped_by.is_none() {
        for (c, chunk) in e.samples.chunks(400).enumerate() {
            let sql = format!(
                "INSERT INTO event_samples (event_id, seq, t, dx, dv, dy, cyclist_accel, host_speed, host_accel, \
                 lane_left, lane_right, host_x, host_y) VALUES {}",
                placeholders(chunk.len(), 13)
            );
            let mut q = sqlx::query(&sql);
            for (i, x) in chunk.iter().enumerate() {
                q = q
                    .bind(event_id)
                    .bind((c * 400 + i) as i64)
                    .bind(x.t)
                    .bind(x.dx)
                    .bind(x.dv)
                    .bind(x.dy)
                    .bind(x.cyclist_accel)
                    .bind(x.host_speed)
                    .bind(x.host_accel)
                    .bind(x.lane_left)
                    .bind(x.lane_right)
                    .bind(x.host_x)
                    .bind(x.host_y);
            }
            q.execute(&mut *conn).await?;
        }
    }
    Ok(true)
}

/// A stored event with its id and split.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StoredEvent {
    /// Row id.
    pub id: i64,
    /// Its split (kept events only).
    pub split: Option<Split>,
    /// Its scene's id (`None` for events imported before scenes were recorded: each such
    /// event is a scene of its own).
    pub scene: Option<i64>,
    /// The event (samples loaded for kept events).
    pub event: CyclistEvent,
}

fn parse_split(s: Option<String>) -> Result<Option<Split>, StoreError> {
    match s.as_deref() {
        None => Ok(None),
        Some("train") => Ok(Some(Split::Train)),
        Some("validation") => Ok(Some(Split::Validation)),
        Some("test") => Ok(Some(Split::Test)),
        Some(other) => Err(StoreError::Corrupt(format!("unknown split `{other}`"))),
    }
}

fn parse_reason(s: Option<String>) -> Result<Option<DropReason>, StoreError> {
    match s.as_deref() {
        None => Ok(None),
        Some(r) => DropReason::ALL
            .into_iter()
            .find(|x| x.as_str() == r)
            .map(Some)
            .ok_or_else(|| StoreError::Corrupt(format!("unknown drop reason `{r}`"))),
    }
}

const EVENT_COLUMNS: &str =
    "e.id, e.device, e.trip, e.obstacle_id, e.start_time_cs, e.end_time_cs, e.dropped_by, s.split, e.scene_id";

async fn samples_of(pool: &AnyPool, event_id: i64) -> Result<Vec<Sample>, StoreError> {
    let rows = sqlx::query(
        "SELECT t, dx, dv, dy, cyclist_accel, host_speed, host_accel, lane_left, lane_right, host_x, host_y \
         FROM event_samples WHERE event_id = $1 ORDER BY seq",
    )
    .bind(event_id)
    .fetch_all(pool)
    .await?;
    rows.iter()
        .map(|r| {
            Ok(Sample {
                t: r.try_get(0)?,
                dx: r.try_get(1)?,
                dv: r.try_get(2)?,
                dy: r.try_get(3)?,
                cyclist_accel: r.try_get(4)?,
                host_speed: r.try_get(5)?,
                host_accel: r.try_get(6)?,
                lane_left: r.try_get(7)?,
                lane_right: r.try_get(8)?,
                host_x: r.try_get(9)?,
                host_y: r.try_get(10)?,
            })
        })
        .collect::<Result<_, sqlx::Error>>()
        .map_err(StoreError::from)
}

async fn stored_event(pool: &AnyPool, row: &sqlx::any::AnyRow) -> Result<StoredEvent, StoreError> {
    let id: i64 = row.try_get(0)?;
    let dropped_by = parse_reason(row.try_get(6)?)?;
    let samples = if dropped_by.is_none() { samples_of(pool, id).await? } else { Vec::new() };
    Ok(StoredEvent {
        id,
        split: parse_split(row.try_get(7)?)?,
        scene: row.try_get(8)?,
        event: CyclistEvent {
            device: row.try_get(1)?,
            trip: row.try_get(2)?,
            obstacle_id: row.try_get(3)?,
            start_time_cs: row.try_get(4)?,
            end_time_cs: row.try_get(5)?,
            samples,
            dropped_by,
        },
    })
}

/// One event without its samples.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema, sqlx::FromRow)]
pub struct EventListing {
    /// Event id.
    pub id: i64,
    /// SPMD device.
    pub device: i64,
    /// SPMD trip.
    pub trip: i64,
    /// Camera obstacle id.
    pub obstacle_id: i64,
    /// First detection [cs].
    pub start_time_cs: i64,
    /// Duration [s].
    pub duration_s: f64,
    /// Samples.
    pub samples: i64,
    /// Smallest longitudinal range [m].
    pub min_range_m: f64,
    /// `kept` or `dropped`.
    pub status: String,
    /// The filter that dropped it.
    pub dropped_by: Option<String>,
    /// Its split (kept events).
    pub split: Option<String>,
    /// Its scene (none for events imported before scenes were recorded).
    pub scene_id: Option<i64>,
}

const LISTING: &str = "SELECT e.id, e.device, e.trip, e.obstacle_id, e.start_time_cs, e.duration_s, e.samples, \
    e.min_range_m, e.status, e.dropped_by, s.split, e.scene_id FROM events e LEFT JOIN splits s ON s.event_id = e.id";

/// A page of events (kept and dropped, in id order), of one split if given, and how many
/// match in all.
pub async fn list(
    store: &Store,
    split: Option<Split>,
    limit: i64,
    offset: i64,
) -> Result<(i64, Vec<EventListing>), StoreError> {
    let (filter, page) = if split.is_some() { (" WHERE s.split = $1", "$2 OFFSET $3") } else { ("", "$1 OFFSET $2") };
    let count_sql = format!("SELECT COUNT(*) FROM events e LEFT JOIN splits s ON s.event_id = e.id{filter}");
    let page_sql = format!("{LISTING}{filter} ORDER BY e.id LIMIT {page}");
    let mut count = sqlx::query_scalar::<_, i64>(&count_sql);
    let mut page = sqlx::query_as::<_, EventListing>(&page_sql);
    if let Some(split) = split {
        count = count.bind(split.as_str());
        page = page.bind(split.as_str());
    }
    let total = count.fetch_one(store.pool()).await?;
    Ok((total, page.bind(limit).bind(offset).fetch_all(store.pool()).await?))
}

/// One event's listing and its samples in the model's frame (none for a dropped event), in
/// one read.
pub async fn get_listed(store: &Store, id: i64) -> Result<Option<(EventListing, Vec<Sample>)>, StoreError> {
    let Some(listing) = sqlx::query_as::<_, EventListing>(&format!("{LISTING} WHERE e.id = $1"))
        .bind(id)
        .fetch_optional(store.pool())
        .await?
    else {
        return Ok(None);
    };
    let samples = get(store, id).await?.map(|s| s.event.samples).unwrap_or_default();
    Ok(Some((listing, samples)))
}

/// One event with its samples, or `None`.
pub async fn get(store: &Store, id: i64) -> Result<Option<StoredEvent>, StoreError> {
    let sql = format!("SELECT {EVENT_COLUMNS} FROM events e LEFT JOIN splits s ON s.event_id = e.id WHERE e.id = $1");
    match sqlx::query(&sql).bind(id).fetch_optional(store.pool()).await? {
        Some(row) => Ok(Some(stored_event(store.pool(), &row).await?)),
        None => Ok(None),
    }
}

/// sha256 over the natural keys of the train, validation and test events, in split and id
/// order: which events a model was trained on (recorded in model sidecars).
pub fn split_fingerprint<'a>(keys: impl IntoIterator<Item = (Split, &'a CyclistEvent)>) -> String {
    use sha2::{Digest, Sha256};
    let mut keys: Vec<_> = keys.into_iter().collect();
    let order = |s: Split| [Split::Train, Split::Validation, Split::Test].iter().position(|x| *x == s);
    // Stable: keeps the id order within a split.
    keys.sort_by_key(|(s, _)| order(*s));
    let mut h = Sha256::new();
    for (split, e) in keys {
        h.update(
            format!("{} {} {} {} {}\\n", split.as_str(), e.device, e.trip, e.obstacle_id, e.start_time_cs).as_bytes(),
        );
    }
    format!("{:x}", h.finalize())
}

/// The fingerprint of the store's current splits (events without their samples).
pub async fn current_fingerprint(store: &Store) -> Result<String, StoreError> {
    let rows = sqlx::query(
        "SELECT s.split, e.device, e.trip, e.obstacle_id, e.start_time_cs FROM events e JOIN splits s ON s.event_id = e.id \
         ORDER BY e.id",
    )
    .fetch_all(store.pool())
    .await?;
    let mut events = Vec::with_capacity(rows.len());
    for row in &rows {
        let split = parse_split(Some(row.try_get("split")?))?.expect("a split was selected");
        let event = CyclistEvent {
            device: row.try_get("device")?,
            trip: row.try_get("trip")?,
            obstacle_id: row.try_get("obstacle_id")?,
            start_time_cs: row.try_get("start_time_cs")?,
            end_time_cs: 0,
            samples: Vec::new(),
            dropped_by: None,
        };
        events.push((split, event));
    }
    Ok(split_fingerprint(events.iter().map(|(s, e)| (*s, e))))
}

/// The kept events of `split`, with samples, in id order.
pub async fn load_split(store: &Store, split: Split) -> Result<Vec<StoredEvent>, StoreError> {
    let sql = format!(
        "SELECT {EVENT_COLUMNS} FROM events e JOIN splits s ON s.event_id = e.id WHERE s.split = $1 ORDER BY e.id"
    );
    let rows = sqlx::query(&sql).bind(split.as_str()).fetch_all(store.pool()).await?;
    let mut out = Vec::with_capacity(rows.len());
    for row in &rows {
        out.push(stored_event(store.pool(), row).await?);
    }
    Ok(out)
}

/// Number of events in the store.
pub async fn count(store: &Store) -> Result<i64, StoreError> {
    Ok(sqlx::query_scalar("SELECT COUNT(*) FROM events").fetch_one(store.pool()).await?)
}

/// A scene as stored: its tracks (kept and dropped) in order of first detection.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct StoredScene {
    /// Scene id.
    pub id: i64,
    /// What it looks like (docs/model.md section 6).
    pub kind: SceneKind,
    /// Tracks grouped into it at import.
    pub cyclists: i64,
    /// First detection of any of its tracks [cs].
    pub start_time_cs: i64,
    /// Last detection [cs].
    pub end_time_cs: i64,
    /// Its events' ids, in order of first detection.
    pub events: Vec<i64>,
}

/// Scene `id` with its events' ids, or `None`.
pub async fn scene(store: &Store, id: i64) -> Result<Option<StoredScene>, StoreError> {
    let Some(row) = sqlx::query("SELECT kind, cyclists, start_time_cs, end_time_cs FROM scenes WHERE id = $1")
        .bind(id)
        .fetch_optional(store.pool())
        .await?
    else {
        return Ok(None);
    };
    let kind: String = row.try_get(0)?;
    let kind = SceneKind::parse(&kind).ok_or_else(|| StoreError::Corrupt(format!("unknown scene kind `{kind}`")))?;
    let events: Vec<i64> =
        sqlx::query_scalar("SELECT id FROM events WHERE scene_id = $1 ORDER BY start_time_cs, obstacle_id, id")
            .bind(id)
            .fetch_all(store.pool())
            .await?;
    Ok(Some(StoredScene {
        id,
        kind,
        cyclists: row.try_get(1)?,
        start_time_cs: row.try_get(2)?,
        end_time_cs: row.try_get(3)?,
        events,
    }))
}
