//! The published artifact sets (docs/architecture.md, "Artifact sets"): what a replica may
//! switch to. Each is recorded once, under its id, in the order of publication.

use sqlx::FromRow;

use super::{Store, StoreError};

/// A published set as recorded.
#[derive(Clone, Debug, PartialEq, FromRow, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct PublishedSet {
    /// sha256 over its artifacts' names and hashes.
    pub id: String,
    /// JSON list of `[name, sha256]` pairs.
    #[serde(skip)]
    #[schema(ignore)]
    pub parts: String,
    /// What published it: `precompute`, or `sweep <job id>`.
    pub produced_by: String,
    /// When it was first published.
    pub published_at: String,
    /// Publication order: the newest has the highest.
    pub seq: i64,
}

impl PublishedSet {
    /// Its artifacts' names and hashes.
    pub fn parts(&self) -> Result<Vec<(String, String)>, StoreError> {
        serde_json::from_str(&self.parts)
            .map_err(|e| StoreError::Corrupt(format!("artifact set {}: parts: {e}", self.id)))
    }
}

/// Records set `id` (made of `parts`) as published by `produced_by`, now, the newest; a set
/// published before keeps its record (what first published it, and its place). The record,
/// and whether it is new.
pub async fn publish(
    store: &Store,
    id: &str,
    parts: &[(String, String)],
    produced_by: &str,
) -> Result<(PublishedSet, bool), StoreError> {
    let now = store.backend().now();
    let parts = serde_json::to_string(parts).expect("pairs of strings serialise");
    // One publisher at a time (PostgreSQL's advisory lock, SQLite's write lock): two sets
    // published at once get distinct places.
    let mut tx = store.backend().begin_write(store.pool()).await?;
    let inserted = sqlx::query(&format!(
        "INSERT INTO artifact_sets (id, parts, produced_by, published_at, seq) \
         VALUES ($1, $2, $3, {now}, (SELECT COALESCE(MAX(seq), 0) + 1 FROM artifact_sets)) \
         ON CONFLICT (id) DO NOTHING"
    ))
    .bind(id)
    .bind(&parts)
    .bind(produced_by)
    .execute(&mut *tx)
    .await?
    .rows_affected()
        == 1;
    tx.commit().await?;
    let set = get(store, id).await?;
    Ok((set.ok_or_else(|| StoreError::Corrupt(format!("artifact set {id} vanished as it was published")))?, inserted))
}

const COLUMNS: &str = "id, parts, produced_by, published_at, seq";

/// Set `id`, if published.
pub async fn get(store: &Store, id: &str) -> Result<Option<PublishedSet>, StoreError> {
    Ok(sqlx::query_as(&format!("SELECT {COLUMNS} FROM artifact_sets WHERE id = $1"))
        .bind(id)
        .fetch_optional(store.pool())
        .await?)
}

/// The published sets, newest first, at most `limit`.
pub async fn list(store: &Store, limit: i64) -> Result<Vec<PublishedSet>, StoreError> {
    Ok(sqlx::query_as(&format!("SELECT {COLUMNS} FROM artifact_sets ORDER BY seq DESC, published_at DESC LIMIT $1"))
        .bind(limit)
        .fetch_all(store.pool())
        .await?)
}

/// The newest published set, if any.
pub async fn newest(store: &Store) -> Result<Option<PublishedSet>, StoreError> {
    Ok(list(store, 1).await?.into_iter().next())
}
