//! Cyclist events: list and get with samples.

use axum::Json;
use axum::extract::{Path, Query, State};
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::data::event::Sample;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;
use crate::store::events::{self, EventListing, StoredScene};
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

/// A page of events.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EventPage {
    /// Events matching the filter in all.
    pub total: i64,
    /// This page.
    pub events: Vec<EventListing>,
    /// Page size used.
    pub limit: i64,
    /// Offset used.
    pub offset: i64,
}

/// One event with its time series.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EventDetail {
    /// The summary.
    pub event: EventListing,
    /// Samples in the model's frame (kept events; empty for dropped ones).
    #[schema(value_type = Vec<Object>)]
    pub samples: Vec<Sample>,
    /// The scene it was seen in, with every event of it (docs/model.md section 6); none for
    /// an event imported before scenes were recorded.
    pub scene: Option<StoredScene>,
}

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
    let (total, events) = events::list(&state.store, q.split, limit, offset).await?;
    Ok(Json(EventPage { total, events, limit, offset }))
}

/// One event with its samples.
#[utoipa::path(get, path = "/v1/events/{id}", tag = "events", operation_id = "get_event", params(("id" = i64, Path, description = "Event id")),
    responses(
        (status = 200, description = "The event, its samples and its scene (every event seen with it)", body = EventDetail),
        (status = 400, description = "The id is not an integer", body = ErrorBody),
        (status = 404, description = "No such event", body = ErrorBody),
    ))]
pub async fn get(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<i64>, ApiError>,
) -> Result<Json<EventDetail>, ApiError> {
    let (event, samples) =
        events::get_listed(&state.store, id).await?.ok_or_else(|| ApiError::not_found(format!("no event {id}")))?;
    let scene = match event.scene_id {
        Some(scene) => events::scene(&state.store, scene).await?,
        None => None,
    };
    Ok(Json(EventDetail { event, samples, scene }))
}
