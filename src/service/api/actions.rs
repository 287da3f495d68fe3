//! Action recommendations: the trained DQN policies through ONNX Runtime, optionally through
//! the HJ safety filter.

use std::time::Instant;

use axum::Json;
use axum::extract::State;
use axum_extra::extract::WithRejection;
use ndarray::Array2;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::nav::actions::Action;
use crate::nav::env::{OBSERVATION, RawObservation};
use crate::nav::policy::greedy;
use crate::nav::{PolicyName, QFunction, SafetyFilter};
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;

/// One observation to act on.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"policy": "ours", "filter": true, "observation": {"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}}))]
pub struct RecommendRequest {
    /// `fisac19` or `ours`.
    #[schema(value_type = String, example = "ours")]
    pub policy: PolicyName,
    /// Pass the action through the HJ safety filter (default false).
    #[serde(default)]
    pub filter: bool,
    /// The training run (seed) of the policy to use; default: the run with the best
    /// validation return.
    #[serde(default)]
    pub seed: Option<u64>,
    /// The observation.
    pub observation: RawObservation,
}

/// A batch of observations.
#[derive(Clone, Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"policy": "fisac19", "observations": [{"dx": 12.0, "dv": -6.0, "dy": 0.4, "speed": 11.0, "lane_left": 1.7, "lane_right": 1.7, "goal_distance": 60.0}]}))]
pub struct BatchRecommendRequest {
    /// `fisac19` or `ours`.
    #[schema(value_type = String, example = "fisac19")]
    pub policy: PolicyName,
    /// Pass the actions through the HJ safety filter (default false).
    #[serde(default)]
    pub filter: bool,
    /// The training run (seed) of the policy to use; default: the run with the best
    /// validation return.
    #[serde(default)]
    pub seed: Option<u64>,
    /// 1 to `service.max_batch` observations.
    pub observations: Vec<RawObservation>,
}

/// The recommendation for one observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"action": {"index": 17, "accel": -1.0, "yaw": 0.0}, "lateral_velocity": 0.0, "policy_action": {"index": 17, "accel": -1.0, "yaw": 0.0}, "filtered": false, "predicted_value": 3.2, "q_values": [1.0, 1.2], "seed": 21}))]
pub struct Recommendation {
    /// The action to take: acceleration [m/s^2] and yaw angle to the road [rad].
    pub action: Action,
    /// The action's lateral velocity at the observed speed [m/s], left > 0.
    pub lateral_velocity: f64,
    /// The policy's own (greedy) choice.
    pub policy_action: Action,
    /// Whether the safety filter replaced the policy's choice.
    pub filtered: bool,
    /// With the filter: the predicted `V` one step after the policy's choice [m].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted_value: Option<f64>,
    /// The Q-values of every action, by index.
    pub q_values: Vec<f32>,
    /// The training run (seed) of the policy that answered.
    pub seed: u64,
}

/// The recommendations of a batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BatchRecommendation {
    /// The policy used.
    #[schema(value_type = String)]
    pub policy: PolicyName,
    /// Whether the filter was applied.
    pub filter: bool,
    /// The training run (seed) of the policy that answered.
    pub seed: u64,
    /// One per observation, in order.
    pub results: Vec<Recommendation>,
}

fn check(observations: &[RawObservation], single: bool) -> Result<(), ApiError> {
    for (i, o) in observations.iter().enumerate() {
        let at = if single { "observation".to_owned() } else { format!("observations[{i}]") };
        let fields = [
            ("dx", o.dx),
            ("dv", o.dv),
            ("dy", o.dy),
            ("speed", o.speed),
            ("lane_left", o.lane_left),
            ("lane_right", o.lane_right),
            ("goal_distance", o.goal_distance),
        ];
        for (name, v) in fields {
            if !v.is_finite() || v.abs() > 1e6 {
                return Err(ApiError::invalid(&format!("{at}.{name}"), "must be a finite number within +-1e6"));
            }
        }
        if !(o.yaw.is_finite() && o.yaw.abs() < 1.6) {
            return Err(ApiError::invalid(&format!("{at}.yaw"), "must be an angle in (-1.6, 1.6) rad"));
        }
        if o.speed < 0.0 {
            return Err(ApiError::invalid(&format!("{at}.speed"), "must be >= 0"));
        }
    }
    Ok(())
}

async fn recommend_all(
    state: &Shared,
    policy: PolicyName,
    seed: Option<u64>,
    filter: bool,
    observations: Vec<RawObservation>,
) -> Result<(u64, Vec<Recommendation>), ApiError> {
    check(&observations, observations.len() == 1)?;
    let Some(seed) = state.policy(policy, seed).map(|p| p.meta.seed) else {
        return Err(match seed {
            Some(s) => ApiError::invalid("seed", format!("the {} policy has no run with seed {s}", policy.as_str())),
            None => ApiError::invalid("policy", format!("the {} policy is not loaded", policy.as_str())),
        });
    };
    let permit = state.cpu.clone().try_acquire_owned().map_err(|_| ApiError::overloaded())?;
    let shared = state.clone();
    let out = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<Recommendation>> {
        let _permit = permit;
        let loaded = shared.policy(policy, Some(seed)).expect("checked above");
        let mut x = Array2::<f32>::zeros((observations.len(), OBSERVATION));
        for (mut row, o) in x.rows_mut().into_iter().zip(&observations) {
            row.assign(&ndarray::ArrayView1::from(&o.normalised()));
        }
        let started = Instant::now();
        let q = loaded.q.q_values(x.view())?;
        shared.metrics.inference.with_label_values(&[policy.as_str()]).observe(started.elapsed().as_secs_f64());
        let value = shared.value(policy.value_function()).map(|v| &v.value);
        let nav = &shared.nav;
        let safety = match (filter, value) {
            (true, Some(v)) => Some(SafetyFilter::new(
                v,
                shared.vehicle,
                shared.config.navigation.filter.epsilon,
                nav.dt,
                nav.max_speed,
            )),
            (true, None) => anyhow::bail!("no value function for the filter"),
            _ => None,
        };
        Ok(observations
            .iter()
            .zip(q.rows())
            .map(|(o, qs)| {
                let q_values = qs.to_vec();
                let chosen = nav.actions.get(greedy(&q_values));
                let (action, filtered, predicted_value) = match &safety {
                    Some(f) => {
                        let d = f.decide(o, chosen, &nav.actions);
                        (d.action, d.replaced, Some(d.predicted_value))
                    }
                    None => (chosen, false, None),
                };
                Recommendation {
                    action,
                    lateral_velocity: o.speed * action.yaw.sin(),
                    policy_action: chosen,
                    filtered,
                    predicted_value,
                    q_values,
                    seed,
                }
            })
            .collect())
    })
    .await
    .map_err(|e| ApiError::internal("recommending actions", e))?
    .map_err(|e| ApiError::internal("recommending actions", e))?;
    Ok((seed, out))
}

/// The recommended action for one observation.
#[utoipa::path(post, path = "/v1/actions/recommend", tag = "actions", request_body = RecommendRequest,
    responses(
        (status = 200, description = "The action, its meaning, the Q-values and whether the filter replaced it", body = Recommendation),
        (status = 400, description = "Malformed JSON, wrong types or an unknown policy", body = ErrorBody),
        (status = 422, description = "A field with a bad value", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn recommend(
    State(state): State<Shared>,
    WithRejection(Json(req), _): WithRejection<Json<RecommendRequest>, ApiError>,
) -> Result<Json<Recommendation>, ApiError> {
    let (_, mut out) = recommend_all(&state, req.policy, req.seed, req.filter, vec![req.observation]).await?;
    Ok(Json(out.remove(0)))
}

/// The recommended actions for a batch of observations.
#[utoipa::path(post, path = "/v1/actions/recommendations", tag = "actions", request_body = BatchRecommendRequest,
    responses(
        (status = 200, description = "One recommendation per observation", body = BatchRecommendation),
        (status = 400, description = "Malformed JSON, wrong types or an unknown policy", body = ErrorBody),
        (status = 413, description = "Body too large", body = ErrorBody),
        (status = 422, description = "Empty or oversized batch, or a bad value", body = ErrorBody),
        (status = 429, description = "Overloaded", body = ErrorBody),
    ))]
pub async fn recommendations(
    State(state): State<Shared>,
    WithRejection(Json(req), _): WithRejection<Json<BatchRecommendRequest>, ApiError>,
) -> Result<Json<BatchRecommendation>, ApiError> {
    super::batch("observations", req.observations.len(), state.config.service.max_batch)?;
    let (seed, results) = recommend_all(&state, req.policy, req.seed, req.filter, req.observations).await?;
    Ok(Json(BatchRecommendation { policy: req.policy, filter: req.filter, seed, results }))
}
