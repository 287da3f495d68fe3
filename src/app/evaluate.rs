//! Table I on the held-out test events: the one evaluation `cyclesafe evaluate` and the
//! service's evaluation job both run.

use std::ops::ControlFlow;

use anyhow::{Context, Result, bail};

use super::ValueFunctions;
use crate::artifact::policy_artifact::LoadedPolicy;
use crate::config::Config;
use crate::eval::{EvalInputs, Evaluation, PassSettings, RunSummary, TableSettings, evaluate_with_table, yardsticks};
use crate::nav::{NavSettings, PolicyId, QFunction};
use crate::reach::ValueFunctionName;
use crate::store::events::StoredEvent;

/// Runs the human driver and every loaded policy run on `test`, scores every trajectory by
/// every loaded value function (`scored_by` first) and makes Table I. `progress` gets the
/// fraction done and what runs next; returning `Break` stops the evaluation with
/// [`crate::eval::Cancelled`].
pub fn evaluate_test_events<'a>(
    config: &Config,
    nav: &NavSettings,
    values: &ValueFunctions,
    policies: impl IntoIterator<Item = &'a LoadedPolicy>,
    test: &[StoredEvent],
    scored_by: ValueFunctionName,
    progress: impl FnMut(f64, &str) -> ControlFlow<()>,
) -> Result<(Evaluation, RunSummary)> {
    let scenarios = crate::nav::env::scenarios(test.iter().map(|e| (&e.event, e.id)), nav);
    if scenarios.is_empty() {
        bail!("the store holds no test events; run `cyclesafe data ensure` first");
    }
    let policies: Vec<(PolicyId, &dyn QFunction, &crate::reach::ValueFunction)> = policies
        .into_iter()
        .filter_map(|p| {
            let own = &values.get(p.meta.value_function)?.value;
            Some((PolicyId { name: p.meta.name, seed: p.meta.seed }, &p.q as &dyn QFunction, own))
        })
        .collect();
    if policies.is_empty() {
        bail!("no trained policies in {}; run `cyclesafe precompute`", config.artifacts_dir().display());
    }
    let inputs = EvalInputs {
        scenarios: &scenarios,
        nav,
        yardsticks: yardsticks(scored_by, &values.nominal.value, values.comfort.as_ref().map(|c| &c.value))
            .context("evaluation.scored_by")?,
        policies,
        filter: super::recommend::filter_settings(config, nav),
        passes: PassSettings::from_config(&config.evaluation),
    };
    evaluate_with_table(&inputs, &TableSettings::from_config(&config.evaluation), progress)
}
