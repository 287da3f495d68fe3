//! Safety-value queries: `V`, unsafe or not, the gradient and the HJ optimal safe control, for
//! one state or a batch, against the nominal or the comfort-aware value function.

use std::time::Instant;

use axum::Json;
use axum::extract::Query;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum_extra::extract::WithRejection;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::app::inputs::{Quantity, RelativeState, check_horizon};
use crate::app::trajectory::{Moment, check_trajectory};
use crate::reach::ValueFunctionName;
use crate::reach::{TimeToUnsafe, TimedQuery, ValueRule};
use crate::service::error::{ApiError, ErrorBody};
use crate::service::extract::JsonObject;
use crate::service::state::{ServedBy, ServedSet, Shared};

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

/// One state to query.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "nominal", "state": {"dx": 10.0, "dv": -3.0, "dy": 1.5}, "horizon": 1.5}))]
pub struct ValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// The state.
    pub state: RelativeState,
    /// The horizon of the value, gradient and optimal control [s], in `(0, T]` (default
    /// `T`, `reachability.horizon`).
    #[serde(default, deserialize_with = "present_number")]
    #[schema(value_type = f64, exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
}

/// Several states to query.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "comfort", "states": [{"dx": 10.0, "dv": -3.0, "dy": 1.5}, {"dx": 2.0, "dv": -6.0, "dy": 0.2}]}))]
pub struct BatchValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// The states (1 to `service.max_batch`, default 10000).
    #[schema(min_items = 1, max_items = 10000)]
    pub states: Vec<RelativeState>,
    /// The horizon of the values [s], in `(0, T]` (default `T`).
    #[serde(default, deserialize_with = "present_number")]
    #[schema(value_type = f64, exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
}

/// One state to query by the query string (`GET /v1/safety/value`).
#[derive(Clone, Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ValueParams {
    /// Longitudinal range [m], cyclist ahead > 0.
    #[param(minimum = -1000.0, maximum = 1000.0)]
    pub dx: f64,
    /// Range rate [m/s], closing < 0.
    #[param(minimum = -100.0, maximum = 100.0)]
    pub dv: f64,
    /// Lateral range [m], cyclist to the left > 0.
    #[param(minimum = -1000.0, maximum = 1000.0)]
    pub dy: f64,
    /// Which value function (default `nominal`).
    pub function: Option<FunctionName>,
    /// The horizon [s], in `(0, T]` (default `T`).
    #[param(exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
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
#[schema(example = json!({"inside": true, "rule": "interpolated", "horizon": 3.0, "value": 6.99, "unsafe": false, "time_to_unsafe": null, "gradient": {"dx": 0.96, "dv": 1.39, "dy": 0.27}, "optimal_control": {"accel": -4.0, "lateral_velocity": -1.0}}))]
pub struct ValueAnswer {
    /// Whether the state lies on the grid.
    pub inside: bool,
    /// The rule that gave the value: `interpolated` on the grid; off it `extrapolated`
    /// (first order from the nearest grid point, clamped to `[-r, g(s)]`).
    pub rule: ValueRule,
    /// The horizon of `value`, `gradient` and `optimal_control` [s].
    pub horizon: f64,
    /// `V(s)` [m], the worst-case clearance over the horizon.
    pub value: f64,
    /// `V(s) <= 0`: the cyclist can force a collision within the horizon.
    #[serde(rename = "unsafe")]
    pub unsafe_: bool,
    /// The time to unsafe [s]: the shortest horizon within which the cyclist can force a
    /// collision, over the whole `T` whatever the `horizon` asked (0: already in collision);
    /// null: not within `T`.
    pub time_to_unsafe: Option<f64>,
    /// `D_s V(s)` (off the grid: at the nearest grid point).
    pub gradient: Gradient,
    /// The HJ optimal safe control `u*(s)` (off the grid: from the nearest grid point's gradient).
    pub optimal_control: Control,
}

/// The answer for a batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BatchValueAnswer {
    /// The value function used.
    pub function: FunctionName,
    /// One answer per state, in order.
    pub results: Vec<ValueAnswer>,
}

fn answer(t: TimedQuery) -> ValueAnswer {
    let q = t.query;
    ValueAnswer {
        inside: q.inside(),
        rule: q.rule,
        horizon: t.horizon.unwrap_or(f64::NAN),
        value: q.value,
        unsafe_: q.unsafe_,
        time_to_unsafe: t.time_to_unsafe.and_then(TimeToUnsafe::seconds),
        gradient: Gradient { dx: q.gradient[0], dv: q.gradient[1], dy: q.gradient[2] },
        optimal_control: Control { accel: q.optimal_control[0], lateral_velocity: q.optimal_control[1] },
    }
}

/// Where a state's fields are named in errors: `state` (one state in a body), `states[i]` (a
/// batch), or nothing (the query string of a GET).
#[derive(Clone, Copy)]
enum StatesAt {
    Body,
    Batch,
    Query,
}

fn query(
    state: &Shared,
    served: &ServedSet,
    function: FunctionName,
    states: &[RelativeState],
    horizon: Option<f64>,
    at: StatesAt,
) -> Result<Vec<ValueAnswer>, ApiError> {
    let name = ValueFunctionName::from(function);
    let loaded = served.models.value(name).ok_or_else(|| {
        ApiError::invalid("function", "the comfort value function is not configured (comfort.map = \"none\")")
    })?;
    let horizon = check_horizon(horizon, loaded.value.horizon(), "horizon").map_err(ApiError::from)?;
    let started = Instant::now();
    let out = states
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let at = match at {
                StatesAt::Body => "state".to_owned(),
                StatesAt::Batch => format!("states[{i}]"),
                StatesAt::Query => String::new(),
            };
            let s = s.check(&at)?;
            loaded
                .value
                .query_timed(s, horizon, &state.config.dynamics.vehicle)
                .map(answer)
                .ok_or_else(|| ApiError::invalid(if at.is_empty() { "state" } else { &at }, "must be finite"))
        })
        .collect::<Result<_, _>>()?;
    state.metrics.inference.with_label_values(&[name.as_str()]).observe(started.elapsed().as_secs_f64());
    Ok(out)
}

/// The safety value of one state.
#[utoipa::path(post, path = "/v1/safety/value", tag = "safety", operation_id = "safety_value", request_body = ValueRequest,
    responses(
        (status = 200, description = "The value, unsafe flag, gradient and optimal safe control", body = ValueAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
    ))]
pub async fn value(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<ValueRequest>,
) -> Result<(ServedBy, Json<ValueAnswer>), ApiError> {
    let served = state.current();
    let mut out = query(&state, &served, req.function, &[req.state], req.horizon, StatesAt::Body)?;
    Ok((served.tag(), Json(out.remove(0))))
}

/// The safety value of one state given in the query string: the same answer as the POST,
/// for curl users and HTTP caches. The answer to a URL depends only on the artifact set that
/// gives it (its value function and that function's tube) and on this server's version, so
/// they make its ETag, and a matching `If-None-Match` (or `*`) gets 304 once the request is
/// known to be answerable.
#[utoipa::path(get, path = "/v1/safety/value", tag = "safety", operation_id = "safety_value_get", params(ValueParams),
    responses(
        (status = 200, description = "The value, unsafe flag, time to unsafe, gradient and optimal safe control", body = ValueAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"), ("etag" = String, description = "The artifact set's id, the tube's sha256 (first 16 hex digits) and the server's version, quoted"))),
        (status = 304, description = "Not modified: the set and version named by `If-None-Match` still serve"),
        (status = 400, description = "A parameter missing, not a number, or unknown", body = ErrorBody),
        (status = 422, description = "A parameter out of range (the field named as in the query string)", body = ErrorBody),
    ))]
pub async fn value_get(
    State(state): State<Shared>,
    headers: HeaderMap,
    WithRejection(Query(q), _): WithRejection<Query<ValueParams>, ApiError>,
) -> Result<Response, ApiError> {
    let served = state.current();
    let s = RelativeState { dx: q.dx, dv: q.dv, dy: q.dy };
    let function = q.function.unwrap_or_default();
    let mut out = query(&state, &served, function, &[s], q.horizon, StatesAt::Query)?;
    // The set's id covers each value function's V; the tube behind the time and the other
    // horizons is named too.
    let tube = served.models.value(function.into()).map_or("", |l| l.meta.tube_npy_sha256.get(..16).unwrap_or(""));
    let etag = format!("\"{}-{tube}-{}\"", served.set.id, env!("CARGO_PKG_VERSION"));
    let cached = headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(|t| t.trim())
        .any(|t| t == "*" || t.trim_start_matches("W/") == etag);
    if cached {
        return Ok((StatusCode::NOT_MODIFIED, served.tag(), [(header::ETAG, etag)]).into_response());
    }
    Ok((served.tag(), [(header::ETAG, etag)], Json(out.remove(0))).into_response())
}

/// The safety values of a batch of states.
#[utoipa::path(post, path = "/v1/safety/values", tag = "safety", operation_id = "safety_values", request_body = BatchValueRequest,
    responses(
        (status = 200, description = "One answer per state", body = BatchValueAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn values(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<BatchValueRequest>,
) -> Result<(ServedBy, Json<BatchValueAnswer>), ApiError> {
    super::batch("states", req.states.len(), state.config.service.max_batch)?;
    let (shared, served) = (state.clone(), state.current());
    let tag = served.tag();
    let results = state
        .cpu
        .run("batch value query", move || {
            query(&shared, &served, req.function, &req.states, req.horizon, StatesAt::Batch)
        })
        .await??;
    Ok((tag, Json(BatchValueAnswer { function: req.function, results })))
}

/// A planned trajectory to check.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "comfort", "dt": 0.1, "states": [{"dx": -12.0, "dv": 4.0, "dy": 1.5}, {"dx": -11.6, "dv": 4.0, "dy": 1.4}]}))]
pub struct TrajectoryRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// Time between consecutive states [s], in (0, 10].
    #[schema(exclusive_minimum = 0.0, maximum = 10.0)]
    pub dt: f64,
    /// The planned relative states, one every `dt` (1 to `service.max_batch`).
    #[schema(min_items = 1, max_items = 10000)]
    pub states: Vec<RelativeState>,
    /// The filter's margin: it steps in when the next state's `V` is at most this [m]
    /// (default `navigation.filter.margin`).
    #[serde(default, deserialize_with = "present_number")]
    #[schema(value_type = f64, minimum = -1000.0, maximum = 1000.0)]
    pub margin: Option<f64>,
}

/// A number when the key is given (absent: `None`; `null` is refused like any other non-number).
fn present_number<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    f64::deserialize(d).map(Some)
}

/// What the check of a trajectory found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrajectoryAnswer {
    /// The value function used.
    pub function: FunctionName,
    /// The answer at each state, in order.
    pub results: Vec<ValueAnswer>,
    /// The smallest value along the trajectory [m].
    pub min_value: f64,
    /// Where it is reached (the first such state).
    pub min_at: Moment,
    /// The first state in the unsafe set (`V <= 0`); null: none.
    pub first_unsafe: Option<Moment>,
    /// The shortest time to unsafe along the trajectory [s]; null: every state stays safe
    /// for the whole horizon.
    pub min_time_to_unsafe: Option<f64>,
    /// Where it is reached (the first such state); null with it.
    pub min_time_to_unsafe_at: Option<Moment>,
    /// The margin the filter used [m].
    pub margin: f64,
    /// The first step at which the HJ safety filter would have stepped in (its next state
    /// has `V <= margin`); null: never.
    pub filter_first_step_in: Option<Moment>,
    /// Every step at which it would have.
    pub filter_steps: Vec<Moment>,
    /// States off the value function's grid (valued by extrapolation).
    pub off_grid: usize,
}

/// The safety value along a planned trajectory: its minimum, the first time it enters the
/// unsafe set, and where the HJ safety filter would have stepped in.
#[utoipa::path(post, path = "/v1/safety/trajectory", tag = "safety", operation_id = "safety_trajectory", request_body = TrajectoryRequest,
    responses(
        (status = 200, description = "The value along the trajectory and what it implies", body = TrajectoryAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn trajectory(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<TrajectoryRequest>,
) -> Result<(ServedBy, Json<TrajectoryAnswer>), ApiError> {
    super::batch("states", req.states.len(), state.config.service.max_batch)?;
    let served = state.current();
    let tag = served.tag();
    if !(req.dt > 0.0 && req.dt <= 10.0) {
        return Err(ApiError::invalid("dt", "must be in (0, 10] s"));
    }
    let margin = req.margin.unwrap_or(state.config.navigation.filter.margin);
    if margin.abs() > 1e3 {
        return Err(ApiError::invalid("margin", "must be in [-1000, 1000] m"));
    }
    let name = ValueFunctionName::from(req.function);
    if served.models.value(name).is_none() {
        return Err(ApiError::invalid(
            "function",
            "the comfort value function is not configured (comfort.map = \"none\")",
        ));
    }
    let states: Vec<[f64; 3]> =
        req.states.iter().enumerate().map(|(i, s)| s.check(&format!("states[{i}]"))).collect::<Result<_, _>>()?;
    let shared = state.clone();
    let dt = req.dt;
    let checked = state
        .cpu
        .run("trajectory check", move || {
            let loaded = served.models.value(name).expect("checked above");
            check_trajectory(&loaded.value, &shared.config.dynamics.vehicle, &states, dt, margin)
        })
        .await?
        .ok_or_else(|| ApiError::invalid("states", "must be finite"))?;
    Ok((
        tag,
        Json(TrajectoryAnswer {
            function: req.function,
            off_grid: checked.queries.iter().filter(|q| !q.query.inside()).count(),
            min_time_to_unsafe: checked.min_time_to_unsafe.map(|m| m.0),
            min_time_to_unsafe_at: checked.min_time_to_unsafe.map(|m| m.1),
            results: checked.queries.into_iter().map(answer).collect(),
            min_value: checked.minimum.0,
            min_at: checked.minimum.1,
            first_unsafe: checked.first_unsafe,
            margin,
            filter_first_step_in: checked.filter_steps.first().copied(),
            filter_steps: checked.filter_steps,
        }),
    ))
}
