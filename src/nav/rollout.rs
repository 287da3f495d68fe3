//! Greedy rollouts of a Q-function on many scenarios at once (one batched inference per
//! step across the episodes still running), optionally through the safety filter.

use ndarray::Array2;

use super::env::{Ending, Episode, NavSettings, OBSERVATION, Scenario, StepRecord};
use super::filter::SafetyFilter;
use super::policy::{QFunction, greedy};
use crate::reach::ValueFunction;

/// One finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeResult {
    /// Sum of rewards.
    pub total_reward: f64,
    /// How it ended.
    pub ending: Ending,
    /// Steps taken.
    pub steps: usize,
    /// Duration [s].
    pub time: f64,
    /// Steps at which the safety filter replaced the policy's action.
    pub interventions: usize,
    /// The steps, when recorded.
    pub records: Vec<StepRecord>,
}

/// Runs `q` greedily on every scenario; the reward's safety term comes from `value`.
/// `progress` sees the number of finished episodes.
pub fn run_greedy(
    q: &dyn QFunction,
    scenarios: &[&Scenario],
    nav: &NavSettings,
    value: &ValueFunction,
    filter: Option<&SafetyFilter<'_>>,
    record: bool,
    mut progress: impl FnMut(usize),
) -> anyhow::Result<Vec<EpisodeResult>> {
    let mut episodes: Vec<Episode<'_>> = scenarios.iter().map(|s| Episode::new(s, nav, value)).collect();
    let mut results: Vec<EpisodeResult> = scenarios
        .iter()
        .map(|_| EpisodeResult {
            total_reward: 0.0,
            ending: Ending::TimeLimit,
            steps: 0,
            time: 0.0,
            interventions: 0,
            records: Vec::new(),
        })
        .collect();
    let mut active: Vec<usize> = (0..episodes.len()).collect();
    let mut finished = 0;
    while !active.is_empty() {
        let mut obs = Array2::<f32>::zeros((active.len(), OBSERVATION));
        let raw: Vec<_> = active.iter().map(|&i| episodes[i].raw_observation()).collect();
        for (row, r) in raw.iter().enumerate() {
            obs.row_mut(row).assign(&ndarray::ArrayView1::from(&r.normalised()));
        }
        let qs = q.q_values(obs.view())?;
        for (row, &i) in active.iter().enumerate() {
            let chosen = nav.actions.get(greedy(qs.row(row).as_slice().expect("rows are contiguous")));
            let action = match filter {
                Some(f) => {
                    // A scene of several cyclists is decided for all at once (docs/model.md
                    // section 8); one cyclist's decision is the scene decision of one.
                    let d = match episodes[i].scenario().cyclist_count() {
                        1 => f.decide(&raw[row], chosen, &nav.actions),
                        _ => f.decide_scene(&episodes[i].scene_observations(), chosen, &nav.actions).decision,
                    };
                    results[i].interventions += usize::from(d.replaced);
                    d.action
                }
                None => chosen,
            };
            let step = episodes[i].step(action);
            let r = &mut results[i];
            r.total_reward += step.reward.total();
            if record {
                r.records.push(step);
            }
        }
        active.retain(|&i| match episodes[i].ending() {
            Some(ending) => {
                let r = &mut results[i];
                r.ending = ending;
                r.steps = episodes[i].steps();
                r.time = episodes[i].time();
                finished += 1;
                progress(finished);
                false
            }
            None => true,
        });
    }
    Ok(results)
}
