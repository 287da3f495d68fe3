//! Pictures: value-function slices (the paper's Figure 1) and evaluated events (Figure 2) as
//! PNG or SVG.

use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum_extra::extract::WithRejection;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use crate::nav::Scenario;
use crate::plot::event::{EventPicture, one_run_per_policy, render_event};
use crate::plot::time_to_unsafe::{render_time_to_unsafe, time_panels};
use crate::plot::value_slice::{SlicePanel, render_value_slice};
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;
use crate::store::{evaluations, events};

/// Picture formats.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum PictureFormat {
    /// Raster.
    #[default]
    Png,
    /// Vector.
    Svg,
}

/// Draws a picture off the async runtime through the CPU gate (429 when its queue is full):
/// `draw` writes the file it is given (its extension says the format), the answer is its bytes.
async fn render(
    state: &Shared,
    format: PictureFormat,
    what: &'static str,
    draw: impl FnOnce(&std::path::Path) -> anyhow::Result<()> + Send + 'static,
) -> Result<Response, ApiError> {
    let bytes = state
        .cpu
        .run(what, move || -> anyhow::Result<Vec<u8>> {
            let dir = tempfile::tempdir()?;
            let path = dir.path().join(if format == PictureFormat::Png { "picture.png" } else { "picture.svg" });
            draw(&path)?;
            Ok(std::fs::read(&path)?)
        })
        .await?
        .map_err(|e| ApiError::internal(what, e))?;
    let content_type = if format == PictureFormat::Png { "image/png" } else { "image/svg+xml" };
    Ok(([(header::CONTENT_TYPE, content_type)], bytes).into_response())
}

/// A slice's lateral range must lie on the served grid's `dy` axis.
fn check_dy(served: &crate::service::state::ServedSet, dy: f64) -> Result<(), ApiError> {
    let axis = served.models.values.nominal.value.grid().axes[2];
    if !(dy.is_finite() && dy >= axis.min && dy <= axis.max) {
        return Err(ApiError::invalid("dy", format!("must lie in the grid's dy range [{}, {}]", axis.min, axis.max)));
    }
    Ok(())
}

/// Which slice.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct SliceQuery {
    /// Lateral range of the slice [m], within the grid (the default grid's `[-4, 4]`;
    /// default -1.25: the cyclist to the right, the paper's slice).
    #[param(minimum = -4.0, maximum = 4.0)]
    pub dy: Option<f64>,
    /// `png` (default) or `svg`.
    pub format: Option<PictureFormat>,
}

/// V over (dx, dv) at one lateral range, nominal and (when configured) comfort-aware side by
/// side, with the zero level sets and the extra unsafe region.
#[utoipa::path(get, path = "/v1/pictures/value-slice", tag = "pictures", operation_id = "value_slice_picture", params(SliceQuery),
    responses(
        (status = 200, description = "The picture (PNG or SVG by `format`)"),
        (status = 422, description = "dy outside the configured grid", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn value_slice(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<SliceQuery>, ApiError>,
) -> Result<Response, ApiError> {
    let dy = q.dy.unwrap_or(crate::plot::value_slice::FIGURE_DY);
    let served = state.current();
    check_dy(&served, dy)?;
    render(&state, q.format.unwrap_or_default(), "drawing a value slice", move |path| {
        let mut panels = vec![SlicePanel {
            title: "nominal (Fisac '19)".into(),
            value: &served.models.values.nominal.value,
            baseline: None,
        }];
        if let Some(c) = &served.models.values.comfort {
            panels.push(SlicePanel {
                title: "comfort-aware".into(),
                value: &c.value,
                baseline: Some(&served.models.values.nominal.value),
            });
        }
        render_value_slice(path, &[dy], &panels)
    })
    .await
}

/// Which slice of the time-to-unsafe map.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TimeSliceQuery {
    /// Lateral range of the slice [m], within the grid (default -0.5: the cyclist 0.5 m to
    /// the right).
    #[param(minimum = -4.0, maximum = 4.0)]
    pub dy: Option<f64>,
    /// `png` (default) or `svg`.
    pub format: Option<PictureFormat>,
}

/// The time to unsafe over (dx, dv) at one lateral range, nominal and (when configured)
/// comfort-aware side by side, with contours every 0.5 s.
#[utoipa::path(get, path = "/v1/pictures/time-to-unsafe", tag = "pictures", operation_id = "time_to_unsafe_picture", params(TimeSliceQuery),
    responses(
        (status = 200, description = "The picture (PNG or SVG by `format`)"),
        (status = 422, description = "dy outside the configured grid", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn time_to_unsafe(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<TimeSliceQuery>, ApiError>,
) -> Result<Response, ApiError> {
    let dy = q.dy.unwrap_or(crate::plot::time_to_unsafe::DEFAULT_DY);
    let served = state.current();
    check_dy(&served, dy)?;
    render(&state, q.format.unwrap_or_default(), "drawing a time-to-unsafe map", move |path| {
        let values = &served.models.values;
        render_time_to_unsafe(path, dy, &time_panels(values))
    })
    .await
}

/// Which evaluation run and format.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct EventPictureQuery {
    /// Evaluation run (default: the newest one holding the event).
    pub run: Option<i64>,
    /// `png` (default) or `svg`.
    pub format: Option<PictureFormat>,
}

/// One evaluated event (the paper's Figure 2): the cyclist, the human driver, fisac19, ours
/// and ours with the filter, dots every second, a star at the start, a circle at the goal.
#[utoipa::path(get, path = "/v1/pictures/event/{id}", tag = "pictures", operation_id = "event_picture",
    params(("id" = i64, Path, description = "Event id"), EventPictureQuery),
    responses(
        (status = 200, description = "The picture (PNG or SVG by `format`)"),
        (status = 404, description = "No such event, or the event is in no evaluation run", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn event(
    State(state): State<Shared>,
    WithRejection(Path(id), _): WithRejection<Path<i64>, ApiError>,
    WithRejection(Query(q), _): WithRejection<Query<EventPictureQuery>, ApiError>,
) -> Result<Response, ApiError> {
    let stored = events::get(&state.store, id).await.map_err(|e| ApiError::internal("reading an event", e))?;
    let stored = stored.ok_or_else(|| ApiError::not_found(format!("no event {id}")))?;
    let run = match q.run {
        Some(r) => Some(r),
        None => evaluations::latest_run_with_event(&state.store, id)
            .await
            .map_err(|e| ApiError::internal("finding a run", e))?,
    };
    let rows = match run {
        Some(r) => crate::app::run_rows(&state.store, r, Some(id), true)
            .await
            .map_err(|e| ApiError::internal("reading a run's rows", e))?,
        None => Vec::new(),
    };
    let Some(run) = run.filter(|_| !rows.is_empty()) else {
        return Err(ApiError::not_found(format!("event {id} is in no evaluation run; submit an `evaluate` job")));
    };
    let scenario = Scenario::from_event(&stored.event, Some(id), &state.nav)
        .ok_or_else(|| ApiError::not_found(format!("event {id} has too few samples")))?;
    // One run per learned policy: the one the recommendation endpoint answers with.
    let served = state.current();
    let rows =
        one_run_per_policy(rows, |p| p.policy().and_then(|name| served.models.policy(name, None)).map(|l| l.meta.seed));
    render(&state, q.format.unwrap_or_default(), "drawing an event", move |path| {
        let picture = EventPicture {
            title: format!("Event {id} (evaluation run {run}): cyclist, human driver and policies"),
            road: scenario.road,
            goal_x: scenario.goal_x,
            rows: &rows,
        };
        render_event(path, &picture)
    })
    .await
}
