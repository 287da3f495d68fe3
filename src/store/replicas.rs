//! The replicas serving one store: each records the artifact set it serves and renews
//! `seen_at` while it lives, so that every replica can tell whether the others agree.

use sqlx::FromRow;

use super::{Store, StoreError};

/// A replica as recorded.
#[derive(Clone, Debug, PartialEq, FromRow, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Replica {
    /// Its id.
    pub id: String,
    /// sha256 over its artifacts' hashes.
    pub artifact_set: String,
    /// The address it serves on.
    pub address: String,
    /// Its cyclesafe version.
    pub version: String,
    /// When it started.
    pub started_at: String,
    /// When it last renewed its record.
    pub seen_at: String,
}

/// Records (or renews) replica `id` with its artifact set; `artifacts` is the JSON list of
/// its artifacts' names and hashes.
pub async fn register(store: &Store, replica: &Replica, artifacts: &serde_json::Value) -> Result<(), StoreError> {
    let now = store.backend().now();
    sqlx::query(&format!(
        "INSERT INTO replicas (id, artifact_set, artifacts, address, version, started_at, seen_at) \
         VALUES ($1, $2, $3, $4, $5, {now}, {now}) ON CONFLICT (id) DO UPDATE SET artifact_set = $2, artifacts = $3, \
         address = $4, version = $5, seen_at = {now}"
    ))
    .bind(&replica.id)
    .bind(&replica.artifact_set)
    .bind(artifacts.to_string())
    .bind(&replica.address)
    .bind(&replica.version)
    .execute(store.pool())
    .await?;
    Ok(())
}

/// Records that replica `id` now serves set `artifact_set` (made of `artifacts`).
pub async fn set_artifact_set(
    store: &Store,
    id: &str,
    artifact_set: &str,
    artifacts: &serde_json::Value,
) -> Result<(), StoreError> {
    sqlx::query("UPDATE replicas SET artifact_set = $2, artifacts = $3 WHERE id = $1")
        .bind(id)
        .bind(artifact_set)
        .bind(artifacts.to_string())
        .execute(store.pool())
        .await?;
    Ok(())
}

/// Renews replica `id`'s `seen_at`.
pub async fn heartbeat(store: &Store, id: &str) -> Result<(), StoreError> {
    let now = store.backend().now();
    sqlx::query(&format!("UPDATE replicas SET seen_at = {now} WHERE id = $1")).bind(id).execute(store.pool()).await?;
    Ok(())
}

/// The replicas seen within the last `within_s` seconds, oldest first.
pub async fn live(store: &Store, within_s: f64) -> Result<Vec<Replica>, StoreError> {
    let since = store.backend().now_plus(-within_s);
    Ok(sqlx::query_as(&format!(
        "SELECT id, artifact_set, address, version, started_at, seen_at FROM replicas WHERE seen_at >= {since} \
         ORDER BY started_at, id"
    ))
    .fetch_all(store.pool())
    .await?)
}

/// Removes replica `id` (at a clean shutdown).
pub async fn deregister(store: &Store, id: &str) -> Result<(), StoreError> {
    sqlx::query("DELETE FROM replicas WHERE id = $1").bind(id).execute(store.pool()).await?;
    Ok(())
}
