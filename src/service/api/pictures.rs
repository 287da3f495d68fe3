//! Pictures: value-function slices (the paper's Figure 1) as PNG or SVG.

use axum::extract::{Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum_extra::extract::WithRejection;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use crate::plot::value_slice::{SlicePanel, render_value_slice};
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;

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

/// Which slice.
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct SliceQuery {
    /// Lateral range of the slice [m] (default 1.5).
    pub dy: Option<f64>,
    /// `png` (default) or `svg`.
    pub format: Option<PictureFormat>,
}

/// V over (dx, dv) at one lateral range, nominal and (when configured) comfort-aware side by
/// side, with the zero level sets and the extra unsafe region.
#[utoipa::path(get, path = "/v1/pictures/value-slice", tag = "pictures", params(SliceQuery),
    responses(
        (status = 200, description = "The picture", content_type = "image/png"),
        (status = 400, description = "Bad query parameters", body = ErrorBody),
        (status = 422, description = "dy outside the grid", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn value_slice(
    State(state): State<Shared>,
    WithRejection(Query(q), _): WithRejection<Query<SliceQuery>, ApiError>,
) -> Result<Response, ApiError> {
    let dy = q.dy.unwrap_or(1.5);
    let axis = state.nominal.value.grid().axes[2];
    if !(dy.is_finite() && dy >= axis.min && dy <= axis.max) {
        return Err(ApiError::invalid("dy", format!("must lie in the grid's dy range [{}, {}]", axis.min, axis.max)));
    }
    let format = q.format.unwrap_or_default();
    let permit = state.cpu.clone().try_acquire_owned().map_err(|_| ApiError::overloaded())?;
    let shared = state.clone();
    let bytes = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<u8>> {
        let _permit = permit;
        let mut panels =
            vec![SlicePanel { title: "nominal (Fisac '19)".into(), value: &shared.nominal.value, baseline: None }];
        if let Some(c) = &shared.comfort {
            panels.push(SlicePanel {
                title: "comfort-aware".into(),
                value: &c.value,
                baseline: Some(&shared.nominal.value),
            });
        }
        let dir = tempfile::tempdir()?;
        let path = dir.path().join(if format == PictureFormat::Png { "slice.png" } else { "slice.svg" });
        render_value_slice(&path, dy, &panels)?;
        Ok(std::fs::read(&path)?)
    })
    .await
    .map_err(|e| ApiError::internal("drawing a value slice", e))?
    .map_err(|e| ApiError::internal("drawing a value slice", e))?;
    let content_type = if format == PictureFormat::Png { "image/png" } else { "image/svg+xml" };
    Ok(([(header::CONTENT_TYPE, content_type)], bytes).into_response())
}
