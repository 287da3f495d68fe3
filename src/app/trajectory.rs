//! Checking a planned trajectory: the value along it, its minimum, the first time it enters
//! the unsafe set, and where the one-step HJ safety filter would have stepped in (it replaces
//! an action whose next state has `V <= margin`; the default filter also looks ahead with its
//! backup, docs/model.md section 5, and may step in earlier), and the shortest time to unsafe
//! along it: what a planner asks before it commits.

use crate::reach::{Encounter, StateError, TimeToUnsafe, TimedQuery, ValueFunction};

/// A moment of the trajectory.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Moment {
    /// Index of the state.
    pub index: usize,
    /// Its time from the first state [s].
    pub t: f64,
}

/// What the check found.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryCheck {
    /// The query at each state, in order (at the full horizon, with its time to unsafe).
    pub queries: Vec<TimedQuery>,
    /// The smallest value and where.
    pub minimum: (f64, Moment),
    /// The first state with `V <= 0`, if any.
    pub first_unsafe: Option<Moment>,
    /// The shortest time to unsafe along the trajectory [s] and where (the first such
    /// state); `None` when every state stays safe for the whole horizon.
    pub min_time_to_unsafe: Option<(f64, Moment)>,
    /// The steps whose next state has `V <= margin`: the one-step filter would have replaced
    /// the action taken at each (by the moment the action starts).
    pub filter_steps: Vec<Moment>,
}

/// Checks `states` (a planned trajectory sampled every `dt` seconds) against `value`; the
/// first state it cannot value, with why (the caller checks inputs first).
pub fn check_trajectory(
    value: &ValueFunction,
    states: &[Encounter],
    dt: f64,
    margin: f64,
) -> Result<TrajectoryCheck, (usize, StateError)> {
    let queries: Vec<TimedQuery> = states
        .iter()
        .enumerate()
        .map(|(k, s)| value.query_timed(s, None).map(|q| q.expect("at its own horizon")).map_err(|e| (k, e)))
        .collect::<Result<_, _>>()?;
    let moment = |index: usize| Moment { index, t: index as f64 * dt };
    let (k, min) = queries
        .iter()
        .enumerate()
        .map(|(k, q)| (k, q.query.value))
        .fold((0, f64::INFINITY), |best, (k, v)| if v < best.1 { (k, v) } else { best });
    let first_unsafe = queries.iter().position(|q| q.query.unsafe_).map(moment);
    let min_time_to_unsafe = queries
        .iter()
        .enumerate()
        .filter_map(|(k, q)| q.time_to_unsafe.and_then(TimeToUnsafe::seconds).map(|t| (k, t)))
        .fold(None, |best: Option<(usize, f64)>, (k, t)| if best.is_none_or(|b| t < b.1) { Some((k, t)) } else { best })
        .map(|(k, t)| (t, moment(k)));
    let filter_steps =
        (1..queries.len()).filter(|&k| queries[k].query.value <= margin).map(|k| moment(k - 1)).collect();
    Ok(TrajectoryCheck { minimum: (min, moment(k)), first_unsafe, min_time_to_unsafe, filter_steps, queries })
}
