//! Scenes: the cyclists seen together (docs/model.md sections 5a and 6).
//!
//! The importer keeps each cyclist's track as its own event; a scene is the set of tracks of
//! one trip that were in view together. The rule, applied to a trip's tracks in order of
//! their first detection: a track joins the open scene when it starts no later than `gap`
//! seconds after the scene's last detection so far, the scene then spans at most `window`
//! seconds from its first detection, and holds fewer than `max_cyclists` tracks; otherwise
//! it opens a new scene. The window and the count bound what chained overlaps can merge:
//! without them, a busy trip's tracks, each overlapping the next, would make one scene of
//! the whole trip.
//!
//! Each scene also gets a kind, read from its tracks' samples by [`classify`], the same
//! rule for imported and generated data (so that the generator's kinds can be checked
//! against what the importer makes of them).

use serde::{Deserialize, Serialize};

use super::event::CyclistEvent;
use crate::settings::{Range, SettingError, count, number};

/// The grouping rule (`data.scenes`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneRule {
    /// A track joins a scene when it starts at most this long after the scene's last
    /// detection so far [s] (0: only tracks whose detections overlap in time).
    pub gap: f64,
    /// The longest a scene may span, first to last detection [s].
    pub window: f64,
    /// The most tracks a scene may hold.
    pub max_cyclists: usize,
}

impl SceneRule {
    /// Checks every value against its allowed range; errors name the key within
    /// `[data.scenes]`.
    pub fn validate(&self) -> Result<(), SettingError> {
        number("gap", self.gap, Range::closed(0.0, 60.0).unit("s"))?;
        number("window", self.window, Range::open_closed(0.0, 3600.0).unit("s"))?;
        count("max_cyclists", self.max_cyclists, Range::closed(1.0, 64.0))
    }
}

/// What a scene looks like, read from its tracks' samples (docs/model.md section 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// One cyclist.
    Single,
    /// Cyclists riding in line, one behind the other.
    InLine,
    /// Two cyclists side by side (within 3 m along the road, 0.5 to 2 m apart across it).
    Abreast,
    /// Cyclists on both sides of the vehicle at the same time (each more than 0.5 m to its
    /// side, more than 2 m apart: not a pair riding together).
    BothSides,
    /// A cyclist riding towards the vehicle (mean speed over the ground below zero).
    Oncoming,
}

impl SceneKind {
    /// Every kind, in the order `data stats` lists them.
    pub const ALL: [SceneKind; 5] = [Self::Single, Self::InLine, Self::Abreast, Self::BothSides, Self::Oncoming];

    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Single => "single",
            Self::InLine => "in_line",
            Self::Abreast => "abreast",
            Self::BothSides => "both_sides",
            Self::Oncoming => "oncoming",
        }
    }

    /// The kind of a stored name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == name)
    }
}

/// Groups tracks into scenes by `rule`: each scene as the indices of its tracks in `events`
/// in order of their first detection; every track is in exactly one scene, and scenes come
/// in order of (device, trip, first detection).
pub fn group(events: &[CyclistEvent], rule: &SceneRule) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..events.len()).collect();
    let key = |i: usize| {
        let e = &events[i];
        (e.device, e.trip, e.start_time_cs, e.obstacle_id, e.end_time_cs)
    };
    order.sort_by_key(|&i| key(i));
    let (gap_cs, window_cs) = ((rule.gap * 100.0).round() as i64, (rule.window * 100.0).round() as i64);
    let mut scenes: Vec<Vec<usize>> = Vec::new();
    let mut open: Option<(i64, i64, i64, i64)> = None; // device, trip, first, last detection
    for i in order {
        let e = &events[i];
        let joins = open.is_some_and(|(device, trip, first, last)| {
            device == e.device
                && trip == e.trip
                && e.start_time_cs <= last + gap_cs
                && e.end_time_cs.max(last) - first <= window_cs
                && scenes.last().is_some_and(|s| s.len() < rule.max_cyclists)
        });
        match (joins, open.as_mut(), scenes.last_mut()) {
            (true, Some(o), Some(scene)) => {
                o.3 = o.3.max(e.end_time_cs);
                scene.push(i);
            }
            _ => {
                open = Some((e.device, e.trip, e.start_time_cs, e.end_time_cs));
                scenes.push(vec![i]);
            }
        }
    }
    scenes
}

/// A cyclist's state at an absolute time [cs]: (dx, dy).
fn at(e: &CyclistEvent, time_cs: i64) -> Option<(f64, f64)> {
    let t = (time_cs - e.start_time_cs) as f64 / 100.0;
    e.samples.iter().find(|s| (s.t - t).abs() < 0.051).map(|s| (s.dx, s.dy))
}

/// The kind of a scene of `members` (see [`SceneKind`]); tracks without samples count only
/// towards the number of cyclists.
pub fn classify(members: &[&CyclistEvent]) -> SceneKind {
    if members.len() < 2 {
        return SceneKind::Single;
    }
    let mean_ground_speed = |e: &CyclistEvent| {
        (!e.samples.is_empty())
            .then(|| e.samples.iter().map(|s| s.host_speed + s.dv).sum::<f64>() / e.samples.len() as f64)
    };
    if members.iter().any(|e| mean_ground_speed(e).is_some_and(|v| v < 0.0)) {
        return SceneKind::Oncoming;
    }
    // Pairs at the times both were seen, at 10 Hz.
    let (mut opposite, mut beside, mut together) = (false, 0usize, 0usize);
    for (a, ea) in members.iter().enumerate() {
        for eb in &members[a + 1..] {
            for s in &ea.samples {
                let time = ea.start_time_cs + (s.t * 100.0).round() as i64;
                let Some((dxb, dyb)) = at(eb, time) else { continue };
                together += 1;
                if s.dy * dyb < 0.0 && s.dy.abs() > 0.5 && dyb.abs() > 0.5 && (s.dy - dyb).abs() > 2.0 {
                    opposite = true;
                }
                if (s.dx - dxb).abs() < 3.0 && (0.5..=2.0).contains(&(s.dy - dyb).abs()) {
                    beside += 1;
                }
            }
        }
    }
    if opposite {
        SceneKind::BothSides
    } else if together > 0 && 2 * beside > together {
        SceneKind::Abreast
    } else {
        SceneKind::InLine
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::event::Sample;

    fn track(trip: i64, obstacle: i64, start: i64, end: i64) -> CyclistEvent {
        CyclistEvent {
            device: 1,
            trip,
            obstacle_id: obstacle,
            start_time_cs: start,
            end_time_cs: end,
            samples: Vec::new(),
            dropped_by: None,
        }
    }

    const RULE: SceneRule = SceneRule { gap: 1.0, window: 30.0, max_cyclists: 3 };

    #[test]
    fn overlapping_tracks_of_a_trip_make_one_scene() {
        let events = [track(1, 5, 0, 500), track(1, 6, 200, 900), track(2, 7, 300, 600), track(1, 8, 2000, 2300)];
        // Trip 1's first two overlap; trip 2's track overlaps in time but is another trip;
        // trip 1's last starts 11 s after the scene's last detection.
        assert_eq!(group(&events, &RULE), vec![vec![0, 1], vec![3], vec![2]]);
        // Within the gap: 0.8 s after the last detection joins, 1.2 s does not.
        let events = [track(1, 5, 0, 500), track(1, 6, 580, 700), track(1, 7, 820, 900)];
        assert_eq!(group(&events, &RULE), vec![vec![0, 1], vec![2]]);
        // Gap 0: only overlaps.
        let touching = SceneRule { gap: 0.0, ..RULE };
        assert_eq!(
            group(&[track(1, 5, 0, 500), track(1, 6, 500, 600), track(1, 7, 601, 700)], &touching),
            vec![vec![0, 1], vec![2]]
        );
    }

    #[test]
    fn chained_overlaps_are_bounded_by_the_window_and_the_count() {
        // Ten tracks, each overlapping the next, 5 s apart and 8 s long: one chain.
        let chain: Vec<CyclistEvent> = (0..10).map(|k| track(1, k, 500 * k, 500 * k + 800)).collect();
        let by_count = group(&chain, &RULE);
        assert!(by_count.iter().all(|s| s.len() <= 3), "{by_count:?}");
        assert_eq!(by_count.iter().map(Vec::len).sum::<usize>(), 10);
        let by_window = group(&chain, &SceneRule { window: 15.0, max_cyclists: 64, ..RULE });
        for scene in &by_window {
            let first = chain[scene[0]].start_time_cs;
            let last = scene.iter().map(|&i| chain[i].end_time_cs).max().unwrap();
            assert!(last - first <= 1500, "{scene:?}");
        }
        assert_eq!(by_window, vec![vec![0, 1], vec![2, 3], vec![4, 5], vec![6, 7], vec![8, 9]]);
        // Every track in one scene, in any input order.
        let mut reversed = chain.clone();
        reversed.reverse();
        let again: Vec<Vec<i64>> =
            group(&reversed, &RULE).iter().map(|s| s.iter().map(|&i| reversed[i].obstacle_id).collect()).collect();
        let first: Vec<Vec<i64>> = by_count.iter().map(|s| s.iter().map(|&i| chain[i].obstacle_id).collect()).collect();
        assert_eq!(again, first);
    }

    fn riding(obstacle: i64, dx: f64, dy: f64, ground_speed: f64) -> CyclistEvent {
        let host = 10.0;
        let samples = (0..30)
            .map(|n| Sample {
                t: f64::from(n) / 10.0,
                dx: dx - f64::from(n) * 0.1 * (host - ground_speed),
                dv: ground_speed - host,
                dy,
                cyclist_accel: 0.0,
                host_speed: host,
                host_accel: 0.0,
                lane_left: None,
                lane_right: None,
                host_x: 0.0,
                host_y: 0.0,
            })
            .collect();
        CyclistEvent { samples, end_time_cs: 290, ..track(1, obstacle, 0, 0) }
    }

    #[test]
    fn kinds_from_the_samples() {
        let lead = riding(1, 20.0, 1.0, 5.0);
        assert_eq!(classify(&[&lead]), SceneKind::Single);
        assert_eq!(classify(&[&lead, &riding(2, 26.0, 1.1, 5.0)]), SceneKind::InLine);
        assert_eq!(classify(&[&lead, &riding(2, 20.5, 2.0, 5.0)]), SceneKind::Abreast);
        assert_eq!(classify(&[&lead, &riding(2, 24.0, -1.5, 5.0)]), SceneKind::BothSides);
        // Abreast across the vehicle's centre line is still abreast.
        assert_eq!(classify(&[&riding(1, 20.0, 0.6, 5.0), &riding(2, 20.3, -0.6, 5.0)]), SceneKind::Abreast);
        assert_eq!(classify(&[&lead, &riding(2, 40.0, 3.5, -5.0)]), SceneKind::Oncoming);
        for kind in SceneKind::ALL {
            assert_eq!(SceneKind::parse(kind.as_str()), Some(kind));
        }
    }
}
