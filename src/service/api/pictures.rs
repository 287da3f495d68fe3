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
use crate::plot::time_to_unsafe::{DEFAULT_SPEED, render_time_to_unsafe, time_panels};
use crate::plot::value_slice::{
    FIGURE_SPEEDS, Plane, Slice, SliceError, figure_slices, render_value_slice, value_panels,
};
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::{ServedSet, Shared};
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

/// The slices, which must lie on the served grid (its `dy` axis, and its `v` axis in the game
/// with speed): each lateral range of `dys` at `speed` (ignored by the paper's game; default
/// [`FIGURE_SPEEDS`] for the value slice, [`DEFAULT_SPEED`] for the time map).
fn slices_on_grid(
    served: &crate::service::state::ServedSet,
    dys: Option<&[f64]>,
    speed: Option<f64>,
    default_speeds: &[f64],
) -> Result<Vec<Slice>, ApiError> {
    let value = &served.models.values.nominal.value;
    let speeds = speed.map(|v| vec![v]).unwrap_or_else(|| default_speeds.to_vec());
    let slices = figure_slices(value.model(), dys, Some(&speeds));
    for slice in &slices {
        Plane::of(value, *slice).map_err(|e| match e {
            SliceError::Dy { .. } => ApiError::invalid("dy", e.to_string()),
            SliceError::MissingSpeed | SliceError::Speed { .. } => ApiError::invalid("speed", e.to_string()),
        })?;
    }
    Ok(slices)
}

/// Which slice.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct SliceQuery {
    /// Lateral range of the slice [m], within the grid (the default grid's `[-6, 6]`, the
    /// paper's `[-4, 4]`; default -1.25: the cyclist to the right, the paper's slice).
    #[param(minimum = -6.0, maximum = 6.0)]
    pub dy: Option<f64>,
    /// The vehicle's speed of the slice [m/s], within the grid's `v` axis (the game with
    /// speed; default: a row each at 5, 10 and 15 m/s; the paper's game ignores it).
    #[param(minimum = 0.0)]
    pub speed: Option<f64>,
    /// `png` (default) or `svg`.
    pub format: Option<PictureFormat>,
}

/// V over (dx, dv) at one lateral range (and vehicle speed), nominal and (when configured)
/// comfort-aware side by side, with the zero level sets and the extra unsafe region.
#[utoipa::path(get, path = "/v1/pictures/value-slice", tag = "pictures", operation_id = "value_slice_picture", params(SliceQuery),
    responses(
        (status = 200, description = "The picture (PNG or SVG by `format`)"),
        (status = 422, description = "dy or speed outside the configured grid", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn value_slice(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<SliceQuery>, ApiError>,
) -> Result<Response, ApiError> {
    let dy = q.dy.unwrap_or(crate::plot::value_slice::FIGURE_DY);
    let served = state.current();
    both_panels(&state, &served)?;
    let slices = slices_on_grid(&served, Some(&[dy]), q.speed, &FIGURE_SPEEDS)?;
    render(&state, q.format.unwrap_or_default(), "drawing a value slice", move |path| {
        let values = &served.models.values;
        render_value_slice(
            path,
            &slices,
            &value_panels(&values.nominal.value, values.comfort.as_ref().map(|c| &c.value)),
        )
    })
    .await
}

/// A picture of both value functions is drawn once both are served (503 while the
/// comfort-aware one is computed), so that it is the picture the complete set draws.
fn both_panels(state: &crate::service::state::AppState, served: &ServedSet) -> Result<(), ApiError> {
    if served.lacks(&crate::artifact::value_part(crate::reach::ValueFunctionName::Comfort)) {
        return Err(state.not_served_yet(served, "the comfort value function's panel"));
    }
    Ok(())
}

/// Which slice of the time-to-unsafe map.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TimeSliceQuery {
    /// Lateral range of the slice [m], within the grid (the default grid's `[-6, 6]`, the
    /// paper's `[-4, 4]`; default -0.5: the cyclist 0.5 m to the right).
    #[param(minimum = -6.0, maximum = 6.0)]
    pub dy: Option<f64>,
    /// The vehicle's speed of the slice [m/s], within the grid's `v` axis (the game with
    /// speed; default 10; the paper's game ignores it).
    #[param(minimum = 0.0)]
    pub speed: Option<f64>,
    /// `png` (default) or `svg`.
    pub format: Option<PictureFormat>,
}

/// The time to unsafe over (dx, dv) at one lateral range (and vehicle speed), nominal and
/// (when configured) comfort-aware side by side, with contours every 0.5 s.
#[utoipa::path(get, path = "/v1/pictures/time-to-unsafe", tag = "pictures", operation_id = "time_to_unsafe_picture", params(TimeSliceQuery),
    responses(
        (status = 200, description = "The picture (PNG or SVG by `format`)"),
        (status = 422, description = "dy or speed outside the configured grid", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn time_to_unsafe(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<TimeSliceQuery>, ApiError>,
) -> Result<Response, ApiError> {
    let dy = q.dy.unwrap_or(crate::plot::time_to_unsafe::DEFAULT_DY);
    let served = state.current();
    both_panels(&state, &served)?;
    let slice = slices_on_grid(&served, Some(&[dy]), q.speed, &[DEFAULT_SPEED])?[0];
    render(&state, q.format.unwrap_or_default(), "drawing a time-to-unsafe map", move |path| {
        let values = &served.models.values;
        render_time_to_unsafe(
            path,
            slice,
            &time_panels(&values.nominal.value, values.comfort.as_ref().map(|c| &c.value)),
        )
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
    // The best run of a policy is the best of all its runs: none while some are computed.
    let best = |name| (!served.lacks_runs_of(name)).then(|| served.models.policy(name, None)).flatten();
    let rows = one_run_per_policy(rows, |p| p.policy().and_then(best).map(|l| l.meta.seed));
    render(&state, q.format.unwrap_or_default(), "drawing an event", move |path| {
        let picture = EventPicture {
            title: format!("Event {id} (evaluation run {run}): cyclist, human driver and policies"),
            road: scenario.road,
            goal_x: scenario.goal_x,
            rows: &rows,
            others: Vec::new(),
        };
        render_event(path, &picture)
    })
    .await
}
