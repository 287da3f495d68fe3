//! Artifact sets: the published ones, and switching between them (`service/reload.rs`).

use axum::Json;
use axum::extract::{FromRequest, Request, State};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::service::error::{ApiError, ErrorBody};
use crate::service::extract::JsonObject;
use crate::service::reload::{self, Reloaded};
use crate::service::state::Shared;
use crate::store::artifact_sets;

/// A published artifact set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ArtifactSetInfo {
    /// Its id: sha256 over its artifacts' names and hashes.
    pub id: String,
    /// What published it: `precompute`, or `sweep <job id>`.
    pub produced_by: String,
    /// When it was first published.
    pub published_at: String,
    /// Whether this replica serves it now.
    pub serving: bool,
    /// Its artifacts: name and sha256.
    pub artifacts: Vec<SetMember>,
}

/// One artifact of a set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SetMember {
    /// Artifact name (`value_nominal`, `comfort_model`, `policy_ours_seed21`, ...).
    pub name: String,
    /// sha256 of its file.
    pub sha256: String,
}

/// The published sets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ArtifactSets {
    /// The set this replica serves.
    pub serving: String,
    /// Whether it holds every part the configuration calls for (a server may start with the
    /// nominal value function alone and switch to the complete set when it is published).
    pub complete: bool,
    /// What the served set lacks, and why (empty when complete).
    pub missing: Vec<crate::app::MissingPart>,
    /// While it lacks parts: the queued or running jobs that make them.
    pub computing: Vec<crate::service::partial::Computing>,
    /// Newest first (at most 100).
    pub sets: Vec<ArtifactSetInfo>,
}

/// The published artifact sets, newest first, with what produced each.
#[utoipa::path(get, path = "/v1/artifact-sets", tag = "artifacts", operation_id = "artifact_sets",
    responses((status = 200, description = "Published sets, newest first", body = ArtifactSets)))]
pub async fn list(State(state): State<Shared>) -> Result<Json<ArtifactSets>, ApiError> {
    let served = state.current();
    let serving = served.set.id.clone();
    let computing = if served.is_complete() { Vec::new() } else { state.computing.load().to_vec() };
    let mut sets = Vec::new();
    for s in artifact_sets::list(&state.store, 100).await? {
        let artifacts = s.parts()?.into_iter().map(|(name, sha256)| SetMember { name, sha256 }).collect();
        sets.push(ArtifactSetInfo {
            serving: s.id == serving,
            id: s.id,
            produced_by: s.produced_by,
            published_at: s.published_at,
            artifacts,
        });
    }
    Ok(Json(ArtifactSets { serving, complete: served.is_complete(), missing: served.missing.clone(), computing, sets }))
}

/// Which set to switch to.
#[derive(Clone, Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ReloadRequest {
    /// A published set's id, 64 hex digits (default: the newest published).
    #[schema(pattern = "^[0-9a-fA-F]{64}$", min_length = 64, max_length = 64)]
    pub artifact_set: Option<String>,
}

/// Loads a published artifact set beside the one in use, checks and warms it, then swaps it
/// in; requests already running finish on the old one. A set that fails its checks is
/// refused (409) and the old one keeps serving. Rolling back is a reload of an earlier id.
/// The body is optional.
#[utoipa::path(post, path = "/v1/artifacts/reload", tag = "artifacts", operation_id = "reload_artifacts",
    request_body(content = Option<ReloadRequest>, description = "Optional: the set to switch to"),
    responses(
        (status = 200, description = "The set served now", body = Reloaded),
        (status = 401, description = "A bearer token is required", body = ErrorBody),
        (status = 404, description = "No such set is published (or none is)", body = ErrorBody),
        (status = 409, description = "The set failed its checks; the old one keeps serving", body = ErrorBody),
    ))]
pub async fn reload(State(state): State<Shared>, request: Request) -> Result<Json<Reloaded>, ApiError> {
    let empty = axum::body::HttpBody::size_hint(request.body()).exact() == Some(0);
    let req = if empty { ReloadRequest::default() } else { JsonObject::from_request(request, &()).await?.0 };
    if let Some(id) = &req.artifact_set
        && !(id.len() == 64 && id.bytes().all(|b| b.is_ascii_hexdigit()))
    {
        return Err(ApiError::invalid("artifact_set", "must be a set id: 64 hex digits"));
    }
    let id = req.artifact_set.map(|id| id.to_ascii_lowercase());
    Ok(Json(reload::reload(&state, id.as_deref()).await?))
}
