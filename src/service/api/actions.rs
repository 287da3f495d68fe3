//! Action recommendations: the trained DQN policies through ONNX Runtime, optionally through
//! the HJ safety filter.

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::app::inputs::{Observation, Quantity};
use crate::app::recommend::{Decision, decide, safety_filter};
use crate::nav::PolicyName;
use crate::nav::actions::Action;
use crate::nav::env::RawObservation;
use crate::reach::{ValueFunctionName, ValueRule};
use crate::service::error::{ApiError, ErrorBody};
use crate::service::extract::JsonObject;
use crate::service::state::{AppState, ServedBy, ServedSet, Shared};

/// One observation to act on.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"policy": "ours", "filter": true, "observation": {"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}}))]
pub struct RecommendRequest {
    /// `fisac19` or `ours`.
    #[schema(example = "ours")]
    pub policy: PolicyName,
    /// Pass the action through the HJ safety filter (default false).
    #[serde(default)]
    pub filter: bool,
    /// The training run (seed) of the policy to use; default: the run with the best
    /// validation return.
    #[serde(default, deserialize_with = "crate::app::inputs::optional_integer")]
    pub seed: Option<u64>,
    /// The observation.
    pub observation: Observation,
}

/// A batch of observations.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"policy": "fisac19", "observations": [{"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}]}))]
pub struct BatchRecommendRequest {
    /// `fisac19` or `ours`.
    #[schema(example = "fisac19")]
    pub policy: PolicyName,
    /// Pass the actions through the HJ safety filter (default false).
    #[serde(default)]
    pub filter: bool,
    /// The training run (seed) of the policy to use; default: the run with the best
    /// validation return.
    #[serde(default, deserialize_with = "crate::app::inputs::optional_integer")]
    pub seed: Option<u64>,
    /// 1 to `service.max_batch` (default 10000) observations.
    #[schema(min_items = 1, max_items = 10000)]
    pub observations: Vec<Observation>,
}

/// The recommendation for one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"action": {"index": 17, "accel": -1.0, "yaw": 0.0}, "lateral_velocity": 0.0, "policy_action": {"index": 17, "accel": -1.0, "yaw": 0.0}, "filtered": false, "filtered_with": "comfort", "predicted_value": 3.2, "predicted_rule": "interpolated", "action_value": 3.2, "action_rule": "interpolated", "backup_value": 2.9, "worst_cyclist": [-5.0, 1.2], "q_values": [1.0, 1.2], "seed": 21}))]
pub struct Recommendation {
    /// The action to take: acceleration [m/s^2] and yaw angle to the road [rad].
    pub action: Action,
    /// The action's lateral velocity at the observed speed [m/s], left > 0.
    pub lateral_velocity: f64,
    /// The policy's own (greedy) choice.
    pub policy_action: Action,
    /// Whether the safety filter replaced the policy's choice.
    pub filtered: bool,
    /// With the filter: the value function it decided with (the policy's own: `nominal` for
    /// fisac19, `comfort` for ours).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub filtered_with: Option<ValueFunctionName>,
    /// With the filter: the predicted `V` one step after the policy's choice, against the
    /// cyclist's best reply to it [m].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted_value: Option<f64>,
    /// With the filter: the rule that gave `predicted_value` (`extrapolated`: the predicted
    /// state lies off the grid).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted_rule: Option<ValueRule>,
    /// With the filter: the predicted `V` one step after the action taken [m].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_value: Option<f64>,
    /// With the filter: the rule that gave `action_value`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_rule: Option<ValueRule>,
    /// With the filter: the smallest `V` its backup (the HJ optimal control) keeps over the
    /// lookahead after the action taken, against the cyclist's best reply at every step [m];
    /// the action stands or is chosen so that this stays above the margin where it can.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub backup_value: Option<f64>,
    /// With the filter: the cyclist's best reply to the policy's choice over the step,
    /// `[a_c, w_c]` ([m/s^2], [m/s]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worst_cyclist: Option<[f64; 2]>,
    /// The Q-values of every action, by index.
    pub q_values: Vec<f32>,
    /// The training run (seed) of the policy that answered.
    pub seed: u64,
}

/// The recommendations of a batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BatchRecommendation {
    /// The policy used.
    pub policy: PolicyName,
    /// Whether the filter was applied.
    pub filter: bool,
    /// The training run (seed) of the policy that answered.
    pub seed: u64,
    /// One per observation, in order.
    pub results: Vec<Recommendation>,
}

fn check(observations: &[Observation], single: bool) -> Result<Vec<RawObservation>, ApiError> {
    observations
        .iter()
        .enumerate()
        .map(|(i, o)| Ok(o.check(&if single { "observation".to_owned() } else { format!("observations[{i}]") })?))
        .collect()
}

async fn recommend_all(
    state: &Shared,
    policy: PolicyName,
    seed: Option<u64>,
    filter: bool,
    observations: Vec<Observation>,
    single: bool,
) -> Result<(ServedBy, u64, Vec<Recommendation>), ApiError> {
    let observations = check(&observations, single)?;
    let served = state.current();
    let index = policy_run(state, &served, policy, seed)?;
    let seed = served.models.policies[index].meta.seed;
    if filter && served.models.value(policy.value_function()).is_none() {
        return Err(ApiError::unavailable("no value function is loaded for the filter"));
    }
    // One model call for this and whatever else is queued for the same run.
    let rows = observations.iter().map(RawObservation::normalised).collect();
    let q = served.models.q_values(index, rows).await?;
    // As for the model call: small requests decide on the runtime, large ones on the pool.
    let inline = observations.len() <= crate::service::batcher::INLINE_ROWS;
    let (shared, tag) = (state.clone(), served.tag());
    let decide = move || decide_all(&shared, &served, policy, seed, filter, &observations, q);
    let out = if inline {
        decide()
    } else {
        tokio::task::spawn_blocking(decide).await.map_err(|e| ApiError::internal("recommending actions", e))?
    };
    Ok((tag, seed, out))
}

/// The index of the policy's run `seed` among the served policies (default: its best run);
/// 503 while the served set lacks that run (or, without a seed, any run of the policy: its
/// best run is the best of them all), else 404 naming the seed, or 422 when the policy is
/// not loaded.
pub(super) fn policy_run(
    state: &AppState,
    served: &ServedSet,
    policy: PolicyName,
    seed: Option<u64>,
) -> Result<usize, ApiError> {
    // A complete set (every set but a partial start) lacks nothing: no look.
    let lacking = !served.is_complete()
        && match seed {
            Some(seed) => served
                .lacks(&crate::artifact::policy_artifact::policy_part(crate::nav::PolicyId { name: policy, seed })),
            None => served.lacks_runs_of(policy),
        };
    if lacking {
        let run = seed.map_or(String::new(), |s| format!(" (seed {s})"));
        return Err(state.not_served_yet(served, &format!("the {} policy{run}", policy.as_str())));
    }
    served.models.policy_index(policy, seed).ok_or_else(|| match seed {
        Some(s) => ApiError::new(
            axum::http::StatusCode::NOT_FOUND,
            crate::service::error::ErrorCode::NotFound,
            format!("seed: the {} policy has no run with seed {s}", policy.as_str()),
            Some("seed"),
        ),
        None => ApiError::invalid("policy", format!("the {} policy is not loaded", policy.as_str())),
    })
}

/// The answer of decision `d` of `policy`'s run `seed` from its Q-values.
pub(super) fn recommendation(d: Decision, policy: PolicyName, q_values: Vec<f32>, seed: u64) -> Recommendation {
    Recommendation {
        action: d.action,
        lateral_velocity: d.lateral_velocity,
        policy_action: d.policy_action,
        filtered: d.filtered,
        filtered_with: d.filter.map(|_| policy.value_function()),
        predicted_value: d.filter.map(|f| f.predicted_value).filter(|v| v.is_finite()),
        predicted_rule: d.filter.and_then(|f| f.predicted_rule),
        action_value: d.filter.map(|f| f.action_value).filter(|v| v.is_finite()),
        action_rule: d.filter.and_then(|f| f.action_rule),
        backup_value: d.filter.map(|f| f.backup_value).filter(|v| v.is_finite()),
        worst_cyclist: d.filter.map(|f| f.cyclist),
        q_values,
        seed,
    }
}

/// The greedy choice for each observation from its Q-values and, with `filter`, the safety
/// filter's decision.
fn decide_all(
    state: &AppState,
    served: &ServedSet,
    policy: PolicyName,
    seed: u64,
    filter: bool,
    observations: &[RawObservation],
    q: Vec<Vec<f32>>,
) -> Vec<Recommendation> {
    // Loaded value functions always know their game (the artifact stores it).
    let safety = served
        .models
        .value(policy.value_function())
        .filter(|_| filter)
        .and_then(|v| safety_filter(&state.config, &state.nav, &v.value).ok());
    let decisions = decide(&state.nav, safety.as_ref(), observations, &q);
    decisions.into_iter().zip(q).map(|(d, q_values)| recommendation(d, policy, q_values, seed)).collect()
}

/// The recommended action for one observation.
#[utoipa::path(post, path = "/v1/actions/recommend", tag = "actions", operation_id = "recommend_action", request_body = RecommendRequest,
    responses(
        (status = 200, description = "The action, its meaning, the Q-values and whether the filter replaced it", body = Recommendation, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 404, description = "The policy has no training run with that seed", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn recommend(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<RecommendRequest>,
) -> Result<(ServedBy, Json<Recommendation>), ApiError> {
    let (tag, _, mut out) =
        recommend_all(&state, req.policy, req.seed, req.filter, vec![req.observation], true).await?;
    Ok((tag, Json(out.remove(0))))
}

/// The recommended actions for a batch of observations.
#[utoipa::path(post, path = "/v1/actions/recommendations", tag = "actions", operation_id = "recommend_actions", request_body = BatchRecommendRequest,
    responses(
        (status = 200, description = "One recommendation per observation", body = BatchRecommendation, headers(("x-artifact-set" = String, description = "The id of the artifact set that gave the answer"))),
        (status = 404, description = "The policy has no training run with that seed", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn recommendations(
    State(state): State<Shared>,
    JsonObject(req): JsonObject<BatchRecommendRequest>,
) -> Result<(ServedBy, Json<BatchRecommendation>), ApiError> {
    super::batch("observations", req.observations.len(), state.config.service.max_batch)?;
    let (tag, seed, results) = recommend_all(&state, req.policy, req.seed, req.filter, req.observations, false).await?;
    Ok((tag, Json(BatchRecommendation { policy: req.policy, filter: req.filter, seed, results })))
}
