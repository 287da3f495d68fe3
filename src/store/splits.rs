//! Train / validation / test assignment of kept events, deterministic from a seed.
//!
//! Events are ranked by the sha256 of the seed and their natural key (device, trip, obstacle
//! id, start time), so the assignment depends on neither insertion order nor row ids: the
//! first `test_events` form the test split, the next `validation_fraction` of the rest the
//! validation split, and the remainder the training split.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use sqlx::AnyConnection;

use super::StoreError;

/// A split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training events.
    Train,
    /// Validation events (threshold choice, early stopping).
    Validation,
    /// Held-out test events (evaluation only).
    Test,
}

impl Split {
    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Validation => "validation",
            Self::Test => "test",
        }
    }

    /// Every split.
    pub const ALL: [Split; 3] = [Self::Train, Self::Validation, Self::Test];
}

/// An event's identity for the assignment: row id and natural key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EventKey {
    /// Row id.
    pub id: i64,
    /// (device, trip, obstacle id, start time [cs]).
    pub natural: (i64, i64, i64, i64),
}

fn rank(seed: u64, key: &EventKey) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(seed.to_le_bytes());
    for v in [key.natural.0, key.natural.1, key.natural.2, key.natural.3] {
        h.update(v.to_le_bytes());
    }
    h.finalize().into()
}

/// The split of each event.
pub fn assign(keys: &[EventKey], seed: u64, test_events: usize, validation_fraction: f64) -> Vec<(i64, Split)> {
    let mut ranked: Vec<([u8; 32], i64)> = keys.iter().map(|k| (rank(seed, k), k.id)).collect();
    ranked.sort_unstable();
    let n_test = test_events.min(ranked.len());
    let n_val = ((ranked.len() - n_test) as f64 * validation_fraction).round() as usize;
    ranked
        .into_iter()
        .enumerate()
        .map(|(i, (_, id))| {
            let split = if i < n_test {
                Split::Test
            } else if i < n_test + n_val {
                Split::Validation
            } else {
                Split::Train
            };
            (id, split)
        })
        .collect()
}

/// Recomputes the splits of all kept events inside the caller's transaction.
pub async fn recompute(
    conn: &mut AnyConnection,
    seed: u64,
    test_events: usize,
    validation_fraction: f64,
) -> Result<(), StoreError> {
    let rows: Vec<(i64, i64, i64, i64, i64)> = sqlx::query_as(
        "SELECT id, device, trip, obstacle_id, start_time_cs FROM events WHERE status = 'kept' ORDER BY id",
    )
    .fetch_all(&mut *conn)
    .await?;
    let keys: Vec<EventKey> = rows.into_iter().map(|(id, d, t, o, s)| EventKey { id, natural: (d, t, o, s) }).collect();
    sqlx::query("DELETE FROM splits").execute(&mut *conn).await?;
    let seed_i64 = i64::from_le_bytes(seed.to_le_bytes());
    for chunk in assign(&keys, seed, test_events, validation_fraction).chunks(300) {
        let sql = format!("INSERT INTO splits (event_id, split, seed) VALUES {}", super::placeholders(chunk.len(), 3));
        let mut q = sqlx::query(&sql);
        for (id, split) in chunk {
            q = q.bind(*id).bind(split.as_str()).bind(seed_i64);
        }
        q.execute(&mut *conn).await?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(n: i64) -> Vec<EventKey> {
        (0..n).map(|i| EventKey { id: i + 1, natural: (10100 + i % 7, i / 7, i % 64, 1000 * i) }).collect()
    }

    #[test]
    fn sizes_and_determinism() {
        let k = keys(500);
        let a = assign(&k, 7, 60, 0.15);
        let count = |s: Split| a.iter().filter(|(_, x)| *x == s).count();
        assert_eq!(count(Split::Test), 60);
        assert_eq!(count(Split::Validation), 66);
        assert_eq!(count(Split::Train), 374);
        // Order of the input does not matter; the seed does.
        let mut reversed = k.clone();
        reversed.reverse();
        let mut b = assign(&reversed, 7, 60, 0.15);
        let mut a_sorted = a.clone();
        a_sorted.sort();
        b.sort();
        assert_eq!(a_sorted, b);
        let c = assign(&k, 8, 60, 0.15);
        assert_ne!(a, c);
    }

    #[test]
    fn fewer_events_than_the_test_size() {
        let a = assign(&keys(5), 1, 60, 0.15);
        assert!(a.iter().all(|(_, s)| *s == Split::Test));
    }
}
