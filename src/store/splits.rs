//! Train / validation / test assignment of kept events, deterministic from a seed.
//!
//! Whole scenes go to one split, so that no cyclist of a scene leaks between them. Scenes
//! are ranked by the sha256 of the seed and the natural key (device, trip, obstacle id,
//! start time) of their first track, so the assignment depends on neither insertion order
//! nor row ids: scenes in rank order form the test split until it holds `test_events`
//! events, the next ones the validation split until it holds `validation_fraction` of the
//! rest, and the remainder the training split. With every scene a single track this is the
//! assignment of events by their own keys (an event imported before scenes were recorded is
//! a scene of its own).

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

/// The split of each event, whole scenes at a time: `scenes` holds each scene's events
/// (none empty), the first in order of (start time, obstacle id) its key.
pub fn assign(scenes: &[Vec<EventKey>], seed: u64, test_events: usize, validation_fraction: f64) -> Vec<(i64, Split)> {
    let mut ranked: Vec<([u8; 32], usize)> = scenes
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.iter().min_by_key(|k| (k.natural.3, k.natural.2, k.id)).map(|k| (rank(seed, k), i)))
        .collect();
    ranked.sort_unstable();
    let total: usize = scenes.iter().map(Vec::len).sum();
    let n_test = test_events.min(total);
    let mut out = Vec::with_capacity(total);
    let (mut in_test, mut in_validation) = (0, 0);
    let mut n_val = None;
    for (_, i) in ranked {
        let scene = &scenes[i];
        let split = if in_test < n_test {
            in_test += scene.len();
            Split::Test
        } else {
            let n_val = *n_val.get_or_insert_with(|| ((total - in_test) as f64 * validation_fraction).round() as usize);
            if in_validation < n_val {
                in_validation += scene.len();
                Split::Validation
            } else {
                Split::Train
            }
        };
        out.extend(scene.iter().map(|k| (k.id, split)));
    }
    out
}

/// Recomputes the splits of all kept events inside the caller's transaction.
pub async fn recompute(
    conn: &mut AnyConnection,
    seed: u64,
    test_events: usize,
    validation_fraction: f64,
) -> Result<(), StoreError> {
    let rows: Vec<(i64, i64, i64, i64, i64, Option<i64>)> = sqlx::query_as(
        "SELECT id, device, trip, obstacle_id, start_time_cs, scene_id FROM events WHERE status = 'kept' ORDER BY id",
    )
    .fetch_all(&mut *conn)
    .await?;
    // Kept events by scene; an event without one is a scene of its own.
    let mut by_scene: std::collections::BTreeMap<(i64, i64), Vec<EventKey>> = std::collections::BTreeMap::new();
    for (id, d, t, o, s, scene) in rows {
        let group = scene.map_or((1, id), |scene| (0, scene));
        by_scene.entry(group).or_default().push(EventKey { id, natural: (d, t, o, s) });
    }
    let scenes: Vec<Vec<EventKey>> = by_scene.into_values().collect();
    sqlx::query("DELETE FROM splits").execute(&mut *conn).await?;
    let seed_i64 = i64::from_le_bytes(seed.to_le_bytes());
    for chunk in assign(&scenes, seed, test_events, validation_fraction).chunks(300) {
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

    fn keys(n: i64) -> Vec<Vec<EventKey>> {
        (0..n).map(|i| vec![EventKey { id: i + 1, natural: (10100 + i % 7, i / 7, i % 64, 1000 * i) }]).collect()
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

    #[test]
    fn scenes_stay_whole() {
        // 200 scenes of 1 to 4 events.
        let scenes: Vec<Vec<EventKey>> = (0..200i64)
            .map(|i| {
                (0..1 + i % 4).map(|m| EventKey { id: 10 * i + m, natural: (10100, i, m, 1000 * i + 10 * m) }).collect()
            })
            .collect();
        let total: usize = scenes.iter().map(Vec::len).sum();
        let a = assign(&scenes, 3, 60, 0.15);
        assert_eq!(a.len(), total);
        let split_of: std::collections::HashMap<i64, Split> = a.iter().copied().collect();
        for scene in &scenes {
            let first = split_of[&scene[0].id];
            assert!(scene.iter().all(|k| split_of[&k.id] == first), "a scene split between splits");
        }
        // Each split is as large as asked, up to one scene's overshoot.
        let count = |s: Split| a.iter().filter(|(_, x)| *x == s).count();
        assert!((60..60 + 4).contains(&count(Split::Test)), "{}", count(Split::Test));
        let val = ((total - count(Split::Test)) as f64 * 0.15).round() as usize;
        assert!((val..val + 4).contains(&count(Split::Validation)), "{}", count(Split::Validation));
        // A scene's rank is that of its first track: a scene of one is ranked as its event
        // would be alone.
        let single: Vec<Vec<EventKey>> = scenes.iter().map(|s| vec![s[0]]).collect();
        let alone = assign(&single, 3, 10, 0.15);
        let of_scene: std::collections::HashMap<i64, Split> = alone.into_iter().collect();
        let tested: Vec<i64> = scenes.iter().filter(|s| split_of[&s[0].id] == Split::Test).map(|s| s[0].id).collect();
        // The first scenes in rank order are the same in both (the larger test split holds
        // at least the smaller one's first scenes).
        assert!(
            tested.len() >= 15
                && of_scene.iter().filter(|(_, s)| **s == Split::Test).all(|(id, _)| tested.contains(id))
        );
    }
}
