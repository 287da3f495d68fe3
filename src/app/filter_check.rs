//! The safety filter's promise checked on the artifacts (docs/model.md, "The safety
//! filter"): for each value function, how far `V` can fall in one step, and the runs of the
//! filtered AV (over a random policy and over the learned policy rewarded with that value
//! function) against the worst-case cyclist from states across the grid and against the
//! recorded cyclists of the test events. `cyclesafe study filter` prints it; a test keeps it.

use anyhow::{Context, Result};
use serde::Serialize;

use super::Artifacts;
use super::recommend::filter_settings;
use crate::artifact::policy_artifact::best_run;
use crate::config::Config;
use crate::nav::invariance::{
    self, CheckSettings, OneStepDrop, Run, StartSampling, Summary, Underneath, against_events, against_worst_case,
};
use crate::nav::{FilterSettings, NavSettings, PolicyName, QFunction, SafetyFilter, Scenario};
use crate::reach::ValueFunctionName;
use crate::reach::sets::Interval;

/// How the check runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterCheck {
    /// Runs against the worst-case cyclist per value function and policy.
    pub runs: usize,
    /// The AV's speeds at the start of those runs [m/s].
    pub speed: Interval,
    /// Seed of the starting states (and of the random policy).
    pub seed: u64,
}

impl Default for FilterCheck {
    /// 1000 runs, speeds 8-20 m/s (the hosts of the data), seed 1.
    fn default() -> Self {
        Self { runs: 1000, speed: Interval::new(8.0, 20.0), seed: 1 }
    }
}

/// The check of one value function's filter with one policy underneath.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FilterCheckRow {
    /// The value function the filter decides by.
    pub value_function: ValueFunctionName,
    /// The policy underneath: `random`, or a learned policy's name and seed.
    pub underneath: String,
    /// Whether the filter was on (off: the same runs with the policy alone, for comparison).
    pub filtered: bool,
    /// Against the worst-case cyclist from states across the grid.
    pub worst_case: Summary,
    /// Against the recorded cyclists of the test events.
    pub events: Summary,
    /// The runs of both that reached `V <= 0` (worst case first), each with its cause.
    pub failures: Vec<Run>,
}

/// The whole check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FilterCheckReport {
    /// The margin [m].
    pub margin: f64,
    /// Steps per run (the horizon).
    pub steps: usize,
    /// For each value function: how far `V` falls in one step under the best action.
    pub drops: Vec<(ValueFunctionName, OneStepDrop)>,
    /// The runs.
    pub rows: Vec<FilterCheckRow>,
}

/// Runs the check on every loaded value function, with a random policy and the best run of
/// the learned policy rewarded with it underneath, on the test `scenarios`.
pub fn check_filter(
    config: &Config,
    artifacts: &Artifacts,
    scenarios: &[Scenario],
    check: FilterCheck,
) -> Result<FilterCheckReport> {
    let nav = NavSettings::from_config(config);
    let settings = filter_settings(config, &nav);
    let steps = (config.reachability.horizon / nav.dt).round() as usize;
    let check_settings =
        CheckSettings { steps, vehicle: config.dynamics.vehicle, max_yaw: config.navigation.max_yaw, dt: nav.dt };
    let sampling = StartSampling { runs: check.runs, speed: check.speed, seed: check.seed, margin: settings.margin };
    let mut drops = Vec::new();
    let mut rows = Vec::new();
    for loaded in artifacts.values.iter() {
        let name = loaded.meta.name;
        let filter = SafetyFilter::new(&loaded.value, settings)?;
        let speeds: Vec<f64> = [check.speed.lo, 0.5 * (check.speed.lo + check.speed.hi), check.speed.hi].to_vec();
        drops.push((name, invariance::one_step_drop(&filter, &nav, &speeds, 1.0)));
        let learned = PolicyName::ALL.into_iter().find(|p| p.value_function() == name).and_then(|p| {
            let best = best_run(artifacts.policies.iter().filter(|r| r.meta.name == p).map(|r| &r.meta))?;
            artifacts.policies.iter().find(|r| std::ptr::eq(&r.meta, best))
        });
        let random = Underneath::Random { seed: check.seed };
        let mut under: Vec<(String, Underneath<'_>, bool)> = vec![("random".into(), random, true)];
        if let Some(p) = learned {
            let label = format!("{} seed {}", p.meta.name.as_str(), p.meta.seed);
            under.push((label, Underneath::Greedy(&p.native as &dyn QFunction), true));
        }
        // The same random runs without the filter: what it changes.
        under.push(("random".into(), random, false));
        // A margin no prediction falls below: the filter never steps in (starts keep the margin).
        let off = SafetyFilter::new(&loaded.value, FilterSettings { margin: f64::NEG_INFINITY, ..settings })?;
        for (label, u, filtered) in under {
            let f = if filtered { &filter } else { &off };
            let sampling = StartSampling { margin: settings.margin, ..sampling };
            let worst = against_worst_case(f, &nav, u, check_settings, sampling)
                .with_context(|| format!("the worst-case runs of the {name} filter"))?;
            let recorded = against_events(f, &nav, u, check_settings, scenarios, settings.margin)?;
            let failures = worst.iter().chain(&recorded).filter(|r| r.first_unsafe.is_some()).copied().collect();
            rows.push(FilterCheckRow {
                value_function: name,
                underneath: label,
                filtered,
                worst_case: Summary::of(&worst),
                events: Summary::of(&recorded),
                failures,
            });
        }
    }
    Ok(FilterCheckReport { margin: settings.margin, steps, drops, rows })
}
