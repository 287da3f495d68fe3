//! Comfort classification through the served ONNX model.

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::app::inputs::{ComfortSample, Quantity};
use crate::comfort::ComfortLabel;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::extract::JsonObject;
use crate::service::state::{ServedBy, Shared};

/// States to classify.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"samples": [{"dx": 12.0, "dv": -3.0, "dy": 1.5, "da": -0.2}]}))]
pub struct ClassifyRequest {
    /// 1 to `service.max_batch` (default 10000) samples.
    #[schema(min_items = 1, max_items = 10000)]
    pub samples: Vec<ComfortSample>,
}

/// One verdict.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Verdict {
    /// Mean-squared reconstruction error of the normalised features.
    pub error: f32,
    /// The model's threshold: above it is `outlier`.
    pub threshold: f32,
    /// The autoencoder's verdict: `target` (comfortable) or `outlier` (uncomfortable).
    #[schema(example = "target")]
    pub label: ComfortLabel,
    /// Whether the state lies in the interaction zone (`comfort.zone`), the only place where
    /// the comfort map can startle the cyclist.
    pub in_zone: bool,
    /// `outlier` inside the zone: the comfort map's reading of this one sample (the map
    /// itself takes the majority over several cyclist accelerations per grid node).
    pub startled: bool,
}

/// The verdicts, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ClassifyAnswer {
    /// One per sample.
    pub results: Vec<Verdict>,
}

/// Classifies states as comfortable (`target`) or not (`outlier`).
#[utoipa::path(post, path = "/v1/comfort/classify", tag = "comfort", operation_id = "classify_comfort", request_body = ClassifyRequest,
    responses(
        (status = 200, description = "Reconstruction error, threshold and label per sample", body = ClassifyAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 429, description = "Overloaded", body = ErrorBody),
        (status = 503, description = "No comfort model loaded: comfort.map is not learned, or the served set lacks it while it is computed (`Retry-After`)", body = ErrorBody),
    ))]
pub async fn classify(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<ClassifyRequest>,
) -> Result<(ServedBy, Json<ClassifyAnswer>), ApiError> {
    super::batch("samples", req.samples.len(), state.config.service.max_batch)?;
    let served = state.current();
    let rows = req
        .samples
        .iter()
        .enumerate()
        .map(|(i, s)| Ok(s.check(&format!("samples[{i}]"))?))
        .collect::<Result<Vec<[f32; 4]>, ApiError>>()?;
    let Some(classified) = served.models.classify(rows).await else {
        if served.lacks("comfort_model") {
            return Err(state.not_served_yet(&served, "the comfort model"));
        }
        return Err(ApiError::unavailable("no comfort model is loaded: comfort.map is not \"learned\""));
    };
    let (model, out) = classified?;
    let zone = state.config.comfort.zone;
    let results = out
        .into_iter()
        .zip(&req.samples)
        .map(|(c, s)| {
            let in_zone = zone.contains([s.dx, s.dv, s.dy]);
            Verdict {
                error: c.error,
                threshold: model.0.threshold,
                label: c.label,
                in_zone,
                startled: in_zone && c.label == ComfortLabel::Outlier,
            }
        })
        .collect();
    Ok((served.tag(), Json(ClassifyAnswer { results })))
}
