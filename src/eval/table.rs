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

/// A paired difference `a - b` of Table I's statistics, over the events both ran.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Difference {
    /// The first policy.
    pub a: EvalPolicy,
    /// The one subtracted.
    pub b: EvalPolicy,
    /// Safety factor difference [m].
    pub safety_factor: Interval,
    /// Unsafe-state share difference [percentage points].
    pub unsafe_percent: Interval,
    /// Time difference [s].
    pub time_s: Interval,
}

/// The differences reported: each change the paper (and this project) argues for.
pub const PAIRS: [(EvalPolicy, EvalPolicy); 4] = [
    (EvalPolicy::Fisac19, EvalPolicy::Human),
    (EvalPolicy::Ours, EvalPolicy::Human),
    (EvalPolicy::Ours, EvalPolicy::Fisac19),
    (EvalPolicy::OursFiltered, EvalPolicy::Ours),
];

/// Table I and the paired differences.
#[derive(Clone, Debug, PartialEq)]
pub struct Tables {
    /// Table I.
    pub rows: Vec<TableRow>,
    /// The differences of [`PAIRS`] (those whose policies both ran).
    pub differences: Vec<Difference>,
}

fn interval(estimate: f64, samples: &mut [f64]) -> Interval {
    samples.sort_by(f64::total_cmp);
    Interval { estimate, lo: percentile(samples, 0.025), hi: percentile(samples, 0.975) }
}

/// Table I of `rows` with `resamples` bootstrap resamples drawn from `seed`, and the paired
/// differences (each resample's events are the same for every policy, so a difference's
/// interval is that of the difference, not of two independent estimates).
pub fn bootstrap_table(rows: &[EventRow], resamples: usize, seed: u64) -> Tables {
    let mut events: Vec<i64> = rows.iter().map(|r| r.event_id).collect();
    events.sort_unstable();
    events.dedup();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let draws: Vec<Vec<usize>> =
        (0..resamples).map(|_| (0..events.len()).map(|_| rng.random_range(0..events.len())).collect()).collect();
    // Per policy: its row per event, the estimates and the statistics of every resample.
    let mut per_policy = Vec::new();
    for policy in EvalPolicy::ALL {
        let by_event: Vec<Option<&EventRow>> =
            events.iter().map(|id| rows.iter().find(|r| r.policy == policy && r.event_id == *id)).collect();
        let present: Vec<&EventRow> = by_event.iter().flatten().copied().collect();
        if present.is_empty() {
            continue;
        }
        let samples: Vec<[f64; 5]> = draws
            .iter()
            .map(|draw| statistics(&draw.iter().filter_map(|&i| by_event[i]).collect::<Vec<_>>()))
            .collect();
        per_policy.push((
            policy,
            present,
            statistics(&rows.iter().filter(|r| r.policy == policy).collect::<Vec<_>>()),
            samples,
        ));
    }
    let mut table = Vec::new();
    for (policy, present, estimate, samples) in &per_policy {
        let column = |k: usize| interval(estimate[k], &mut samples.iter().map(|s| s[k]).collect::<Vec<_>>());
        let steps: usize = present.iter().map(|r| r.steps).sum();
        table.push(TableRow {
            policy: *policy,
            events: present.len(),
            safety_factor: column(0),
            unsafe_percent: column(1),
            time_s: column(2),
            collisions: column(3),
            goal_reached: column(4),
            filter_interventions: present.iter().map(|r| r.filter_interventions).sum(),
            outside_percent: 100.0 * present.iter().map(|r| r.outside_steps).sum::<usize>() as f64
                / steps.max(1) as f64,
        });
    }
    let find = |p: EvalPolicy| per_policy.iter().find(|x| x.0 == p);
    let mut differences = Vec::new();
    for (a, b) in PAIRS {
        let (Some(pa), Some(pb)) = (find(a), find(b)) else { continue };
        let column = |k: usize| {
            let mut d: Vec<f64> = pa.3.iter().zip(&pb.3).map(|(x, y)| x[k] - y[k]).collect();
            interval(pa.2[k] - pb.2[k], &mut d)
        };
        differences.push(Difference { a, b, safety_factor: column(0), unsafe_percent: column(1), time_s: column(2) });
    }
    Tables { rows: table, differences }
}

/// Table I and the paired differences as Markdown, saying which value function scored them.
pub fn markdown_table(tables: &Tables, scored_by: ValueFunctionName, resamples: usize) -> String {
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
    for r in &tables.rows {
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
    if !tables.differences.is_empty() {
        out.push_str("\nPaired differences (same resamples; an interval that excludes 0 is a difference these events support):\n\n");
        out.push_str("| difference | safety factor [m] | unsafe states [points] | time [s] |\n");
        out.push_str("|---|---:|---:|---:|\n");
        for d in &tables.differences {
            out.push_str(&format!(
                "| {} - {} | {} | {} | {} |\n",
                d.a.as_str(),
                d.b.as_str(),
                fmt(&d.safety_factor, 2),
                fmt(&d.unsafe_percent, 1),
                fmt(&d.time_s, 0)
            ));
        }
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
        let tables = bootstrap_table(&rows, 500, 3);
        let t = &tables.rows;
        assert_eq!(t.len(), 2);
        let human = &t[0];
        // Mean of (i mod 5) over 40 events is 2; unsafe 39 of 400 states (i mod 3 summed).
        assert!((human.safety_factor.estimate - 2.0).abs() < 1e-12);
        let unsafe_steps: usize = (0..40).map(|i| i % 3).sum();
        assert!((human.unsafe_percent.estimate - 100.0 * unsafe_steps as f64 / 400.0).abs() < 1e-12);
        assert_eq!(human.time_s.estimate, 160.0);
        for r in t {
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
        // ours is constant (1), so each resample's difference is 1 minus the human's mean: the
        // difference's interval is the human's, mirrored.
        let d = &tables.differences;
        assert_eq!(d.len(), 1, "only ours - human has both rows");
        assert_eq!((d[0].a, d[0].b), (EvalPolicy::Ours, EvalPolicy::Human));
        assert!((d[0].safety_factor.estimate + 1.0).abs() < 1e-12);
        assert!((d[0].safety_factor.lo - (1.0 - human.safety_factor.hi)).abs() < 1e-9);
        assert!((d[0].safety_factor.hi - (1.0 - human.safety_factor.lo)).abs() < 1e-9);
        let md = markdown_table(&tables, ValueFunctionName::Comfort, 500);
        assert!(md.contains("V_comfort") && md.contains("| human | 40 |") && md.contains("| ours - human |"), "{md}");
    }
}
