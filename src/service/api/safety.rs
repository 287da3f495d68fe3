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

use crate::app::answers::answer;
pub use crate::app::answers::{Control, Gradient, ValueAnswer};
use crate::app::inputs::{Quantity, RelativeState, check_horizon, state_error};
use crate::app::trajectory::{Moment, check_trajectory};
use crate::reach::{Encounter, ValueFunctionName};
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
#[schema(example = json!({"function": "nominal", "state": {"dx": 10.0, "dv": -3.0, "dy": 1.5, "speed": 12.0}, "horizon": 1.5}))]
pub struct ValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// The state.
    pub state: RelativeState,
    /// The horizon of the value, gradient and optimal control [s], up to the game's cap
    /// (default `T`: the horizon the solve converged at, or the paper's game's fixed one;
    /// past a converged value's `T`, the value at `T`, which the answer's `horizon` names).
    #[serde(default, deserialize_with = "present_number")]
    #[schema(value_type = f64, exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
}

/// Several states to query.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "comfort", "states": [{"dx": 10.0, "dv": -3.0, "dy": 1.5, "speed": 12.0}, {"dx": 2.0, "dv": -6.0, "dy": 0.2, "speed": 8.0}]}))]
pub struct BatchValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: FunctionName,
    /// The states (1 to `service.max_batch`, default 10000).
    #[schema(min_items = 1, max_items = 10000)]
    pub states: Vec<RelativeState>,
    /// The horizon of the values [s], up to the game's cap (default `T`; past a converged
    /// value's `T`, the value at `T`).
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
    /// The vehicle's speed [m/s]: required by the game with speed (`speed-4d`, the
    /// default), ignored by the paper's (`paper-3d`).
    #[param(minimum = 0.0, maximum = 100.0)]
    pub speed: Option<f64>,
    /// Which value function (default `nominal`).
    pub function: Option<FunctionName>,
    /// The horizon [s], up to the game's cap (default `T`; past a converged value's `T`, the
    /// value at `T`).
    #[param(exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
}

/// The answer for a batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BatchValueAnswer {
    /// The value function used.
    pub function: FunctionName,
    /// One answer per state, in order.
    pub results: Vec<ValueAnswer>,
}

/// Where a state's fields are named in errors: `state` (one state in a body), `states[i]` (a
/// batch), or nothing (the query string of a GET).
#[derive(Clone, Copy)]
pub(super) enum StatesAt {
    Body,
    Batch,
    Query,
    /// A scene's cyclists (`cyclists[2]`).
    Scene,
}

pub(super) fn query(
    state: &Shared,
    served: &ServedSet,
    function: FunctionName,
    states: &[RelativeState],
    horizon: Option<f64>,
    at: StatesAt,
) -> Result<Vec<ValueAnswer>, ApiError> {
    let name = ValueFunctionName::from(function);
    let loaded = state.served_value(served, name, not_configured)?;
    let up_to = crate::app::value_horizon(&state.config);
    let horizon = check_horizon(horizon, &loaded.value, up_to, "horizon").map_err(ApiError::from)?;
    let model = loaded.value.model();
    let started = Instant::now();
    let out = states
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let at = match at {
                StatesAt::Body => "state".to_owned(),
                StatesAt::Batch => format!("states[{i}]"),
                StatesAt::Scene => format!("cyclists[{i}]"),
                StatesAt::Query => String::new(),
            };
            let e = s.check(&at)?;
            let t = loaded.value.query_timed(&e, horizon).map_err(|err| state_error(&at, err))?;
            Ok(answer(model, t.expect("a horizon checked to lie in (0, T]")))
        })
        .collect::<Result<_, ApiError>>()?;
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
        (status = 200, description = "The value, unsafe flag, time to unsafe, gradient and optimal safe control", body = ValueAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"), ("etag" = String, description = "The artifact set's id, the tube's and the times to unsafe's sha256 (first 16 hex digits each) and the server's version, quoted"))),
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
    let s = RelativeState { dx: q.dx, dv: q.dv, dy: q.dy, speed: q.speed };
    let function = q.function.unwrap_or_default();
    let mut out = query(&state, &served, function, &[s], q.horizon, StatesAt::Query)?;
    // The set's id covers each value function's V; the tube and the times to unsafe behind
    // the other horizons and the time are named too.
    let part = |sha: &str| sha.get(..16).unwrap_or("").to_owned();
    let (tube, times) = served
        .models
        .value(function.into())
        .map_or_else(Default::default, |l| (part(&l.meta.tube_npy_sha256), part(&l.meta.ttu_npy_sha256)));
    let etag = format!("\"{}-{tube}-{times}-{}\"", served.set.id, env!("CARGO_PKG_VERSION"));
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
#[schema(example = json!({"function": "comfort", "dt": 0.1, "states": [{"dx": -12.0, "dv": 4.0, "dy": 1.5, "speed": 10.0}, {"dx": -11.6, "dv": 4.0, "dy": 1.4, "speed": 10.0}]}))]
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
    /// The filter's margin: the one-step filter steps in when the next state's `V` is at
    /// most this [m] (default `navigation.filter.margin`).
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
    /// The first step at which the one-step HJ safety filter (`navigation.filter.lookahead =
    /// 0`) would have stepped in (its next state has `V <= margin`); null: never. The default
    /// filter also looks ahead with its backup, and may step in earlier.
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
    state.served_value(&served, name, not_configured)?;
    let states: Vec<Encounter> =
        req.states.iter().enumerate().map(|(i, s)| s.check(&format!("states[{i}]"))).collect::<Result<_, _>>()?;
    let dt = req.dt;
    let (model, checked) = state
        .cpu
        .run("trajectory check", move || {
            let loaded = served.models.value(name).expect("checked above");
            (*loaded.value.model(), check_trajectory(&loaded.value, &states, dt, margin))
        })
        .await?;
    let checked = checked.map_err(|(i, e)| state_error(&format!("states[{i}]"), e))?;
    Ok((
        tag,
        Json(TrajectoryAnswer {
            function: req.function,
            off_grid: checked.queries.iter().filter(|q| !q.query.inside()).count(),
            min_time_to_unsafe: checked.min_time_to_unsafe.map(|m| m.0),
            min_time_to_unsafe_at: checked.min_time_to_unsafe.map(|m| m.1),
            results: checked.queries.into_iter().map(|q| answer(&model, q)).collect(),
            min_value: checked.minimum.0,
            min_at: checked.minimum.1,
            first_unsafe: checked.first_unsafe,
            margin,
            filter_first_step_in: checked.filter_steps.first().copied(),
            filter_steps: checked.filter_steps,
        }),
    ))
}

/// The answer for the comfort value function under a configuration without one.
fn not_configured() -> ApiError {
    ApiError::invalid("function", "the comfort value function is not configured (comfort.map = \"none\")")
}
