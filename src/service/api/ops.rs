//! Operations: liveness, readiness, metrics and what is loaded.

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::artifact::short;
use crate::service::error::{ApiError, ErrorBody};
use crate::service::state::Shared;
use crate::store::replicas::{self, Replica};

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", tag = "operations", operation_id = "healthz", responses((status = 200, description = "Alive", body = String)))]
pub async fn healthz() -> &'static str {
    "ok"
}

/// Readiness: artifacts loaded and the store answers. The text says so when other replicas
/// of the store serve other artifacts (each evaluation then runs only on replicas of the set
/// it was submitted to), and, while the served set lacks parts, what it lacks and which jobs
/// make them: ready for what it serves, or with `service.ready_when = "complete"` not ready
/// (503 with `Retry-After`) until the set is complete.
#[utoipa::path(get, path = "/readyz", tag = "operations", operation_id = "readyz",
    responses(
        (status = 200, description = "Ready (the text lists what a partial set lacks)", body = String),
        (status = 503, description = "The store does not answer, or (`service.ready_when = \"complete\"`) the served set lacks parts", body = ErrorBody),
    ))]
pub async fn readyz(State(state): State<Shared>) -> Response {
    if let Err(e) = state.store.ping().await {
        return crate::service::error::ApiError::unavailable(format!("the store does not answer: {e}")).into_response();
    }
    let served = state.current();
    let serving = served.set.id.clone();
    let partial = (!served.is_complete()).then(|| {
        format!(
            "{}; {}",
            crate::service::partial::describe_missing(&served),
            crate::service::partial::describe(&state.computing.load())
        )
    });
    if let Some(partial) = &partial
        && state.config.service.ready_when == crate::settings::service::ReadyWhen::Complete
    {
        return crate::service::error::ApiError::unavailable(format!(
            "not ready: {partial} (service.ready_when = \"complete\")"
        ))
        .retry_after(crate::service::partial::PARTIAL_RETRY_AFTER_S)
        .into_response();
    }
    let ready = match &partial {
        None => "ready".to_owned(),
        Some(partial) => format!("ready for what it serves (the nominal value function at least); {partial}"),
    };
    match other_sets(&state, &serving).await {
        Ok(others) if others.is_empty() => format!("{ready}; serving artifact set {}", short(&serving)).into_response(),
        Ok(others) => format!(
            "{ready}; artifacts differ: this replica {} serves set {}, {}; each evaluation runs only on replicas of the \
             set it was submitted to",
            state.replica,
            short(&serving),
            others.iter().map(|r| format!("{} serves {}", r.id, short(&r.artifact_set))).collect::<Vec<_>>().join(", ")
        )
        .into_response(),
        Err(e) => crate::service::error::ApiError::unavailable(format!("the store does not answer: {e}")).into_response(),
    }
}

/// The live serving replicas of the store whose artifact set is not this one's (workers
/// serve no set: they are not compared).
async fn other_sets(state: &Shared, serving: &str) -> Result<Vec<Replica>, crate::store::StoreError> {
    let live = replicas::live(&state.store, 3.0 * state.config.service.job_lease_s).await?;
    Ok(live
        .into_iter()
        .filter(|r| r.id != state.replica && !r.artifact_set.is_empty() && r.artifact_set != serving)
        .collect())
}

/// Prometheus metrics (text exposition format).
#[utoipa::path(get, path = "/metrics", tag = "operations", operation_id = "metrics", responses((status = 200, description = "Metrics (Prometheus text format)", body = String, content_type = "text/plain; version=0.0.4")))]
pub async fn metrics(State(state): State<Shared>) -> Response {
    match crate::store::jobs::count_by_state(&state.store).await {
        Ok(counts) => {
            for (job_state, n) in counts {
                state.metrics.jobs.with_label_values(&[job_state.as_str()]).set(n);
            }
        }
        Err(e) => tracing::warn!("metrics: cannot count jobs: {e}"),
    }
    match crate::store::jobs::count_by_replica(&state.store).await {
        Ok(counts) => {
            state.metrics.jobs_by_replica.reset();
            for (replica, job_state, n) in counts {
                state.metrics.jobs_by_replica.with_label_values(&[&replica, job_state.as_str()]).set(n);
            }
        }
        Err(e) => tracing::warn!("metrics: cannot count jobs by replica: {e}"),
    }
    let backend = state.store.backend().as_str();
    let serving = state.current().set.id.clone();
    state.metrics.replica_info.reset();
    state.metrics.replica_info.with_label_values(&[&state.replica, backend, &serving]).set(1);
    state.metrics.artifact_set_info.reset();
    state.metrics.artifact_set_info.with_label_values(&[&serving]).set(1);
    (StatusCode::OK, [(header::CONTENT_TYPE, "text/plain; version=0.0.4")], state.metrics.render()).into_response()
}

/// One loaded artifact.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ArtifactInfo {
    /// Artifact name.
    pub name: String,
    /// sha256 of its file.
    pub sha256: String,
    /// Its sidecar (configuration, scheme, timings, metrics).
    #[schema(value_type = Object)]
    pub sidecar: serde_json::Value,
}

/// What is loaded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ArtifactsAnswer {
    /// cyclesafe version.
    pub version: String,
    /// This replica's id in the store.
    pub replica: String,
    /// The store's backend: `sqlite` or `postgres`.
    pub store: String,
    /// sha256 over the names and hashes of the loaded artifacts (what replicas compare).
    pub artifact_set: String,
    /// The loaded artifacts.
    pub artifacts: Vec<ArtifactInfo>,
    /// What the served set lacks of the configured one, and why (empty when it is complete).
    pub missing: Vec<crate::app::MissingPart>,
    /// The store's live replicas (this one included).
    pub replicas: Vec<Replica>,
}

/// The loaded artifacts with hashes, configuration and training metrics.
#[utoipa::path(get, path = "/v1/artifacts", tag = "artifacts", operation_id = "artifacts", responses((status = 200, description = "Loaded artifacts", body = ArtifactsAnswer)))]
pub async fn artifacts(State(state): State<Shared>) -> Result<Json<ArtifactsAnswer>, ApiError> {
    let served = state.current();
    let mut out = Vec::new();
    for v in served.models.values.iter() {
        let mut sidecar = serde_json::to_value(&v.meta).unwrap_or_default();
        sidecar.as_object_mut().map(|o| o.remove("config"));
        out.push(ArtifactInfo {
            name: crate::artifact::value_part(v.meta.name),
            sha256: v.meta.npy_sha256.clone(),
            sidecar,
        });
    }
    if let Some(model) = &served.models.comfort_model {
        let meta = &model.1;
        let mut sidecar = serde_json::to_value(meta).unwrap_or_default();
        if let Some(o) = sidecar.as_object_mut() {
            o.remove("config");
            if let Some(r) = o.get_mut("report").and_then(|r| r.as_object_mut()) {
                r.remove("test_errors");
            }
        }
        out.push(ArtifactInfo { name: "comfort_model".into(), sha256: meta.onnx_sha256.clone(), sidecar });
    }
    for p in &served.models.policies {
        let mut sidecar = serde_json::to_value(&p.meta).unwrap_or_default();
        sidecar.as_object_mut().map(|o| o.remove("config"));
        out.push(ArtifactInfo {
            name: crate::artifact::policy_artifact::policy_part(crate::nav::PolicyId {
                name: p.meta.name,
                seed: p.meta.seed,
            }),
            sha256: p.meta.onnx_sha256.clone(),
            sidecar,
        });
    }
    let replicas = replicas::live(&state.store, 3.0 * state.config.service.job_lease_s).await?;
    Ok(Json(ArtifactsAnswer {
        version: env!("CARGO_PKG_VERSION").into(),
        replica: state.replica.clone(),
        store: state.store.backend().as_str().into(),
        artifact_set: served.set.id.clone(),
        artifacts: out,
        missing: served.missing.clone(),
        replicas,
    }))
}
