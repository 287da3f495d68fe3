//! The safety filter's promise checked on the artifacts (docs/model.md, "The safety
//! filter"): for each value function, how far `V` can fall in one step, and the runs of the
//! filtered AV (over a random policy and over the learned policy rewarded with that value
//! function) against the worst-case cyclist and against its best reply, from states across the
//! grid, near the filter's margin and at the speeds' and the grid's edges, and against the
//! recorded cyclists of the test events. `cyclesafe study filter` prints it; a test keeps it.

use anyhow::{Context, Result};
use serde::Serialize;

use super::Artifacts;
use super::recommend::filter_settings;
use crate::artifact::policy_artifact::best_run;
use crate::config::Config;
use crate::nav::invariance::{
    self, Adversary, CheckSettings, OneStepDrop, Run, StartSampling, Starts, Summary, Underneath, against_events,
    against_worst_case,
};
use crate::nav::scene_check::{SceneSampling, SceneStart, SceneSummary, scene_runs};
use crate::nav::{FilterSettings, NavSettings, PolicyName, QFunction, SafetyFilter, Scenario};
use crate::reach::ValueFunctionName;
use crate::reach::sets::Interval;

/// How the check runs.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterCheck {
    /// Runs per row against a worst-case cyclist.
    pub runs: usize,
    /// Length of each run [s] (at least the horizon of a finite-horizon value).
    pub seconds: f64,
    /// The AV's speeds at the start of runs of the paper's game [m/s] (the game with speed
    /// draws them over its grid).
    pub speed: Interval,
    /// The cyclists played.
    pub adversaries: Vec<Adversary>,
    /// Where runs start.
    pub starts: Vec<Starts>,
    /// Seed of the starting states (and of the random policy).
    pub seed: u64,
    /// Runs start where `V` exceeds this [m] (the filter's margin; set by [`check_filter`]).
    pub margin: f64,
}

impl Default for FilterCheck {
    /// 1000 runs of 10 s, both adversaries, every kind of start, speeds 8-20 m/s in the
    /// paper's game, seed 1.
    fn default() -> Self {
        Self {
            runs: 1000,
            seconds: 10.0,
            speed: Interval::new(8.0, 20.0),
            adversaries: Adversary::ALL.to_vec(),
            starts: Starts::ALL.to_vec(),
            seed: 1,
            margin: 0.0,
        }
    }
}

/// The check of one value function's filter with one policy underneath against one cyclist.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FilterCheckRow {
    /// The value function the filter decides by.
    pub value_function: ValueFunctionName,
    /// The policy underneath: `random`, or a learned policy's name and seed.
    pub underneath: String,
    /// Whether the filter was on (off: the same runs with the policy alone, for comparison).
    pub filtered: bool,
    /// The cyclist: an adversary, or `None` for the recorded cyclists of the test events.
    pub adversary: Option<Adversary>,
    /// Where the worst-case runs started (`None`: the events' own starts).
    pub starts: Option<Starts>,
    /// What the runs show.
    pub summary: Summary,
    /// The first runs that reached `V <= 0` or collided (at most 20), each with its cause.
    pub failures: Vec<Run>,
    /// Against a worst-case cyclist: the drawn starts with `V > margin` that the filter's
    /// backup could not keep above the margin, and so were not run.
    pub uncertified_starts: Option<usize>,
}

/// The whole check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FilterCheckReport {
    /// The margin [m].
    pub margin: f64,
    /// Steps per run.
    pub steps: usize,
    /// For each value function: the game, the horizon it was solved to and whether it
    /// converged.
    pub values: Vec<(ValueFunctionName, String, f64, Option<bool>)>,
    /// For each value function: how far `V` falls in one step under the best action.
    pub drops: Vec<(ValueFunctionName, OneStepDrop)>,
    /// The runs.
    pub rows: Vec<FilterCheckRow>,
}

/// The rows of one filter and one policy underneath: every adversary from every kind of
/// start, and the recorded cyclists.
#[allow(clippy::too_many_arguments)]
fn rows_of(
    name: ValueFunctionName,
    label: &str,
    filter: &SafetyFilter<'_>,
    filtered: bool,
    under: Underneath<'_>,
    nav: &NavSettings,
    settings: CheckSettings,
    check: &FilterCheck,
    scenarios: &[Scenario],
) -> Result<Vec<FilterCheckRow>> {
    let margin = check.margin;
    let mut rows = Vec::new();
    let failures = |runs: &[Run]| -> Vec<Run> {
        runs.iter().filter(|r| r.first_unsafe.is_some() || r.collided).take(20).copied().collect()
    };
    for &adversary in &check.adversaries {
        for &starts in &check.starts {
            let sampling = StartSampling { runs: check.runs, margin, speed: check.speed, starts, seed: check.seed };
            let drawn = against_worst_case(filter, nav, under, settings, sampling, adversary).with_context(|| {
                format!("the {name} filter's runs {} against the {}", starts.as_str(), adversary.as_str())
            })?;
            rows.push(FilterCheckRow {
                value_function: name,
                underneath: label.to_owned(),
                filtered,
                adversary: Some(adversary),
                starts: Some(starts),
                summary: Summary::of(&drawn.runs),
                failures: failures(&drawn.runs),
                uncertified_starts: Some(drawn.uncertified),
            });
        }
    }
    let recorded = against_events(filter, nav, under, settings, scenarios, margin)?;
    rows.push(FilterCheckRow {
        value_function: name,
        underneath: label.to_owned(),
        filtered,
        adversary: None,
        starts: None,
        summary: Summary::of(&recorded),
        failures: failures(&recorded),
        uncertified_starts: None,
    });
    Ok(rows)
}

/// Runs the check on every loaded value function, with a random policy and the best run of
/// the learned policy rewarded with it underneath, on the test `scenarios`.
pub fn check_filter(
    config: &Config,
    artifacts: &Artifacts,
    scenarios: &[Scenario],
    check: &FilterCheck,
) -> Result<FilterCheckReport> {
    let nav = NavSettings::from_config(config);
    let settings = filter_settings(config, &nav);
    let check = &FilterCheck { margin: settings.margin, ..check.clone() };
    let steps = (check.seconds / nav.dt).round() as usize;
    let check_settings = CheckSettings { steps, max_yaw: config.dynamics.vehicle.max_yaw, dt: nav.dt };
    let mut drops = Vec::new();
    let mut rows = Vec::new();
    let mut values = Vec::new();
    for loaded in artifacts.values.iter() {
        let name = loaded.meta.name;
        let vf = &loaded.value;
        values.push((name, vf.model().game_name().to_owned(), vf.horizon(), vf.converged()));
        let filter = SafetyFilter::new(vf, settings)?;
        let speeds: Vec<f64> = [check.speed.lo, 0.5 * (check.speed.lo + check.speed.hi), check.speed.hi].to_vec();
        drops.push((name, invariance::one_step_drop(&filter, &nav, &speeds, 1.0)));
        let learned = PolicyName::ALL.into_iter().find(|p| p.value_function() == name).and_then(|p| {
            let best = best_run(artifacts.policies.iter().filter(|r| r.meta.name == p).map(|r| &r.meta))?;
            artifacts.policies.iter().find(|r| std::ptr::eq(&r.meta, best))
        });
        let random = Underneath::Random { seed: check.seed };
        rows.extend(rows_of(name, "random", &filter, true, random, &nav, check_settings, check, scenarios)?);
        if let Some(p) = learned {
            let label = format!("{} seed {}", p.meta.name.as_str(), p.meta.seed);
            let greedy = Underneath::Greedy(&p.native as &dyn QFunction);
            rows.extend(rows_of(name, &label, &filter, true, greedy, &nav, check_settings, check, scenarios)?);
        }
        // The same random runs without the filter, against d* from across the grid: what it
        // changes. (A margin no prediction falls below: the filter never steps in.)
        let off = SafetyFilter::new(vf, FilterSettings { margin: f64::NEG_INFINITY, ..settings })?;
        let only =
            FilterCheck { adversaries: vec![Adversary::WorstCase], starts: vec![Starts::Uniform], ..check.clone() };
        let mut unfiltered = rows_of(name, "random", &off, false, random, &nav, check_settings, &only, scenarios)?;
        unfiltered.retain(|r| r.adversary.is_some());
        rows.extend(unfiltered);
    }
    Ok(FilterCheckReport { margin: settings.margin, steps, values, drops, rows })
}

/// The scene check of one value function's filter with one policy underneath, from one kind
/// of scene start against every cyclist playing one adversary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SceneCheckRow {
    /// The value function the filter decides by.
    pub value_function: ValueFunctionName,
    /// The policy underneath: `random`, or a learned policy's name and seed.
    pub underneath: String,
    /// Where the runs started.
    pub starts: SceneStart,
    /// How every cyclist played.
    pub adversary: Adversary,
    /// What the runs show.
    pub summary: SceneSummary,
}

/// The filter's promise in scenes (docs/model.md section 5a): for every loaded value function
/// of the game with speed, a random policy and the best run of the learned policy rewarded
/// with it underneath, every kind of scene start, both adversaries; `check.runs` runs of
/// `check.seconds` each.
pub fn check_filter_scenes(config: &Config, artifacts: &Artifacts, check: &FilterCheck) -> Result<Vec<SceneCheckRow>> {
    let nav = NavSettings::from_config(config);
    let settings = filter_settings(config, &nav);
    let steps = (check.seconds / nav.dt).round() as usize;
    let check_settings = CheckSettings { steps, max_yaw: config.dynamics.vehicle.max_yaw, dt: nav.dt };
    let mut rows = Vec::new();
    for loaded in artifacts.values.iter() {
        let name = loaded.meta.name;
        let filter = SafetyFilter::new(&loaded.value, settings)?;
        let learned = PolicyName::ALL.into_iter().find(|p| p.value_function() == name).and_then(|p| {
            let best = best_run(artifacts.policies.iter().filter(|r| r.meta.name == p).map(|r| &r.meta))?;
            artifacts.policies.iter().find(|r| std::ptr::eq(&r.meta, best))
        });
        let mut under = vec![("random".to_owned(), Underneath::Random { seed: check.seed })];
        if let Some(p) = learned {
            let label = format!("{} seed {}", p.meta.name.as_str(), p.meta.seed);
            under.push((label, Underneath::Greedy(&p.native as &dyn QFunction)));
        }
        for (label, underneath) in &under {
            for starts in SceneStart::ALL {
                for &adversary in &check.adversaries {
                    let sampling =
                        SceneSampling { runs: check.runs, margin: settings.margin, starts, seed: check.seed };
                    let runs = scene_runs(&filter, &nav, *underneath, check_settings, sampling, adversary)
                        .with_context(|| format!("the {name} filter's {} scenes", starts.as_str()))?;
                    rows.push(SceneCheckRow {
                        value_function: name,
                        underneath: label.clone(),
                        starts,
                        adversary,
                        summary: SceneSummary::of(&runs),
                    });
                }
            }
        }
    }
    Ok(rows)
}
