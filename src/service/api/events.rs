//! Cyclist events: list and get with samples.

use axum::Json;
use axum::extract::{Path, Query, State};
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::data::event::Sample;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;
use crate::store::events;
use crate::store::splits::Split;

/// Pagination and filters of the event list.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct EventListQuery {
    /// Page size, 1 to 500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<i64>,
    /// Events to skip (default 0).
    #[param(minimum = 0)]
    pub offset: Option<i64>,
    /// Only this split.
    pub split: Option<Split>,
}

/// One event without its samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema, sqlx::FromRow)]
pub struct EventSummary {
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
}

/// A page of events.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EventPage {
    /// Events matching the filter in all.
    pub total: i64,
    /// This page.
    pub events: Vec<EventSummary>,
    /// Page size used.
    pub limit: i64,
    /// Offset used.
    pub offset: i64,
}

/// One event with its time series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EventDetail {
    /// The summary.
    pub event: EventSummary,
    /// Samples in the model's frame (kept events; empty for dropped ones).
    #[schema(value_type = Vec<Object>)]
    pub samples: Vec<Sample>,
}

const SUMMARY: &str = "SELECT e.id, e.device, e.trip, e.obstacle_id, e.start_time_cs, e.duration_s, e.samples, \
    e.min_range_m, e.status, e.dropped_by, s.split FROM events e LEFT JOIN splits s ON s.event_id = e.id";

/// Lists events, paginated.
#[utoipa::path(get, path = "/v1/events", tag = "events", operation_id = "list_events", params(EventListQuery),
    responses(
        (status = 200, description = "A page of events", body = EventPage),
        (status = 400, description = "Bad query parameters: an unknown split or parameter, a wrong type", body = ErrorBody),
        (status = 422, description = "Out-of-range limit or offset", body = ErrorBody),
    ))]
pub async fn list(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<EventListQuery>, ApiError>,
) -> Result<Json<EventPage>, ApiError> {
    let (limit, offset) = super::page(q.limit, q.offset)?;
    let split = q.split.map(Split::as_str);
    let pool = state.store.pool();
    let filter = if split.is_some() { " WHERE s.split = ?" } else { "" };
    let count_sql = format!("SELECT COUNT(*) FROM events e LEFT JOIN splits s ON s.event_id = e.id{filter}");
    let page_sql = format!("{SUMMARY}{filter} ORDER BY e.id LIMIT ? OFFSET ?");
    let mut count = sqlx::query_scalar::<_, i64>(&count_sql);
    let mut page = sqlx::query_as::<_, EventSummary>(&page_sql);
    if let Some(split) = split {
        count = count.bind(split);
        page = page.bind(split);
    }
    let total = count.fetch_one(pool).await.map_err(|e| ApiError::internal("listing events", e))?;
    let events =
        page.bind(limit).bind(offset).fetch_all(pool).await.map_err(|e| ApiError::internal("listing events", e))?;
    Ok(Json(EventPage { total, events, limit, offset }))
}

/// One event with its samples.
#[utoipa::path(get, path = "/v1/events/{id}", tag = "events", operation_id = "get_event", params(("id" = i64, Path, description = "Event id")),
    responses(
        (status = 200, description = "The event and its samples", body = EventDetail),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such event", body = ErrorBody),
    ))]
pub async fn get(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<i64>, ApiError>,
) -> Result<Json<EventDetail>, ApiError> {
    let summary: Option<EventSummary> = sqlx::query_as(&format!("{SUMMARY} WHERE e.id = ?"))
        .bind(id)
        .fetch_optional(state.store.pool())
        .await
        .map_err(|e| ApiError::internal("reading an event", e))?;
    let summary = summary.ok_or_else(|| ApiError::not_found(format!("no event {id}")))?;
    let stored = events::get(&state.store, id).await.map_err(|e| ApiError::internal("reading an event", e))?;
    Ok(Json(EventDetail { event: summary, samples: stored.map(|s| s.event.samples).unwrap_or_default() }))
}
