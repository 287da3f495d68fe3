//! Switching the artifact set a replica serves without a restart (docs/architecture.md,
//! "Artifact sets"): the set is fetched, loaded and checked beside the one in use, its ONNX
//! sessions warmed, then swapped in at once; requests already running finish on the set they
//! started with, and the old set is freed when the last of them ends. A set that fails its
//! checks is refused and the old one keeps serving. With `service.follow_artifacts` a
//! replica does this by itself for each newly published set.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::ApiError;
use super::state::{ServedSet, Shared};
use crate::app::{Artifacts, sets};
use crate::store::{artifact_sets, replicas};

/// What a reload did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Reloaded {
    /// The set served now.
    pub artifact_set: String,
    /// The set served before.
    pub previous: String,
    /// Whether the set changed (false: the asked-for set was already served).
    pub switched: bool,
    /// Time to fetch, load, check and warm the new set [s] (0 when unchanged).
    pub load_s: f64,
}

/// Switches to published set `wanted` (default: the newest). The switch runs as a task of
/// its own: a client that goes away, or the request timeout, cannot stop it half-way.
pub async fn reload(state: &Shared, wanted: Option<&str>) -> Result<Reloaded, ApiError> {
    let (state, wanted) = (state.clone(), wanted.map(str::to_owned));
    tokio::spawn(async move {
        let outcome = switch(&state, wanted.as_deref()).await;
        // Refused: the set failed its checks (409); failed: it could not be had (a store
        // away, an unknown id).
        let label = match &outcome {
            Ok(r) if r.switched => "switched",
            Ok(_) => "unchanged",
            Err(e) if e.status == axum::http::StatusCode::CONFLICT => "refused",
            Err(_) => "failed",
        };
        state.metrics.reloads.with_label_values(&[label]).inc();
        outcome
    })
    .await
    .map_err(|e| ApiError::internal("switching the artifact set", e))?
}

async fn switch(state: &Shared, wanted: Option<&str>) -> Result<Reloaded, ApiError> {
    let _one_at_a_time = state.reloading.lock().await;
    let previous = state.current().set.id.clone();
    let id = match wanted {
        Some(id) => {
            artifact_sets::get(&state.store, id)
                .await?
                .ok_or_else(|| ApiError::not_found(format!("artifact_set: no set {id} is published")))?
                .id
        }
        None => {
            artifact_sets::newest(&state.store)
                .await?
                .ok_or_else(|| ApiError::not_found("no artifact set is published yet (precompute publishes one)"))?
                .id
        }
    };
    if id == previous {
        return Ok(Reloaded { artifact_set: id, previous, switched: false, load_s: 0.0 });
    }
    // The newest published set before the switch: recorded with it, so that a set published
    // while it loads makes the record stale.
    let newest_before = match artifact_sets::newest(&state.store).await {
        Ok(newest) => Some(newest.map(|s| s.id)),
        Err(e) => {
            tracing::warn!("cannot read the newest published set; the switch is not recorded for a restart: {e}");
            None
        }
    };
    let started = Instant::now();
    let refused = |e: anyhow::Error| {
        tracing::warn!(set = %id, "artifact set refused; the old one keeps serving: {e:#}");
        ApiError::conflict(format!("artifact set {id} refused (set {previous} keeps serving): {e:#}"))
    };
    // A store that does not answer is worth another try (503); a set that is not there, or
    // does not pass its checks, is not (409).
    let config = sets::config_of(&state.config, &id).map_err(refused)?;
    state.storage.pull(config.artifacts_dir(), &sets::relative(&id)).await.map_err(|e| {
        ApiError::unavailable(format!("cannot fetch artifact set {id} (set {previous} keeps serving): {e}"))
    })?;
    if !config.artifacts_dir().join(sets::MANIFEST).exists() {
        return Err(refused(anyhow::anyhow!(
            "it is not frozen in {} (nor in the artifact store)",
            config.artifacts_dir().display()
        )));
    }
    let artifacts = tokio::task::spawn_blocking(move || -> anyhow::Result<Artifacts> {
        let artifacts = Artifacts::load(&config, None)?;
        artifacts.warm()?;
        Ok(artifacts)
    })
    .await
    .map_err(|e| ApiError::internal("loading an artifact set", e))?
    .map_err(refused)?;
    let loaded = artifacts.set();
    if loaded.id != id {
        return Err(refused(anyhow::anyhow!("its files make set {} instead", loaded.id)));
    }
    let next = ServedSet::start(artifacts, Vec::new(), state.batching, &state.metrics);
    let parts = serde_json::to_value(&next.set.parts).unwrap_or_default();
    state.served.store(std::sync::Arc::new(next));
    tracing::info!(from = %previous, to = %id, "artifact set switched");
    if let Err(e) = replicas::set_artifact_set(&state.store, &state.replica, &id, &parts).await {
        tracing::warn!("cannot record the new artifact set in the replicas table: {e}");
    }
    // A restart serves it too, while no newer set is published.
    if let Err(e) = sets::record_served(&state.config, &id, newest_before.as_ref().map(Option::as_deref)) {
        tracing::warn!("cannot record the switch for a restart: {e:#}");
    }
    Ok(Reloaded { artifact_set: id, previous, switched: true, load_s: started.elapsed().as_secs_f64() })
}

/// With `service.follow_artifacts`, or while the served set lacks parts: looks for a newer
/// published set every `service.follow_interval_s` and switches to it, until `shutdown` turns
/// true (or, without `follow_artifacts`, until the served set is complete). Each publication
/// is followed once: a refused set (409) is not tried again, one that could not be fetched is
/// tried at the next look, and a set chosen by hand stays until another is published. While
/// the served set lacks parts, each look also sees which jobs make them (`partial.rs`).
pub async fn follow(state: Shared, mut shutdown: tokio::sync::watch::Receiver<bool>) {
    let every = Duration::from_secs_f64(state.config.service.follow_interval_s);
    // The publication order seen at the last look: a set published since is followed, once
    // (a hand reload to an older set stays until a newer one is published, also across a
    // restart that served the set it was switched to).
    let mut seen = 0;
    // Restored, or following only until complete: what was published before is not taken
    // (an older set, perhaps of other data), only what is published from now on.
    if state.restored || !state.config.service.follow_artifacts {
        match artifact_sets::newest(&state.store).await {
            Ok(newest) => seen = newest.map_or(0, |s| s.seq),
            Err(e) => tracing::warn!("following artifact sets: {e}"),
        }
    }
    loop {
        if !state.current().is_complete() {
            state.refresh_computing().await;
        } else if !state.config.service.follow_artifacts {
            tracing::info!("the served artifact set is complete");
            return;
        }
        tokio::select! {
            () = tokio::time::sleep(every) => {}
            _ = shutdown.changed() => return,
        }
        let newest = match artifact_sets::newest(&state.store).await {
            Ok(Some(set)) => set,
            Ok(None) => continue,
            Err(e) => {
                tracing::warn!("following artifact sets: {e}");
                continue;
            }
        };
        if newest.seq <= seen {
            continue;
        }
        if newest.id == state.current().set.id {
            seen = newest.seq;
            continue;
        }
        match reload(&state, Some(&newest.id)).await {
            Ok(_) => seen = newest.seq,
            Err(e) if e.status == axum::http::StatusCode::CONFLICT => {
                tracing::warn!(set = %newest.id, "following artifact sets: refused: {}", e.body.detail);
                seen = newest.seq;
            }
            Err(e) => tracing::warn!(set = %newest.id, "following artifact sets: {}; trying again", e.body.detail),
        }
    }
}
