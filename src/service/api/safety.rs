//! Safety-value queries: `V`, unsafe or not, the gradient and the HJ optimal safe control, for
//! one state or a batch, against the nominal or the comfort-aware value function.

use std::time::Instant;

use axum::Json;
use axum::extract::State;
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::config::ValueFunctionName;
use crate::reach::StateQuery;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;

/// Which value function.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum FunctionName {
    /// Nominal cyclist disturbance everywhere (Fisac '19).
    #[default]
    Nominal,
    /// Comfort-aware disturbance (the paper's framework).
    Comfort,
}

impl From<FunctionName> for ValueFunctionName {
    fn from(f: FunctionName) -> Self {
        match f {
            FunctionName::Nominal => Self::Nominal,
            FunctionName::Comfort => Self::Comfort,
        }
    }
}

/// A relative state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"dx": 10.0, "dv": -3.0, "dy": 1.5}))]
pub struct RelativeState {
    /// Longitudinal range [m], cyclist ahead > 0.
    pub dx: f64,
    /// Range rate [m/s], closing < 0.
    pub dv: f64,
    /// Lateral range [m], cyclist to the left > 0.
    pub dy: f64,
}

/// One state to query.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "nominal", "state": {"dx": 10.0, "dv": -3.0, "dy": 1.5}}))]
pub struct ValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// The state.
    pub state: RelativeState,
    /// Outside the grid, also give the value at the nearest boundary point (a hint only).
    #[serde(default)]
    pub boundary_value: bool,
}

/// Several states to query.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "comfort", "states": [{"dx": 10.0, "dv": -3.0, "dy": 1.5}, {"dx": 2.0, "dv": -6.0, "dy": 0.2}]}))]
pub struct BatchValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// The states (1 to `service.max_batch`).
    pub states: Vec<RelativeState>,
    /// Outside the grid, also give the value at the nearest boundary point.
    #[serde(default)]
    pub boundary_value: bool,
}

/// A 3-vector over `(dx, dv, dy)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Gradient {
    /// dV/d(dx).
    pub dx: f64,
    /// dV/d(dv) [s].
    pub dv: f64,
    /// dV/d(dy).
    pub dy: f64,
}

/// A control of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Control {
    /// Longitudinal acceleration [m/s^2].
    pub accel: f64,
    /// Lateral velocity [m/s], left > 0.
    pub lateral_velocity: f64,
}

/// The answer for one state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"inside": true, "value": 6.99, "unsafe": false, "gradient": {"dx": 0.96, "dv": 1.39, "dy": 0.27}, "optimal_control": {"accel": -4.0, "lateral_velocity": -1.0}}))]
pub struct ValueAnswer {
    /// Whether the state lies on the grid; outside, nothing is interpolated.
    pub inside: bool,
    /// `V(s)` [m], the worst-case clearance over the horizon.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value: Option<f64>,
    /// `V(s) <= 0`: the cyclist can force a collision.
    #[serde(rename = "unsafe", skip_serializing_if = "Option::is_none")]
    pub unsafe_: Option<bool>,
    /// `D_s V(s)`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gradient: Option<Gradient>,
    /// The HJ optimal safe control `u*(s)`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub optimal_control: Option<Control>,
    /// Outside the grid and asked for: the value at the nearest boundary point.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nearest_boundary_value: Option<f64>,
}

/// The answer for a batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BatchValueAnswer {
    /// The value function used.
    pub function: FunctionName,
    /// One answer per state, in order.
    pub results: Vec<ValueAnswer>,
}

fn answer(q: StateQuery) -> ValueAnswer {
    match q {
        StateQuery::Inside(i) => ValueAnswer {
            inside: true,
            value: Some(i.value),
            unsafe_: Some(i.unsafe_),
            gradient: Some(Gradient { dx: i.gradient[0], dv: i.gradient[1], dy: i.gradient[2] }),
            optimal_control: Some(Control { accel: i.optimal_control[0], lateral_velocity: i.optimal_control[1] }),
            nearest_boundary_value: None,
        },
        StateQuery::Outside { nearest_boundary_value } => ValueAnswer {
            inside: false,
            value: None,
            unsafe_: None,
            gradient: None,
            optimal_control: None,
            nearest_boundary_value,
        },
    }
}

fn query(
    state: &Shared,
    function: FunctionName,
    states: &[RelativeState],
    boundary: bool,
) -> Result<Vec<ValueAnswer>, ApiError> {
    let name = ValueFunctionName::from(function);
    let loaded = state.value(name).ok_or_else(|| {
        ApiError::invalid("function", "the comfort value function is not configured (comfort.map = \"none\")")
    })?;
    let started = Instant::now();
    let out = states.iter().map(|s| answer(loaded.value.query([s.dx, s.dv, s.dy], &state.vehicle, boundary))).collect();
    state.metrics.inference.with_label_values(&[name.as_str()]).observe(started.elapsed().as_secs_f64());
    Ok(out)
}

/// The safety value of one state.
#[utoipa::path(post, path = "/v1/safety/value", tag = "safety", request_body = ValueRequest,
    responses(
        (status = 200, description = "The value, unsafe flag, gradient and optimal safe control", body = ValueAnswer),
        (status = 400, description = "Malformed JSON or wrong types", body = ErrorBody),
        (status = 422, description = "A field with a bad value", body = ErrorBody),
    ))]
pub async fn value(
    State(state): State<Shared>,
    WithRejection(Json(req), _): WithRejection<Json<ValueRequest>, ApiError>,
) -> Result<Json<ValueAnswer>, ApiError> {
    let mut out = query(&state, req.function, &[req.state], req.boundary_value)?;
    Ok(Json(out.remove(0)))
}

/// The safety values of a batch of states.
#[utoipa::path(post, path = "/v1/safety/values", tag = "safety", request_body = BatchValueRequest,
    responses(
        (status = 200, description = "One answer per state", body = BatchValueAnswer),
        (status = 400, description = "Malformed JSON or wrong types", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 422, description = "Empty or oversized batch", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn values(
    State(state): State<Shared>,
    WithRejection(Json(req), _): WithRejection<Json<BatchValueRequest>, ApiError>,
) -> Result<Json<BatchValueAnswer>, ApiError> {
    super::batch("states", req.states.len(), state.config.service.max_batch)?;
    let permit = state.cpu.clone().try_acquire_owned().map_err(|_| ApiError::overloaded())?;
    let shared = state.clone();
    let results = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        query(&shared, req.function, &req.states, req.boundary_value)
    })
    .await
    .map_err(|e| ApiError::internal("batch value query", e))??;
    Ok(Json(BatchValueAnswer { function: req.function, results }))
}
