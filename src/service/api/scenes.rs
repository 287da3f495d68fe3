//! Scenes: several cyclists at once (docs/model.md section 5a). The vehicle's own state once,
//! each cyclist's relative state; the policy acts on the critical cyclist (the smallest
//! `V(s_i)`), the safety filter decides for all of them at once.

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::actions::{Recommendation, recommendation};
use crate::app::inputs::{Observation, Quantity};
use crate::app::recommend::{Decision, safety_filter};
use crate::app::scenes;
use crate::nav::PolicyName;
use crate::nav::env::RawObservation;
use crate::nav::policy::greedy;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::extract::JsonObject;
use crate::service::state::{ServedBy, ServedSet, Shared};

/// The vehicle of a scene: an observation's own fields.
#[derive(Clone, Copy, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SceneVehicle {
    /// The vehicle's speed [m/s].
    #[schema(minimum = 0.0, maximum = 100.0)]
    pub speed: f64,
    /// Distance from the vehicle to the left lane line (positive inside the lane) [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub lane_left: f64,
    /// Distance from the vehicle to the right lane line (positive inside the lane) [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub lane_right: f64,
    /// Distance along the road to the goal [m].
    #[schema(minimum = -100000.0, maximum = 100000.0)]
    pub goal_distance: f64,
    /// The vehicle's yaw angle to the road [rad] (default 0; strictly within +-1.6).
    #[schema(minimum = -1.599, maximum = 1.599)]
    #[serde(default)]
    pub yaw: f64,
}

/// One cyclist of a scene: its state relative to the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SceneCyclist {
    /// Longitudinal range, cyclist ahead > 0 [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dx: f64,
    /// Longitudinal relative speed `v_c - v cos(yaw)`, closing < 0 [m/s].
    #[schema(minimum = -100.0, maximum = 100.0)]
    pub dv: f64,
    /// Lateral range, cyclist to the left > 0 [m].
    #[schema(minimum = -1000.0, maximum = 1000.0)]
    pub dy: f64,
}

/// A scene to act in.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"policy": "ours", "filter": true, "vehicle": {"speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}, "cyclists": [{"dx": 12.0, "dv": -6.0, "dy": 0.4}, {"dx": 20.0, "dv": -6.0, "dy": -1.2}]}))]
pub struct SceneRecommendRequest {
    /// `fisac19` or `ours`.
    pub policy: PolicyName,
    /// Pass the action through the HJ safety filter, which checks every action against
    /// every cyclist's worst case (default false).
    #[serde(default)]
    pub filter: bool,
    /// The training run (seed) of the policy to use; default: the run with the best
    /// validation return.
    #[serde(default, deserialize_with = "crate::app::inputs::optional_integer")]
    pub seed: Option<u64>,
    /// The vehicle.
    pub vehicle: SceneVehicle,
    /// 1 to `service.max_scene_cyclists` (default 64) cyclists, no two alike.
    #[schema(min_items = 1, max_items = 64)]
    pub cyclists: Vec<SceneCyclist>,
}

/// What a scene's recommendation says beyond one cyclist's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SceneRecommendation {
    /// The recommendation: the policy's choice on the critical cyclist's observation and,
    /// with the filter, the filter's decision over all cyclists (its values the limiting
    /// cyclist's). A scene of one cyclist answers exactly `POST /v1/actions/recommend`.
    pub recommendation: Recommendation,
    /// `V(s_i)` now per cyclist, by the policy's value function (null where it cannot be
    /// computed) [m].
    pub values: Vec<Option<f64>>,
    /// The critical cyclist (the smallest `V` now; the first among equals), whose
    /// observation the policy saw.
    pub critical: usize,
    /// The scene's value: the smallest `V(s_i)` (the pairwise decomposition, an upper bound
    /// on the joint value) [m].
    pub value: Option<f64>,
    /// With the filter: the cyclist that limits the action taken.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub limiting: Option<usize>,
    /// With the filter: whether the cyclists' escapes conflict (every `V(s_i)` above the
    /// filter's margin, yet no action keeps them all above it); see `conflict_scope`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub conflict: Option<bool>,
    /// What a conflict flag covers.
    pub conflict_scope: &'static str,
}

/// The scene's observations, one per cyclist, checked: fields named `vehicle.speed` or
/// `cyclists[2].dx`; no cyclists, too many or two alike are refused.
fn observations(req: &SceneRecommendRequest, most: usize) -> Result<Vec<RawObservation>, ApiError> {
    counted(&req.cyclists, most)?;
    let v = req.vehicle;
    let observation = |c: SceneCyclist| Observation {
        dx: c.dx,
        dv: c.dv,
        dy: c.dy,
        speed: v.speed,
        lane_left: v.lane_left,
        lane_right: v.lane_right,
        goal_distance: v.goal_distance,
        yaw: v.yaw,
    };
    // The vehicle's fields first, so that their errors name the vehicle (a zero relative
    // state is always within bounds, so only the vehicle's fields can fail here).
    observation(SceneCyclist { dx: 0.0, dv: 0.0, dy: 0.0 }).check("vehicle")?;
    req.cyclists.iter().enumerate().map(|(i, c)| Ok(observation(*c).check(&format!("cyclists[{i}]"))?)).collect()
}

/// A scene's cyclists are 1 to `most`, no two alike.
fn counted(cyclists: &[SceneCyclist], most: usize) -> Result<(), ApiError> {
    let n = cyclists.len();
    if n == 0 || n > most {
        return Err(ApiError::invalid(
            "cyclists",
            format!("give 1 to {most} cyclists (`service.max_scene_cyclists`), got {n}"),
        ));
    }
    for (i, c) in cyclists.iter().enumerate() {
        if let Some(j) = cyclists[..i].iter().position(|d| d == c) {
            return Err(ApiError::invalid(&format!("cyclists[{i}]"), format!("the same state as cyclists[{j}]")));
        }
    }
    Ok(())
}

/// A scene to value: the vehicle's speed once, each cyclist's relative state.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "nominal", "speed": 11.0, "conflict": true, "cyclists": [{"dx": 12.0, "dv": -6.0, "dy": 0.4}, {"dx": 20.0, "dv": -6.0, "dy": -1.2}]}))]
pub struct SceneValueRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: super::safety::FunctionName,
    /// The vehicle's speed [m/s] (required by the game with speed).
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 100.0)]
    pub speed: Option<f64>,
    /// 1 to `service.max_scene_cyclists` (default 64) cyclists, no two alike.
    #[schema(min_items = 1, max_items = 64)]
    pub cyclists: Vec<SceneCyclist>,
    /// The horizon of the values [s] (as `POST /v1/safety/values` takes it).
    #[serde(default)]
    #[schema(exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
    /// Also look for a conflict between the cyclists' escapes: one safety-filter decision
    /// over the scene (about 35 k predicted values, a hundred times a value's cost; default
    /// false, and then `conflict` is null).
    #[serde(default)]
    pub conflict: bool,
}

/// A scene's values.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct SceneValueAnswer {
    /// Each cyclist's answer, as `POST /v1/safety/values` gives it, in order.
    pub results: Vec<super::safety::ValueAnswer>,
    /// The critical cyclist: the smallest value (the first among equals).
    pub critical: usize,
    /// The scene's value, the smallest over cyclists (the pairwise decomposition, an upper
    /// bound on the joint value) [m].
    pub value: f64,
    /// Whether the cyclists' escapes conflict, by the safety filter at the full horizon
    /// with the road not considered (the request has none): every cyclist's value above
    /// the filter's margin, yet no action keeps them all above it. Null unless the request
    /// asked for it (`conflict: true`), and without the vehicle's speed (the paper's game),
    /// which the filter's prediction needs.
    pub conflict: Option<bool>,
    /// What the flag covers.
    pub conflict_scope: &'static str,
}

/// The safety values of a scene's cyclists, the critical one and whether their escapes
/// conflict.
#[utoipa::path(post, path = "/v1/scenes/value", tag = "safety", operation_id = "scene_value", request_body = SceneValueRequest,
    responses(
        (status = 200, description = "Each cyclist's value, the critical one, the scene's value and whether the cyclists' escapes conflict", body = SceneValueAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 422, description = "No cyclists, more than `service.max_scene_cyclists`, two alike, a field out of range (named) or the speed missing where the game needs it", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn value(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<SceneValueRequest>,
) -> Result<(ServedBy, Json<SceneValueAnswer>), ApiError> {
    counted(&req.cyclists, state.config.service.max_scene_cyclists)?;
    let (shared, served) = (state.clone(), state.current());
    let tag = served.tag();
    // A small scene without the conflict flag costs a few value queries, as a single value
    // does, and is answered on the runtime as that is; a larger one, or the flag's filter
    // decision, waits its turn for the CPU (429 when the queue is full).
    let answer = if !req.conflict && req.cyclists.len() <= INLINE_SCENE_CYCLISTS {
        scene_value(&shared, &served, &req)?
    } else {
        state.cpu.run("scene value query", move || scene_value(&shared, &served, &req)).await??
    };
    Ok((tag, Json(answer)))
}

/// Scenes of at most this many cyclists (without the conflict flag) are valued on the async
/// runtime: a few tens of microseconds, as for a single value.
const INLINE_SCENE_CYCLISTS: usize = 8;

fn scene_value(state: &Shared, served: &ServedSet, req: &SceneValueRequest) -> Result<SceneValueAnswer, ApiError> {
    use crate::app::inputs::RelativeState;
    let states: Vec<RelativeState> =
        req.cyclists.iter().map(|c| RelativeState { dx: c.dx, dv: c.dv, dy: c.dy, speed: req.speed }).collect();
    let results =
        super::safety::query(state, served, req.function, &states, req.horizon, super::safety::StatesAt::Scene)
            .map_err(|mut e| {
                // The speed is the vehicle's, given once: named as the request names it.
                if e.body.field.as_deref().is_some_and(|f| f.ends_with("].speed")) {
                    e.body.field = Some("speed".into());
                    e.body.detail = e.body.detail.replacen("cyclists[0].speed", "speed", 1);
                }
                e
            })?;
    let critical = scenes::critical(&results.iter().map(|r| r.value).collect::<Vec<_>>());
    // The filter's verdict, the road left open (no lanes are given). Without the vehicle's
    // speed (the paper's game takes none) the filter cannot predict.
    let loaded = served.models.value(req.function.into()).expect("queried above");
    let cyclists: Vec<[f64; 3]> = req.cyclists.iter().map(|c| [c.dx, c.dv, c.dy]).collect();
    let conflict = req
        .speed
        .filter(|_| req.conflict)
        .and_then(|speed| scenes::open_road_conflict(&state.config, &state.nav, &loaded.value, speed, &cyclists));
    Ok(SceneValueAnswer {
        value: results[critical].value,
        results,
        critical,
        conflict,
        conflict_scope: scenes::CONFLICT_SCOPE,
    })
}

/// One scene of a batch: the vehicle's speed once, each cyclist's relative state.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchScene {
    /// The vehicle's speed [m/s] (required by the game with speed).
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 100.0)]
    pub speed: Option<f64>,
    /// 1 to `service.max_scene_cyclists` (default 64) cyclists, no two alike.
    #[schema(min_items = 1, max_items = 64)]
    pub cyclists: Vec<SceneCyclist>,
}

/// Several scenes to value at once.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"function": "nominal", "scenes": [{"speed": 11.0, "cyclists": [{"dx": 12.0, "dv": -6.0, "dy": 0.4}, {"dx": 20.0, "dv": -6.0, "dy": -1.2}]}, {"speed": 8.0, "cyclists": [{"dx": 5.0, "dv": -2.0, "dy": 1.0}]}]}))]
pub struct SceneBatchRequest {
    /// Which value function (default `nominal`).
    #[serde(default)]
    pub function: super::safety::FunctionName,
    /// 1 to `service.max_batch / service.max_scene_cyclists` scenes (156 by default), so
    /// that a request holds at most `service.max_batch` cyclists.
    #[schema(min_items = 1, max_items = 156)]
    pub scenes: Vec<BatchScene>,
    /// The horizon of the values [s] (as `POST /v1/safety/values` takes it).
    #[serde(default)]
    #[schema(exclusive_minimum = 0.0)]
    pub horizon: Option<f64>,
    /// Also look for each scene's conflict (as `POST /v1/scenes/value` does; default false).
    #[serde(default)]
    pub conflict: bool,
}

/// Each scene's answer, in order.
#[derive(Clone, Debug, PartialEq, Serialize, ToSchema)]
pub struct SceneBatchAnswer {
    /// As `POST /v1/scenes/value` answers each scene.
    pub results: Vec<SceneValueAnswer>,
}

/// The most scenes a batch may hold: as many as keep its cyclists within `service.max_batch`.
pub fn max_batch_scenes(config: &crate::config::Config) -> usize {
    (config.service.max_batch / config.service.max_scene_cyclists.max(1)).max(1)
}

/// The values of several scenes, each as `POST /v1/scenes/value` gives it.
#[utoipa::path(post, path = "/v1/scenes/values", tag = "safety", operation_id = "scene_values", request_body = SceneBatchRequest,
    responses(
        (status = 200, description = "Each scene's answer, in order", body = SceneBatchAnswer, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 422, description = "No scenes or too many, a scene without cyclists or with too many, two cyclists of a scene alike, a field out of range (named, as `scenes[2].cyclists[0].dx`) or a scene's speed missing where the game needs it", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn values(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<SceneBatchRequest>,
) -> Result<(ServedBy, Json<SceneBatchAnswer>), ApiError> {
    super::batch("scenes", req.scenes.len(), max_batch_scenes(&state.config))?;
    let most = state.config.service.max_scene_cyclists;
    for (j, scene) in req.scenes.iter().enumerate() {
        counted(&scene.cyclists, most).map_err(|e| within_scene(e, j))?;
    }
    let (shared, served) = (state.clone(), state.current());
    let tag = served.tag();
    let results = state
        .cpu
        .run("scene batch value query", move || {
            req.scenes
                .iter()
                .enumerate()
                .map(|(j, scene)| {
                    let one = SceneValueRequest {
                        function: req.function,
                        speed: scene.speed,
                        cyclists: scene.cyclists.clone(),
                        horizon: req.horizon,
                        conflict: req.conflict,
                    };
                    scene_value(&shared, &served, &one).map_err(|e| within_scene(e, j))
                })
                .collect::<Result<Vec<_>, ApiError>>()
        })
        .await??;
    Ok((tag, Json(SceneBatchAnswer { results })))
}

/// A scene's error, its field seen from the batch (`scenes[2].cyclists[0].dx`); the horizon
/// and the function are the batch's own.
fn within_scene(mut e: ApiError, j: usize) -> ApiError {
    if let Some(field) = e.body.field.as_mut().filter(|f| !matches!(f.as_str(), "horizon" | "function")) {
        let old = field.clone();
        *field = format!("scenes[{j}].{old}");
        if e.body.detail.starts_with(&old) {
            e.body.detail = format!("scenes[{j}].{}", e.body.detail);
        }
    }
    e
}

/// The recommended action for a scene of several cyclists.
#[utoipa::path(post, path = "/v1/scenes/recommend", tag = "actions", operation_id = "recommend_scene_action", request_body = SceneRecommendRequest,
    responses(
        (status = 200, description = "The action for the whole scene, each cyclist's value, the critical one and whether their escapes conflict", body = SceneRecommendation, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 404, description = "The policy has no training run with that seed", body = ErrorBody),
        (status = 422, description = "No cyclists, more than `service.max_scene_cyclists`, two alike, or a field out of range (named)", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn recommend(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<SceneRecommendRequest>,
) -> Result<(ServedBy, Json<SceneRecommendation>), ApiError> {
    let scene = observations(&req, state.config.service.max_scene_cyclists)?;
    let served = state.current();
    let index = super::actions::policy_run(&state, &served, req.policy, req.seed)?;
    let seed = served.models.policies[index].meta.seed;
    let function = req.policy.value_function();
    let (values, critical) = {
        let Some(value) = served.models.value(function) else {
            return Err(ApiError::unavailable("no value function is loaded to tell the critical cyclist"));
        };
        // Loaded value functions always know their game (the artifact stores it).
        let filter =
            safety_filter(&state.config, &state.nav, &value.value).map_err(|e| ApiError::unavailable(e.to_string()))?;
        filter.scene_values(&scene)
    };
    let q = served.models.q_values(index, vec![scene[critical].normalised()]).await?.remove(0);
    let chosen = state.nav.actions.get(greedy(&q));
    let (state2, tag) = (state.clone(), served.tag());
    let filtered = req.filter;
    // Through the CPU gate as a scene value is: a scene of 64 cyclists is 64 decisions' work,
    // so it waits its turn and is refused (429) when the queue is full.
    let answer = state
        .cpu
        .run("scene recommendation", move || {
            let value = served.models.value(function).expect("checked above");
            let filter = safety_filter(&state2.config, &state2.nav, &value.value).expect("checked above");
            let scene_decision = filtered.then(|| filter.decide_scene(&scene, chosen, &state2.nav.actions));
            let decision = scene_decision.as_ref().map(|s| s.decision);
            let (action, replaced) = decision.map_or((chosen, false), |d| (d.action, d.replaced));
            let d = Decision {
                action,
                lateral_velocity: scene[critical].speed * action.yaw.sin(),
                policy_action: chosen,
                filtered: replaced,
                filter: decision,
            };
            let finite = |v: f64| Some(v).filter(|v| v.is_finite());
            SceneRecommendation {
                recommendation: recommendation(d, req.policy, q, seed),
                value: finite(values[critical]),
                values: values.iter().copied().map(finite).collect(),
                critical,
                limiting: scene_decision.as_ref().map(|s| s.limiting),
                conflict: scene_decision.as_ref().map(|s| s.conflict),
                conflict_scope: scenes::CONFLICT_SCOPE,
            }
        })
        .await?;
    Ok((tag, Json(answer)))
}
