//! Table I from per-event rows, under one yardstick (the value function that scores the
//! rows), with 95 % percentile-bootstrap intervals that cover both the events and the
//! training seeds.
//!
//! A learned policy's statistic is the mean over its training runs (seeds) of the statistic
//! of each run on the events. Every bootstrap resample draws the events with replacement
//! (the same draw for every policy, so that rows and differences stay paired by event) and,
//! for each learned policy, its seeds with replacement (a filtered row shares the draw of
//! its policy: the same networks with and without the filter). The human driver has no
//! seeds. A filtered row counts only the rows its filter ran with this table's yardstick.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{EvalPolicy, EventRow};
use crate::reach::ValueFunctionName;

/// An estimate with its 95 % confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Estimate {
    /// On the events (and seeds) as they are.
    pub estimate: f64,
    /// 2.5th percentile of the bootstrap distribution.
    pub lo: f64,
    /// 97.5th percentile.
    pub hi: f64,
}

impl Estimate {
    /// Whether the interval excludes zero.
    pub fn excludes_zero(&self) -> bool {
        self.lo > 0.0 || self.hi < 0.0
    }
}

/// One row of Table I.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TableRow {
    /// The policy.
    pub policy: EvalPolicy,
    /// For a per-seed row, the seed; for a policy's row, none.
    pub seed: Option<u64>,
    /// Training runs in the row (0 for the human driver).
    pub seeds: usize,
    /// Events in the row.
    pub events: usize,
    /// Mean over trajectories of the mean value along them [m] (higher is safer).
    pub safety_factor: Estimate,
    /// Mean over trajectories of the mean of `min(V, 0)` along them [m] (0 is best).
    pub shortfall: Estimate,
    /// States with `V <= 0` over all states [%].
    pub unsafe_percent: Estimate,
    /// States whose time to unsafe is under 1 s over all states [%]; none for runs stored
    /// before it was measured.
    #[serde(default)]
    pub urgent_percent: Option<Estimate>,
    /// Sum over trajectories of the time to the goal [s].
    pub time_s: Estimate,
    /// States within the collision disc.
    pub collisions: Estimate,
    /// Fraction of events reaching the goal.
    pub goal_reached: Estimate,
    /// Passes closer than `evaluation.close_pass` over all passes of all runs [%]; none
    /// without a pass.
    pub close_pass_percent: Option<Estimate>,
    /// Trajectories with a pass (the vehicle alongside the cyclist), per run.
    pub passes: f64,
    /// Safety-filter interventions (steps), per run (divide by `events` for per event).
    pub filter_interventions: f64,
    /// States off the grid (valued by extrapolation) [%].
    pub outside_percent: f64,
}

/// A paired difference `a - b` of Table I's statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Difference {
    /// The first policy.
    pub a: EvalPolicy,
    /// The one subtracted.
    pub b: EvalPolicy,
    /// Safety factor difference [m].
    pub safety_factor: Estimate,
    /// Shortfall difference [m].
    pub shortfall: Estimate,
    /// Unsafe-state share difference [percentage points].
    pub unsafe_percent: Estimate,
    /// Difference of the share of states with time to unsafe under 1 s [percentage points].
    #[serde(default)]
    pub urgent_percent: Option<Estimate>,
    /// Time difference [s].
    pub time_s: Estimate,
    /// Close-pass share difference [percentage points]; none when a side has no pass.
    pub close_pass_percent: Option<Estimate>,
}

/// The differences reported: each change the paper (and this project) argues for; a user's
/// policy is also compared with `human`, `fisac19` and `ours` ([`pairs`]).
pub const PAIRS: [(EvalPolicy, EvalPolicy); 7] = [
    (EvalPolicy::Ours, EvalPolicy::Fisac19),
    (EvalPolicy::Fisac19Filtered, EvalPolicy::Fisac19),
    (EvalPolicy::OursFiltered, EvalPolicy::Ours),
    (EvalPolicy::Fisac19, EvalPolicy::Human),
    (EvalPolicy::Ours, EvalPolicy::Human),
    (EvalPolicy::Fisac19Filtered, EvalPolicy::Human),
    (EvalPolicy::OursFiltered, EvalPolicy::Human),
];

/// The differences of a table of `policies`: [`PAIRS`], then each user's policy minus
/// `human`, `fisac19` and `ours`.
pub fn pairs(policies: &[EvalPolicy]) -> Vec<(EvalPolicy, EvalPolicy)> {
    let mut out = PAIRS.to_vec();
    for &p in policies.iter().filter(|p| matches!(p, EvalPolicy::Custom(_))) {
        out.extend([EvalPolicy::Human, EvalPolicy::Fisac19, EvalPolicy::Ours].map(|b| (p, b)));
    }
    out
}

/// Table I under one yardstick: the policies' rows over all seeds, the per-seed rows and the
/// paired differences.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Tables {
    /// The value function that scored every row.
    pub scored_by: ValueFunctionName,
    /// One row per policy, over all its seeds.
    pub rows: Vec<TableRow>,
    /// One row per learned policy and seed (intervals over events only).
    pub per_seed: Vec<TableRow>,
    /// The differences of [`pairs`] (those whose policies both ran).
    pub differences: Vec<Difference>,
}

/// How the tables are made.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableSettings {
    /// Bootstrap resamples.
    pub resamples: usize,
    /// Seed of the resampling.
    pub seed: u64,
    /// A pass closer than this clearance is a close pass [m].
    pub close_pass: f64,
    /// Alongside: `dx` in `[lo, hi]` [m] (for the table's caption).
    pub alongside: (f64, f64),
}

/// Statistics of one sample of rows: safety factor, shortfall, unsafe %, time, collisions,
/// goal rate, close-pass %, urgent % (time to unsafe under 1 s).
const STATS: usize = 8;

/// The sums one row contributes, from which every statistic of a sample follows.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    trajectories: f64,
    safety: f64,
    shortfall: f64,
    unsafe_steps: f64,
    urgent_steps: f64,
    steps: f64,
    time: f64,
    collisions: f64,
    goals: f64,
    passes: f64,
    close: f64,
}

impl Sums {
    fn of(r: &EventRow, scored_by: ValueFunctionName, close_pass: f64) -> Self {
        let score = r.score(scored_by);
        Self {
            trajectories: 1.0,
            safety: score.map_or(f64::NAN, |s| s.safety_factor),
            shortfall: score.and_then(|s| s.shortfall).unwrap_or(f64::NAN),
            unsafe_steps: score.map_or(f64::NAN, |s| s.unsafe_steps as f64),
            urgent_steps: score.and_then(|s| s.urgent_steps).map_or(f64::NAN, |n| n as f64),
            steps: r.steps as f64,
            time: r.time_counted_s,
            collisions: r.collisions as f64,
            goals: f64::from(u8::from(r.goal_reached)),
            passes: f64::from(u8::from(r.pass.is_some())),
            close: f64::from(u8::from(r.pass.is_some_and(|p| p.clearance < close_pass))),
        }
    }

    fn add(&mut self, o: &Sums) {
        self.trajectories += o.trajectories;
        self.safety += o.safety;
        self.shortfall += o.shortfall;
        self.unsafe_steps += o.unsafe_steps;
        self.urgent_steps += o.urgent_steps;
        self.steps += o.steps;
        self.time += o.time;
        self.collisions += o.collisions;
        self.goals += o.goals;
        self.passes += o.passes;
        self.close += o.close;
    }

    fn statistics(&self) -> [f64; STATS] {
        let n = self.trajectories.max(1.0);
        [
            self.safety / n,
            self.shortfall / n,
            100.0 * self.unsafe_steps / self.steps.max(1.0),
            self.time,
            self.collisions,
            self.goals / n,
            if self.passes > 0.0 { 100.0 * self.close / self.passes } else { f64::NAN },
            100.0 * self.urgent_steps / self.steps.max(1.0),
        ]
    }
}

/// A learned policy's (or the human's) rows, indexed by run and event.
struct PolicyRows {
    policy: EvalPolicy,
    /// Seeds, in order; `[None]` for the human driver.
    seeds: Vec<Option<u64>>,
    /// `sums[run][event]`, `None` where the run has no row for the event.
    sums: Vec<Vec<Option<Sums>>>,
    rows: Vec<Vec<Option<usize>>>,
}

impl PolicyRows {
    /// The statistics of the runs `runs` (with repetition) on the events `events`: the mean
    /// over runs of each run's statistics, except the close-pass share, which pools the passes
    /// of every run (a run without a pass on these events would leave its share undefined).
    fn statistics(&self, runs: &[usize], events: &[usize]) -> [f64; STATS] {
        let mut mean = [0.0; STATS];
        let (mut passes, mut close) = (0.0, 0.0);
        for &k in runs {
            let mut total = Sums::default();
            for &e in events {
                if let Some(s) = &self.sums[k][e] {
                    total.add(s);
                }
            }
            for (m, v) in mean.iter_mut().zip(total.statistics()) {
                *m += v / runs.len() as f64;
            }
            passes += total.passes;
            close += total.close;
        }
        mean[6] = if passes > 0.0 { 100.0 * close / passes } else { f64::NAN };
        mean
    }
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

fn interval(estimate: f64, samples: impl Iterator<Item = f64>) -> Estimate {
    let mut s: Vec<f64> = samples.filter(|v| v.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    Estimate { estimate, lo: percentile(&s, 0.025), hi: percentile(&s, 0.975) }
}

/// Each policy's rows of the table scored by `scored_by`: its runs (seeds) and, per run, the
/// row of each of `events` (sorted ids) with its sums.
fn policy_rows(
    rows: &[EventRow],
    events: &[i64],
    scored_by: ValueFunctionName,
    settings: &TableSettings,
) -> Vec<PolicyRows> {
    // A filtered row of this table: filtered by its yardstick (runs stored before the filter
    // had a yardstick of its own have none, and belong to every table).
    let belongs = |r: &EventRow, policy: EvalPolicy| r.policy == policy && r.filtered_by.is_none_or(|f| f == scored_by);
    let mut per_policy: Vec<PolicyRows> = Vec::new();
    for policy in EvalPolicy::present_in(rows) {
        let mut seeds: Vec<Option<u64>> = rows.iter().filter(|r| belongs(r, policy)).map(|r| r.seed).collect();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.is_empty() {
            continue;
        }
        let index = |seed: Option<u64>| -> Vec<Option<usize>> {
            events
                .iter()
                .map(|id| rows.iter().position(|r| belongs(r, policy) && r.seed == seed && r.event_id == *id))
                .collect()
        };
        let idx: Vec<Vec<Option<usize>>> = seeds.iter().map(|&s| index(s)).collect();
        let sums = idx
            .iter()
            .map(|run| run.iter().map(|i| i.map(|i| Sums::of(&rows[i], scored_by, settings.close_pass))).collect())
            .collect();
        per_policy.push(PolicyRows { policy, seeds, sums, rows: idx });
    }
    per_policy
}

/// One bootstrap resample: the events, and each policy's runs.
struct Draw {
    events: Vec<usize>,
    runs: Vec<Vec<usize>>,
}

/// `settings.resamples` draws of `n_events` events and of each policy's runs, from
/// `settings.seed`; a filtered row shares its policy's draw.
fn resample(per_policy: &[PolicyRows], n_events: usize, settings: &TableSettings) -> Vec<Draw> {
    let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
    (0..settings.resamples)
        .map(|_| {
            let events = (0..n_events).map(|_| rng.random_range(0..n_events)).collect();
            let mut runs: Vec<Vec<usize>> = Vec::new();
            for (k, p) in per_policy.iter().enumerate() {
                let shared = p
                    .policy
                    .is_filtered()
                    .then(|| per_policy.iter().position(|q| q.policy == p.policy.unfiltered()))
                    .flatten()
                    .filter(|&o| o < k && per_policy[o].seeds == p.seeds);
                let draw = match shared {
                    Some(o) => runs[o].clone(),
                    // A user's policy has one run: nothing to draw, and drawing nothing keeps
                    // the other rows' intervals what they are without it.
                    None if matches!(p.policy, EvalPolicy::Custom(_)) => vec![0; p.seeds.len()],
                    None => (0..p.seeds.len()).map(|_| rng.random_range(0..p.seeds.len())).collect(),
                };
                runs.push(draw);
            }
            Draw { events, runs }
        })
        .collect()
}

/// Table I of `rows` scored by `scored_by`, with bootstrap intervals over events and seeds.
pub fn bootstrap_table(rows: &[EventRow], scored_by: ValueFunctionName, settings: &TableSettings) -> Tables {
    let mut events: Vec<i64> = rows.iter().map(|r| r.event_id).collect();
    events.sort_unstable();
    events.dedup();
    let per_policy = policy_rows(rows, &events, scored_by, settings);
    let all_events: Vec<usize> = (0..events.len()).collect();
    let draws = resample(&per_policy, events.len(), settings);
    let samples: Vec<Vec<[f64; STATS]>> = per_policy
        .iter()
        .enumerate()
        .map(|(k, p)| draws.iter().map(|d| p.statistics(&d.runs[k], &d.events)).collect())
        .collect();
    let make_row = |p: &PolicyRows, runs: &[usize], estimate: [f64; STATS], samples: &[[f64; STATS]]| {
        let column = |j: usize| interval(estimate[j], samples.iter().map(|s| s[j]));
        let present: Vec<&EventRow> =
            runs.iter().flat_map(|&k| p.rows[k].iter().flatten().map(|&i| &rows[i])).collect();
        let per_run = runs.len().max(1) as f64;
        let steps: usize = present.iter().map(|r| r.steps).sum();
        let outside: usize = present.iter().filter_map(|r| r.score(scored_by)).map(|s| s.outside_steps).sum();
        TableRow {
            policy: p.policy,
            seed: None,
            seeds: p.seeds.iter().flatten().count(),
            events: p.rows[runs[0]].iter().flatten().count(),
            safety_factor: column(0),
            shortfall: column(1),
            unsafe_percent: column(2),
            urgent_percent: Some(column(7)).filter(|i| i.estimate.is_finite()),
            time_s: column(3),
            collisions: column(4),
            goal_reached: column(5),
            close_pass_percent: Some(column(6)).filter(|i| i.estimate.is_finite()),
            passes: present.iter().filter(|r| r.pass.is_some()).count() as f64 / per_run,
            filter_interventions: present.iter().map(|r| r.filter_interventions).sum::<usize>() as f64 / per_run,
            outside_percent: 100.0 * outside as f64 / steps.max(1) as f64,
        }
    };
    let mut table = Vec::new();
    let mut per_seed = Vec::new();
    for (k, p) in per_policy.iter().enumerate() {
        let runs: Vec<usize> = (0..p.seeds.len()).collect();
        table.push(make_row(p, &runs, p.statistics(&runs, &all_events), &samples[k]));
        if p.seeds.iter().all(Option::is_some) {
            for run in 0..p.seeds.len() {
                let only = [run];
                let s: Vec<[f64; STATS]> = draws.iter().map(|d| p.statistics(&only, &d.events)).collect();
                let mut r = make_row(p, &only, p.statistics(&only, &all_events), &s);
                r.seed = p.seeds[run];
                r.seeds = 1;
                per_seed.push(r);
            }
        }
    }
    let find = |policy: EvalPolicy| per_policy.iter().position(|p| p.policy == policy);
    let mut differences = Vec::new();
    let policies: Vec<EvalPolicy> = per_policy.iter().map(|p| p.policy).collect();
    for (a, b) in pairs(&policies) {
        let (Some(ia), Some(ib)) = (find(a), find(b)) else { continue };
        let column = |j: usize| {
            interval(
                table[ia].column(j) - table[ib].column(j),
                samples[ia].iter().zip(&samples[ib]).map(|(x, y)| x[j] - y[j]),
            )
        };
        differences.push(Difference {
            a,
            b,
            safety_factor: column(0),
            shortfall: column(1),
            unsafe_percent: column(2),
            urgent_percent: Some(column(7)).filter(|i| i.estimate.is_finite()),
            time_s: column(3),
            close_pass_percent: Some(column(6)).filter(|i| i.estimate.is_finite()),
        });
    }
    Tables { scored_by, rows: table, per_seed, differences }
}

/// No estimate.
const NONE: Estimate = Estimate { estimate: f64::NAN, lo: f64::NAN, hi: f64::NAN };

impl TableRow {
    /// Statistic `j` of [`STATS`]'s order.
    fn column(&self, j: usize) -> f64 {
        [
            self.safety_factor,
            self.shortfall,
            self.unsafe_percent,
            self.time_s,
            self.collisions,
            self.goal_reached,
            self.close_pass_percent.unwrap_or(NONE),
            self.urgent_percent.unwrap_or(NONE),
        ][j]
            .estimate
    }
}

fn fmt(i: &Estimate, digits: usize) -> String {
    if !i.estimate.is_finite() {
        return "-".into();
    }
    format!("{:.*} [{:.*}, {:.*}]", digits, i.estimate, digits, i.lo, digits, i.hi)
}

fn markdown_rows(out: &mut String, rows: &[TableRow], first: &str) {
    out.push_str(&format!(
        "| {first} | seeds | events | safety factor [m] | shortfall [m] | unsafe states [%] | time to unsafe < 1 s [%] | time [s] | collisions | goal reached | close passes [%] of passes | filter interventions per event | off grid [%] |\n"
    ));
    out.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in rows {
        let name = match r.seed {
            Some(s) => format!("{} seed {s}", r.policy.as_str()),
            None => r.policy.as_str().to_owned(),
        };
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |\n",
            r.seeds,
            r.events,
            fmt(&r.safety_factor, 2),
            fmt(&r.shortfall, 3),
            fmt(&r.unsafe_percent, 1),
            fmt(&r.urgent_percent.unwrap_or(NONE), 1),
            fmt(&r.time_s, 0),
            fmt(&r.collisions, 1),
            fmt(&r.goal_reached, 2),
            match &r.close_pass_percent {
                Some(i) => format!("{} of {:.0}", fmt(i, 0), r.passes),
                None => "no pass".into(),
            },
            if r.policy.is_filtered() {
                format!("{:.2}", r.filter_interventions / r.events.max(1) as f64)
            } else {
                "-".into()
            },
            r.outside_percent
        ));
    }
}

/// Table I, its per-seed rows and the paired differences as Markdown, saying which value
/// function scored them.
pub fn markdown_table(tables: &Tables, settings: &TableSettings) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "Scored by V_{}, and the safety filter of the +filter rows decides by V_{} too; learned policies: the mean \
         over their training runs (seeds); 95 % bootstrap intervals over events and seeds ({} resamples); a pass: \
         the vehicle alongside the cyclist (dx in [{}, {}] m), close when the clearance is under {} m edge to \
         edge.\n\n",
        tables.scored_by.as_str(),
        tables.scored_by.as_str(),
        settings.resamples,
        settings.alongside.0,
        settings.alongside.1,
        settings.close_pass
    ));
    markdown_rows(&mut out, &tables.rows, "policy");
    if !tables.per_seed.is_empty() {
        out.push_str("\nPer training run (intervals over events only):\n\n");
        markdown_rows(&mut out, &tables.per_seed, "run");
    }
    if !tables.differences.is_empty() {
        out.push_str(&format!(
            "\nPaired differences scored by V_{} (same resamples; an interval that excludes 0 is a difference these \
             events and seeds support):\n\n",
            tables.scored_by.as_str()
        ));
        out.push_str("| difference | safety factor [m] | shortfall [m] | unsafe states [points] | time to unsafe < 1 s [points] | time [s] | close passes [points] |\n");
        out.push_str("|---|---:|---:|---:|---:|---:|---:|\n");
        for d in &tables.differences {
            out.push_str(&format!(
                "| {} - {} | {} | {} | {} | {} | {} | {} |\n",
                d.a.as_str(),
                d.b.as_str(),
                fmt(&d.safety_factor, 2),
                fmt(&d.shortfall, 3),
                fmt(&d.unsafe_percent, 1),
                fmt(&d.urgent_percent.unwrap_or(NONE), 1),
                fmt(&d.time_s, 0),
                d.close_pass_percent.as_ref().map_or("-".into(), |i| fmt(i, 0))
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{Pass, Score};
    use crate::nav::Ending;

    const BY: ValueFunctionName = ValueFunctionName::Comfort;

    fn settings() -> TableSettings {
        TableSettings { resamples: 1000, seed: 3, close_pass: 1.5, alongside: (-4.5, 0.5) }
    }

    fn row(
        event_id: i64,
        policy: EvalPolicy,
        seed: Option<u64>,
        safety: f64,
        unsafe_steps: usize,
        goal: bool,
    ) -> EventRow {
        EventRow {
            event_id,
            policy,
            seed,
            filtered_by: None,
            scores: vec![Score {
                scored_by: BY,
                safety_factor: safety,
                shortfall: Some(-0.1 * unsafe_steps as f64),
                unsafe_steps,
                // Half of the unsafe states (rounded down) are within 1 s of unsafe.
                urgent_steps: Some(unsafe_steps / 2),
                outside_steps: 0,
            }],
            steps: 10,
            time_to_goal_s: goal.then_some(4.0),
            time_counted_s: if goal { 4.0 } else { 20.0 },
            collisions: 0,
            goal_reached: goal,
            ending: if goal { Ending::Goal } else { Ending::TimeLimit },
            filter_interventions: 0,
            pass: None,
            trajectory: Vec::new(),
        }
    }

    #[test]
    fn estimates_are_the_definitions_and_intervals_contain_them() {
        let rows: Vec<EventRow> = (0..40)
            .flat_map(|i| {
                [
                    row(i, EvalPolicy::Human, None, f64::from(i as i32 % 5), (i % 3) as usize, true),
                    row(i, EvalPolicy::Ours, Some(1), 1.0, 0, i % 4 != 0),
                    row(i, EvalPolicy::Ours, Some(2), 1.0, 0, i % 4 != 0),
                ]
            })
            .collect();
        let tables = bootstrap_table(&rows, BY, &settings());
        let t = &tables.rows;
        assert_eq!(t.len(), 2);
        let human = &t[0];
        assert_eq!((human.seeds, human.events), (0, 40));
        // Mean of (i mod 5) over 40 events is 2; unsafe: (i mod 3) summed over 400 states.
        assert!((human.safety_factor.estimate - 2.0).abs() < 1e-12);
        let unsafe_steps: usize = (0..40).map(|i| i % 3).sum();
        assert!((human.unsafe_percent.estimate - 100.0 * unsafe_steps as f64 / 400.0).abs() < 1e-12);
        assert!((human.shortfall.estimate + 0.1 * unsafe_steps as f64 / 40.0).abs() < 1e-12);
        let urgent_steps: usize = (0..40).map(|i| (i % 3) / 2).sum();
        let urgent = human.urgent_percent.expect("measured");
        assert!((urgent.estimate - 100.0 * urgent_steps as f64 / 400.0).abs() < 1e-12, "{urgent:?}");
        assert!(urgent.lo <= urgent.estimate && urgent.estimate <= urgent.hi && urgent.hi > urgent.lo, "{urgent:?}");
        assert_eq!(human.time_s.estimate, 160.0);
        for r in t {
            for i in [r.safety_factor, r.shortfall, r.unsafe_percent, r.time_s, r.goal_reached] {
                assert!(i.lo <= i.estimate && i.estimate <= i.hi, "{i:?}");
            }
        }
        // A constant has a zero-width interval; a varying one does not.
        assert_eq!((t[1].safety_factor.lo, t[1].safety_factor.hi), (1.0, 1.0));
        assert!(human.safety_factor.hi - human.safety_factor.lo > 0.1);
        assert!((t[1].goal_reached.estimate - 0.75).abs() < 1e-12);
        // The goal-rate interval of 30/40 is about +-0.13 (binomial standard error 0.068);
        // two identical seeds add nothing.
        let width = t[1].goal_reached.hi - t[1].goal_reached.lo;
        assert!((0.18..0.36).contains(&width), "{width}");
        assert_eq!(t[1].seeds, 2);
        assert_eq!(tables.per_seed.len(), 2);
        // ours is constant (1), so each resample's difference is 1 minus the human's mean.
        let d = &tables.differences;
        assert_eq!(d.len(), 1, "only ours - human has both rows");
        assert_eq!((d[0].a, d[0].b), (EvalPolicy::Ours, EvalPolicy::Human));
        assert!((d[0].safety_factor.estimate + 1.0).abs() < 1e-12);
        assert!((d[0].safety_factor.lo - (1.0 - human.safety_factor.hi)).abs() < 1e-9);
        assert!((d[0].safety_factor.hi - (1.0 - human.safety_factor.lo)).abs() < 1e-9);
        let md = markdown_table(&tables, &settings());
        assert!(
            md.contains("V_comfort") && md.contains("| human | 0 | 40 |") && md.contains("| ours - human |"),
            "{md}"
        );
        assert!(md.contains("| ours seed 2 | 1 | 40 |"), "{md}");
    }

    /// Two seeds that differ, each constant over events: resampling events alone sees no
    /// spread; resampling seeds too covers both. With two seeds a resample's mean is 1, 2 or 3
    /// (probabilities 1/4, 1/2, 1/4), so the 95 % interval is [1, 3].
    #[test]
    fn intervals_cover_the_spread_between_seeds() {
        let rows: Vec<EventRow> = (0..30)
            .flat_map(|i| {
                [
                    row(i, EvalPolicy::Ours, Some(1), 1.0, 0, true),
                    row(i, EvalPolicy::Ours, Some(2), 3.0, 0, true),
                    row(i, EvalPolicy::OursFiltered, Some(1), 1.5, 0, true),
                    row(i, EvalPolicy::OursFiltered, Some(2), 3.5, 0, true),
                ]
            })
            .collect();
        let tables = bootstrap_table(&rows, BY, &settings());
        let ours = &tables.rows[0];
        assert_eq!(ours.safety_factor, Estimate { estimate: 2.0, lo: 1.0, hi: 3.0 });
        for per_seed in &tables.per_seed {
            let sf = per_seed.safety_factor;
            assert_eq!(sf.lo, sf.hi, "one seed, constant over events: {per_seed:?}");
        }
        // The filter is paired with the same networks: its difference is exactly 0.5 in every
        // resample, although each row's interval is wide.
        let d = tables.differences.iter().find(|d| d.a == EvalPolicy::OursFiltered).unwrap();
        assert_eq!(d.safety_factor, Estimate { estimate: 0.5, lo: 0.5, hi: 0.5 });
    }

    #[test]
    fn close_passes_are_a_share_of_the_passes() {
        let mut rows: Vec<EventRow> = (0..20).map(|i| row(i, EvalPolicy::Fisac19, Some(1), 1.0, 0, true)).collect();
        for (i, r) in rows.iter_mut().enumerate() {
            // Half the events pass, and of those one in five closer than 1.5 m.
            if i % 2 == 0 {
                r.pass = Some(Pass { clearance: if i % 10 == 0 { 1.0 } else { 2.0 }, speed_difference: 3.0 });
            }
        }
        let t = &bootstrap_table(&rows, BY, &settings()).rows[0];
        assert_eq!(t.passes, 10.0);
        let close = t.close_pass_percent.unwrap();
        assert!((close.estimate - 20.0).abs() < 1e-12, "{t:?}");
        assert!(close.lo < 20.0 && close.hi > 20.0);
        // Without a pass there is no share, and the table survives a JSON round trip.
        let none = &bootstrap_table(&rows[1..2], BY, &settings());
        assert_eq!(none.rows[0].close_pass_percent, None);
        let back: Tables = serde_json::from_str(&serde_json::to_string(none).unwrap()).unwrap();
        assert_eq!(&back, none);
    }
}
