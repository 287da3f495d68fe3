//! Table I from per-event rows, with 95 % percentile-bootstrap confidence intervals: events
//! are resampled with replacement (the same resample for every policy, so that rows stay
//! comparable) and each statistic is recomputed on every resample.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{EvalPolicy, EventRow};
use crate::config::ValueFunctionName;

/// An estimate with its 95 % confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Interval {
    /// On the events as they are.
    pub estimate: f64,
    /// 2.5th percentile of the bootstrap distribution.
    pub lo: f64,
    /// 97.5th percentile.
    pub hi: f64,
}

/// One row of Table I.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TableRow {
    /// The policy.
    pub policy: EvalPolicy,
    /// Events in the row.
    pub events: usize,
    /// Mean over trajectories of the mean value along them [m] (higher is safer).
    pub safety_factor: Interval,
    /// States with `V <= 0` over all states [%].
    pub unsafe_percent: Interval,
    /// Sum over trajectories of the time to the goal [s].
    pub time_s: Interval,
    /// States within the collision disc.
    pub collisions: Interval,
    /// Fraction of events reaching the goal.
    pub goal_reached: Interval,
    /// Safety-filter interventions (steps), in all.
    pub filter_interventions: usize,
    /// States off the grid (scored at the nearest grid point) [%].
    pub outside_percent: f64,
}

/// The statistics of Table I on one sample of rows: safety factor, unsafe %, time, collisions,
/// goal rate.
fn statistics(rows: &[&EventRow]) -> [f64; 5] {
    let n = rows.len().max(1) as f64;
    let steps: usize = rows.iter().map(|r| r.steps).sum();
    [
        rows.iter().map(|r| r.safety_factor).sum::<f64>() / n,
        100.0 * rows.iter().map(|r| r.unsafe_steps).sum::<usize>() as f64 / steps.max(1) as f64,
        rows.iter().map(|r| r.time_counted_s).sum(),
        rows.iter().map(|r| r.collisions).sum::<usize>() as f64,
        rows.iter().filter(|r| r.goal_reached).count() as f64 / n,
    ]
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos - pos.floor());
    let j = (i + 1).min(sorted.len() - 1);
    sorted[i] + f * (sorted[j] - sorted[i])
}

/// Table I of `rows` with `resamples` bootstrap resamples drawn from `seed`.
pub fn bootstrap_table(rows: &[EventRow], resamples: usize, seed: u64) -> Vec<TableRow> {
    let mut events: Vec<i64> = rows.iter().map(|r| r.event_id).collect();
    events.sort_unstable();
    events.dedup();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let draws: Vec<Vec<usize>> =
        (0..resamples).map(|_| (0..events.len()).map(|_| rng.random_range(0..events.len())).collect()).collect();
    let mut table = Vec::new();
    for policy in EvalPolicy::ALL {
        // The policy's row per event (index into `events`).
        let by_event: Vec<Option<&EventRow>> =
            events.iter().map(|id| rows.iter().find(|r| r.policy == policy && r.event_id == *id)).collect();
        let present: Vec<&EventRow> = by_event.iter().flatten().copied().collect();
        if present.is_empty() {
            continue;
        }
        let estimate = statistics(&present);
        let mut samples: [Vec<f64>; 5] = Default::default();
        for draw in &draws {
            let sample: Vec<&EventRow> = draw.iter().filter_map(|&i| by_event[i]).collect();
            for (k, v) in statistics(&sample).into_iter().enumerate() {
                samples[k].push(v);
            }
        }
        let interval = |k: usize| {
            let mut s = samples[k].clone();
            s.sort_by(f64::total_cmp);
            Interval { estimate: estimate[k], lo: percentile(&s, 0.025), hi: percentile(&s, 0.975) }
        };
        let steps: usize = present.iter().map(|r| r.steps).sum();
        table.push(TableRow {
            policy,
            events: present.len(),
            safety_factor: interval(0),
            unsafe_percent: interval(1),
            time_s: interval(2),
            collisions: interval(3),
            goal_reached: interval(4),
            filter_interventions: present.iter().map(|r| r.filter_interventions).sum(),
            outside_percent: 100.0 * present.iter().map(|r| r.outside_steps).sum::<usize>() as f64
                / steps.max(1) as f64,
        });
    }
    table
}

/// Table I as Markdown, saying which value function scored it.
pub fn markdown_table(table: &[TableRow], scored_by: ValueFunctionName, resamples: usize) -> String {
    let fmt =
        |i: &Interval, digits: usize| format!("{:.*} [{:.*}, {:.*}]", digits, i.estimate, digits, i.lo, digits, i.hi);
    let mut out = String::new();
    out.push_str(&format!(
        "Scored by V_{} for every row; 95 % bootstrap confidence intervals over events ({} resamples).\n\n",
        scored_by.as_str(),
        resamples
    ));
    out.push_str("| policy | events | safety factor [m] | unsafe states [%] | time [s] | collisions | goal reached | filter interventions | off grid [%] |\n");
    out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in table {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |\n",
            r.policy.as_str(),
            r.events,
            fmt(&r.safety_factor, 2),
            fmt(&r.unsafe_percent, 1),
            fmt(&r.time_s, 0),
            fmt(&r.collisions, 0),
            fmt(&r.goal_reached, 2),
            if r.policy == EvalPolicy::OursFiltered { r.filter_interventions.to_string() } else { "-".into() },
            r.outside_percent
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::Ending;

    fn row(event_id: i64, policy: EvalPolicy, safety: f64, unsafe_steps: usize, goal: bool) -> EventRow {
        EventRow {
            event_id,
            policy,
            safety_factor: safety,
            unsafe_steps,
            steps: 10,
            time_to_goal_s: goal.then_some(4.0),
            time_counted_s: if goal { 4.0 } else { 20.0 },
            collisions: 0,
            goal_reached: goal,
            ending: if goal { Ending::Goal } else { Ending::TimeLimit },
            filter_interventions: 0,
            outside_steps: 0,
            trajectory: Vec::new(),
        }
    }

    #[test]
    fn estimates_are_the_definitions_and_intervals_contain_them() {
        let rows: Vec<EventRow> = (0..40)
            .flat_map(|i| {
                [
                    row(i, EvalPolicy::Human, f64::from(i as i32 % 5), (i % 3) as usize, true),
                    row(i, EvalPolicy::Ours, 1.0, 0, i % 4 != 0),
                ]
            })
            .collect();
        let t = bootstrap_table(&rows, 500, 3);
        assert_eq!(t.len(), 2);
        let human = &t[0];
        // Mean of (i mod 5) over 40 events is 2; unsafe 39 of 400 states (i mod 3 summed).
        assert!((human.safety_factor.estimate - 2.0).abs() < 1e-12);
        let unsafe_steps: usize = (0..40).map(|i| i % 3).sum();
        assert!((human.unsafe_percent.estimate - 100.0 * unsafe_steps as f64 / 400.0).abs() < 1e-12);
        assert_eq!(human.time_s.estimate, 160.0);
        for r in &t {
            for i in [r.safety_factor, r.unsafe_percent, r.time_s, r.goal_reached] {
                assert!(i.lo <= i.estimate && i.estimate <= i.hi, "{i:?}");
            }
        }
        // A constant has a zero-width interval; a varying one does not.
        assert_eq!((t[1].safety_factor.lo, t[1].safety_factor.hi), (1.0, 1.0));
        assert!(human.safety_factor.hi - human.safety_factor.lo > 0.1);
        assert!((t[1].goal_reached.estimate - 0.75).abs() < 1e-12);
        // The goal-rate interval of 30/40 is about +-0.13 (binomial standard error 0.068).
        let width = t[1].goal_reached.hi - t[1].goal_reached.lo;
        assert!((0.18..0.36).contains(&width), "{width}");
        let md = markdown_table(&t, ValueFunctionName::Comfort, 500);
        assert!(md.contains("V_comfort") && md.contains("| human | 40 |"), "{md}");
    }
}
