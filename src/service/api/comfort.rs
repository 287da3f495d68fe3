//! Comfort classification through the served ONNX model.

use std::time::Instant;

use axum::Json;
use axum::extract::State;
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::comfort::ComfortLabel;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;

/// One state with the cyclist's acceleration.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ComfortSample {
    /// Longitudinal range [m].
    pub dx: f64,
    /// Range rate [m/s].
    pub dv: f64,
    /// Lateral range [m].
    pub dy: f64,
    /// Cyclist longitudinal acceleration [m/s^2].
    pub da: f64,
}

/// States to classify.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"samples": [{"dx": 12.0, "dv": -3.0, "dy": 1.5, "da": -0.2}]}))]
pub struct ClassifyRequest {
    /// 1 to `service.max_batch` samples.
    pub samples: Vec<ComfortSample>,
}

/// One verdict.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Verdict {
    /// Mean-squared reconstruction error of the normalised features.
    pub error: f32,
    /// The model's threshold: above it is `outlier`.
    pub threshold: f32,
    /// `target` (comfortable) or `outlier` (uncomfortable).
    #[schema(value_type = String, example = "target")]
    pub label: ComfortLabel,
}

/// The verdicts, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ClassifyAnswer {
    /// One per sample.
    pub results: Vec<Verdict>,
}

/// Classifies states as comfortable (`target`) or not (`outlier`).
#[utoipa::path(post, path = "/v1/comfort/classify", tag = "comfort", request_body = ClassifyRequest,
    responses(
        (status = 200, description = "Reconstruction error, threshold and label per sample", body = ClassifyAnswer),
        (status = 400, description = "Malformed JSON or wrong types", body = ErrorBody),
        (status = 422, description = "Empty or oversized batch", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
        (status = 503, description = "No comfort model loaded (comfort.map is not learned)", body = ErrorBody),
    ))]
pub async fn classify(
    State(state): State<Shared>,
    WithRejection(Json(req), _): WithRejection<Json<ClassifyRequest>, ApiError>,
) -> Result<Json<ClassifyAnswer>, ApiError> {
    if state.comfort_model.is_none() {
        return Err(ApiError::unavailable("no comfort model is loaded: comfort.map is not \"learned\""));
    }
    super::batch("samples", req.samples.len(), state.config.service.max_batch)?;
    let permit = state.cpu.clone().try_acquire_owned().map_err(|_| ApiError::overloaded())?;
    let shared = state.clone();
    let results = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let (model, _) = shared.comfort_model.as_ref().expect("checked above");
        let rows: Vec<[f32; 4]> =
            req.samples.iter().map(|s| [s.dx as f32, s.dv as f32, s.dy as f32, s.da as f32]).collect();
        let started = Instant::now();
        let out = model.classify(&rows);
        shared.metrics.inference.with_label_values(&["comfort_model"]).observe(started.elapsed().as_secs_f64());
        out.map(|v| {
            v.into_iter().map(|c| Verdict { error: c.error, threshold: model.threshold, label: c.label }).collect()
        })
    })
    .await
    .map_err(|e| ApiError::internal("comfort classification", e))?
    .map_err(|e| ApiError::internal("comfort classification", e))?;
    Ok(Json(ClassifyAnswer { results }))
}
