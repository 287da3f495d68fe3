//! Table I on the held-out test events: the one evaluation `cyclesafe evaluate` and the
//! service's evaluation job both run.

use std::ops::ControlFlow;

use anyhow::{Context, Result, bail};

use super::ValueFunctions;
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::config::Config;
use crate::data::scene::SceneKind;
use crate::eval::{EvalInputs, Evaluation, PassSettings, RunSummary, TableSettings, evaluate_with_table, yardsticks};
use crate::nav::{NavSettings, PolicyId, QFunction, Scenario};
use crate::reach::ValueFunctionName;
use crate::store::events::StoredEvent;

/// The policies an evaluation runs besides the human driver.
pub struct Contestants<'a> {
    /// Training runs of the built-in policies.
    pub trained: Vec<&'a LoadedPolicy>,
    /// Users' policies.
    pub custom: &'a [super::CustomPolicy],
}

/// Runs the human driver, every training run and each of the users' policies of `runs` on
/// `test`, scores every trajectory by every loaded value function (`scored_by` first) and makes Table I. `progress` gets the
/// fraction done and what runs next; returning `Break` stops the evaluation with
/// [`crate::eval::Cancelled`].
pub fn evaluate_test_events<'a>(
    config: &Config,
    nav: &NavSettings,
    values: &ValueFunctions,
    runs: Contestants<'a>,
    test: &[StoredEvent],
    scored_by: ValueFunctionName,
    progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> Result<(Evaluation, RunSummary)> {
    let scenarios = crate::nav::env::scenarios(test.iter().map(|e| (&e.event, e.id)), nav);
    evaluate_scenarios(config, nav, values, runs, &scenarios, scored_by, progress)
}

/// The scenes of a split's events (docs/model.md section 5a), in the order of their first events:
/// each scene's scenario (its first event's id is the row's) and its kind, read from its
/// kept tracks. An event imported before scenes were recorded is a scene of its own.
pub fn split_scenes(test: &[StoredEvent], nav: &NavSettings) -> Vec<(Scenario, SceneKind)> {
    // The scenes in the order of their first events, each with its events.
    let mut groups: Vec<Vec<&StoredEvent>> = Vec::new();
    let mut place: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
    for e in test {
        match e.scene.map(|scene| *place.entry(scene).or_insert(groups.len())) {
            Some(i) if i < groups.len() => groups[i].push(e),
            _ => groups.push(vec![e]),
        }
    }
    groups
        .into_iter()
        .filter_map(|events| {
            let tracks: Vec<(&crate::data::event::CyclistEvent, i64)> =
                events.iter().map(|e| (&e.event, e.id)).collect();
            let kind = crate::data::scene::classify(&events.iter().map(|e| &e.event).collect::<Vec<_>>());
            Some((Scenario::from_scene(&tracks, nav)?, kind))
        })
        .collect()
}

/// Table I over `scenarios` (the test events', or the test scenes'): as
/// [`evaluate_test_events`].
pub fn evaluate_scenarios<'a>(
    config: &Config,
    nav: &NavSettings,
    values: &ValueFunctions,
    runs: Contestants<'a>,
    scenarios: &[Scenario],
    scored_by: ValueFunctionName,
    progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> Result<(Evaluation, RunSummary)> {
    if scenarios.is_empty() {
        bail!("the store holds no test events; run `cyclesafe data ensure` first");
    }
    let custom = runs.custom;
    let policies: Vec<(PolicyId, &dyn QFunction, &crate::reach::ValueFunction)> = runs
        .trained
        .into_iter()
        .filter_map(|p| {
            let own = &values.get(p.meta.value_function)?.value;
            Some((PolicyId { name: p.meta.name, seed: p.meta.seed }, &p.native as &dyn QFunction, own))
        })
        .collect();
    if policies.is_empty() {
        bail!("no trained policies in {}; run `cyclesafe precompute`", config.artifacts_dir().display());
    }
    let inputs = EvalInputs {
        scenarios,
        nav,
        yardsticks: yardsticks(scored_by, &values.nominal.value, values.comfort.as_ref().map(|c| &c.value))
            .context("evaluation.scored_by")?,
        policies,
        custom: custom.iter().map(|p| (p.label, &p.q as &dyn QFunction)).collect(),
        filter: super::recommend::filter_settings(config, nav),
        passes: PassSettings::from_config(&config.evaluation),
    };
    evaluate_with_table(&inputs, &TableSettings::from_config(&config.evaluation), progress)
}
